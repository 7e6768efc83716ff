"""The paper's handwriting experiments: reconstruction (DTWD) and generalisation (convergence
ratio from a grid of starts) of GCF, EF, NCDS and DHNN on LASA and DigiLeTs shapes.

    python benchmarks/handwriting.py [--datasets lasa:Leaf_2 lasa:Snake digilets:l ...]
        [--methods gcf ef ncds dhnn] [--epochs N] [--digilets DIR] [--runs DIR]
        [--out benchmarks/results] [--quick]

Every model is trained once per dataset by `gcf.fit` (`gcf.recipes.train_run`: GCF with the
demo's model and training, each baseline with its authors' settings, `gcf.recipes.training`;
a run already in `--runs DIR` with the same settings is measured again, not retrained)
and scored by `gcf.evaluate` from the same start states: DTWD of the reproduced
demonstrations (data units), and the convergence ratio of rollouts from the 10 × 10 grid
(starts at rest, s = s0), GCF also with its uncertainty-aware control. Writes
`handwriting.{json,md}` (DTWD) and `generalisation.{json,md}` (ratios) with the paper's
figures where this project has them, one sentence per dataset on whether the paper's
ordering holds, and `generalisation.png` (the per-start ratios as violins). DigiLeTs symbols
need the dataset (`--digilets DIR` or `GCF_DIGILETS_DIR`) and are skipped, with a note,
without it. `--quick`: Leaf_2 only, tiny models, 4 epochs (for the tests).
"""

import argparse
import json
import pathlib
import tempfile

import numpy as np

import gcf_jax as gcf

from _results import earlier_rows, write_results
from _runs import DIGILETS, config_of, digilets_root, model_fields, release_compiled, trained_run

ROOT = pathlib.Path(__file__).resolve().parents[1]
DATASETS = ("lasa:Leaf_2", "lasa:Snake", "digilets:l", "digilets:d", "digilets:e", "digilets:4")
METHODS = ("gcf", "ef", "ncds", "dhnn")
NAMES = {"gcf": "GCF", "ef": "EF", "ncds": "NCDS", "dhnn": "DHNN"}
# The paper's LASA figures as this project has them (issue 12's table): DTWD in the paper's
# own units (GCF 0.44, EF 0.43) and convergence ratios (GCF with control 0.69, EF 0.49,
# NCDS 0.94). None where the paper's value is not known here.
PAPER = {
    "dtwd_mean": {"gcf": 0.44, "ef": 0.43, "ncds": None, "dhnn": None},
    "ratio": {"gcf": 0.69, "ef": 0.49, "ncds": 0.94, "dhnn": None},
}


def measure(spec, method, run_dir, *, epochs, root, quick) -> dict:
    config, fields = config_of(method, epochs, quick), model_fields(method, quick)
    model, dataset, _, seconds = trained_run(spec, run_dir, config=config, root=root, model=method, **fields)
    control = method == "gcf"
    result = gcf.evaluate.evaluate(model, dataset, grid=3 if quick else 10, control=control)
    return {
        "method": method,
        "epochs": config.epochs,
        "units": result["units"],
        "dtwd_mean": result["dtwd_mean"],
        "dtwd_std": result["dtwd_std"],
        "dtwd_per_point_mean": result["dtwd_per_point_mean"],
        "convergence_ratio": result["convergence_ratio"],
        "convergence_ratios": result["convergence_ratios"],
        # GCF's generalisation is with its control, as in the paper; the others have none.
        "ratio": result["convergence_ratio_control"] if control else result["convergence_ratio"],
        "ratios": result["convergence_ratios_control"] if control else result["convergence_ratios"],
        "grid_rollouts_diverged": result["grid_rollouts_diverged"],
        "train_seconds": seconds,
    }


def ordering(rows: dict, key: str, lower_better: bool) -> str:
    """Our ordering of the methods by `key` on one dataset and whether the paper's holds."""
    sign = " < " if lower_better else " > "
    scored = [r for r in rows.values() if "failed" not in r and np.isfinite(r[key])]
    best = sorted(scored, key=lambda r: r[key] if lower_better else -r[key])
    ours = sign.join(NAMES[r["method"]] for r in best)
    paper = {m: v for m, v in PAPER[key].items() if v is not None and any(r["method"] == m for r in scored)}
    if len(paper) < 2:
        return f"{ours}; the paper's figures for these methods are not given here."
    expected = sorted(paper, key=lambda m: paper[m] if lower_better else -paper[m])
    got = [r["method"] for r in best if r["method"] in paper]
    theirs = sign.join(NAMES[m] for m in expected)
    return f"{theirs} (paper, LASA): {'holds' if got == expected else 'does not: ours is ' + ours}."


def columns(results: dict) -> list:
    """The methods measured on any dataset of `results`, in the paper's order."""
    return [m for m in METHODS if any(m in rows for rows in results.values())]


