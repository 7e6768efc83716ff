"""What the trial experiments share (`spring_mesh.py`, `quantum.py`): each trial draws its own
trajectories, every method trains one model per trial as one compiled program
(`gcf.fit_trials`, laid over `--devices`), every trained model reproduces its trial's
trajectories from their first states and is scored by `gcf.evaluate` (DTWD on positions),
and one JSON record and one Markdown table say the mean ± std over trials, the paper's value
where this project has it, and whether the paper's ordering of the methods holds.
"""

import argparse
import dataclasses
import json
import pathlib
import time
from collections.abc import Callable

import jax
import jax.random as jr
import numpy as np

import gcf_jax as gcf

from _results import earlier_rows, write_results
from _runs import config_of, model_fields

ROOT = pathlib.Path(__file__).resolve().parents[1]
NAMES = {"gcf": "GCF", "dhnn": "DHNN", "hnn": "HNN", "ef": "EF", "ncds": "NCDS", "mlp": "MLP"}


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One trial experiment.

    - `name`: the driver (`benchmarks/{name}.py`) and its result files.
    - `title`, `label`: the Markdown's heading and the system's name in its ordering sentence.
    - `methods`: the methods it trains, in the paper's order.
    - `paper_dtwd`: the paper's DTWD per method, `None` where this project does not have it.
    - `make(size, seed)`: one trial's dataset from the keyword arguments `size`.
    - `full`, `quick`: the sizes of a full and of a `--quick` trial.
    - `describe`: what a trial holds, formatted with its size, for the Markdown.
    """

    name: str
    title: str
    label: str
    methods: tuple[str, ...]
    paper_dtwd: dict
    make: Callable[..., object]
    full: dict
    quick: dict
    describe: str

    def size(self, quick: bool) -> dict:
        return self.quick if quick else self.full

    def datasets(self, trials: int, quick: bool) -> list:
        """One dataset per trial, the trial's index its seed."""
        return [self.make(self.size(quick), t) for t in range(trials)]


def measure(method, data, *, epochs, quick, devices, seed):
    """Train `method` on every trial of `data` (one program) and score each trained model."""
    trials = len(data)
    fields = model_fields(method, quick)
    keys = jr.split(jr.key(seed), trials)
    models = [gcf.make_model(method, data[0].dim, key=k, **fields) for k in keys]
    config = config_of(method, epochs, quick)
    mesh = None
    if devices > 1:
        ensemble = models[0].ensemble if method == "gcf" else 1
        mesh = gcf.trial_mesh(trials, ensemble=ensemble, devices=jax.devices()[:devices])
    t0 = time.perf_counter()
    trained, history = gcf.fit_trials(models, data, config, mesh=mesh)
    seconds = time.perf_counter() - t0
    grid = 2 if quick else 10
    scores = [gcf.evaluate.evaluate(m, ds, grid=grid, control=False) for m, ds in zip(trained, data)]
    per_trial = [s["dtwd_mean"] for s in scores]
    per_point = [s["dtwd_per_point_mean"] for s in scores]
    return {
        "method": method,
        "epochs": config.epochs,
        "trials": trials,
        "units": scores[0]["units"],
        "dtwd_mean": float(np.mean(per_trial)),
        "dtwd_std": float(np.std(per_trial)),
        "dtwd_per_trial": per_trial,
        "dtwd_per_point_mean": float(np.mean(per_point)),
        "final_loss": [float(v) for v in history["loss"][:, -1]],
        "reproductions_diverged": int(sum(s["reproductions_diverged"] for s in scores)),
        "mesh": None if mesh is None else dict(mesh.shape),
        "train_seconds": seconds,
    }


def ordering(experiment: Experiment, rows: dict) -> str:
    """One sentence: our ordering of the methods by mean DTWD, and the paper's where known."""
    scored = [r for r in rows.values() if np.isfinite(r["dtwd_mean"])]
    ours = " < ".join(NAMES[r["method"]] for r in sorted(scored, key=lambda r: r["dtwd_mean"]))
    diverged = [NAMES[r["method"]] for r in rows.values() if not np.isfinite(r["dtwd_mean"])]
    tail = f" ({', '.join(diverged)}: reproductions diverged)" if diverged else ""
    paper = {m: v for m, v in experiment.paper_dtwd.items() if v is not None and m in rows}
    if len(paper) < 2:
        return (
            f"{ours}{tail} on {experiment.label} DTWD here; the paper's values are not given "
            "here, so whether its ordering holds is not checked."
        )
    order = sorted(paper, key=paper.get)
    theirs = " < ".join(NAMES[m] for m in order)
    ok = all(rows[a]["dtwd_mean"] < rows[b]["dtwd_mean"] for a, b in zip(order, order[1:]))
    return (
        f"{theirs} on {experiment.label} DTWD (paper): "
        f"{'holds' if ok else 'does not: ours is ' + ours + tail}."
    )


