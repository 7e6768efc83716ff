"""Safe stop with the safe latent Hamiltonian H_C under load (the logic of paper Table 5).

A unit point mass tracks a GCF reference through a PD controller; in the loaded case a
constant drag opposes its motion. The actuator's positive work is drawn from an energy
budget (`gcf.control.track`). With the damped H_B the reference runs to the goal: under load
the task completes with more work. With the safe H_C = s² H_B, whose vector field carries
the budget's square as a factor, the reference slows and stops once the budget is spent,
short of the goal.

With `--model DIR` the reference is a trained ensemble (a `gcf train` run on LASA Leaf_2,
trained there if absent) started at the first demonstration's start, and the goal is where
the demonstrations end. Without it (and with `--quick`) the maps are near-identity (an
untrained ensemble with tiny weights) and the reference is the latent flow itself. The
figure in `docs/figures/` comes from `--model gcf_runs/leaf2_drawn`, the Algorithm 2
ensemble of `examples/obstacle.py`.

    python examples/safe_stop.py [--model DIR] [--out DIR] [--quick] [--drag D] [--budget W]

writes `DIR/safe_stop.png` (default `docs/figures/`) and prints the work done
(`gcf.metrics.work`, normalised units) and the final distance to the goal for H_B and H_C,
unloaded and loaded.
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
from gcf_jax.recipes import configuration, load_or_train  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="a `gcf train` run (trained if absent)")
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    parser.add_argument("--quick", action="store_true", help="toy size, for the tests")
    parser.add_argument("--drag", type=float, default=1.0, help="the load: constant drag")
    parser.add_argument(
        "--budget", type=float, default=None,
        help="actuator work allowed (default: halfway between the task's cost unloaded and loaded)",
    )
    args = parser.parse_args(argv)

    if args.model is not None and not args.quick:
        model, dataset = load_or_train(args.model, config=configuration("algorithm2", epochs=300))
        x0 = jnp.asarray(dataset.states[0][0])
        # The task's goal: where the demonstrations end.
        goal = jnp.asarray(np.mean([q[-1] for q in dataset.positions], axis=0))
    else:
        features = 16 if args.quick else 200
        model = gcf.GCF(2, key=jr.key(0), ensemble=2, num_flows=2, features=features, init_scale=1e-3)
        x0 = jnp.array([-0.45, 0.35, 0.0, 0.0, 0.0])  # normalised; p = 0, s = 0
        goal = jnp.zeros(2)
    latents = {"H_B (damped)": False, "H_C (safe)": True}
    steps = 1500
    start = float(jnp.linalg.norm(x0[:2] - goal))
    budget = args.budget
    if budget is None:
        # Halfway between what the task costs unloaded and loaded: enough for the first,
        # not for the second.
        cost = lambda drag: float(gcf.control.track(model, x0, steps, drag=drag, budget=None).spent[-1])
        budget = 0.5 * (cost(0.0) + cost(args.drag))
    print(f"budget {budget:.4f} (normalised work)")
    runs = {}
    print(f"{'latent':14s} {'load':>6s} {'work':>8s} {'W+':>8s} {'final |q|':>10s}  (start |q| {start:.3f})")
    for name, safe in latents.items():
        for drag in (0.0, args.drag):
            r = gcf.control.track(model, x0, steps, safe=safe, drag=drag, budget=budget)
            runs[name, drag] = r
            end = float(jnp.linalg.norm(r.positions[-1] - goal))
            done = "completes" if end < 0.02 else "stops early"
            print(f"{name:14s} {drag:6.2f} {r.work():8.4f} {float(r.spent[-1]):8.4f} {end:10.4f}  {done}")

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for (name, drag), r in runs.items():
        style = "-" if drag == 0 else "--"
        colour = "tab:blue" if name.startswith("H_B") else "tab:red"
        label = f"{name}, {'loaded' if drag else 'unloaded'}"
        t = np.asarray(r.times)
        dist = np.linalg.norm(np.asarray(r.positions - goal), axis=1)
        axes[0].plot(t, dist, style, color=colour, label=label)
        axes[1].plot(t, np.asarray(r.budget), style, color=colour, label=label)
    axes[0].set_ylabel("distance to the goal |q|")
    axes[1].set_ylabel("budget left b")
    for ax in axes:
        ax.set_xlabel("time (normalised)")
        ax.legend(fontsize=8)
    fig.suptitle(f"Safe stop: constant drag {args.drag}, budget {budget:.3g} (normalised work)")
    gcf.plot.save(fig, pathlib.Path(args.out) / "safe_stop.png")
    return runs


if __name__ == "__main__":
    main()
