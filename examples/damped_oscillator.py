"""GCF against a plain MLP vector field on the damped oscillator (paper Fig. 1).

Both models learn from the same demonstrations of `H = ½p² + ½q² + γs` (starts with |q0| in
a band, p0 = 0, s0 = 0). Each is rolled out from one start inside the band and one twice
as far out, and compared with the true trajectory from that start by DTW distance:

    python examples/damped_oscillator.py [--quick] [--out DIR] [--epochs N] [--json PATH]

writes `DIR/damped_oscillator.png` (default `docs/figures/`), phase portraits of the data,
the truth, GCF and the MLP, and prints the distances. GCF's latent system converges to its
attractor from any start, so outside the data it keeps the shape of the dynamics; the MLP's
field there is whatever its weights extrapolate to.
"""

import argparse
import json
import pathlib
import time

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import gcf_jax as gcf  # noqa: E402
import gcf_jax.baselines  # noqa: E402

# The data sampled every 0.1 time units (half the default rate) keep the full-size run
# within a few minutes on two cores; the dynamics are smooth enough that nothing is lost.
FULL = dict(
    data=dict(dt=0.1),
    gcf=dict(ensemble=3, num_flows=6, features=50),
    mlp=dict(width=64, depth=3),
    epochs=3000,
)
QUICK = dict(
    data=dict(num_trajectories=2, duration=4.0, dt=0.4),
    gcf=dict(ensemble=2, num_flows=1, features=8),
    mlp=dict(width=8, depth=1),
    epochs=10,
)


