"""Obstacle avoidance with the uncertainty-aware control of a GCF (paper §5, eq. 19).

A disc-shaped obstacle is put on the demonstrations' path, where the controlled rollout
from one demonstration's start passes without the obstacle term. Its positions, paired with
momenta and actions from the data's range, are encoded by every member; the control cost
adds their Gaussian-kernel density in the latent space. From the demonstration's start we
compare the receding-horizon rollout with the obstacle term against the same control
without it (which follows the demonstration through the obstacle):

    python examples/obstacle.py [--model DIR] [--out DIR] [--quick]

With `--model DIR` (default `./gcf_runs/leaf2_algorithm2`, trained there with the paper's
Algorithm 2 for 300 epochs if absent) on LASA Leaf_2; writes `DIR/obstacle.png` (default `docs/figures/`) and prints the minimum
distance to the obstacle's centre, its radius and where the rollouts end (goal `*`; the
model's attractor, its decoded latent origin, `x`).

The figure in `docs/figures/obstacle.png` comes from an ensemble trained with the paper's
Algorithm 2, whose rollouts from off the data join the demonstrations more often than the
demo's (docs/guide.md, "Fitting demonstrations"):

    python benchmarks/lasa_fit.py --decoders drawn --w-z 0.01 --shared-features \
        --no-keep-best --epochs 1400 --minutes 60 --save gcf_runs/leaf2_drawn \
        --out benchmarks/results/lasa_fit_drawn.json
    python examples/obstacle.py --model gcf_runs/leaf2_drawn
"""

import argparse
import pathlib

import jax.numpy as jnp
import jax.random as jr
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import gcf_jax as gcf  # noqa: E402
from gcf_jax.recipes import configuration, default_run_dir, load_dataset, load_or_train  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def toy_model():
    """A small ensemble fitted briefly to three LASA demonstrations (for `--quick`)."""
    dataset = load_dataset("lasa:Leaf_2")
    # Three demonstrations, every other sample: enough to exercise the pipeline quickly.
    dataset = type(dataset)(
        name=dataset.name,
        times=[t[::2] for t in dataset.times[:3]],
        positions=[q[::2] for q in dataset.positions[:3]],
        velocities=[v[::2] for v in dataset.velocities[:3]],
        states=[x[::2] for x in dataset.states[:3]],
        normaliser=dataset.normaliser,
        meta=dataset.meta,
    )
    model = gcf.GCF(2, key=jr.key(0), ensemble=2, num_flows=2, features=16)
    model, _ = gcf.fit(model, dataset, gcf.TrainConfig(epochs=20, chunk=20, lr=1e-2, progress=False))
    return model, dataset


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--model", default=str(default_run_dir("leaf2_algorithm2")),
        help="a `gcf train` run (trained there if absent)",
    )
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    parser.add_argument("--quick", action="store_true", help="toy size, for the tests")
    parser.add_argument("--demo", type=int, default=0)
    parser.add_argument("--radius", type=float, default=0.04, help="normalised units")
    parser.add_argument("--at", type=float, default=0.35, help="obstacle at this fraction of the demo")
    args = parser.parse_args(argv)

    if args.quick:
        model, dataset = toy_model()
    else:
        model, dataset = load_or_train(args.model, config=configuration("algorithm2", epochs=300))
    demo = dataset.states[args.demo]
    dt = float(np.mean(np.diff(dataset.times[args.demo])))
    config = gcf.control.ControlConfig(
        horizon=30, dt=dt, iterations=3, cost_stride=5, w_sigma=1.0, w_obstacle=5.0,
        w_effort=0.05, lr=0.5, sigma_floor=gcf.control.uncertainty_floor(model, dataset),
    )
    steps = 20 if args.quick else int(2.5 * len(demo))
    x0 = jnp.asarray(demo[0])
    free = gcf.control.rollout(model, x0, steps, config=config)
    # The obstacle sits on the demonstrations where the rollout without the obstacle term
    # passes: the demonstration point nearest to that rollout at fraction `at` of the demo.
    q_at = np.asarray(free.positions[int(args.at * len(demo)) % (steps + 1)])
    points = np.concatenate(dataset.positions)
    centre = points[np.argmin(np.linalg.norm(points - q_at, axis=1))]
    obstacle = gcf.control.Obstacle.disc(
        model, centre, args.radius, num=64, samples=16, bandwidth=0.05, dataset=dataset, key=jr.key(0)
    )
    runs = {
        "control + obstacle": gcf.control.rollout(model, x0, steps, config=config, obstacle=obstacle),
        "control, no obstacle term": free,
    }
    fig, ax = plt.subplots(figsize=(5, 5))
    for q in dataset.positions:
        ax.plot(q[:, 0], q[:, 1], color="0.75", lw=1)
    ax.add_patch(plt.Circle(centre, args.radius, color="tab:red", alpha=0.4, label="obstacle"))
    # The model's attractor: where its latent flow ends (the decoded latent origin).
    attractor = np.asarray(model.decode_normalised(jnp.zeros(5)).mean(0)[:2])
    free_end = np.asarray(free.positions[-1])
    for (name, r), colour in zip(runs.items(), ["tab:blue", "tab:orange"]):
        q = np.asarray(r.positions)
        dmin = float(np.min(np.linalg.norm(q - centre, axis=1)))
        print(
            f"{name:26s} min distance to centre {dmin:.4f} (radius {args.radius}); final |q| "
            f"{np.linalg.norm(q[-1]):.4f}, to the no-obstacle end {np.linalg.norm(q[-1] - free_end):.4f}, "
            f"to the model's attractor {np.linalg.norm(q[-1] - attractor):.4f}"
        )
        ax.plot(q[:, 0], q[:, 1], color=colour, lw=2, label=name)
    ax.plot(*demo[0, :2], "ko", ms=4)
    ax.plot(0, 0, "k*", ms=10)
    ax.plot(*attractor, "kx", ms=8)
    ax.set_aspect("equal")
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{dataset.name}: obstacle on demonstration {args.demo} (normalised)")
    gcf.plot.save(fig, pathlib.Path(args.out) / "obstacle.png")
    return runs, centre


if __name__ == "__main__":
    main()
