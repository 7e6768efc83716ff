"""Time of one call of an exported skill: what a robot's control loop pays per tick.

    python benchmarks/export_speed.py [--model DIR] [--calls 2000] [--processes 3] [--out benchmarks/results]

Exports the learned field of a GCF (`gcf.export_field`; `--model DIR`: a run of `gcf train`
or `gcf demo`, default an untrained model of the demo's size on Leaf_2, whose calls cost the
same: the weights' values do not change the program), loads it back with
`jax.export.deserialize` in a fresh process that imports only `jax` and `numpy`, jits its
`call` as a controller should, and times `calls` single calls on one state, each waited for
(`jax.block_until_ready`), in each of `processes` fresh processes (a process's calls
are alike, but processes differ with what the machine's neighbours do: the median and
percentile pool them, and each process's median is listed). Each field is timed twice: in a process free to use every core,
and in one pinned to a single core (`os.sched_setaffinity` before `jax` starts; Linux only),
as a real-time control loop is. The exported program is a chain of several hundred small
kernels; with more than one core, XLA's CPU runtime hands them between its threads, which
costs more than the kernels on these sizes. Reports the median and the 99th percentile in
microseconds, for the learned field and for the field with `gcf evaluate`'s uncertainty-aware
control (its plan solved at every call), beside the goal: well under a millisecond, so that a
1 kHz loop can call the learned field. Writes `export_speed.{json,md}`.
"""

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile

import equinox as eqx
import jax
import jax.random as jr
import numpy as np

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_DATASET, DEMO_MODEL, load_dataset, load_run

from _results import write_results

ROOT = pathlib.Path(__file__).resolve().parents[1]


# The controller's side: only jax and numpy, the pinning before jax starts its threads.
_LOADER = """
import os, sys, time
path, x_path, calls, out, pin = sys.argv[1:]
if pin == "1":
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
import jax, numpy as np
from jax import export
field = jax.jit(export.deserialize(open(path, "rb").read()).call)
x = np.load(x_path)
jax.block_until_ready(field(x))  # the first call compiles the loaded program
times = np.empty(int(calls))
for i in range(len(times)):
    start = time.perf_counter()
    jax.block_until_ready(field(x))
    times[i] = time.perf_counter() - start
assert "gcf_jax" not in sys.modules
np.save(out, times)
"""


def can_pin() -> bool:
    """Whether this platform lets a process choose its cores (`os.sched_setaffinity`)."""
    return hasattr(os, "sched_setaffinity")


def call_times(path, x, calls: int, *, pin: bool) -> np.ndarray:
    """Seconds of each of `calls` calls of the exported program in `path` at `x`, in a fresh
    process without this library (`pin`: on one core)."""
    path = pathlib.Path(path)
    x_path, out = path.with_suffix(".x.npy"), path.with_suffix(".times.npy")
    np.save(x_path, x)
    args = [str(path), str(x_path), str(calls), str(out), "1" if pin else "0"]
    subprocess.run([sys.executable, "-c", _LOADER, *args], check=True)
    return np.load(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="a run directory (default: an untrained demo-size model)")
    parser.add_argument("--calls", type=int, default=2000, help="timed calls per field and process")
    parser.add_argument("--processes", type=int, default=3, help="fresh loading processes per field")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    if args.calls < 1:
        parser.error(f"--calls must be >= 1, got {args.calls}")
    if args.processes < 1:
        parser.error(f"--processes must be >= 1, got {args.processes}")
    if args.model:
        model, dataset = load_run(args.model)
        source = args.model
    else:
        dataset = load_dataset(DEMO_DATASET)
        model = gcf.GCF(dataset.dim, key=jr.key(0), **DEMO_MODEL)
        model = eqx.tree_at(lambda m: m.normaliser, model, dataset.normaliser)
        source = f"untrained, the demo's size ({DEMO_MODEL})"
    x = np.asarray(dataset.normaliser.denormalise_state(dataset.states[0][0]), np.float32)
    controller = gcf.evaluate.control_config(model, dataset)
    fields = [
        (name, control, contraction)
        for name, control in (("learned", None), ("controlled", controller))
        for contraction in ("elementwise", "matmul")
    ]
    cores = ["all", "one"] if can_pin() else ["all"]
    runs = {(name, contraction, core): [] for name, _, contraction in fields for core in cores}
    with tempfile.TemporaryDirectory() as tmp:
        paths = {
            (name, contraction): gcf.export_field(
                model, pathlib.Path(tmp) / f"{name}-{contraction}.jaxexport", control=control,
                contraction=contraction,
            )
            for name, control, contraction in fields
        }  # fmt: skip
        # Processes of every field alternate, so that the neighbours' load falls on all alike.
        for _ in range(args.processes):
            for (name, contraction, core), times in runs.items():
                times.append(call_times(paths[name, contraction], x, args.calls, pin=core == "one") * 1e6)
        rows = {}
        for (name, contraction, core), per_process in runs.items():
            times = np.concatenate(per_process)
            rows[f"{name}, {contraction}, {core}"] = {
                "field": name,
                "contraction": contraction,
                "cores": core,
                "median_us": float(np.median(times)),
                "p99_us": float(np.quantile(times, 0.99)),
                "process_medians_us": [float(np.median(r)) for r in per_process],
                "calls": args.calls,
                "processes": args.processes,
                "bytes": paths[name, contraction].stat().st_size,
            }
            print(json.dumps(rows[f"{name}, {contraction}, {core}"]), flush=True)
    for name in ("learned", "controlled"):
        for core in cores:
            rows[f"{name}, elementwise, {core}"]["speedup_over_matmul"] = (
                rows[f"{name}, matmul, {core}"]["median_us"] / rows[f"{name}, elementwise, {core}"]["median_us"]
            )
    settings = {
        "model": source, "calls": args.calls, "processes": args.processes, "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()], "machine": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
    }  # fmt: skip
    lines = [
        "# Exported field: time of one call",
        "",
        f"`python benchmarks/export_speed.py`: `gcf.export_field` of a GCF ({source}), loaded with "
        f"`jax.export.deserialize` in a fresh process that imports only `jax`, and called "
        f"{args.calls} times on one state in each of {args.processes} such processes "
        f"({settings['backend']}, {os.cpu_count()} cores). "
        "Cores: `all`, the process free to use every core; `one`, pinned to one core before "
        "`jax` starts, as a control loop is. Contraction: how the random-feature networks sum "
        "(`export_field(contraction=...)`: `elementwise`, fused products and sums, the default for "
        "the learned field; `matmul`, training's matrix products, the default for the controlled "
        "field); the processes of all fields alternate. Goal: well under 1000 µs.",
        "",
        "| field | contraction | cores | median µs | 99th percentile µs | each process's median µs | file bytes |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['field']} | {r['contraction']} | {r['cores']} | {r['median_us']:.0f} | {r['p99_us']:.0f} | "
        f"{', '.join(f'{m:.0f}' for m in r['process_medians_us'])} | {r['bytes']} |"
        for r in rows.values()
    ]
    lines += [""] + [
        f"- {name} field, {core} core(s): elementwise takes "
        f"{1 / rows[f'{name}, elementwise, {core}']['speedup_over_matmul']:.2f}× the time of matmul."
        for name in ("learned", "controlled")
        for core in cores
    ]
    write_results(args.out, "export_speed", settings, rows, "\n".join(lines) + "\n", say=True)
    return rows


if __name__ == "__main__":
    main()