def markdown(results: dict, *, key: str, settings: dict) -> str:
    dtwd, methods = key == "dtwd_mean", columns(results)
    title = "Handwriting: reconstruction (DTWD)" if dtwd else "Handwriting: generalisation (convergence ratio)"
    what = (
        "DTWD of the reproduced demonstrations, mean ± std over them, data units"
        if dtwd else "convergence ratio from the 10 × 10 grid (starts at rest, s = s0); GCF with "
        "its uncertainty-aware control (without it in brackets), the others have none"
    )  # fmt: skip
    lines = [
        f"# {title}",
        "",
        f"`python benchmarks/handwriting.py{' --quick' if settings['quick'] else ''}`: each method "
        f"trained once per dataset with its own defaults; {what}.",
        "",
        "| dataset | " + " | ".join(NAMES[m] for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for spec, rows in results.items():
        if "skipped" in rows:
            lines.append(f"| {spec} | skipped: {rows['skipped']} |" + " |" * (len(methods) - 1))
            continue
        cells = []
        for m in methods:
            r = rows.get(m)
            if r is None:
                cells.append("—")
            elif "failed" in r:
                cells.append(f"failed: {r['failed']}")
            elif dtwd:
                cells.append(f"{r['dtwd_mean']:.1f} ± {r['dtwd_std']:.1f} {r['units']}")
            else:
                extra = f" ({r['convergence_ratio']:.3f})" if m == "gcf" else ""
                cells.append(f"{r['ratio']:.3f}{extra}")
        lines.append(f"| {spec} | " + " | ".join(cells) + " |")
    paper = PAPER[key]
    lines += ["", "The paper (LASA, its units): " + ", ".join(
        f"{NAMES[m]} {v}" for m, v in paper.items() if v is not None) + ".", ""]  # fmt: skip
    for spec, rows in results.items():
        if "skipped" not in rows:
            lines.append(f"- {spec}: {ordering(rows, key, lower_better=dtwd)}")
    return "\n".join(lines) + "\n"


def violin(results: dict, path: pathlib.Path, methods) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    specs = [s for s, rows in results.items() if "skipped" not in rows]
    if not specs:
        return
    fig, axes = plt.subplots(1, len(specs), figsize=(3.2 * len(specs), 3.2), squeeze=False)
    for ax, spec in zip(axes[0], specs):
        rows = results[spec]
        names = [m for m in methods if m in rows and "failed" not in rows[m]]
        ax.violinplot([rows[m]["ratios"] for m in names], showmedians=True)
        ax.set_xticks(range(1, len(names) + 1), [NAMES[m] for m in names])
        ax.set_title(spec)
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("convergence ratio per start")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=None, help="dataset specs (default: the paper's six)")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--epochs", type=int, default=None, help="default: each method's own")
    parser.add_argument("--digilets", default=DIGILETS)
    parser.add_argument("--runs", default=None, help="where to keep the trained runs (default: a temporary folder); a run already there with the same settings is measured, not retrained")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--quick", action="store_true", help="Leaf_2, tiny models, 4 epochs: for the tests")
    args = parser.parse_args(argv)
    specs = args.datasets or (["lasa:Leaf_2"] if args.quick else list(DATASETS))
    runs = pathlib.Path(args.runs or tempfile.mkdtemp(prefix="handwriting_"))
    settings = {"epochs": args.epochs, "quick": args.quick}
    # Rows measured before with the same settings are kept: other datasets', and on these
    # datasets the methods not among `--methods` (`--methods ncds` redoes one method).
    results = earlier_rows(args.out, "handwriting", settings)
    out = pathlib.Path(args.out)

    def write(say=False):
        for name, key in (("handwriting", "dtwd_mean"), ("generalisation", "ratio")):
            write_results(out, name, settings, results, markdown(results, key=key, settings=settings), say=say)
        violin(results, out / "generalisation.png", columns(results))

    for spec in specs:
        release_compiled()
        root, why = digilets_root(spec, args.digilets)
        if why:
            results[spec] = {"skipped": why}
            print(f"{spec}: skipped, {why}", flush=True)
            continue
        kept = {m: r for m, r in results.get(spec, {}).items() if m in METHODS and m not in args.methods}
        results[spec] = kept
        for method in args.methods:
            run_dir = runs / f"{spec.replace(':', '_')}_{method}"
            try:
                row = measure(spec, method, run_dir, epochs=args.epochs, root=root, quick=args.quick)
            except ValueError as err:  # recorded; the next method runs
                row = {"method": method, "failed": f"{type(err).__name__}: {err}"}
            results[spec][method] = row
            results[spec] = {m: results[spec][m] for m in METHODS if m in results[spec]}  # the paper's order
            print(json.dumps({"dataset": spec, **{k: v for k, v in row.items() if k not in ("ratios", "convergence_ratios")}}), flush=True)
            write()  # after every model: a long run keeps what it measured
    write(say=True)
    print(markdown(results, key="dtwd_mean", settings=settings))
    print(markdown(results, key="ratio", settings=settings))
    return results


if __name__ == "__main__":
    main()
