"""GCF's ablations: one switch of the model or of its training at a time, against the default.

    python benchmarks/ablations.py EXPERIMENT [--datasets lasa:Leaf_2 ...] [--seeds 3]
        [--epochs N] [--out benchmarks/results] [--quick]

EXPERIMENT is one of

- `ensemble`: the demo's five-member ensemble against a one-member model, both trained as
  models, with and without the uncertainty-aware control (paper: 0.69 against 0.61 on the
  convergence ratio with control);
- `contact_vs_diffeo`: the contact maps against general diffeomorphisms (`maps="diffeo"`);
- `latent_weight`: the latent term's weight `w_z` in {0, 0.001, 0.01, 0.1, 1}: ambient and
  latent DTWD;
- `hamiltonian_terms`: the flows' Hamiltonians in full, with `M ≡ 1` (`mass=False`), with
  `F ≡ 0` (`potential_f=False`), and both;
- `networks`: RFF, RBF and MLP scalar networks inside the flows.

Every variant is the demo's model and training (`gcf.recipes.DEMO_MODEL`,
`configuration("demo")`) with its one change. The seeds of a variant are independent
trainings run as one compiled program (`gcf.fit_trials`, model keys and training seeds `0 …
S-1`; on the CPU one after another, vmapped with `--batched`). Scores are `gcf.evaluate`'s:
DTWD (data units), the convergence ratio from its 10 × 10 grid (starts at rest, s = s0) and,
for `ensemble`, with control; `latent_weight` adds the latent DTWD, between the encoded
demonstrations and the latent flow from their first states (normalised units). Writes
`ablation_EXPERIMENT.{json,md}`: mean ± std over seeds of each variant on each dataset, our
ordering of the variants, and the paper's where this project has it. Rows of other datasets
measured before into the same `--out` with the same settings are kept, so that an ablation
can be run one dataset at a time. `--quick`: tiny models, 4 epochs, one seed, the damped
oscillator.
"""

import argparse
import dataclasses
import json
import pathlib
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_MODEL, configuration, load_dataset

from _results import earlier_rows, write_results
from _runs import release_compiled

