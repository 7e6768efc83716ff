"""Scalability: GCF's training and inference time over the maps' size and the state's dimension.

    python benchmarks/scalability.py [--flows 5 10 20] [--features 200 500] [--dims 2 4 8 16]
        [--chunk 10] [--repeats 3] [--out benchmarks/results] [--quick]

Two sweeps, each a fresh model of `gcf demo`'s kind (`gcf.recipes.DEMO_MODEL`, N = 5 members)
trained with the demo's configuration (`gcf.recipes.configuration("demo")`) for a few
compiled chunks:

- **maps** (paper App. F.5's K × n_f): LASA Leaf_2, every `K` flows per map of `--flows`
  against every `n_f` random features per network of `--features`;
- **dimension**: the coupled damped oscillators `gcf.data.coupled_system(d)` (10 trajectories
  of 15 s), every `d` of `--dims`, with the demo's K = 12 and n_f = 200. This is the
  library's reading of the paper's coupled system; the Hamiltonian printed in its
  scalability appendix is not in the sources available here, so the sweep measures how the
  cost grows with `d` on a system of the same kind, not on the paper's own.

Each row: seconds per training epoch (the median compiled chunk of `gcf.fit`, the first
excluded), the first chunk's extra time (about the compilation), the seconds of one
prediction of the longest demonstration from its first state (`GCF.predict_normalised`,
compiled) and of one evaluation of the learned field (`GCF.vector_field_normalised`, the
call a controller makes at its own rate). Writes `scalability.{json,md}`. The paper's
timings are not given here, so no ordering is checked. `--quick`: K = 1, n_f ∈ {8, 16}, d = 2,
two members, one-epoch chunks (for the tests).
"""

import argparse
import dataclasses
import pathlib
import platform

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_MODEL, configuration

from _results import write_results
from timing import epoch_seconds, timeit

ROOT = pathlib.Path(__file__).resolve().parents[1]
FULL = dict(flows=[5, 10, 20], features=[200, 500], dims=[2, 4, 8, 16], chunk=10, repeats=3, ensemble=5)
QUICK = dict(flows=[1], features=[8, 16], dims=[2], chunk=1, repeats=1, ensemble=2)


def measure(dataset, *, flows: int, features: int, ensemble: int, chunk: int, repeats: int) -> dict:
    """One row: training epoch, compilation and inference times of a fresh demo-kind model."""
    model = gcf.GCF(
        dataset.dim, key=jr.key(0),
        **{**DEMO_MODEL, "ensemble": ensemble, "num_flows": flows, "features": features},
    )  # fmt: skip
    epoch, compile_s = epoch_seconds(model, dataset, configuration("demo"), chunk=chunk, repeats=repeats)
    longest = max(range(len(dataset.times)), key=lambda i: len(dataset.times[i]))
    x0 = jnp.asarray(dataset.states[longest][0])
    ts = jnp.asarray(dataset.times[longest])
    predict = eqx.filter_jit(lambda m, x, t: m.predict_normalised(x, t))
    field = eqx.filter_jit(lambda m, x: m.vector_field_normalised(x))
    return {
        "dataset": dataset.name,
        "d": dataset.dim,
        "flows": flows,
        "features": features,
        "ensemble": ensemble,
        "states": int(sum(len(x) for x in dataset.states)),
        "epoch_s": epoch,
        "compile_s": compile_s,
        "predict_s": timeit(predict, model, x0, ts, repeats=max(repeats, 3)),
        "predict_steps": int(len(ts)),
        "field_s": timeit(field, model, x0, repeats=max(10 * repeats, 10)),
    }


def markdown(rows: dict, settings: dict) -> str:
    command = "python benchmarks/scalability.py" + (" --quick" if settings["quick"] else "")
    head = "| flows K | features n_f | epoch s | first chunk's extra s | predict s | field ms |\n|---|---|---|---|---|---|"
    line = lambda r: (
        f"| {r['flows']} | {r['features']} | {r['epoch_s']:.3f} | {r['compile_s']:.1f} | "
        f"{r['predict_s']:.4f} | {1e3 * r['field_s']:.3f} |"
    )
    maps = [r for key, r in rows.items() if key.startswith("maps")]
    dims = [r for key, r in rows.items() if key.startswith("dim")]
    text = [
        "# Scalability: training and inference time",
        "",
        f"`{command}` on {settings['backend']} ({settings['cpu']}), N = {settings['ensemble']} members, "
        "the demo's training (`gcf.recipes.configuration(\"demo\")`): seconds per epoch (median "
        "compiled chunk), the first chunk's extra time (about the compilation), one prediction of the "
        "longest demonstration (`predict`) and one evaluation of the learned field (`field`).",
        "",
        f"## Over the maps' size (K × n_f), {maps[0]['dataset'] if maps else ''}",
        "",
        head,
        *map(line, maps),
        "",
        "## Over the dimension d, coupled damped oscillators (K = "
        f"{dims[0]['flows'] if dims else ''}, n_f = {dims[0]['features'] if dims else ''})",
        "",
        "The library's reading of the paper's coupled system (`gcf.data.coupled_system`); the "
        "Hamiltonian printed in the paper's scalability appendix is not in the sources available "
        "here, so this sweep is not the paper's system.",
        "",
        "| d | states | epoch s | first chunk's extra s | predict s (steps) | field ms |",
        "|---|---|---|---|---|---|",
        *(
            f"| {r['d']} | {r['states']} | {r['epoch_s']:.3f} | {r['compile_s']:.1f} | "
            f"{r['predict_s']:.4f} ({r['predict_steps']}) | {1e3 * r['field_s']:.3f} |"
            for r in dims
        ),
        "",
        *growth(maps, dims),
        "The paper's timings are not given here, so no ordering is checked against them.",
        "",
    ]
    return "\n".join(text)


