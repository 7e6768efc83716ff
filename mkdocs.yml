site_name: gcf_jax
site_description: Geometric Contact Flows in JAX and Equinox
repo_name: gcf_jax
docs_dir: docs
site_dir: site
strict: true
# Every problem a link can have is a warning, so that `--strict` fails on it.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
exclude_docs: |
  figures/*.py

theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - search.suggest
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      # The results page includes the files under benchmarks/results/ as they are.
      base_path: [!relative $config_dir]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings are Markdown with `**Arguments:**` sections: render them as
            # Markdown, without parsing sections.
            docstring_style: null
            show_source: false
            members_order: source
            group_by_category: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: false
            separate_signature: true
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Concepts: concepts.md
  - User guide: guide.md
  - How-to:
      - Train on your own data: howto/own-data.md
      - Choose a latent Hamiltonian: howto/latent.md
      - Avoid obstacles: howto/obstacles.md
      - The safe stop: howto/safe-stop.md
      - Compare with the baselines: howto/baselines.md
      - Run the paper's experiments: howto/experiments.md
      - Several devices: howto/devices.md
      - Deploy a skill: howto/deploy.md
  - Gallery: gallery.md
  - Results: results.md
  - API reference:
      - gcf_jax: api/index.md
      - gcf_jax.data: api/data.md
      - gcf_jax.canonical: api/canonical.md
      - gcf_jax.hamiltonians: api/hamiltonians.md
      - gcf_jax.nn: api/nn.md
      - gcf_jax.control: api/control.md
      - gcf_jax.evaluate: api/evaluate.md
      - gcf_jax.metrics: api/metrics.md
      - gcf_jax.baselines: api/baselines.md
      - gcf_jax.recipes: api/recipes.md
      - gcf_jax.plot: api/plot.md
