"""Seconds per training epoch of `gcf.fit_trials`, vmapped and mapped, against `gcf.fit`.

    python benchmarks/trials_speed.py [--trials 3] [--chunk 10] [--repeats 3] [--out benchmarks/results] [--quick]

The demo's model and training (`gcf.recipes.DEMO_MODEL`, `configuration("demo")`) on LASA
Leaf_2: one `fit`, then `fit_trials` with one trial and with `--trials` trials, each
`batched=True` (the trials as one vmapped batch) and `batched=False` (one after another
inside the compiled program, `jax.lax.map`). Each figure is the median compiled chunk over
`--repeats` chunks after the first, per epoch, and per trial. Writes `trials_speed.{json,md}`:
what `fit_trials`'s default on the CPU is measured by. `--quick`: tiny model, one-epoch chunks,
two trials (for the tests).
"""

import argparse
import pathlib
import platform

import jax
import jax.random as jr

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_MODEL, configuration

from _results import write_results
from timing import epoch_seconds

ROOT = pathlib.Path(__file__).resolve().parents[1]


def markdown(rows: dict, settings: dict) -> str:
    command = "python benchmarks/trials_speed.py" + (" --quick" if settings["quick"] else "")
    fit = rows["fit"]["epoch_s"]
    lines = [
        "# Trials: seconds per epoch",
        "",
        f"`{command}` on {settings['backend']} ({settings['cpu']}): the demo's training on "
        f"{settings['dataset']}, seconds per epoch and per trial (median compiled chunk).",
        "",
        "| run | trials | epoch s per trial | against `fit` |",
        "|---|---|---|---|",
        *(f"| {r['run']} | {r['trials']} | {r['epoch_s']:.3f} | ×{r['epoch_s'] / fit:.2f} |" for r in rows.values()),
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=None, help="the larger trial count (default 3; --quick: 2)")
    parser.add_argument("--chunk", type=int, default=None, help="epochs per timed chunk (default 10)")
    parser.add_argument("--repeats", type=int, default=None, help="timed chunks (default 3)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for the tests")
    args = parser.parse_args(argv)
    trials = args.trials or (2 if args.quick else 3)
    chunk = args.chunk or (1 if args.quick else 10)
    repeats = args.repeats or (1 if args.quick else 3)
    for name, value in (("trials", trials), ("chunk", chunk), ("repeats", repeats)):
        if value < 1:
            parser.error(f"--{name} must be >= 1, got {value}")
    dataset = gcf.data.lasa("Leaf_2")
    fields = dict(DEMO_MODEL, ensemble=2, num_flows=1, features=8) if args.quick else DEMO_MODEL
    model = gcf.GCF(dataset.dim, key=jr.key(0), **fields)
    config = configuration("demo")
    settings = {
        "dataset": dataset.name, "trials": trials, "chunk": chunk, "repeats": repeats, "quick": args.quick,
        "backend": jax.default_backend(), "cpu": platform.processor() or platform.machine(),
    }  # fmt: skip
    rows = {"fit": {"run": "`fit`", "trials": 1, "epoch_s": epoch_seconds(model, dataset, config, chunk=chunk, repeats=repeats)[0]}}
    for count in sorted({1, trials}):
        for batched in (True, False):
            run = f"`fit_trials`, {'vmapped' if batched else 'mapped'}"
            seconds = epoch_seconds(model, dataset, config, chunk=chunk, repeats=repeats, trials=count, batched=batched)[0]
            rows[f"{'batched' if batched else 'mapped'} {count}"] = {"run": run, "trials": count, "epoch_s": seconds}
    for row in rows.values():
        print(f"{row['run']:28s} trials {row['trials']}   {row['epoch_s']:.3f} s per epoch and trial", flush=True)
    write_results(args.out, "trials_speed", settings, rows, markdown(rows, settings), say=True)
    return rows


if __name__ == "__main__":
    main()
