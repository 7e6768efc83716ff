"""The `gcf` command: argument parsing and printing; the recipes live in `gcf_jax.recipes`.

Every expected failure (a bad flag, an unwritable or mismatched run directory, a corrupt
file, a full disk) ends in one line on stderr and exit code 2, never a traceback. An
interrupted `gcf train` saves a checkpoint and exits with 128 + the signal number (130 for
Ctrl-C), saying how to resume.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

# Bounds on what one command computes: past them a typo (`--duration 1e9`) would run for
# hours or exhaust memory instead of failing.
MAX_STEPS = 100_000
MAX_DURATION_FACTOR = 100.0  # `--duration` at most this many times the longest demonstration


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _examples(*commands: str) -> dict:
    """`add_parser` keywords for a subcommand's help that ends with its example commands."""
    text = "examples:\n" + "\n".join(f"  {c}" for c in commands)
    return {"epilog": text, "formatter_class": argparse.RawDescriptionHelpFormatter}


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _count(text: str) -> int:
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an int >= 1, got {text!r}")
    return value


def _index(text: str) -> int:
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an int >= 0, got {text!r}")
    return value


def _seed(text: str) -> int:
    from ._checks import SEED_LIMIT

    value = _integer(text)
    if not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"must be an int in [0, {SEED_LIMIT - 1}], got {text!r}")
    return value