def distances(pred, truth, normaliser) -> dict:
    """DTWD to the truth in the simulator's units: on positions (the paper's metric) and
    on the phase trajectory (q, p), which a time warp cannot fool as easily in 1-D."""
    pred, truth = (np.asarray(normaliser.denormalise_state(x)) for x in (pred, truth))
    return {
        "dtwd_q": gcf.metrics.dtwd(pred[:, :1], truth[:, :1]),
        "dtwd_qp": gcf.metrics.dtwd(pred[:, :2], truth[:, :2]),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/figures", help="output directory")
    parser.add_argument("--quick", action="store_true", help="toy size, for the tests")
    parser.add_argument("--epochs", type=int, default=None, help="epochs of each model")
    parser.add_argument("--latent-rate", type=float, default=None,
                        help="GCF latent time per normalised data time (default: the one "
                        "that matches the data's linearisation)")  # fmt: skip
    parser.add_argument("--latent-damping", type=float, default=None,
                        help="γ of GCF's damped latent (default: the data's damping)")  # fmt: skip
    parser.add_argument("--paper-latent", action="store_true",
                        help="the paper's H_B (γ = 1), time rate matched to the data's "
                        "frequency: a contactomorphism cannot then match the data's decay")  # fmt: skip
    parser.add_argument("--damping", type=float, default=0.3, help="the data's damping")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="also write the numbers to this file")
    args = parser.parse_args(argv)
    size = QUICK if args.quick else FULL
    epochs = args.epochs or size["epochs"]

    size = dict(size, data=dict(size["data"], damping=args.damping))
    dataset = gcf.data.damped_oscillator(seed=args.seed, **size["data"])
    norm = dataset.normaliser
    band = (0.8, 1.2)  # the dataset's default band of |q0|
    starts = {"inside": 0.5 * sum(band), "outside": 2 * band[1]}
    # The truth from each start, by the dataset's own simulator (p0 = 0, s0 = 0 as in the
    # data), in the training data's normalised units.
    truth_raw = gcf.data.damped_oscillator(starts=[[q] for q in starts.values()], **size["data"])
    truths = dict(zip(starts, norm.normalise_state(jnp.asarray(truth_raw.meta["raw_states"]))))
    ts = jnp.asarray(dataset.times[0])
    # A contactomorphism conjugates flows without changing time, so the linearisation at
    # the attractor (frequency and decay) must come from the latent system. In normalised
    # time t' = k t the data obey q'' + (γ/k) q' + q/k² = 0; the latent ½|p|² + ½|q|² + g s
    # at rate r gives q'' + r g q' + r² q = 0: r = 1/k and g = γ match both.
    if args.paper_latent:
        args.latent_damping = 1.0
        if args.latent_rate is None:
            # Damped frequencies: sqrt(1 - γ²/4) for the data (raw time), sqrt(3)/2 for H_B.
            omega = np.sqrt(max(1 - args.damping**2 / 4, 1e-3)) / float(norm.time_scale)
            args.latent_rate = float(omega / (np.sqrt(3) / 2))
    if args.latent_damping is None:
        args.latent_damping = args.damping
    if args.latent_rate is None:
        args.latent_rate = 1.0 / float(norm.time_scale)

    key_gcf, key_mlp = jr.split(jr.key(args.seed))
    t0 = time.perf_counter()
    model = gcf.GCF(
        1,
        latent_rate=args.latent_rate,
        latent=gcf.hamiltonians.Damped(args.latent_damping),
        key=key_gcf,
        **size["gcf"],
    )
    config = gcf.TrainConfig(
        epochs=epochs, chunk=min(50, epochs), lr=3e-3, seed=args.seed, progress=not args.quick
    )
    model, gcf_history = gcf.fit(model, dataset, config)
    t_gcf = time.perf_counter() - t0
    t0 = time.perf_counter()
    field = gcf_jax.baselines.MLPField(1, key=key_mlp, **size["mlp"])
    field, mlp_history = gcf_jax.baselines.fit_mlp(
        field, dataset, epochs=epochs, chunk=min(50, epochs), lr=3e-3, progress=not args.quick
    )
    t_mlp = time.perf_counter() - t0

    models = {"GCF": model, "MLP": field}
    predict = eqx.filter_jit(lambda m, x0: m.predict_normalised(x0, ts))
    rollouts = {
        (name, where): predict(m, truths[where][0])
        for name, m in models.items()
        for where in starts
    }
    results = {
        f"{name}/{where}": distances(xs, truths[where], norm)
        for (name, where), xs in rollouts.items()
    }
    for label, r in results.items():
        print(f"{label:12s} DTWD to truth: positions {r['dtwd_q']:9.3f}   (q, p) {r['dtwd_qp']:9.3f}")
    ratio = results["GCF/outside"]["dtwd_q"] / results["MLP/outside"]["dtwd_q"]
    print(f"outside the data: GCF / MLP DTWD (positions) = {ratio:.3f}")
    print(f"final loss: GCF {gcf_history['loss'][-1]:.4g}, MLP {mlp_history['loss'][-1]:.4g}")
    print(f"training time: GCF {t_gcf:.1f} s, MLP {t_mlp:.1f} s ({epochs} epochs each)")

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), sharex=True, sharey=True)
    raw = lambda x: np.asarray(norm.denormalise_state(x))
    colours = {"inside": "tab:blue", "outside": "tab:red"}
    for ax, title in zip(axes, ("data and truth", "GCF", "MLP")):
        for x in dataset.states:
            ax.plot(raw(x)[:, 0], raw(x)[:, 1], color="0.75", lw=0.8)
        for where, truth in truths.items():
            ax.plot(raw(truth)[:, 0], raw(truth)[:, 1], "k--", lw=1.0)
            if title in models:
                xs = raw(rollouts[(title, where)])
                r = results[f"{title}/{where}"]["dtwd_q"]
                ax.plot(xs[:, 0], xs[:, 1], color=colours[where], lw=1.5,
                        label=f"from q0 = {starts[where]:g} ({where}), DTWD {r:.1f}")  # fmt: skip
            ax.plot(raw(truth)[0, 0], raw(truth)[0, 1], "ko", ms=5)
        ax.set_title(title if title != "data and truth" else "data (grey), truth (dashed)")
        ax.set_xlabel("q")
        if title in models:
            ax.legend(loc="lower left", fontsize=8)
    axes[0].set_ylabel("p")
    limit = 1.3 * starts["outside"]
    axes[0].set_xlim(-limit, limit)
    axes[0].set_ylim(-limit, limit)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out / "damped_oscillator.png", dpi=80 if args.quick else 120)
    plt.close(fig)
    print(f"wrote {out / 'damped_oscillator.png'}")

    if args.json is not None:
        record = {
            "command": "python examples/damped_oscillator.py"
            + (" --quick" if args.quick else "")
            + (" --paper-latent" if args.paper_latent else "")
            + f" --epochs {epochs} --damping {args.damping} --seed {args.seed}",
            "starts_q0": starts,
            "dtwd": results,
            "gcf_over_mlp_outside_dtwd_q": ratio,
            "epochs": epochs,
            "gcf": dict(
                size["gcf"], latent_rate=args.latent_rate, latent_damping=args.latent_damping
            ),
            "mlp": size["mlp"],
            "data": size["data"],
            "final_loss": {"GCF": gcf_history["loss"][-1], "MLP": mlp_history["loss"][-1]},
            "train_seconds": {"GCF": t_gcf, "MLP": t_mlp},
        }
        path = pathlib.Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {path}")
    return results


if __name__ == "__main__":
    main()
