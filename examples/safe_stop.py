"""Safe stop with the safe latent Hamiltonian H_C under load (the logic of paper Table 5).

A unit point mass tracks a GCF reference through a PD controller; in the loaded case a
constant drag opposes its motion. The actuator's positive work is drawn from an energy
budget (`gcf.control.track`). With the damped H_B the reference runs to the goal: under load
the task completes with more work. With the safe H_C = s² H_B, a model trained over the safe
latent, the reference's action is set from the budget left (`stop="contact"`): H_C's field
shrinks with it, and the reference slows and stops once the budget is spent, short of the
goal. The proxy (`stop="proxy"`: H_B's flow slowed by b², b the budget fraction left) is
drawn beside them as a labelled variant.

With `--model DIR` the references are trained ensembles on LASA Leaf_2: `DIR` over H_B and
`--safe-model DIR` (default: DIR with `_safe` appended) over H_C, each trained there with
the paper's Algorithm 2 (300 epochs) if absent; they start at the first demonstration's
start and the goal is where the demonstrations end. Without it (and with `--quick`) the maps
are near-identity (untrained ensembles with tiny weights) and the reference is the latent
flow itself. The figure in `docs/figures/` comes from the two runs of
`benchmarks/safe_stop.py`: `--model gcf_runs/leaf2_damped --safe-model gcf_runs/leaf2_safe`.

    python examples/safe_stop.py [--model DIR] [--safe-model DIR] [--out DIR] [--quick] [--drag D] [--budget W]

writes `DIR/safe_stop.png` (default `docs/figures/`) and prints the actuator's work
(`TrackResult.work`, normalised units) and the final distance to the goal for each variant,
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
from gcf_jax.recipes import DEMO_DATASET, configuration, load_or_train, load_run, train_run  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


def trained(directory, latent):
    """The run in `directory` (GCF over `latent`), trained there with Algorithm 2 if absent."""
    config = configuration("algorithm2", epochs=300)
    if latent == "damped":
        return load_or_train(directory, config=config)
    if (pathlib.Path(directory) / "model.json").exists():
        return load_run(directory)
    print(f"training {DEMO_DATASET} over the safe latent into {directory} ({config.epochs} epochs)...")
    model, dataset, _, _ = train_run(DEMO_DATASET, directory, config=config, latent="safe")
    return model, dataset


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="a `gcf train` run over H_B (trained if absent)")
    parser.add_argument("--safe-model", default=None, help="a run over H_C (default: --model with _safe appended)")
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    parser.add_argument("--quick", action="store_true", help="toy size, for the tests")
    parser.add_argument("--drag", type=float, default=1.0, help="the load: constant drag")
    parser.add_argument(
        "--budget", type=float, default=None,
        help="actuator work allowed (default, for each model: halfway between the task's cost to it unloaded and loaded)",
    )
    args = parser.parse_args(argv)

    if args.model is not None and not args.quick:
        damped, dataset = trained(args.model, "damped")
        safe, _ = trained(args.safe_model or args.model.rstrip("/") + "_safe", "safe")
        x0 = jnp.asarray(dataset.states[0][0])
        # The task's goal: where the demonstrations end.
        goal = jnp.asarray(np.mean([q[-1] for q in dataset.positions], axis=0))
    else:
        features = 16 if args.quick else 200
        make = lambda latent: gcf.GCF(
            2, key=jr.key(0), latent=latent, ensemble=2, num_flows=2, features=features, init_scale=1e-3
        )
        damped, safe = make("damped"), make("safe")
        x0 = jnp.array([-0.45, 0.35, 0.0, 0.0, 1.0])  # normalised; at rest, the full budget s = 1
        goal = jnp.zeros(2)
    variants = {"H_B (damped)": (damped, None), "H_C (safe)": (safe, "contact"), "H_C proxy": (damped, "proxy")}
    steps = 1500
    start = float(jnp.linalg.norm(x0[:2] - goal))
    budgets = {}
    for name, (model, stop) in variants.items():
        if args.budget is not None:
            budgets[name] = args.budget
            continue
        # Halfway between what the task costs the model unloaded and loaded without a
        # budget (the proxy's is H_B's): enough for the first, not for the second.
        free = None if stop == "proxy" else stop
        cost = lambda drag: float(gcf.control.track(model, x0, steps, stop=free, drag=drag, budget=None).spent[-1])
        budgets[name] = 0.5 * (cost(0.0) + cost(args.drag))
    print("budgets (normalised work):", ", ".join(f"{name} {w:.4f}" for name, w in budgets.items()))
    runs = {}
    print(f"{'variant':14s} {'load':>6s} {'work':>8s} {'W+':>8s} {'final |q|':>10s}  (start |q| {start:.3f})")
    for name, (model, stop) in variants.items():
        budget = budgets[name]
        for drag in (0.0, args.drag):
            r = gcf.control.track(model, x0, steps, stop=stop, drag=drag, budget=budget)
            runs[name, drag] = r
            end = float(jnp.linalg.norm(r.positions[-1] - goal))
            done = "completes" if end < 0.02 else "stops early"
            print(f"{name:14s} {drag:6.2f} {r.work():8.4f} {float(r.spent[-1]):8.4f} {end:10.4f}  {done}")

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    colours = dict(zip(variants, ("tab:blue", "tab:red", "tab:gray")))
    for (name, drag), r in runs.items():
        style = "-" if drag == 0 else "--"
        label = f"{name}, {'loaded' if drag else 'unloaded'}"
        t = np.asarray(r.times)
        dist = np.linalg.norm(np.asarray(r.positions - goal), axis=1)
        axes[0].plot(t, dist, style, color=colours[name], label=label)
        axes[1].plot(t, np.asarray(r.budget), style, color=colours[name], label=label)
    axes[0].set_ylabel("distance to the goal |q|")
    axes[1].set_ylabel("budget left b")
    for ax in axes:
        ax.set_xlabel("time (normalised)")
        ax.legend(fontsize=8)
    shown = ", ".join(f"{name.split(' (')[0]} {w:.3g}" for name, w in budgets.items())
    fig.suptitle(f"Safe stop: constant drag {args.drag}; budgets {shown} (normalised work)")
    gcf.plot.save(fig, pathlib.Path(args.out) / "safe_stop.png")
    return runs


if __name__ == "__main__":
    main()