def _finite(text: str) -> float:
    value = _number(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _finite(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def _nonnegative(text: str) -> float:
    value = _finite(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def _quantile(text: str) -> float:
    value = _finite(text)
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1], got {text!r}")
    return value


def _one_line(err: BaseException) -> str:
    text = str(err).strip() or type(err).__name__
    if type(err).__module__.startswith("equinox"):
        text = text.splitlines()[0]  # eqx.error_if appends a paragraph of debugging hints
    return " ".join(text.split())


def _warn(command: str, message: str) -> None:
    print(f"gcf {command}: warning: {message}", file=sys.stderr)


def _json(data) -> str:
    from ._checkpoint import finite_json

    # Strict JSON: non-finite numbers are `null`, never `NaN`.
    return json.dumps(finite_json(data), allow_nan=False)


def _fmt(x) -> str:
    return np.array2string(np.asarray(x), precision=4, separator=", ")


def _start(args, dataset):
    """The start state of `--demo I` or `--start Q... [--velocity V...]`, in user units."""
    from .canonical import start_state

    d = dataset.dim
    if args.demo is not None:
        if args.start is not None or args.velocity is not None:
            raise ValueError("give --demo I or --start (and --velocity), not both.")
        if not 0 <= args.demo < len(dataset):
            raise ValueError(f"--demo must be in [0, {len(dataset)}), got {args.demo}.")
        return np.asarray(dataset.normaliser.denormalise_state(dataset.states[args.demo][0]))
    if args.start is None or len(args.start) != d:
        got = "none" if args.start is None else len(args.start)
        raise ValueError(f"give --demo I or --start with {d} positions (data units), got {got}.")
    if args.velocity is not None and len(args.velocity) != d:
        raise ValueError(f"--velocity takes {d} components (data units), got {len(args.velocity)}.")
    return start_state(np.asarray(args.start), args.velocity, dataset=dataset)


def _check_start_region(command: str, x0, dataset) -> None:
    d = dataset.dim
    q = np.asarray(dataset.normaliser.normalise_positions(np.asarray(x0)[:d]))
    reach = float(max(np.max(np.abs(p)) for p in dataset.positions))
    if float(np.max(np.abs(q))) > 2.0 * max(reach, 1e-12):
        _warn(
            command,
            f"the start lies far outside the demonstrations (normalised |q| = "
            f"{float(np.max(np.abs(q))):.3g}; the data lie within {reach:.3g}): the model "
            "extrapolates there.",
        )


def _print_evaluation(result):
    units = result["units"]
    fmt = lambda v, spec: "nan" if v is None or not math.isfinite(v) else format(v, spec)
    for i, (v, vn) in enumerate(zip(result["dtwd"], result["dtwd_normalised"])):
        print(f"  demo {i}: DTWD {fmt(v, '9.1f')} {units}   ({fmt(vn, '.3f')} normalised)")
    print(
        f"DTWD mean {fmt(result['dtwd_mean'], '.1f')} ± {fmt(result['dtwd_std'], '.1f')} {units} "
        f"(per point {fmt(result['dtwd_per_point_mean'], '.2f')} {units}; normalised "
        f"{fmt(result['dtwd_normalised_mean'], '.3f')})"
    )
    g, starts = result["grid"], len(result["convergence_ratios"])
    where = f"a {g}x{g} grid" if starts == g * g else f"{starts} starts on a line"
    line = f"convergence ratio from {where}: {fmt(result['convergence_ratio'], '.3f')} without control"
    if result.get("convergence_ratio_control") is not None:
        line += f", {fmt(result['convergence_ratio_control'], '.3f')} with the uncertainty-aware control"
    print(line)
    if result.get("convergence_arrival") is not None:
        from .evaluate import after_arrival  # the CLI imports JAX's modules lazily

        before, after = result["convergence_arrival"], after_arrival(result)
        print(f"  steps off the data, without control: {fmt(before, '.3f')} on the way to them, {fmt(after, '.3f')} after reaching them")
        where = result.get("off_data_after_arrival")
        if where and where["distance_median"] is not None and math.isfinite(where["distance_median"]):
            print(
                f"    those after: median distance to the data {fmt(where['distance_median'], '.3f')} (normalised), "
                f"{fmt(where['near_end_fraction'], '.2f')} of them nearest the last 10% of a demonstration"
            )
    if result.get("convergence_ratio_data_starts") is not None:
        print(f"  from the demonstrations' own starts (at rest): {fmt(result['convergence_ratio_data_starts'], '.3f')}")
    bad = result.get("reproductions_diverged", 0)
    if bad:
        print(f"  {bad} of {len(result['dtwd'])} reproductions are non-finite (DTWD nan)")
    diverged = result.get("grid_rollouts_diverged", 0)
    if diverged:
        print(f"  {diverged} of {len(result['convergence_ratios'])} grid rollouts are non-finite (scored 0)")


def _print_trained(history, seconds, out, *, kept: bool | None, resumed=False):
    """What training did. With `kept` (`TrainConfig.keep_best`) the saved parameters are the
    lowest loss's, not the last epoch's, whose loss may be a skipped step's: that is the
    loss reported. `None`: not known here, both are."""
    losses = history["loss"]
    skipped = sum(history.get("skipped", []))
    note = f" ({skipped} of {len(losses)} steps skipped: loss non-finite, above max_loss or max_rise × the lowest)" if skipped else ""
    final = losses[-1] if losses else float("nan")
    best = history.get("best_epoch", -1)
    if not 0 <= best < len(losses):
        loss = f"final loss {final:.4g}"
    elif kept:
        loss = f"lowest loss {losses[best]:.4g} at epoch {best + 1} of {len(losses)}, its parameters kept"
    else:
        loss = f"final loss {final:.4g} (lowest {losses[best]:.4g} at epoch {best + 1})"
    verb = "resumed and trained" if resumed else "trained"
    print(f"{verb} in {seconds:.0f} s, {loss}{note}; saved to {out}")


def cmd_demo(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .evaluate import evaluate, grid_finite, uncertainty_contrast, uncertainty_map
    from .plot import plot_model
    from .recipes import DEMO_DATASET, configuration, train_run

    start = time.perf_counter()
    config = configuration("demo", epochs=args.epochs, seed=args.seed)
    print(f"Training a GCF ensemble on {DEMO_DATASET} ({config.epochs} epochs)...")
    model, dataset, history, seconds = train_run(
        DEMO_DATASET, args.out, config=config, seed=args.seed, overwrite=args.overwrite
    )
    _print_trained(history, seconds, args.out, kept=config.keep_best)
    # The controlled grid is three quarters of the scoring (a receding-horizon solve per
    # step of every rollout): `--control` or `gcf evaluate` run it.
    result = evaluate(model, dataset, control=args.control)
    _print_evaluation(result)
    if not args.control:
        print(f"  with the uncertainty-aware control: gcf evaluate {args.out} (about three minutes more)")
    unc = uncertainty_contrast(model, dataset)
    result["uncertainty"] = unc
    print(
        f"sigma_x at start states: {unc['sigma_x_starts']:.3g} on the demonstrations' positions, "
        f"{unc['sigma_x_outside']:.3g} at 0.5 outside the data ({unc['start_ratio']:.3g}x); "
        f"{unc['sigma_x_train']:.3g} on the moving training states, where nothing ties the members"
    )
    rank = uncertainty_map(model, dataset)["spearman"]
    result["sigma_x_spearman"] = rank
    print(f"sigma_x on the start manifold: rank correlation with the distance to the data {rank:.2f}")
    grid = grid_finite(model, dataset)
    result["grid_finite"] = grid
    print(
        f"predictions from a 20x20 grid of starts over [-1, 1]^2 (normalised): "
        f"{grid['finite']}/{grid['starts']} finite"
    )
    out = pathlib.Path(args.out)
    from ._checkpoint import write_atomic

    text = _json(result).encode()
    write_atomic(out / "evaluation.json", lambda f: f.write(text))
    ax = plot_model(model, dataset)
    ax.figure.savefig(out / "demo.png", dpi=150, bbox_inches="tight")
    plt.close(ax.figure)
    print(f"wrote {out / 'demo.png'} and the model to {out}/ ({time.perf_counter() - start:.0f} s in all)")


# Flags that set GCF's model or loss: refused for the baselines, which have neither.
_GCF_FLAGS = (
    "config", "ensemble", "flows", "features", "bandwidth", "latent_rate", "latent_damping", "w_z",
    "w_p", "w_goal", "decoders", "stride",
)  # fmt: skip
# Flags that set a run's configuration: `--resume` takes it from the run instead.
_RUN_FLAGS = (
    "model", "dataset", "config", "ensemble", "flows", "features", "bandwidth", "lr", "lr_final", "horizon",
    "horizon_epochs", "w_z", "w_p", "w_goal", "decoders", "latent_damping", "latent_rate",
    "seed", "root", "chunk", "data", "stride",
)  # fmt: skip


def _given(args, names) -> list[str]:
    return [f"--{n.replace('_', '-')}" for n in names if getattr(args, n) is not None]


def cmd_train(args):
    from .recipes import DEMO_DATASET, configuration, replace, resume_run, train_run, training

    if args.resume is not None:
        given = _given(args, _RUN_FLAGS) + (["--overwrite"] if args.overwrite else [])
        if args.out is not None and pathlib.Path(args.out).resolve() != pathlib.Path(args.resume).resolve():
            given.append("--out")
        if given:
            raise ValueError(
                f"{', '.join(given)}: --resume DIR continues the run with the configuration in "
                "DIR/run.json (only --epochs and --checkpoint-every may change)."
            )
        _, _, history, seconds = resume_run(
            args.resume, epochs=args.epochs, checkpoint_every=args.checkpoint_every
        )
        _print_trained(history, seconds, args.resume, kept=None, resumed=True)
        return
    if args.out is None:
        raise ValueError("--out DIR is required (or --resume DIR to continue a run).")
    kind = args.model or "gcf"
    seed = 0 if args.seed is None else args.seed
    if kind not in ("gcf", "diffeo"):  # diffeo is GCF with other maps
        given = _given(args, _GCF_FLAGS)
        if given:
            raise ValueError(f"{', '.join(given)} set GCF's model or loss; not for --model {kind}.")
        base = training(kind, epochs=args.epochs, seed=seed)
    else:
        base = configuration(args.config or "demo", epochs=args.epochs, seed=seed)
    config = replace(
        base, lr=args.lr, lr_final=args.lr_final, horizon=args.horizon,
        horizon_epochs=args.horizon_epochs, w_z=args.w_z, w_p=args.w_p, w_goal=args.w_goal,
        decoders=args.decoders, chunk=args.chunk, stride=args.stride,
    )  # fmt: skip
    given = dict(
        ensemble=args.ensemble, num_flows=args.flows, features=args.features,
        bandwidth=args.bandwidth, latent_rate=args.latent_rate,
    )  # fmt: skip
    if args.latent_damping is not None:
        from .hamiltonians import Damped

        given["latent"] = Damped(args.latent_damping)
    model_kwargs = {k: v for k, v in given.items() if v is not None}
    spec = args.dataset or DEMO_DATASET
    if args.data is not None:
        if args.dataset is not None:
            raise ValueError("--data FILE and --dataset SPEC both name the data; give one.")
        spec = f"file:{pathlib.Path(args.data).resolve()}"
    _, _, history, seconds = train_run(
        spec, args.out, config=config, seed=seed, root=args.root,
        model=kind, overwrite=args.overwrite, checkpoint_every=args.checkpoint_every,
        **model_kwargs,
    )  # fmt: skip
    _print_trained(history, seconds, args.out, kept=config.keep_best)


def cmd_export(args):
    from ._export import export_field
    from .recipes import load_run

    model, dataset = load_run(args.dir)
    if model.family != "gcf":
        raise ValueError(f"`gcf export` serialises a GCF's field; {args.dir!r} holds a {model.family!r} model.")
    control = None
    if args.control:
        from .evaluate import control_config

        control = control_config(model, dataset)
    path = export_field(model, args.out, control=control)
    kind = "with the uncertainty-aware control (gcf evaluate's controller)" if control else "learned"
    print(
        f"wrote {path}: the {kind} field dx/dt at a state (q, p, s) of {2 * model.d + 1} floats, "
        "user units; load it with field = jax.jit(jax.export.deserialize(open(FILE, 'rb').read()).call), "
        "then call field(x); for a control loop, pin the process to one core before jax starts "
        "(os.sched_setaffinity): the program's many small kernels then run on the calling thread"
    )


def cmd_evaluate(args):
    from .evaluate import evaluate
    from .recipes import load_run

    model, dataset = load_run(args.dir)
    control = False
    if not args.no_control:
        from ._model import GCF
        from .evaluate import control_config

        # A baseline has no latent system to control: `evaluate` reports its keys as null.
        control = (
            control_config(model, dataset, uncertainty=args.uncertainty, floor_quantile=args.floor_quantile)
            if isinstance(model, GCF)
            else True
        )
    result = evaluate(model, dataset, grid=args.grid, control=control)
    if args.json:
        print(_json(result))
    else:
        _print_evaluation(result)


def cmd_predict(args):
    import jax.numpy as jnp

    from .recipes import load_run, trusted_prediction

    model, dataset = load_run(args.dir)
    d = model.d
    x0 = _start(args, dataset)
    _check_start_region("predict", x0, dataset)
    longest = max(float(dataset.normaliser.denormalise_time(t[-1] - t[0])) for t in dataset.times)
    duration = longest if args.duration is None else args.duration
    if duration > MAX_DURATION_FACTOR * longest:
        raise ValueError(
            f"--duration must be at most {MAX_DURATION_FACTOR:g} × the longest demonstration "
            f"({MAX_DURATION_FACTOR * longest:.4g} time units), got {duration:g}."
        )
    if args.steps > MAX_STEPS:
        raise ValueError(f"--steps must be at most {MAX_STEPS}, got {args.steps}.")
    ts = jnp.linspace(0.0, duration, args.steps)
    if args.steps > 1 and not bool(jnp.all(jnp.diff(ts) > 0)):
        raise ValueError(f"--duration {duration:g} is too short for {args.steps} steps (in float32).")
    pred = trusted_prediction(model, dataset, jnp.asarray(x0, jnp.float32), ts)
    xs, finite, trusted, error = pred["states"], pred["finite"], pred["trusted"], pred["roundtrip_error"]
    t = np.asarray(ts)
    names = [f"q{i}" for i in range(d)]
    if xs.shape[1] > d:  # a first-order model predicts positions only
        names += [f"p{i}" for i in range(d)] + ["s"]
    n_bad, n_untrusted = int(np.sum(~finite)), int(np.sum(~trusted))
    if n_bad:
        k = int(np.argmax(~finite))
        _warn("predict", f"{n_bad} of {len(t)} predicted states are non-finite, the first at step {k} (t = {t[k]:.4g}).")
    if n_untrusted > n_bad:
        k = int(np.argmax(finite & ~trusted))
        _warn(
            "predict",
            f"{n_untrusted - n_bad} of {len(t)} predicted states fail the encode-decode round trip "
            f"(error above {pred['tolerance']:g}), first at step {k} (t = {t[k]:.4g}): the model is "
            "outside the domain it can be trusted in there.",
        )
    if args.json:
        print(_json({
            "columns": ["t", *names], "t": t, "states": xs, "finite": finite, "trusted": trusted,
            "roundtrip_error": error, "roundtrip_tolerance": pred["tolerance"],
            "start": np.asarray(x0), "end": xs[-1] if finite[-1] else None,
            "all_finite": bool(finite.all()), "all_trusted": bool(trusted.all()),
        }))  # fmt: skip
    elif args.out:
        extra = [finite.astype(float)[:, None]]
        header = ["t", *names, "finite"]
        if error is not None:
            extra.append(error[:, None])
            header.append("roundtrip_error")
        extra.append(trusted.astype(float)[:, None])
        header.append("trusted")
        table = np.concatenate([t[:, None], xs, *extra], axis=1)
        np.savetxt(args.out, table, delimiter=",", header=",".join(header))
        print(f"wrote {args.steps} states to {args.out}" + (f" ({n_bad} non-finite)" if n_bad else ""))
    elif n_bad:
        k = int(np.argmax(~finite))
        print(
            f"start {_fmt(np.asarray(x0)[:d])} -> no finite end: {n_bad} of {len(t)} predicted states "
            f"are non-finite, the first at step {k} (t = {t[k]:.4g})"
        )
    else:
        note = "" if trusted.all() else f" ({n_untrusted} of {len(t)} states untrusted)"
        print(f"start {_fmt(np.asarray(x0)[:d])} -> end {_fmt(xs[-1, :d])} after {duration:.3g} time units{note}")


def cmd_rollout(args):
    import jax.numpy as jnp
    import jax.random as jr

    from . import control
    from .recipes import load_run

    model, dataset = load_run(args.dir)
    if model.family != "gcf":
        raise ValueError(
            f"`gcf rollout` controls a GCF's latent flow; {args.dir!r} holds a {model.family!r} model."
        )
    if args.steps > MAX_STEPS:
        raise ValueError(f"--steps must be at most {MAX_STEPS}, got {args.steps}.")
    d = model.d
    norm = dataset.normaliser
    x0_user = _start(args, dataset)
    _check_start_region("rollout", x0_user, dataset)
    x0 = norm.normalise_state(jnp.asarray(x0_user))
    dt = float(np.mean(np.diff(dataset.times[0])))
    config = control.ControlConfig(
        horizon=args.horizon, dt=dt, iterations=args.iterations, cost_stride=min(args.stride, args.horizon),
        w_sigma=1.0, w_effort=0.005, w_obstacle=5.0, lr=0.5,
        sigma_floor=control.uncertainty_floor(model, dataset),
    )  # fmt: skip
    obstacle = None
    if args.obstacle is not None:
        if len(args.obstacle) != d + 1:
            raise ValueError(f"--obstacle takes {d} centre coordinates and a radius (data units), got {len(args.obstacle)} numbers.")
        if not args.obstacle[d] > 0:
            raise ValueError(f"--obstacle: the radius must be > 0, got {args.obstacle[d]:g}.")
        centre = norm.normalise_positions(jnp.asarray(args.obstacle[:d]))
        radius = float(norm.normalise_positions(args.obstacle[d]))
        obstacle = control.Obstacle.disc(model, centre, radius, dataset=dataset, key=jr.key(0))
    result = control.rollout(
        model, x0, args.steps, config=config, obstacle=obstacle, control=not args.no_control
    )
    xs = np.asarray(result.user_states())
    ts = np.asarray(result.user_times())
    finite = np.all(np.isfinite(xs), axis=1)
    n_bad = int(np.sum(~finite))
    if n_bad:
        k = int(np.argmax(~finite))
        _warn("rollout", f"{n_bad} of {len(ts)} states are non-finite, the first at step {k} (t = {ts[k]:.4g}).")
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
        table = np.concatenate(
            [ts[:, None], xs, np.asarray(result.sigma)[:, None], finite.astype(float)[:, None]], axis=1
        )
        names = [f"q{i}" for i in range(d)] + [f"p{i}" for i in range(d)] + ["s", "sigma_z", "finite"]
        np.savetxt(args.out, table, delimiter=",", header="t," + ",".join(names))
        print(f"wrote {len(ts)} states to {args.out}" + (f" ({n_bad} non-finite)" if n_bad else ""))
    else:
        mode = "uncontrolled" if args.no_control else "controlled"
        if n_bad:
            k = int(np.argmax(~finite))
            print(f"{mode}: start {_fmt(xs[0, :d])} -> no finite end: {n_bad} of {len(ts)} states are non-finite, the first at step {k}")
        else:
            print(
                f"{mode}: start {_fmt(xs[0, :d])} -> end {_fmt(xs[-1, :d])} after {ts[-1]:.3g} time units; "
                f"mean sigma_z {float(result.sigma.mean()):.3g}"
            )


def _parser() -> _Parser:
    from ._loss import DECODERS
    from .recipes import CONFIGURATIONS, DEMO_DATASET, DEMO_EPOCHS, DEMO_MODEL, MODELS, configuration

    demo = configuration("demo")

    parser = _Parser(prog="gcf", description="Geometric Contact Flows.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "demo", help="train a small ensemble on LASA Leaf_2, report DTWD, draw it",
        description="Train the default configuration on LASA Leaf_2 into --out, then print "
        "its DTWD, convergence ratio and uncertainty and draw demo.png.",
        **_examples("gcf demo", "gcf demo --out leaf2 --epochs 200 --seed 1", "gcf demo --control"),
    )  # fmt: skip
    p.add_argument("--out", default="gcf_demo", help="output directory (default: gcf_demo)")
    p.add_argument("--epochs", type=_count, default=None, help=f"epochs (default {DEMO_EPOCHS})")
    p.add_argument("--seed", type=_seed, default=0, help="random seed of the weights and the training (default 0)")
    p.add_argument("--overwrite", action="store_true", help="replace a run of another configuration in --out")
    p.add_argument(
        "--control", action="store_true",
        help="also score the grid with the uncertainty-aware control (about three minutes more; "
        "gcf evaluate OUT does it later)",
    )
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser(
        "train", help="train a GCF ensemble (or a baseline) on a dataset",
        description="Train into a run directory. The run checkpoints as it trains (every "
        "--checkpoint-every epochs, and on Ctrl-C); `gcf train --resume DIR` continues it "
        "exactly. A run of another configuration in --out is refused unless --overwrite.",
        **_examples(
            "gcf train --dataset lasa:Snake --out snake",
            "gcf train --data demos.csv --out mine --epochs 400",
            "gcf train --model ef --dataset lasa:Leaf_2 --out leaf2_ef",
            "gcf train --resume snake",
        ),
    )  # fmt: skip
    p.add_argument(
        "--model", choices=MODELS, default=None,
        help="model family: gcf (default) or a baseline of gcf_jax.baselines, with its own training",
    )
    p.add_argument("--dataset", default=None, help=f"lasa:NAME, digilets:SYMBOL[:P], ... (default {DEMO_DATASET})")
    p.add_argument(
        "--data", default=None, metavar="FILE",
        help="your own demonstrations instead of --dataset: a .csv with the header "
        "demo,t,q1,...,qd (one row per sample) or an .npz of positions_i, times_i arrays",
    )
    p.add_argument("--out", default=None, help="the run directory (required unless --resume)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR from its last checkpoint")
    p.add_argument("--overwrite", action="store_true", help="replace a run of another configuration in --out")
    p.add_argument("--epochs", type=_count, default=None, help=f"epochs (default {DEMO_EPOCHS})")
    p.add_argument("--chunk", type=_count, default=None, help=f"epochs per compiled step (default {demo.chunk})")
    p.add_argument(
        "--checkpoint-every", type=_count, default=None, metavar="N",
        help="save a checkpoint every N epochs (default: every chunk)",
    )
    p.add_argument(
        "--ensemble", type=_count, default=None,
        help=f"ensemble members N (default {DEMO_MODEL['ensemble']}; 1 has no uncertainty)",
    )
    p.add_argument(
        "--flows", type=_count, default=None, help=f"flows per member (default {DEMO_MODEL['num_flows']})"
    )
    p.add_argument(
        "--features", type=_count, default=None, help=f"RFF features (default {DEMO_MODEL['features']})"
    )
    p.add_argument(
        "--bandwidth", type=_positive, default=None,
        help=f"RFF length scale in normalised units: frequencies ~ N(0, 1/bandwidth²); smaller "
        f"fits sharper turns (default {DEMO_MODEL['bandwidth']}; the paper's is 1)",
    )
    p.add_argument(
        "--config", choices=CONFIGURATIONS, default=None,
        help="named training configuration (gcf_jax.recipes.configuration; default demo)",
    )
    p.add_argument("--lr", type=_positive, default=None, help=f"learning rate (default {demo.lr})")
    p.add_argument(
        "--lr-final", type=_nonnegative, default=None,
        help="learning rate at the last epoch, reached along a half cosine from --lr "
        "(default: none, the rate stays at --lr but for the plateau rule)",
    )
    p.add_argument("--horizon", type=_count, default=None, help="shooting horizon in steps (default: whole)")
    p.add_argument("--horizon-epochs", type=_index, default=None, help="epochs to grow the horizon")
    p.add_argument("--w-z", type=_nonnegative, default=None, help=f"latent weight in eq. 10 (default {demo.w_z})")
    p.add_argument("--w-p", type=_nonnegative, default=None, help=f"momentum weight in eq. 10 (default {demo.w_p})")
    p.add_argument(
        "--w-goal", type=_nonnegative, default=None,
        help=f"attractor-at-goal weight (default {demo.w_goal}; 0 for data that do not end at rest)",
    )
    p.add_argument(
        "--decoders", choices=DECODERS, default=None,
        help=f"ensemble training (TrainConfig.decoders; default {demo.decoders})",
    )
    p.add_argument(
        "--stride", type=_count, default=None,
        help=f"compare every k-th demonstration state in the loss (TrainConfig.stride; default {demo.stride})",
    )
    p.add_argument("--latent-damping", type=_positive, default=None, help="gamma of the damped latent (default 1)")
    p.add_argument("--latent-rate", type=_positive, default=None, help=f"default {DEMO_MODEL['latent_rate']}")
    p.add_argument("--seed", type=_seed, default=None, help="default 0")
    p.add_argument("--root", default=None, help="DigiLeTs directory (or GCF_DIGILETS_DIR)")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "evaluate", help="DTWD and convergence ratio of a trained run",
        description="Score a run: DTWD of its reproductions, and the convergence ratio of "
        "rollouts from a grid of starts without and with the uncertainty-aware control.",
        **_examples("gcf evaluate snake", "gcf evaluate snake --json --no-control"),
    )  # fmt: skip
    p.add_argument("dir", help="a run directory written by gcf train or gcf demo")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout (null for non-finite numbers)")
    p.add_argument("--grid", type=_count, default=10, help="grid of starts per axis")
    p.add_argument(
        "--no-control", action="store_true",
        help="skip the rollouts with the uncertainty-aware control (convergence_ratio_control)",
    )
    p.add_argument(
        "--uncertainty", choices=("position", "latent"), default="position",
        help="what the controller penalises: the uncertainty at the decoded position (default) "
        "or the paper's latent sigma_z (gcf.control.ControlConfig.uncertainty)",
    )
    p.add_argument(
        "--floor-quantile", type=_quantile, default=None, metavar="Q",
        help="penalise the uncertainty above this quantile of its level on the demonstrations "
        "(default: 0.75 for the position, 0.95 for sigma_z; gcf.control.uncertainty_floor)",
    )
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "export", help="serialise a run's learned field for a controller (jax.export)",
        description="Write the jitted field dx/dt of a GCF run to a file that a controller "
        "loads with only jax installed.",
        **_examples("gcf export leaf2 --out leaf2.jaxexport", "gcf export leaf2 --out leaf2_control.jaxexport --control"),
    )  # fmt: skip
    p.add_argument("dir", help="a run directory written by gcf train or gcf demo")
    p.add_argument("--out", required=True, help="the file to write (e.g. skill.jaxexport)")
    p.add_argument(
        "--control", action="store_true",
        help="export the field of the uncertainty-aware control (the controller of gcf "
        "evaluate: its plan is solved at every call) instead of the learned field",
    )  # fmt: skip
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "predict", help="roll a trained model out from a start",
        description="Predict from a start. States that are non-finite or fail the model's "
        "encode-decode round trip are reported on stderr and flagged in the output (columns "
        "finite, roundtrip_error, trusted).",
        **_examples(
            "gcf predict snake --demo 0 --out demo0.csv",
            "gcf predict snake --start -20 15 --velocity 0 0 --duration 5 --json",
        ),
    )  # fmt: skip
    p.add_argument("dir", help="a run directory written by gcf train or gcf demo")
    p.add_argument("--demo", type=_index, default=None, help="start at demonstration I's first state")
    p.add_argument("--start", type=_finite, nargs="+", help="start positions (data units)")
    p.add_argument("--velocity", type=_finite, nargs="+", help="start velocity (data units; default at rest)")
    p.add_argument(
        "--duration", type=_positive, default=None,
        help=f"data time units (default: the longest demonstration; at most {MAX_DURATION_FACTOR:g}× it)",
    )
    p.add_argument("--steps", type=_count, default=200, help=f"at most {MAX_STEPS}")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--out", default=None, help="CSV file for the trajectory")
    group.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser(
        "rollout", help="receding-horizon controlled rollout of a trained run",
        description="Roll a GCF run out from a start with the uncertainty-aware control "
        "(and an optional disc obstacle), re-planning at every sample.",
        **_examples(
            "gcf rollout snake --start -20 15 --out rollout.png",
            "gcf rollout snake --demo 2 --obstacle -10 5 3 --out avoid.csv",
        ),
    )  # fmt: skip
    p.add_argument("dir", help="a run directory written by gcf train or gcf demo")
    p.add_argument("--demo", type=_index, default=None, help="start at demonstration I's first state")
    p.add_argument("--start", type=_finite, nargs="+", help="start positions (data units)")
    p.add_argument("--velocity", type=_finite, nargs="+", help="start velocity (data units; default at rest)")
    p.add_argument("--steps", type=_count, default=300, help=f"at most {MAX_STEPS}")
    p.add_argument("--horizon", type=_count, default=16, help="plan length in data samples")
    p.add_argument("--iterations", type=_count, default=2, help="optimiser steps per sample")
    p.add_argument("--stride", type=_count, default=4, help="sigma_z at every k-th planned state")
    p.add_argument("--obstacle", type=_finite, nargs="+", help="X Y R: a disc (data units)")
    p.add_argument("--no-control", action="store_true", help="the uncontrolled latent flow")
    p.add_argument("--out", default=None, help="CSV file for the trajectory, or a .png figure")
    p.set_defaults(func=cmd_rollout)
    return parser


def main(argv=None):
    import equinox as eqx

    from .recipes import TrainingInterrupted

    args = _parser().parse_args(argv)
    command = args.command
    try:
        args.func(args)
    except TrainingInterrupted as err:
        print(
            f"gcf {command}: interrupted at epoch {err.epoch} of {err.epochs}; the checkpoint is "
            f"saved in {err.checkpoint}. Continue with: gcf train --resume {err.checkpoint}",
            file=sys.stderr,
        )
        raise SystemExit(128 + int(err.signum)) from None
    except KeyboardInterrupt:
        print(f"gcf {command}: interrupted.", file=sys.stderr)
        raise SystemExit(130) from None
    except (ValueError, OSError, eqx.EquinoxRuntimeError, eqx.EquinoxTracetimeError) as err:
        print(f"gcf {command}: error: {_one_line(err)}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
