"""DTWD on LASA Leaf_2 against wall-clock training time, until convergence.

    python benchmarks/lasa_fit.py [--epochs 2000] [--every 50] [--minutes 10]
        [--ensemble 5] [--[no-]shared-features] [--decoders all] [--w-z 0] [--[no-]keep-best]
        [--latent-damping 1] [--latent-rate 2] [--save DIR]
        [--out benchmarks/results/lasa_fit.json]

Trains the `gcf demo` configuration (N = 5, K = 12, n_f = 200; the schedule in
`gcf_jax.recipes.configuration("demo")`) on Leaf_2 (7 demonstrations, ×4 downsampling) and, every
`--every` epochs, reproduces every demonstration from its first state with the model that
`gcf.fit` would return at that point (the lowest-loss parameters so far: the demo keeps
the best) and measures the DTWD to it in mm (mean over demonstrations; per point and
normalised values beside it). The time axis is training time only: evaluation time is
subtracted. Stops after `--epochs` or after `--minutes` of training; `--save DIR` writes the
final model there as a `gcf train` run (the control benchmarks take it with `--model DIR`).
Writes the JSON and `lasa_fit.png` beside it. Reference: the official Euclideanizing-Flows
code reaches 203 mm on the same preprocessing in ~11 minutes.
"""

import argparse
import dataclasses
import json
import pathlib
import time

import jax.random as jr

import gcf_jax as gcf
from gcf_jax.evaluate import evaluate
from gcf_jax.recipes import DEMO_DATASET, DEMO_MODEL, configuration, load_dataset, save_run

EF_DTWD_MM = 203.0


class _Stop(Exception):
    pass


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=2000)
    parser.add_argument("--ensemble", type=int, default=DEMO_MODEL["ensemble"])
    parser.add_argument("--latent-damping", type=float, default=1.0)
    parser.add_argument("--latent-rate", type=float, default=DEMO_MODEL["latent_rate"])
    parser.add_argument(
        "--shared-features", action=argparse.BooleanOptionalAction,
        default=DEMO_MODEL["shared_features"], help="V and F share random features",
    )
    demo = configuration("demo")
    parser.add_argument("--decoders", choices=gcf.DECODERS, default=demo.decoders)
    parser.add_argument(
        "--keep-best", action=argparse.BooleanOptionalAction, default=demo.keep_best,
        help="evaluate and save the lowest-loss parameters so far (the demo's choice)",
    )
    parser.add_argument("--w-z", type=float, default=demo.w_z, help="latent weight")
    parser.add_argument("--save", default=None, help="directory for the last model")
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--out", default=str(pathlib.Path(__file__).parent / "results" / "lasa_fit.json")
    )
    args = parser.parse_args(argv)

    dataset = load_dataset(DEMO_DATASET)
    model_kwargs = {
        **DEMO_MODEL, "ensemble": args.ensemble, "shared_features": args.shared_features,
        "latent": gcf.hamiltonians.Damped(args.latent_damping), "latent_rate": args.latent_rate,
    }
    model = gcf.GCF(dataset.dim, key=jr.key(args.seed), **model_kwargs)
    config = configuration("demo", epochs=args.epochs, seed=args.seed)
    config = dataclasses.replace(
        config, chunk=args.every, progress=True, decoders=args.decoders, w_z=args.w_z,
        keep_best=args.keep_best,
    )
    curve, spent, last = [], {"eval": 0.0}, {}

    def record(m, history):
        start = time.perf_counter()
        last["model"] = m
        train_time = history["time"][-1] - spent["eval"]
        r = evaluate(m, dataset, grid=4)
        curve.append(
            {
                "epoch": history["epoch"][-1],
                "train_seconds": train_time,
                "loss": history["loss"][-1],
                "dtwd_mm": r["dtwd_mean"],
                "dtwd_mm_std": r["dtwd_std"],
                "dtwd_per_point_mm": r["dtwd_per_point_mean"],
                "dtwd_normalised": r["dtwd_normalised_mean"],
            }
        )
        print(
            f"epoch {curve[-1]['epoch']:5d}  train {train_time:7.1f} s  "
            f"loss {curve[-1]['loss']:.4f}  DTWD {r['dtwd_mean']:8.1f} mm "
            f"({r['dtwd_per_point_mean']:.2f} mm per point)",
            flush=True,
        )
        spent["eval"] += time.perf_counter() - start
        if train_time > 60 * args.minutes:
            raise _Stop

    try:
        gcf.fit(model, dataset, config, callback=record)
    except _Stop:
        pass
    best = min(curve, key=lambda c: c["dtwd_mm"])
    reached = next((c for c in curve if c["dtwd_mm"] <= EF_DTWD_MM), None)
    result = {
        "dataset": DEMO_DATASET,
        "model": model.config.to_json(),
        "config": {k: v for k, v in config.__dict__.items()},
        "curve": curve,
        "best": best,
        "ef_reference_mm": EF_DTWD_MM,
        "reached_ef_at": reached,
    }
    if args.save:
        save_run(args.save, last["model"], DEMO_DATASET)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot([c["train_seconds"] / 60 for c in curve], [c["dtwd_mm"] for c in curve], "o-", label="GCF")
    ax.axhline(EF_DTWD_MM, color="k", ls="--", lw=1, label="EF (official code)")
    ax.set(xlabel="training time [min]", ylabel="mean DTWD [mm]", yscale="log", title=DEMO_DATASET)
    ax.legend()
    fig.savefig(out.with_suffix(".png"), dpi=150, bbox_inches="tight")
    print(f"best {best['dtwd_mm']:.1f} mm at epoch {best['epoch']}; wrote {out}")


if __name__ == "__main__":
    main()