ROOT = pathlib.Path(__file__).resolve().parents[1]
QUICK_MODEL = dict(ensemble=2, num_flows=2, features=8)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One change to the demo: model fields and training fields."""

    label: str
    model: dict = dataclasses.field(default_factory=dict)
    train: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Experiment:
    """Variants compared on datasets by `metric` (lower is better for DTWD, higher for ratios)."""

    question: str
    variants: tuple
    datasets: tuple = ("lasa:Leaf_2", "lasa:Snake")
    metric: str = "dtwd_mean"
    control: bool = False
    latent: bool = False
    paper: str | None = None  # the paper's ordering, where this project has it


EXPERIMENTS = {
    "ensemble": Experiment(
        "Does the ensemble (and the control its uncertainty drives) return to the data more often than one member?",
        (Variant("N = 5"), Variant("N = 1", model={"ensemble": 1})),
        metric="convergence_ratio_control", control=True,
        paper="N = 5 > N = 1 on the convergence ratio with control (0.69 against 0.61)",
    ),
    "contact_vs_diffeo": Experiment(
        "Do contact maps fit and generalise better than general diffeomorphisms?",
        (Variant("contact"), Variant("diffeo", model={"maps": "diffeo"})),
    ),
    "latent_weight": Experiment(
        "How does the latent term's weight trade ambient fit for latent fit?",
        tuple(Variant(f"w_z = {w:g}", train={"w_z": w}) for w in (0.0, 0.001, 0.01, 0.1, 1.0)),
        latent=True,
    ),
    "hamiltonian_terms": Experiment(
        "What do the flows' mass term M and potential F add?",
        (
            Variant("full"), Variant("M ≡ 1", model={"mass": False}),
            Variant("F ≡ 0", model={"potential_f": False}),
            Variant("M ≡ 1, F ≡ 0", model={"mass": False, "potential_f": False}),
        ),
    ),
    "networks": Experiment(
        "Which scalar network inside the flows fits best?",
        (Variant("RFF"), Variant("RBF", model={"network": "rbf"}), Variant("MLP", model={"network": "mlp"})),
    ),
}  # fmt: skip


@eqx.filter_jit
def _encode_states(model: gcf.GCF, xs):
    return jax.vmap(model.encode_mean_normalised)(xs)


@eqx.filter_jit
def _latent_path(model: gcf.GCF, z0, ts):
    return model.latent_trajectory(z0, ts)


def latent_dtwd(model: gcf.GCF, dataset) -> float:
    """Mean over the demonstrations of the DTWD between their encoded states and the latent
    flow from the encoding of their first state (normalised units, full latent state)."""
    # The model is an argument of module-level programs: every trained model of the same
    # structure reuses their compilation (`jax.jit` of a bound method would hash the model).
    scores = []
    for x, t in zip(dataset.states, dataset.times):
        z = np.asarray(_encode_states(model, jnp.asarray(x)))
        path = _latent_path(model, jnp.asarray(z[0]), jnp.asarray(t - t[0]))
        scores.append(gcf.metrics.dtwd(np.asarray(path), z))
    return float(np.mean(scores))


def measure(experiment: Experiment, variant: Variant, dataset, *, seeds: int, epochs, quick: bool, batched=None) -> dict:
    base = QUICK_MODEL if quick else DEMO_MODEL
    fields = {**base, **variant.model}
    config = dataclasses.replace(configuration("demo", epochs=epochs), **variant.train)
    if quick:
        config = dataclasses.replace(config, epochs=epochs or 4, chunk=2, reach_starts=2, reach_steps=4, agree_starts=4)
    config = dataclasses.replace(config, progress=not quick)
    models = [gcf.make_model("gcf", dataset.dim, key=jr.key(s), **fields) for s in range(seeds)]
    t0 = time.perf_counter()
    trained, history = gcf.fit_trials(models, [dataset] * seeds, config, seeds=list(range(seeds)), batched=batched)
    seconds = time.perf_counter() - t0
    grid = 3 if quick else 10
    control = experiment.control
    scores = [gcf.evaluate.evaluate(m, dataset, grid=grid, control=control) for m in trained]
    keys = ["dtwd_mean", "convergence_ratio"] + (["convergence_ratio_control"] if control else [])
    row = {"variant": variant.label, "epochs": config.epochs, "seeds": seeds, "units": scores[0]["units"]}
    for key in keys:
        values = [s[key] for s in scores]
        row[key] = float(np.mean(values))
        row[f"{key}_std"] = float(np.std(values))
        row[f"{key}_per_seed"] = values
    if experiment.latent:
        values = [latent_dtwd(m, dataset) for m in trained]
        row["latent_dtwd"], row["latent_dtwd_std"] = float(np.mean(values)), float(np.std(values))
    row["train_seconds"] = seconds
    return row


def ordering(experiment: Experiment, rows: dict) -> str:
    """Our ordering of the variants by the experiment's metric, and whether the paper's holds."""
    lower_better = experiment.metric.startswith("dtwd")
    sign = "<" if lower_better else ">"
    scored = [r for r in rows.values() if "failed" not in r and np.isfinite(r[experiment.metric])]
    best_first = sorted(scored, key=lambda r: r[experiment.metric] * (1 if lower_better else -1))
    ours = f" {sign} ".join(r["variant"] for r in best_first)
    if experiment.paper is None:
        return f"{ours} on {experiment.metric}; the paper's ordering is not given here."
    expected = experiment.paper.split(" on ")[0].split(f" {sign} ")
    got = [r["variant"] for r in best_first if r["variant"] in expected]
    if len(got) < len(expected):
        missing = ", ".join(v for v in expected if v not in got)
        return f"{experiment.paper} (paper): not checked, no score for {missing}."
    verdict = "holds" if got == expected else f"does not: ours is {ours}"
    return f"{experiment.paper} (paper): {verdict}."


def defaults(experiment: Experiment, quick: bool) -> tuple[list, int]:
    """The datasets and the seeds per variant of a run without `--datasets` and `--seeds`."""
    return (["damped_oscillator"] if quick else list(experiment.datasets)), (1 if quick else 3)


def command(name: str, experiment: Experiment, results: dict, settings: dict) -> str:
    """The arguments of the run that measured `results`: those that differ from the defaults."""
    quick = settings["quick"]
    specs, seeds = defaults(experiment, quick)
    args = [name]
    if list(results) != specs:
        args += ["--datasets", *results]
    if settings["seeds"] != seeds:
        args += ["--seeds", str(settings["seeds"])]
    if settings["epochs"] is not None:
        args += ["--epochs", str(settings["epochs"])]
    if settings.get("batched"):
        args.append("--batched")
    return " ".join(args + (["--quick"] if quick else []))


def markdown(name: str, experiment: Experiment, results: dict, settings: dict) -> str:
    cols = ["DTWD", "ratio"] + (["ratio, control"] if experiment.control else []) + (["latent DTWD"] if experiment.latent else [])
    lines = [
        f"# Ablation: {name}",
        "",
        f"`python benchmarks/ablations.py {command(name, experiment, results, settings)}`: "
        f"{experiment.question} The demo's model and training with one change per variant; "
        f"mean ± std over {settings['seeds']} seed(s) (`gcf.fit_trials`); DTWD in data units, "
        "ratios from the 10 × 10 grid of `gcf evaluate` (starts at rest, s = s0).",
        "",
        "| dataset | variant | " + " | ".join(cols) + " | train s |",
        "|---|---|" + "---|" * len(cols) + "---|",
    ]
    for spec, rows in results.items():
        for r in rows.values():
            if "failed" in r:
                lines.append(f"| {spec} | {r['variant']} | failed: {r['failed']} |" + " |" * len(cols))
                continue
            cells = [f"{r['dtwd_mean']:.3g} ± {r['dtwd_mean_std']:.2g} {r['units']}",
                     f"{r['convergence_ratio']:.3f} ± {r['convergence_ratio_std']:.3f}"]
            if experiment.control:
                cells.append(f"{r['convergence_ratio_control']:.3f} ± {r['convergence_ratio_control_std']:.3f}")
            if experiment.latent:
                cells.append(f"{r['latent_dtwd']:.3g} ± {r['latent_dtwd_std']:.2g}")
            lines.append(f"| {spec} | {r['variant']} | " + " | ".join(cells) + f" | {r['train_seconds']:.0f} |")
    lines.append("")
    for spec, rows in results.items():
        lines.append(f"- {spec}: {ordering(experiment, rows)}")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment", choices=sorted(EXPERIMENTS), help="which ablation")
    parser.add_argument("--datasets", nargs="+", default=None, help="dataset specs (default: the experiment's)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per variant (default 3; --quick: 1)")
    parser.add_argument("--epochs", type=int, default=None, help="default: the demo's")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--batched", action="store_true", help="vmap the seeds (gcf.fit_trials(batched=True)) also on the CPU")
    parser.add_argument("--quick", action="store_true", help="tiny sizes on the damped oscillator, for the tests")
    args = parser.parse_args(argv)
    experiment = EXPERIMENTS[args.experiment]
    default_specs, default_seeds = defaults(experiment, args.quick)
    seeds = args.seeds or default_seeds
    if seeds < 1:
        parser.error(f"--seeds must be >= 1, got {seeds}")
    specs = args.datasets or default_specs
    name = f"ablation_{args.experiment}"
    settings = {"experiment": args.experiment, "seeds": seeds, "epochs": args.epochs, "quick": args.quick}
    if args.batched:
        settings["batched"] = True
    # Datasets measured before with the same settings keep their rows; these are redone.
    results = {k: v for k, v in earlier_rows(args.out, name, settings).items() if k not in specs}
    for spec in specs:
        release_compiled()
        quick_data = args.quick and spec == "damped_oscillator"
        dataset = gcf.data.damped_oscillator(num_trajectories=2, duration=2.0, dt=0.1) if quick_data else load_dataset(spec)
        results[spec] = {}
        for variant in experiment.variants:
            try:
                row = measure(
                    experiment, variant, dataset, seeds=seeds, epochs=args.epochs, quick=args.quick,
                    batched=True if args.batched else None,
                )
            except ValueError as err:  # recorded; the next variant runs
                row = {"variant": variant.label, "failed": f"{type(err).__name__}: {err}"}
            results[spec][variant.label] = row
            print(json.dumps({"dataset": spec, **{k: v for k, v in row.items() if not k.endswith("per_seed")}}), flush=True)
            write_results(args.out, name, settings, results, markdown(args.experiment, experiment, results, settings))
    text = markdown(args.experiment, experiment, results, settings)
    print(text)
    write_results(args.out, name, settings, results, text, say=True)
    return results


if __name__ == "__main__":
    main()