def default_trials(quick: bool) -> int:
    return 2 if quick else 4


def markdown(experiment: Experiment, rows: dict, settings: dict) -> str:
    quick, trials = settings["quick"], settings["trials"]
    command = f"python benchmarks/{experiment.name}.py" + (" --quick" if quick else "")
    if trials != default_trials(quick):
        command += f" --trials {trials}"
    lines = [
        f"# {experiment.title}",
        "",
        f"`{command}`: {trials} trial{'s' if trials > 1 else ''}, each "
        f"{experiment.describe.format(**experiment.size(quick))} (seed = trial); "
        "GCF with the demo's model and training, each baseline with its own "
        "(`gcf.recipes.training`). DTWD: mean ± std over trials of the trial's mean over its "
        "trajectories, positions in data units.",
        "",
        "| method | epochs | DTWD | per-point DTWD | paper DTWD | train s |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows.values():
        if "failed" in r:
            lines.append(f"| {NAMES[r['method']]} | failed: {r['failed']} | | | | |")
            continue
        paper = experiment.paper_dtwd[r["method"]]
        lines.append(
            f"| {NAMES[r['method']]} | {r['epochs']} | {r['dtwd_mean']:.3g} ± {r['dtwd_std']:.2g} | "
            f"{r['dtwd_per_point_mean']:.3g} | {'not given here' if paper is None else paper} | "
            f"{r['train_seconds']:.0f} |"
        )
    scored = {k: r for k, r in rows.items() if "failed" not in r}
    lines += ["", ordering(experiment, scored) if scored else "No method trained.", ""]
    return "\n".join(lines)


def main(experiment: Experiment, doc: str, argv=None) -> dict:
    """The command line of a trial experiment's driver (`doc`: its module docstring)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--trials", type=int, default=None, help="default 4 (--quick: 2)")
    parser.add_argument("--methods", nargs="+", default=list(experiment.methods), choices=experiment.methods)
    parser.add_argument("--epochs", type=int, default=None, help="default: each method's own")
    parser.add_argument("--devices", type=int, default=1, help="devices to lay the trials over")
    parser.add_argument("--distributed", action="store_true", help="jax.distributed.initialize() first")
    parser.add_argument("--seed", type=int, default=0, help="key of the models' initialisation")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for the tests")
    args = parser.parse_args(argv)
    if args.distributed:
        jax.distributed.initialize()
    if not 1 <= args.devices <= jax.device_count():
        parser.error(f"--devices must be in [1, {jax.device_count()}] (the devices here), got {args.devices}")
    if args.trials is not None and args.trials < 1:
        parser.error(f"--trials must be >= 1, got {args.trials}")
    trials = args.trials or default_trials(args.quick)
    data = experiment.datasets(trials, args.quick)
    settings = {"trials": trials, "epochs": args.epochs, "seed": args.seed, "quick": args.quick}
    # Methods measured before on the same trials keep their rows (`--methods ncds` redoes one).
    earlier = earlier_rows(args.out, experiment.name, settings)
    rows = {m: earlier[m] for m in experiment.methods if m in earlier and m not in args.methods}
    for method in args.methods:
        try:
            row = measure(method, data, epochs=args.epochs, quick=args.quick, devices=args.devices, seed=args.seed)
        except ValueError as err:  # recorded; the next method runs
            row = {"method": method, "failed": f"{type(err).__name__}: {err}"}
        rows[method] = row
        rows = {m: rows[m] for m in experiment.methods if m in rows}  # the paper's order
        print(json.dumps(row), flush=True)
        if jax.process_index() == 0:  # after every method: a long run keeps what it measured
            write_results(args.out, experiment.name, settings, rows, markdown(experiment, rows, settings))
    text = markdown(experiment, rows, settings)
    print(text)
    if jax.process_index() == 0:
        write_results(args.out, experiment.name, settings, rows, text, say=True)
    return rows
