"""The `gcf` command: demo, train, evaluate, predict."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

DEMO_DATASET = "lasa:Leaf_2"


def load_dataset(spec: str, *, root: str | None = None):
    """A dataset from a spec: `lasa:NAME`, `digilets:SYMBOL[:PARTICIPANT]`, `spring_mesh`,
    `quantum`, `damped_oscillator`, `coupled_system[:D]`."""
    from . import data

    kind, _, rest = spec.partition(":")
    if kind == "lasa":
        return data.lasa(rest or "Leaf_2")
    if kind == "digilets":
        symbol, _, participant = rest.partition(":")
        if not symbol:
            raise ValueError(f"dataset spec {spec!r}: expected digilets:SYMBOL[:PARTICIPANT].")
        kwargs = {"participant": int(participant) if participant.isdigit() and len(participant) < 3 else participant} if participant else {}
        return data.digilets(symbol, root=root, **kwargs)
    if kind in ("spring_mesh", "quantum", "damped_oscillator") and not rest:
        return getattr(data, kind)()
    if kind == "coupled_system":
        return data.coupled_system(int(rest or 2))
    raise ValueError(
        f"unknown dataset spec {spec!r}; expected lasa:NAME, digilets:SYMBOL[:PARTICIPANT], "
        "spring_mesh, quantum, damped_oscillator or coupled_system[:D]."
    )


def demo_config(epochs: int | None = None, seed: int = 0):
    """The training budget of `gcf demo` (and of the benchmarks that reproduce it)."""
    from ._train import TrainConfig

    return TrainConfig(
        epochs=epochs or DEMO_EPOCHS,
        lr=DEMO_LR,
        horizon=DEMO_HORIZON,
        horizon_epochs=DEMO_HORIZON_EPOCHS,
        chunk=25,
        seed=seed,
        decoders=DEMO_DECODERS,
        keep_best=True,
        **DEMO_WEIGHTS,
    )


# The demo's schedule (benchmarks/lasa_fit.py measures it; the weights are explained in
# docs/guide.md, "Fitting demonstrations").
DEMO_EPOCHS = 600
DEMO_LR = 1e-2
DEMO_HORIZON = None
DEMO_HORIZON_EPOCHS = 0
# Position errors weigh most: demonstrations pass the same place at different speeds, and
# with eq. 10's equal weights the momentum error dominates and DTWD worsens as the loss falls.
DEMO_WEIGHTS = dict(w_z=0.0, w_p=0.01, w_s=0.1, w_goal=0.1)
# Every member decodes the latent trajectory from the mean encoding, as `predict` does
# (`TrainConfig.decoders`): on Leaf_2 it learns far faster than Algorithm 2's drawn decoders.
DEMO_DECODERS = "all"
# The paper's H_B on a doubled clock: a demonstration then lasts long enough for the latent
# state to near its attractor, so rollouts that run past the data settle at the goal.
DEMO_MODEL = dict(
    ensemble=5, num_flows=12, features=200, shared_features=False, latent_rate=2.0,
    latent_damping=1.0,
)


def _train(spec, out, *, epochs, ensemble, seed, model_kwargs=None, config=None, root=None):
    import jax.random as jr

    from ._model import GCF
    from ._train import fit

    dataset = load_dataset(spec, root=root)
    kwargs = {**DEMO_MODEL, **(model_kwargs or {})}
    if ensemble is not None:
        kwargs["ensemble"] = ensemble
    model = GCF(dataset.dim, key=jr.key(seed), **kwargs)
    config = config or demo_config(epochs, seed)
    t0 = time.perf_counter()
    model, history = fit(model, dataset, config)
    seconds = time.perf_counter() - t0
    out = save_run(out, model, spec, root=root)
    (out / "history.json").write_text(json.dumps({**history, "seconds": seconds}))
    return model, dataset, history, seconds


def save_run(out, model, spec: str, *, root: str | None = None) -> pathlib.Path:
    """Save `model` and the spec of its dataset to `out`, as `gcf train` does, so that
    `gcf evaluate/predict/rollout out` find both."""
    from ._train import save

    out = save(out, model)
    (out / "dataset.json").write_text(json.dumps({"spec": spec, "root": root}))
    return out


def _load_run(directory):
    from ._train import load

    directory = pathlib.Path(directory)
    info_path = directory / "dataset.json"
    if not info_path.exists():
        raise SystemExit(f"error: {directory} has no dataset.json: not a `gcf train` output.")
    info = json.loads(info_path.read_text())
    return load(directory), load_dataset(info["spec"], root=info.get("root"))


def _print_evaluation(result):
    units = result["units"]
    for i, (v, vn) in enumerate(zip(result["dtwd"], result["dtwd_normalised"])):
        print(f"  demo {i}: DTWD {v:9.1f} {units}   ({vn:.3f} normalised)")
    print(
        f"DTWD mean {result['dtwd_mean']:.1f} ± {result['dtwd_std']:.1f} {units} "
        f"(per point {result['dtwd_per_point_mean']:.2f} {units}; normalised "
        f"{result['dtwd_normalised_mean']:.3f})"
    )
    print(f"convergence ratio (grid, no control): {result['convergence_ratio']:.3f}")


def cmd_demo(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ._evaluate import evaluate, grid_finite, uncertainty_contrast
    from .plot import plot_model

    print(f"Training a GCF ensemble on {DEMO_DATASET} ({args.epochs or DEMO_EPOCHS} epochs)...")
    model, dataset, history, seconds = _train(
        DEMO_DATASET, args.out, epochs=args.epochs, ensemble=None, seed=args.seed
    )
    print(f"trained in {seconds:.0f} s, final loss {history['loss'][-1]:.4g}")
    result = evaluate(model, dataset)
    _print_evaluation(result)
    unc = uncertainty_contrast(model, dataset)
    result["uncertainty"] = unc
    print(
        f"sigma_x: {unc['sigma_x_train']:.3g} on the training states, "
        f"{unc['sigma_x_outside']:.3g} at 0.5 outside the data (ratio {unc['ratio']:.3f})"
    )
    grid = grid_finite(model, dataset)
    result["grid_finite"] = grid
    print(
        f"predictions from a 20x20 grid of starts over [-1, 1]^2 (normalised): "
        f"{grid['finite']}/{grid['starts']} finite"
    )
    out = pathlib.Path(args.out)
    (out / "evaluation.json").write_text(json.dumps(result, indent=2))
    ax = plot_model(model, dataset)
    ax.figure.savefig(out / "demo.png", dpi=150, bbox_inches="tight")
    plt.close(ax.figure)
    print(f"wrote {out / 'demo.png'} and the model to {out}/")


def cmd_train(args):
    import dataclasses

    config = dataclasses.replace(
        demo_config(args.epochs, args.seed),
        lr=args.lr,
        horizon=args.horizon,
        horizon_epochs=args.horizon_epochs,
        w_z=args.w_z,
        w_p=args.w_p,
        w_goal=args.w_goal,
        decoders=args.decoders,
        chunk=50,
    )
    given = dict(
        num_flows=args.flows, features=args.features,
        latent_damping=args.latent_damping, latent_rate=args.latent_rate,
    )
    model_kwargs = {k: v for k, v in given.items() if v is not None}
    _, _, history, seconds = _train(
        args.dataset,
        args.out,
        epochs=args.epochs,
        ensemble=args.ensemble,
        seed=args.seed,
        model_kwargs=model_kwargs,
        config=config,
        root=args.root,
    )
    print(f"trained in {seconds:.0f} s, final loss {history['loss'][-1]:.4g}; saved to {args.out}")


def cmd_evaluate(args):
    from ._evaluate import evaluate

    model, dataset = _load_run(args.dir)
    result = evaluate(model, dataset, grid=args.grid)
    if args.json:
        json.dump(result, sys.stdout)
        print()
    else:
        _print_evaluation(result)


def cmd_predict(args):
    import jax.numpy as jnp

    model, dataset = _load_run(args.dir)
    d = model.d
    if args.demo is not None:
        if not 0 <= args.demo < len(dataset):
            raise SystemExit(f"error: --demo must be in [0, {len(dataset)}), got {args.demo}.")
        x0 = dataset.normaliser.denormalise_state(dataset.states[args.demo][0])
    else:
        if args.start is None or len(args.start) != d:
            raise SystemExit(f"error: give --demo I or --start with {d} positions (data units).")
        x0 = jnp.concatenate([jnp.asarray(args.start), jnp.zeros(d + 1)])
    duration = args.duration
    if duration is None:
        duration = max(float(dataset.normaliser.denormalise_time(t[-1] - t[0])) for t in dataset.times)
    ts = jnp.linspace(0.0, duration, args.steps)
    xs = np.asarray(model.predict(jnp.asarray(x0, jnp.float32), ts))
    table = np.concatenate([np.asarray(ts)[:, None], xs], axis=1)
    if args.out:
        np.savetxt(args.out, table, delimiter=",", header="t," + ",".join(
            [f"q{i}" for i in range(d)] + [f"p{i}" for i in range(d)] + ["s"]))
        print(f"wrote {args.steps} states to {args.out}")
    else:
        print(f"start {np.asarray(x0)[:d]} -> end {xs[-1, :d]} after {duration:.3g} time units")


def cmd_rollout(args):
    import jax.numpy as jnp
    import jax.random as jr

    from . import control

    model, dataset = _load_run(args.dir)
    d = model.d
    norm = dataset.normaliser
    if args.demo is not None:
        if not 0 <= args.demo < len(dataset):
            raise SystemExit(f"error: --demo must be in [0, {len(dataset)}), got {args.demo}.")
        x0 = jnp.asarray(dataset.states[args.demo][0])
    else:
        if args.start is None or len(args.start) != d:
            raise SystemExit(f"error: give --demo I or --start with {d} positions (data units).")
        x0 = norm.normalise_state(jnp.concatenate([jnp.asarray(args.start), jnp.zeros(d + 1)]))
    dt = float(np.mean(np.diff(dataset.times[0])))
    config = control.ControlConfig(
        horizon=args.horizon, dt=dt, iterations=args.iterations, cost_stride=args.stride,
        w_sigma=1.0, w_effort=0.005, w_obstacle=5.0, lr=0.5,
        sigma_floor=control.uncertainty_floor(model, dataset),
    )
    obstacle = None
    if args.obstacle is not None:
        if len(args.obstacle) != d + 1:
            raise SystemExit(f"error: --obstacle takes {d} centre coordinates and a radius (data units).")
        centre = norm.normalise_positions(jnp.asarray(args.obstacle[:d]))
        radius = float(norm.normalise_positions(args.obstacle[d]))
        obstacle = control.Obstacle.disc(model, centre, radius, dataset=dataset, key=jr.key(0))
    result = control.rollout(
        model, x0, args.steps, config=config, obstacle=obstacle, control=not args.no_control
    )
    xs = np.asarray(result.user_states())
    ts = np.asarray(result.user_times())
    if args.out and args.out.endswith(".png"):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 5))
        for q in dataset.positions:
            q = np.asarray(norm.denormalise_positions(q))
            ax.plot(q[:, 0], q[:, 1], color="0.75", lw=1)
        if args.obstacle is not None:
            ax.add_patch(plt.Circle(args.obstacle[:d], args.obstacle[d], color="tab:red", alpha=0.4))
        ax.plot(xs[:, 0], xs[:, 1], lw=2)
        ax.set_aspect("equal")
        fig.savefig(args.out, dpi=150, bbox_inches="tight")
        plt.close(fig)
        print(f"wrote {args.out}")
    elif args.out:
        table = np.concatenate([ts[:, None], xs, np.asarray(result.sigma)[:, None]], axis=1)
        np.savetxt(args.out, table, delimiter=",", header="t," + ",".join(
            [f"q{i}" for i in range(d)] + [f"p{i}" for i in range(d)] + ["s", "sigma_z"]))
        print(f"wrote {len(ts)} states to {args.out}")
    else:
        mode = "uncontrolled" if args.no_control else "controlled"
        print(f"{mode}: start {xs[0, :d]} -> end {xs[-1, :d]} after {ts[-1]:.3g} time units; "
              f"mean sigma_z {float(result.sigma.mean()):.3g}")


def main(argv=None):
    from ._train import DECODERS

    parser = argparse.ArgumentParser(prog="gcf", description="Geometric Contact Flows.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="train a small ensemble on LASA Leaf_2, report DTWD, draw it")
    p.add_argument("--out", default="gcf_demo", help="output directory (default: gcf_demo)")
    p.add_argument("--epochs", type=int, default=None, help=f"epochs (default {DEMO_EPOCHS})")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("train", help="train a GCF ensemble on a dataset")
    p.add_argument("--dataset", default=DEMO_DATASET, help="lasa:NAME, digilets:SYMBOL[:P], ...")
    p.add_argument("--out", required=True)
    p.add_argument("--epochs", type=int, default=DEMO_EPOCHS)
    p.add_argument("--ensemble", type=int, default=None)
    p.add_argument("--flows", type=int, default=None, help="flows per member (default 12)")
    p.add_argument("--features", type=int, default=None, help="RFF features (default 200)")
    p.add_argument("--lr", type=float, default=DEMO_LR)
    p.add_argument("--horizon", type=int, default=DEMO_HORIZON)
    p.add_argument("--horizon-epochs", type=int, default=DEMO_HORIZON_EPOCHS)
    p.add_argument("--w-z", type=float, default=DEMO_WEIGHTS["w_z"], help="latent weight in eq. 10")
    p.add_argument("--w-p", type=float, default=DEMO_WEIGHTS["w_p"], help="momentum weight in eq. 10")
    p.add_argument(
        "--w-goal", type=float, default=DEMO_WEIGHTS["w_goal"],
        help="attractor-at-goal weight (0 for data that do not end at rest)",
    )
    p.add_argument(
        "--decoders", choices=DECODERS, default=DEMO_DECODERS,
        help=f"ensemble training (TrainConfig.decoders; default {DEMO_DECODERS})",
    )
    p.add_argument("--latent-damping", type=float, default=None, help=f"default {DEMO_MODEL['latent_damping']}")
    p.add_argument("--latent-rate", type=float, default=None, help=f"default {DEMO_MODEL['latent_rate']}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--root", default=None, help="DigiLeTs directory (or GCF_DIGILETS_DIR)")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="DTWD and convergence ratio of a trained run")
    p.add_argument("dir")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--grid", type=int, default=10, help="grid of starts per axis")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("predict", help="roll a trained model out from a start")
    p.add_argument("dir")
    p.add_argument("--demo", type=int, default=None, help="start at demonstration I's first state")
    p.add_argument("--start", type=float, nargs="+", help="start positions (data units)")
    p.add_argument("--duration", type=float, default=None, help="data time units")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--out", default=None, help="CSV file for the trajectory")
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser("rollout", help="receding-horizon controlled rollout of a trained run")
    p.add_argument("dir")
    p.add_argument("--demo", type=int, default=None, help="start at demonstration I's first state")
    p.add_argument("--start", type=float, nargs="+", help="start positions (data units)")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--horizon", type=int, default=16, help="plan length in data samples")
    p.add_argument("--iterations", type=int, default=2, help="optimiser steps per sample")
    p.add_argument("--stride", type=int, default=4, help="sigma_z at every k-th planned state")
    p.add_argument("--obstacle", type=float, nargs="+", help="X Y R: a disc (data units)")
    p.add_argument("--no-control", action="store_true", help="the uncontrolled latent flow")
    p.add_argument("--out", default=None, help="CSV file for the trajectory, or a .png figure")
    p.set_defaults(func=cmd_rollout)

    args = parser.parse_args(argv)
    try:
        args.func(args)
    except (ValueError, FileNotFoundError) as err:
        raise SystemExit(f"error: {err}") from None


if __name__ == "__main__":
    main()
