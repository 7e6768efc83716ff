"""Time of one receding-horizon step of `gcf.control` on the CPU (LASA Leaf_2, N = 5).

One step = `gcf.control.receding_step`, the step `gcf.control.rollout` takes: one
warm-started solve over a 2 s horizon at the data's sample time (LASA after ×4
downsampling; 2 s of data time is converted to normalised time with the dataset's
normaliser), applying the first control and shifting the plan. The model is the default
one (`gcf.recipes.configuration()`), the cost the evaluated controller's
(`gcf.evaluate.control_config`: the uncertainty of the decoded position above a quantile of
it on the data, `gcf.evaluate.CONTROL_FLOOR_QUANTILE`) at that horizon and step. Target:
under 50 ms, so a 10 Hz controller has room.

    python benchmarks/control_speed.py [--model DIR] [--iterations 1] [--stride 15]

writes `benchmarks/results/control_speed.json`.
"""

import argparse
import json
import os
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import gcf_jax as gcf
from gcf_jax.recipes import default_run_dir, load_or_train

ROOT = pathlib.Path(__file__).resolve().parents[1]


def control_contrast(model, dataset, config, *, far=0.1):
    """Mean `|u|` of the first solve from demonstration states against grid starts (margin
    0.1, at rest with the data's initial action) farther than `far` from every
    demonstration point (normalised): how much more the controller acts off the data. The
    per-state values' median and 90th percentile on the data say whether a few states or
    most of them carry the mean."""
    from scipy.spatial import cKDTree

    from gcf_jax.evaluate import grid_starts

    def mean_u(x):
        z0 = model.encode_mean_normalised(x)
        plan, _ = gcf.control.solve(model, z0, config=config)
        return jnp.mean(jnp.linalg.norm(plan, axis=-1))

    batched = jax.jit(jax.vmap(mean_u))
    on = np.concatenate(dataset.states)[::10]
    starts = grid_starts(dataset, n=10)
    dist, _ = cKDTree(np.concatenate(dataset.positions)).query(starts[:, : dataset.dim])
    off = starts[dist > far]
    u_on = np.asarray(batched(jnp.asarray(on)))
    u_off = float(np.mean(batched(jnp.asarray(off))))
    return {
        "u_on_data": float(np.mean(u_on)),
        "u_on_data_median": float(np.median(u_on)),
        "u_on_data_p90": float(np.quantile(u_on, 0.9)),
        "u_off_data": u_off,
        "u_ratio": float(np.mean(u_on)) / u_off,
        "off_data_starts": len(off),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--model", default=str(default_run_dir("leaf2")),
        help="a `gcf train` run (trained there with the defaults if absent; default ./gcf_runs/leaf2)",
    )
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--stride", type=int, default=15)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "control_speed.json"))
    args = parser.parse_args(argv)

    model, dataset = load_or_train(args.model)
    dt = float(np.mean(np.diff(dataset.times[0])))
    horizon = int(round(float(dataset.normaliser.normalise_time(2.0)) / dt))
    config = gcf.evaluate.control_config(
        model, dataset, horizon=horizon, dt=dt, iterations=args.iterations, cost_stride=args.stride
    )
    start = jnp.asarray(dataset.states[0][0]) + jnp.array([0.1, 0.1, 0.0, 0.0, 0.0])
    z = model.encode_mean_normalised(start)
    z, _, plan = gcf.control.receding_step(model, z, config=config)  # compile
    jax.block_until_ready(z)
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        z, _, plan = gcf.control.receding_step(model, z, plan, config=config)
        jax.block_until_ready(z)
        times.append(time.perf_counter() - t0)
    ms = 1e3 * np.asarray(times)
    contrast = control_contrast(model, dataset, config)
    result = {
        "dataset": dataset.name,
        "backend": jax.default_backend(),
        "ensemble": model.ensemble,
        "shared_features": model.config.flow.shared_features,
        "horizon_steps": horizon,
        "horizon_data_seconds": 2.0,
        "dt_normalised": dt,
        "dt_data_seconds": float(dataset.normaliser.denormalise_time(dt)),
        "iterations": args.iterations,
        "cost_stride": args.stride,
        "uncertainty": config.uncertainty,
        "sigma_floor": config.sigma_floor,
        "floor_quantile": gcf.evaluate.CONTROL_FLOOR_QUANTILE[config.uncertainty],
        "ms_median": float(np.median(ms)),
        "ms_mean": float(ms.mean()),
        "ms_min": float(ms.min()),
        "target_ms": 50.0,
        # The machine is shared: the mean carries other processes' spikes, the median less so.
        "load_average_1min": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
        **contrast,
    }
    print(json.dumps(result, indent=2))
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(args.out).write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
