"""Generalisation of controlled rollouts from a grid of starts (paper Table 6).

Rollouts from a `grid × grid` grid of starts over the data's bounding box (margin 0.1, at
rest with the data's initial action: `gcf.evaluate.grid_starts`) on LASA Leaf_2, scored by
the convergence ratio (eps 0.02, normalised positions against the demonstrations), for
three settings of the default model (`gcf.recipes.configuration()`, N = 5):

- `ensemble + control`: the ensemble with the controller that `gcf evaluate` scores
  (`gcf.evaluate.control_config`: the uncertainty of the decoded position, above a
  quantile of it on the demonstrations, `gcf.evaluate.CONTROL_FLOOR_QUANTILE`; the results
  file records the floor it was measured with);
- `ensemble, no control`: the same latent flow with `u = 0`;
- `single member + control`: a one-member GCF made of member 0 (its uncertainty is zero,
  so the control vanishes: the paper's ablation point, without retraining).

    python benchmarks/control_generalisation.py [--model DIR] [--grid 10] [--quick]

writes `benchmarks/results/control_generalisation.json` and the violin plot
`docs/figures/control_violin.png` (with `--quick`: a toy model, outputs under `--out`).
The paper reports 0.69 ± 0.19 for GCF with control on LASA.
"""

import argparse
import dataclasses
import json
import pathlib
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import gcf_jax as gcf  # noqa: E402
from gcf_jax.recipes import default_run_dir, load_dataset, load_or_train  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]

def run(model, dataset, *, grid, config, steps=None):
    settings = {
        "ensemble + control": (model, True),
        "ensemble, no control": (model, False),
        "single member + control": (gcf.single_member(model, 0), True),
    }
    results = {}
    for name, (m, control) in settings.items():
        t0 = time.perf_counter()
        r = gcf.evaluate.generalisation(m, dataset, grid=grid, config=config, control=control, steps=steps)
        r["seconds"] = time.perf_counter() - t0
        print(f"{name:26s} convergence ratio {r['mean']:.3f} ± {r['std']:.3f}  ({r['seconds']:.0f} s)", flush=True)
        results[name] = r
    return results


def violin(results, path):
    fig, ax = plt.subplots(figsize=(6, 3.5))
    names = list(results)
    ax.violinplot([results[n]["ratios"] for n in names], showmeans=True)
    ax.set_xticks(range(1, len(names) + 1), names, fontsize=8)
    ax.set_ylabel("convergence ratio")
    ax.set_ylim(0, 1)
    ax.set_title("Rollouts from a grid of starts (LASA Leaf_2)")
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--model", default=str(default_run_dir("leaf2")),
        help="a `gcf train` run (trained there with the defaults if absent; default ./gcf_runs/leaf2)",
    )
    parser.add_argument("--grid", type=int, default=10)
    parser.add_argument("--quick", action="store_true", help="toy model and grid, for the tests")
    parser.add_argument("--out", default=None, help="output directory (default: the repository's)")
    args = parser.parse_args(argv)

    if args.quick:
        import jax.random as jr

        dataset = load_dataset("damped_oscillator")
        model = gcf.GCF(dataset.dim, key=jr.key(0), ensemble=2, num_flows=2, features=16)
        model, _ = gcf.fit(model, dataset, gcf.TrainConfig(epochs=20, chunk=20, progress=False))
        grid, steps = 2, 20
    else:
        model, dataset = load_or_train(args.model)
        grid, steps = args.grid, None
    out = pathlib.Path(args.out) if args.out else None
    json_path = (out or ROOT / "benchmarks" / "results") / "control_generalisation.json"
    png_path = (out or ROOT / "docs" / "figures") / "control_violin.png"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    png_path.parent.mkdir(parents=True, exist_ok=True)

    config = gcf.evaluate.control_config(model, dataset)
    results = run(model, dataset, grid=grid, config=config, steps=steps)
    violin(results, png_path)
    summary = {
        "dataset": dataset.name,
        "ensemble": model.ensemble,
        "grid": grid,
        "config": dataclasses.asdict(config),
        "floor_quantile": gcf.evaluate.CONTROL_FLOOR_QUANTILE[config.uncertainty],
        "paper_gcf_with_control": "0.69 ± 0.19",
        **{
            name: {k: r[k] for k in ("mean", "std", "ratios", "steps", "diverged", "seconds")}
            for name, r in results.items()
        },
    }
    json_path.write_text(json.dumps(summary, indent=2))
    print(f"wrote {json_path} and {png_path}")
    return summary


if __name__ == "__main__":
    main()
