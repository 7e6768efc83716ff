"""Fit and reach: one configuration that reproduces the demonstrations and returns to them.

    python benchmarks/fit_and_reach.py [--datasets lasa:Leaf_2 lasa:Snake ...] [--epochs N]
        [--seeds S] [--ef-port] [--set FIELD=VALUE ...] [--floor-quantile Q] [--digilets DIR]
        [--runs DIR] [--out benchmarks/results] [--quick]

For each dataset, with the defaults of `gcf train` (`gcf_jax.recipes`: `DEMO_MODEL` and
`configuration("demo")`, untouched across datasets), trains a five-member ensemble and,
separately, a one-member model, and reports:

- DTWD of the reproduced demonstrations (data units, mean ± std);
- the convergence ratio from the 10 × 10 grid of `gcf evaluate` (starts at rest with
  `s = s0`, 1.5× the longest demonstration, 300 steps, eps 0.02), without and with the
  uncertainty-aware control (`gcf.evaluate.control_config`), for both models;
- the rank correlation of `σ_x` with the distance to the nearest demonstration over the
  demo figure's 60 × 60 grid (`gcf.evaluate.uncertainty_map`);
- the same ratio from the demonstrations' own first positions, at rest (what the grid's
  ratio can be expected to reach), and the demonstrations' final speed over their peak;
- the training time.

With `--runs DIR` the trained runs are kept in `DIR`, and a run already there with the same
data, model, training and seed is measured again without training (its training time is the
one it took).

With `--set FIELD=VALUE` (repeatable) a field of the demo's `TrainConfig` is changed for
every model, to measure an idea against the default with the same command (e.g. `--set
max_rise=10`); the results and their command name the change. VALUE is read as JSON
(`10`, `0.5`, `true`, `null`), else as a string (`--set decoders=all`).

With `--floor-quantile Q` the evaluated controller's floor is the `Q` quantile of the data's
`σ_x` instead of `gcf.evaluate.CONTROL_FLOOR_QUANTILE`'s (`gcf evaluate --floor-quantile`),
as in `results/fit_and_reach_floor_0.5/` and `_floor_0.9/`; the training does not depend
on it, so with `--runs DIR` the same runs are scored under another floor without training.

With `--seeds S` every model is trained with seeds `0 … S-1` (model keys and training seeds)
and each figure is the mean over seeds, with its standard deviation beside it: one training
at the demo's learning rate follows its rounding, so a target a few per cent from one run's
figure needs several seeds to be judged.

Writes `fit_and_reach.json` and `fit_and_reach.md` to `--out`, with the official
Euclideanizing-Flows code's figures on the same demonstrations beside ours, and whether each
dataset meets the issue's targets against them: DTWD at most 1.1 × EF's and the ratio with
control at least EF's. With `--ef-port`, a dataset that has no official figure gets those of
`gcf.baselines.EF` (our port, within 2.3% of the official code in `ef_official.md`), trained
as the official figures were: its authors' settings for 400 epochs, the lowest-loss model
kept (seed 0). That is how shapes nobody tuned for are checked against EF.
DigiLeTs symbols need the dataset (`--digilets DIR` or `GCF_DIGILETS_DIR`); they are skipped,
with a note, when it is absent.
"""

import argparse
import dataclasses
import json
import numbers
import pathlib
import tempfile
import time

import numpy as np

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_MODEL, configuration, training

from _results import earlier_rows, write_results
from _runs import DIGILETS, digilets_root, release_compiled, trained_run

ROOT = pathlib.Path(__file__).resolve().parents[1]

# The official Euclideanizing-Flows code on the library's preprocessing of the same
# demonstrations (DTWD in mm, convergence ratio on the same grid): the targets.
EF = {
    "lasa:Leaf_2": (205.0, 0.611),
    "lasa:Snake": (309.9, 0.776),
    "lasa:Spoon": (198.7, 0.672),
    "lasa:GShape": (368.5, 0.772),
}
# The port's training for datasets without an official figure: as the figures above were made.
EF_PORT_EPOCHS = 400