def growth(maps: list, dims: list) -> list:
    """One sentence on how the epoch grows along each sweep (from its smallest to its largest
    size), where a sweep has two sizes or more."""
    parts = []
    for n_f in sorted({r["features"] for r in maps}):
        rows = sorted((r for r in maps if r["features"] == n_f), key=lambda r: r["flows"])
        if len(rows) > 1:
            parts.append(
                f"×{rows[-1]['epoch_s'] / rows[0]['epoch_s']:.1f} from K = {rows[0]['flows']} to "
                f"{rows[-1]['flows']} at n_f = {n_f}"
            )
    if len(dims) > 1:
        rows = sorted(dims, key=lambda r: r["d"])
        parts.append(f"×{rows[-1]['epoch_s'] / rows[0]['epoch_s']:.2f} from d = {rows[0]['d']} to {rows[-1]['d']}")
    return [f"The epoch grows {', '.join(parts)}.", ""] if parts else []


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flows", type=int, nargs="+", default=None, help=f"default {FULL['flows']}")
    parser.add_argument("--features", type=int, nargs="+", default=None, help=f"default {FULL['features']}")
    parser.add_argument("--dims", type=int, nargs="+", default=None, help=f"even d, default {FULL['dims']}")
    parser.add_argument("--chunk", type=int, default=None, help=f"epochs per timed chunk, default {FULL['chunk']}")
    parser.add_argument("--repeats", type=int, default=None, help=f"timed chunks, default {FULL['repeats']}")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--quick", action="store_true", help="tiny sizes, for the tests")
    args = parser.parse_args(argv)
    sizes = dict(QUICK if args.quick else FULL)
    for name in ("flows", "features", "dims", "chunk", "repeats"):
        if getattr(args, name) is not None:
            sizes[name] = getattr(args, name)
    for name in ("flows", "features", "chunk", "repeats"):
        values = sizes[name] if isinstance(sizes[name], list) else [sizes[name]]
        if any(v < 1 for v in values):
            parser.error(f"--{name} must be positive integers, got {sizes[name]}")
    if any(d < 2 or d % 2 for d in sizes["dims"]):
        parser.error(f"--dims must be even integers >= 2, got {sizes['dims']}")
    settings = {
        **sizes, "quick": args.quick, "backend": jax.default_backend(),
        "cpu": platform.processor() or platform.machine(), "jax": jax.__version__,
    }  # fmt: skip
    timing = dict(ensemble=sizes["ensemble"], chunk=sizes["chunk"], repeats=sizes["repeats"])
    rows = {}

    def record(key, row):
        rows[key] = row
        print(
            f"{key:28s} epoch {row['epoch_s']:.3f} s   first chunk +{row['compile_s']:.1f} s   "
            f"predict {row['predict_s']:.4f} s   field {1e3 * row['field_s']:.3f} ms",
            flush=True,
        )
        write_results(args.out, "scalability", settings, rows, markdown(rows, settings))

    leaf = gcf.data.lasa("Leaf_2")
    if args.quick:
        two = {name: getattr(leaf, name)[:2] for name in ("times", "positions", "velocities", "states")}
        leaf = dataclasses.replace(leaf, **two)
    for flows in sizes["flows"]:
        for features in sizes["features"]:
            record(f"maps K={flows} n_f={features}", measure(leaf, flows=flows, features=features, **timing))
    flows, features = (sizes["flows"][0], sizes["features"][0]) if args.quick else (DEMO_MODEL["num_flows"], DEMO_MODEL["features"])
    for d in sizes["dims"]:
        dataset = gcf.data.coupled_system(d, num_trajectories=2 if args.quick else 10, duration=2.0 if args.quick else 15.0)
        record(f"dim d={d}", measure(dataset, flows=flows, features=features, **timing))
    write_results(args.out, "scalability", settings, rows, markdown(rows, settings), say=True)
    return rows


if __name__ == "__main__":
    main()
