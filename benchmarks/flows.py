"""Throughput of a paper-size contactomorphism against the cost of its cosines.

    python benchmarks/flows.py [--states 10000] [--repeats 7] [--out benchmarks/results/flows.json]

Times, on `--states` float32 states (jit + vmap, warm-up, median of repeats): `forward` and
`inverse` of `gcf.Contactomorphism(2)` (K=12, tau=0.2, n_f=200), the same with
`shared_features=True`, and `states × K·3·n_f` evaluations of `jnp.cos` and of the
polynomial `gcf.nn.poly_cos_sin` (what one map evaluates). Target: forward ≤ 3× `jnp.cos`.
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
from timing import timeit


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", default=str(pathlib.Path(__file__).parent / "results" / "flows.json"))
    args = parser.parse_args(argv)

    n = args.states
    xs = jr.uniform(jr.key(1), (n, 5), minval=-1.0, maxval=1.0)
    phi = gcf.Contactomorphism(2, key=jr.key(0))
    shared = gcf.Contactomorphism(2, shared_features=True, key=jr.key(0))
    native = gcf.Contactomorphism(2, trig="native", key=jr.key(0))
    per_state = phi.num_flows * 3 * phi.flows.kinetic.weight.shape[-1]  # K·3·n_f = 7200
    theta = jr.uniform(jr.key(2), (n, per_state), minval=-10.0, maxval=10.0)

    forward = eqx.filter_jit(lambda m, x: jax.vmap(m.forward_unchecked)(x))
    inverse = eqx.filter_jit(lambda m, z: jax.vmap(m.inverse_unchecked)(z))
    zs = forward(phi, xs)
    t = {
        "forward": timeit(forward, phi, xs, repeats=args.repeats),
        "inverse": timeit(inverse, phi, zs, repeats=args.repeats),
        "forward_shared_features": timeit(forward, shared, xs, repeats=args.repeats),
        "inverse_shared_features": timeit(inverse, shared, forward(shared, xs), repeats=args.repeats),
        "forward_native_trig": timeit(forward, native, xs, repeats=args.repeats),
        "jnp_cos": timeit(jax.jit(jnp.cos), theta, repeats=args.repeats),
        # Fused into a row sum: the cosines' compute without writing 4·n·7200 bytes out.
        "jnp_cos_fused_sum": timeit(jax.jit(lambda a: jnp.cos(a).sum(1)), theta, repeats=args.repeats),
        "poly_cos_fused_sum": timeit(
            jax.jit(lambda a: gcf.nn.poly_cos_sin(a)[0].sum(1)), theta, repeats=args.repeats
        ),
        "jnp_cos_sin": timeit(jax.jit(lambda a: (jnp.cos(a), jnp.sin(a))), theta, repeats=args.repeats),
        "poly_cos_sin": timeit(jax.jit(gcf.nn.poly_cos_sin), theta, repeats=args.repeats),
    }
    result = {
        "states": n,
        "cos_per_state": per_state,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "jax": jax.__version__,
        "machine": platform.processor() or platform.machine(),
        "repeats": args.repeats,
        "seconds": t,
        "states_per_second": {k: n / t[k] for k in t if not k.startswith(("jnp", "poly"))},
        "ns_per_cos": {
            k: 1e9 * t[k] / (n * per_state) for k in t if k.startswith(("jnp", "poly"))
        },
        "forward_over_cos": t["forward"] / t["jnp_cos"],
        "forward_over_cos_fused": t["forward"] / t["jnp_cos_fused_sum"],
        "target_forward_over_cos": 3.0,
    }
    result["target_met"] = result["forward_over_cos"] <= 3.0

    print(f"{n} states, {per_state} cosines per state, backend {result['backend']}")
    print(f"{'operation':28s} {'time [ms]':>10s} {'states/s':>12s}")
    for k, v in t.items():
        rate = f"{n / v:12.0f}" if k in result["states_per_second"] else " " * 12
        print(f"{k:28s} {1e3 * v:10.2f} {rate}")
    print(f"forward / jnp.cos = {result['forward_over_cos']:.2f} (target <= 3); "
          f"forward / fused jnp.cos = {result['forward_over_cos_fused']:.2f}")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