# The evaluated controller's floor (`gcf.evaluate.control_config`) unless `--floor-quantile`.
DEFAULT_FLOOR_QUANTILE = gcf.evaluate.CONTROL_FLOOR_QUANTILE["position"]

DATASETS = ["lasa:Leaf_2", "lasa:Snake", "lasa:Spoon", "lasa:GShape", "digilets:l", "digilets:e"]


def trained(spec, run_dir, *, config, ensemble, root, seed=0):
    """The run of the demo's model with `ensemble` members and `seed` in `run_dir`, reused
    when it is already there (`_runs.trained_run`): `(model, dataset, history, seconds)`."""
    config = dataclasses.replace(config, seed=seed)
    return trained_run(spec, run_dir, config=config, seed=seed, root=root, **{**DEMO_MODEL, "ensemble": ensemble})


def end_speed(dataset) -> float:
    """The demonstrations' speed at their last state over their peak speed (median over
    them): data that end moving can leave a rollout run on past their end off the data
    (`off_data_after_arrival`'s `near_end_fraction` says whether it does)."""
    d = dataset.dim
    speeds = [np.linalg.norm(np.asarray(x)[:, d : 2 * d], axis=1) for x in dataset.states]
    return float(np.median([v[-1] / v.max() for v in speeds if v.max() > 0]))


def measure(spec, run_dir, *, config, ensemble, root, seed=0, floor_quantile=DEFAULT_FLOOR_QUANTILE):
    t0 = time.perf_counter()
    model, dataset, history, seconds = trained(spec, run_dir, config=config, ensemble=ensemble, root=root, seed=seed)
    control = gcf.evaluate.control_config(model, dataset, floor_quantile=floor_quantile)
    result = gcf.evaluate.evaluate(model, dataset, control=control)
    row = {
        "ensemble": ensemble,
        "train_seconds": seconds,
        "epochs": config.epochs,
        "best_epoch": history.get("best_epoch"),
        "units": result["units"],
        "dtwd_mean": result["dtwd_mean"],
        "dtwd_std": result["dtwd_std"],
        "convergence_ratio": result["convergence_ratio"],
        "convergence_ratio_control": result["convergence_ratio_control"],
        "convergence_arrival": result["convergence_arrival"],
        "off_data_after_arrival": result["off_data_after_arrival"],
        "convergence_ratio_data_starts": result["convergence_ratio_data_starts"],
        "data_end_speed": end_speed(dataset),
        "grid_rollouts_finite": result["grid_rollouts_finite"],
        "grid_rollouts_control_diverged": result["grid_rollouts_control_diverged"],
    }
    if ensemble > 1 and dataset.dim == 2:
        row["sigma_x_spearman"] = gcf.evaluate.uncertainty_map(model, dataset)["spearman"]
    if ensemble > 1:
        # Whether the controller's uncertainty along the grid's rollouts says where the data are.
        row["rollout_uncertainty"] = gcf.evaluate.rollout_uncertainty(model, dataset, control=control)
    row["seconds_total"] = time.perf_counter() - t0
    return row


def measure_ef_port(spec, run_dir, *, root, epochs=EF_PORT_EPOCHS) -> dict:
    """`gcf.baselines.EF` with its authors' training for `epochs` (lowest-loss model kept),
    scored on the same grid without control: `{dtwd, convergence_ratio, train_seconds}`."""
    config = dataclasses.replace(training("ef", epochs=epochs), progress=False)
    model, dataset, _, seconds = trained_run(spec, run_dir, config=config, root=root, model="ef")
    result = gcf.evaluate.evaluate(model, dataset, control=False)
    return {"dtwd": result["dtwd_mean"], "convergence_ratio": result["convergence_ratio"], "train_seconds": seconds}


def ef_figures(spec, row) -> tuple | None:
    """EF's `(DTWD, ratio, source)` on `spec`: the official code's, else the port's measured
    in `row`, else None."""
    if spec in EF:
        return (*EF[spec], "official")
    port = row.get("ef_port")
    return (port["dtwd"], port["convergence_ratio"], "port") if port else None


