"""Seconds per training epoch of GCF at the paper configuration, against its cosine floor.

    python benchmarks/train_speed.py [--repeats 5] [--out benchmarks/results/train_speed.json]

Paper configuration: N = 5 members, K = 12 flows, n_f = 200 features, LASA Leaf_2 (7
demonstrations after ×4 downsampling), full batch, Algorithm 2. Times, in one run:

- `loss`: the eq. 10 loss alone (every member encodes every state, runs the latent flow,
  and a drawn member decodes every latent state);
- `loss_and_grad`: forward and backward;
- `epoch`: one whole optimiser step as `gcf.fit` runs it (inside the compiled chunk);
- `cos_floor`: `jnp.cos` on as many elements as the epoch's maps evaluate cosines
  (N · 2 maps · states · K · 3 · n_f), fused into a sum so that memory traffic does not count.

Each for `shared_features=False` (the paper's independent V and F networks) and `True`.
Then `epoch` again with the training of `gcf demo` at the same sizes (`demo_training`:
`decoders="mean"`, `w_z=0`, so only the initial states are encoded; `gcf_jax.recipes.configuration("demo")`).
"""

import argparse
import json
import pathlib
import platform

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_MODEL, configuration
from timing import epoch_seconds, timeit


def measure(dataset, *, shared, repeats, chunk):
    model = gcf.GCF(2, ensemble=5, shared_features=shared, key=jr.key(0))
    batch = gcf.make_batch(dataset.states, dataset.times)
    params, static = eqx.partition(model, gcf.nn.trainable(model))
    decoders = jnp.asarray([1, 3, 0, 4, 2])
    horizon = jnp.asarray(batch.states.shape[1])

    def loss(params):
        return gcf.gcf_loss(eqx.combine(params, static), batch, decoders, horizon)

    loss_jit = eqx.filter_jit(loss)
    grad_jit = eqx.filter_jit(eqx.filter_value_and_grad(loss))
    return {
        "loss_s": timeit(loss_jit, params, repeats=repeats),
        "loss_and_grad_s": timeit(grad_jit, params, repeats=repeats),
        "epoch_s": epoch_seconds(model, dataset, gcf.TrainConfig(), chunk=chunk, repeats=max(1, repeats // 2))[0],
    }


def measure_demo(dataset, *, shared, repeats, chunk):
    model = gcf.GCF(2, key=jr.key(0), **{**DEMO_MODEL, "shared_features": shared})
    config = configuration("demo")
    return {"epoch_s": epoch_seconds(model, dataset, config, chunk=chunk, repeats=max(1, repeats // 2))[0]}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--chunk", type=int, default=10)
    parser.add_argument(
        "--out", default=str(pathlib.Path(__file__).parent / "results" / "train_speed.json")
    )
    args = parser.parse_args(argv)

    dataset = gcf.data.lasa("Leaf_2")
    states = sum(len(x) for x in dataset.states)
    cosines = 5 * 2 * states * 12 * 3 * 200
    # The floor in pieces of 10^7 elements (one piece timed, scaled): the whole count at
    # once would be a 0.5 GB array whose memory traffic, not the cosines, would be timed.
    piece = 10_000_000
    theta = jr.uniform(jr.key(1), (piece,), minval=-10.0, maxval=10.0)
    cos_floor = timeit(jax.jit(lambda x: jnp.sum(jnp.cos(x))), theta, repeats=args.repeats)
    cos_floor *= cosines / piece
    result = {
        "dataset": dataset.name,
        "states": states,
        "cosines_per_epoch": cosines,
        "cos_floor_s": cos_floor,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "cpu": platform.processor() or platform.machine(),
        "jax": jax.__version__,
    }
    for shared in (False, True):
        key = "shared_features" if shared else "independent_features"
        r = measure(dataset, shared=shared, repeats=args.repeats, chunk=args.chunk)
        r["epoch_over_cos_floor"] = r["epoch_s"] / cos_floor
        result[key] = r
    result["demo_training"] = {
        ("shared_features" if shared else "independent_features"): measure_demo(
            dataset, shared=shared, repeats=args.repeats, chunk=args.chunk
        )
        for shared in (False, True)
    }
    print(f"{dataset.name}: {states} states, {cosines:.3g} cosines per epoch")
    print(f"cos floor (jnp.cos, fused): {cos_floor:.3f} s")
    for key in ("independent_features", "shared_features"):
        r = result[key]
        print(
            f"{key:22s} loss {r['loss_s']:.3f} s   loss+grad {r['loss_and_grad_s']:.3f} s   "
            f"epoch {r['epoch_s']:.3f} s   ({r['epoch_over_cos_floor']:.2f}x cos floor)"
        )
    for key, r in result["demo_training"].items():
        print(f"demo training, {key:22s} epoch {r['epoch_s']:.3f} s")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