def against_ef(results) -> str:
    """Which datasets meet the targets against EF: DTWD ≤ 1.1 × EF's and the ratio with
    control ≥ EF's."""
    met, missed = [], []
    for spec, r in results.items():
        ef = None if "skipped" in r else ef_figures(spec, r)
        if ef is None:
            continue
        e = r["ensemble"]
        misses = []
        if e["dtwd_mean"] > 1.1 * ef[0]:
            misses.append(f"DTWD {e['dtwd_mean']:.1f} > {1.1 * ef[0]:.1f}")
        if e["convergence_ratio_control"] < ef[1]:
            misses.append(f"ratio {e['convergence_ratio_control']:.3f} < {ef[1]:.3f}")
        (missed if misses else met).append(f"{spec} ({', '.join(misses)})" if misses else spec)
    if not met and not missed:
        return ""
    text = f"Against EF (DTWD ≤ 1.1 × EF's, ratio with control ≥ EF's): met on {len(met)} of {len(met) + len(missed)}"
    return text + (f"; missed on {'; '.join(missed)}." if missed else ".")


def over_seeds(rows: list) -> dict:
    """One row from the same measurement with several seeds: a number that differs between
    them by its mean, with `KEY_std` (over seeds) beside it; a nested dict likewise; a value
    that all seeds share as it is; anything else as the list of the seeds' values. With more
    than one seed, `per_seed` keeps the rows."""
    if len(rows) == 1:
        return rows[0]
    out = {}
    for key, first in rows[0].items():
        values = [r.get(key) for r in rows]
        if isinstance(first, dict):
            out[key] = {k: v for k, v in over_seeds(values).items() if k != "per_seed"}
        elif all(v == first for v in values):
            out[key] = first
        elif all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in values):
            out[key], out[f"{key}_std"] = float(np.mean(values)), float(np.std(values))
        else:
            out[key] = values
    out["per_seed"] = rows
    return out


def _pm(row, key, digits) -> str:
    # The value, and its spread over seeds where the row has one.
    spread = row.get(f"{key}_std")
    return f"{row[key]:.{digits}f}" + ("" if spread is None else f" ± {spread:.{digits}f}")


def _dtwd(row, seeds: int) -> str:
    # Over seeds, the spread of the mean over seeds; one seed, the spread over demonstrations.
    return _pm(row, "dtwd_mean", 1) if seeds > 1 else f"{row['dtwd_mean']:.1f} ± {row['dtwd_std']:.1f}"


def markdown(
    results, config, seeds: int = 1, out=None, ef_epochs: int | None = None, floor_quantile: float = DEFAULT_FLOOR_QUANTILE
) -> str:
    over = (
        f" Each figure is the mean over seeds 0–{seeds - 1} ± its standard deviation over them "
        "(DTWD: of the mean over the demonstrations)."
        if seeds > 1 else " DTWD: mean ± std over the demonstrations."
    )
    # The command that measured these rows: a run of some datasets names them.
    args = "" if seeds == 1 else f" --seeds {seeds}"
    if config.epochs != configuration("demo").epochs:
        args += f" --epochs {config.epochs}"
    changes = config_changes(config)
    args += "".join(f" --set {k}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in changes.items())
    if floor_quantile != DEFAULT_FLOOR_QUANTILE:
        args += f" --floor-quantile {floor_quantile:g}"
    if set(results) != set(DATASETS):
        args += " --datasets " + " ".join(results)
    has_port = any("ef_port" in r for r in results.values())
    if has_port:
        args += " --ef-port"
    port = (
        f" EF marked (port): `gcf.baselines.EF`, its authors' training for {ef_epochs or EF_PORT_EPOCHS} "
        "epochs, the lowest-loss model kept, where the official code was not run."
        if has_port else ""
    )
    measured = [r["ensemble"] for r in results.values() if "skipped" not in r]
    unlocated = (
        " Rows that give no distance were measured before it was recorded."
        if any("off_data_after_arrival" not in e for e in measured) else ""
    )
    default_out = ROOT / "benchmarks" / "results"
    if out is not None and pathlib.Path(out).resolve() != default_out:
        where = pathlib.Path(out).resolve()
        args += f" --out {where.relative_to(ROOT) if where.is_relative_to(ROOT) else out}"
    changed = f" with {', '.join(f'`{k}={v}`' for k, v in changes.items())}" if changes else ""
    lines = [
        "# Fit and reach",
        "",
        f"`python benchmarks/fit_and_reach.py{args}`: the "
        f"`gcf train` defaults{changed} on each dataset ({config.epochs} epochs, N = 5 and a separately "
        "trained N = 1). Convergence ratios from the 10 × 10 grid of `gcf evaluate` (starts at "
        "rest, s = s0), without and with the uncertainty-aware control (`gcf.evaluate.control_config`: "
        f"the floor at the {floor_quantile:g} quantile of the data's σ_x, the control's norm at most "
        f"{gcf.evaluate.CONTROL_U_MAX:g} and {gcf.evaluate.CONTROL_U_RELATIVE:g}× the latent flow's speed). EF: the official "
        "Euclideanizing-Flows code on the same demonstrations. From the data's starts: the "
        "same rollouts from each demonstration's first position, at rest, which bounds what "
        "the grid's ratio can be expected to reach; the data's end speed: the demonstrations' "
        "final speed over their peak (median); steps off the data: the fraction of the grid rollouts' "
        "steps (N = 5, without control) before they first reach the data and after they have "
        "reached them (`gcf.metrics.arrival`), and of the latter their median distance to the data "
        "(normalised units; the band is 0.02) and the share nearest a sample in the last 10% of its "
        "demonstration, which is high when rollouts leave the data by running on past their end "
        "(`gcf.evaluate.off_data_after_arrival`)." + unlocated + over + port,
        "",
        "| dataset | DTWD | ratio | ratio, control | N = 1: ratio, control | control's gain | "
        "ensemble's gain | σ_x rank corr. | controller's σ along rollouts: off / on data (floor) | "
        "from the data's starts: N = 5, N = 1 | data's end speed | steps off the data: before / after arriving | "
        "train s | EF: DTWD, ratio |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for spec, r in results.items():
        if "skipped" in r:
            lines.append(f"| {spec} | skipped: {r['skipped']} |" + " |" * 12)
            continue
        e, o = r["ensemble"], r["single"]
        ef = ef_figures(spec, r)
        ef_text = f"{ef[0]:.1f} {e['units']}, {ef[1]:.3f}" + (" (port)" if ef[2] == "port" else "") if ef else "—"
        rho = e.get("sigma_x_spearman")
        u = e.get("rollout_uncertainty")
        u_text = f"{u['off_data_median']:.3g} / {u['on_data_median']:.3g} ({u['sigma_floor']:.3g})" if u else "—"
        if u and "distance_spearman" in u:  # rows measured before it was recorded have none
            u_text += f", ρ {u['distance_spearman']:.2f}"
        # Rows measured before these were recorded have none.
        has = "convergence_ratio_data_starts" in e and "convergence_ratio_data_starts" in o
        starts_text = f"{_pm(e, 'convergence_ratio_data_starts', 3)}, {_pm(o, 'convergence_ratio_data_starts', 3)}" if has else "—"
        end_text = f"{e['data_end_speed']:.2f}" if "data_end_speed" in e else "—"
        if "convergence_arrival" in e:
            off_text = f"{e['convergence_arrival']:.3f} / {gcf.evaluate.after_arrival(e):.3f}"
            where = e.get("off_data_after_arrival")  # rows measured before it was recorded have none
            if where:
                off_text += f" (at {where['distance_median']:.3f}, {where['near_end_fraction']:.2f} near the end)"
        else:
            off_text = "—"
        lines.append(
            f"| {spec} | {_dtwd(e, seeds)} {e['units']} | "
            f"{_pm(e, 'convergence_ratio', 3)} | {_pm(e, 'convergence_ratio_control', 3)} | "
            f"{_pm(o, 'convergence_ratio', 3)}, {_pm(o, 'convergence_ratio_control', 3)} | "
            f"{e['convergence_ratio_control'] - e['convergence_ratio']:+.3f} | "
            f"{e['convergence_ratio_control'] - o['convergence_ratio_control']:+.3f} | "
            f"{'—' if rho is None else f'{rho:.2f}'} | {u_text} | {starts_text} | {end_text} | {off_text} | "
            f"{e['train_seconds']:.0f} | {ef_text} |"
        )
    verdict = against_ef(results)
    return "\n".join(lines + ([] if not verdict else ["", verdict])) + "\n"


# Fields that the driver itself sets (`--epochs`, `--quick`, the seeds), not `--set`.
_OWN_FIELDS = ("epochs", "chunk", "progress", "seed")


def config_changes(config) -> dict:
    """The fields in which `config` differs from the demo's configuration (`--set`), other than
    those the driver sets itself."""
    demo = configuration("demo")
    return {
        f.name: getattr(config, f.name)
        for f in dataclasses.fields(config)
        if f.name not in _OWN_FIELDS and getattr(config, f.name) != getattr(demo, f.name)
    }


def setting(text: str) -> tuple[str, object]:
    """`FIELD=VALUE` of `--set`: the field and its value, read as JSON, else as a string."""
    field, sep, value = text.partition("=")
    names = [f.name for f in dataclasses.fields(gcf.TrainConfig)]
    if not sep or field not in names or field in _OWN_FIELDS:
        raise argparse.ArgumentTypeError(
            f"expected FIELD=VALUE with FIELD a gcf.TrainConfig field other than {', '.join(_OWN_FIELDS)}, got {text!r}"
        )
    try:
        return field, json.loads(value)
    except json.JSONDecodeError:
        return field, value


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="+", default=DATASETS, help="dataset specs")
    parser.add_argument("--epochs", type=int, default=None, help="default: the demo's")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per model: figures are means over them (default 1)")
    parser.add_argument("--ef-port", action="store_true", help=f"train gcf.baselines.EF ({EF_PORT_EPOCHS} epochs) where no official EF figure is recorded")
    parser.add_argument("--digilets", default=DIGILETS)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--runs", default=None, help="where to keep the trained runs (default: a temporary folder); a run already there with the same settings is measured, not retrained")
    parser.add_argument("--quick", action="store_true", help="a few epochs on one dataset, for the tests")
    parser.add_argument(
        "--set", type=setting, action="append", default=[], metavar="FIELD=VALUE",
        help="change a field of the demo's TrainConfig for every model (repeatable; VALUE as JSON, else a string)",
    )
    parser.add_argument(
        "--floor-quantile", type=float, default=DEFAULT_FLOOR_QUANTILE, metavar="Q",
        help=f"the evaluated controller's floor at this quantile of the data's σ_x (default {DEFAULT_FLOOR_QUANTILE:g}); "
        "the training does not depend on it, so `--runs` of another floor are measured, not retrained",
    )
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    if not 0 <= args.floor_quantile <= 1:
        parser.error(f"--floor-quantile must be a number in [0, 1], got {args.floor_quantile}")
    seeds, floor = args.seeds, args.floor_quantile

    try:
        config = dataclasses.replace(configuration("demo", epochs=args.epochs), **dict(args.set))
    except ValueError as err:  # TrainConfig names the field and what it expects
        parser.error(f"--set: {err}")
    datasets = args.datasets
    if args.quick:
        config = dataclasses.replace(config, epochs=args.epochs or 4, chunk=2)
        datasets = ["damped_oscillator"] if args.datasets == DATASETS else args.datasets
    config = dataclasses.replace(config, progress=not args.quick)
    runs = pathlib.Path(args.runs or tempfile.mkdtemp(prefix="fit_and_reach_"))
    # Datasets measured before with the same settings keep their rows; these are redone.
    ef_epochs = (4 if args.quick else EF_PORT_EPOCHS) if args.ef_port else None
    settings = run_settings(config, seeds, ef_epochs, floor)
    results = {k: v for k, v in earlier_rows(args.out, "fit_and_reach", settings).items() if k not in datasets}
    for spec in datasets:
        release_compiled()
        root, why = digilets_root(spec, args.digilets)
        if why:
            results[spec] = {"skipped": why}
            print(f"{spec}: skipped, {why}", flush=True)
            continue
        name = spec.replace(":", "_")
        seed_dir = lambda s: name if seeds == 1 else f"{name}_seed{s}"
        models = {"ensemble": (DEMO_MODEL["ensemble"], ""), "single": (1, "_single")}
        try:
            rows = {
                kind: over_seeds([
                    measure(spec, runs / f"{seed_dir(s)}{suffix}", config=config, ensemble=n, root=root, seed=s,
                            floor_quantile=floor)
                    for s in range(seeds)
                ])
                for kind, (n, suffix) in models.items()
            }  # fmt: skip
            if ef_epochs and spec not in EF:
                rows["ef_port"] = measure_ef_port(spec, runs / f"{name}_ef", root=root, epochs=ef_epochs)
        except ValueError as err:  # recorded, and the next dataset runs
            results[spec] = {"skipped": f"{type(err).__name__}: {err}"}
            print(f"{spec}: failed: {err}", flush=True)
            write(args.out, results, config, seeds, ef_epochs, floor)
            continue
        results[spec] = rows
        e, o = rows["ensemble"], rows["single"]
        print(
            f"{spec}: DTWD {_dtwd(e, seeds)} {e['units']}, ratio "
            f"{e['convergence_ratio']:.3f} / {e['convergence_ratio_control']:.3f} with control "
            f"(one member {o['convergence_ratio']:.3f} / {o['convergence_ratio_control']:.3f}), "
            f"σ_x rank corr. {e.get('sigma_x_spearman', float('nan')):.2f}, "
            f"trained in {e['train_seconds']:.0f} s",
            flush=True,
        )
        write(args.out, results, config, seeds, ef_epochs, floor)  # after every dataset: a long run keeps what it measured
    return write(args.out, results, config, seeds, ef_epochs, floor, say=True)


def run_settings(config, seeds: int = 1, ef_epochs: int | None = None, floor_quantile: float = DEFAULT_FLOOR_QUANTILE) -> dict:
    """What the rows were measured with: the training configuration, the model, the
    controller and, when more than one, the number of seeds; with `--ef-port`, the port's
    epochs."""
    settings = {
        "config": dataclasses.asdict(config),
        "model": dict(DEMO_MODEL),
        "ef_reference": {k: {"dtwd": v[0], "convergence_ratio": v[1]} for k, v in EF.items()},
        # Rows measured with another controller are not this run's.
        "controller": {
            "floor_quantile": floor_quantile,
            "u_max": gcf.evaluate.CONTROL_U_MAX,
            "u_relative": gcf.evaluate.CONTROL_U_RELATIVE,
        },
    }
    if seeds > 1:  # one-seed records keep the settings they were written with
        settings["seeds"] = seeds
    if ef_epochs:  # records made without the port keep the settings they were written with
        settings["ef_port_epochs"] = ef_epochs
    return settings


def write(out, results, config, seeds=1, ef_epochs=None, floor_quantile=DEFAULT_FLOOR_QUANTILE, *, say=False):
    order = lambda k: DATASETS.index(k) if k in DATASETS else len(DATASETS)
    ordered = {k: results[k] for k in sorted(results, key=order)}
    text = markdown(ordered, config, seeds, out, ef_epochs, floor_quantile)
    settings = run_settings(config, seeds, ef_epochs, floor_quantile)
    return write_results(out, "fit_and_reach", settings, ordered, text, say=say)


if __name__ == "__main__":
    main()
