"""Interpretability: the contact Hamiltonian that a trained GCF says its demonstrations have.

    python benchmarks/interpretability.py [--epochs N] [--seed S] [--out benchmarks/results] [--run-dir DIR] [--quick]

Trains GCF with the `gcf train` defaults (`gcf_jax.recipes.train_run("damped_oscillator")`:
`DEMO_MODEL`, `configuration("demo")`), and with the same training weighing the momentum and
the action as the position (`w_p = w_s = 1`), on the damped oscillator of paper Fig. 1,
`H = ½p² + ½q² + γ s` with `γ = 0.3`, whose energy and damping are known. At every
demonstrated state it recovers each member's ambient Hamiltonian `H_n = r H_latent(φ_n(x)) /
a_n(x)` (`GCF.hamiltonian`: the latent Hamiltonian through the map, divided by the map's
conformal factor `a_n`, `φ_n*η = a_n η`) and reports, in the data's units:

- at the demonstrated states and at the model's reproductions of them (the states its field
  visits; with the demo's loose fit of the momenta, a demonstrated state can lie off them):
  the relative RMS error of the members' mean against the true `H`, and the members' spread
  (RMS of their standard deviation, relative to the RMS of `H`);
- the least-squares fit `H_mean ≈ c·E + γ̂·s + h₀` over the states, `E = ½p² + ½q²`: a
  recovered Hamiltonian has `c = 1`, `γ̂ = γ` and `h₀ = 0` — the energy and the damping read
  off the trained model;
- the same fit for the latent Hamiltonian alone at the encoded states, without the conformal
  factor (`r H_latent(φ(x))`): what one would read without the contact geometry;
- the DTWD of the reproduced demonstrations, for context.

Writes `interpretability.{json,md}` to `--out`.
"""

import argparse
import dataclasses
import pathlib
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_MODEL, configuration, train_run

from _results import write_results

ROOT = pathlib.Path(__file__).resolve().parents[1]
SPEC = "damped_oscillator"
QUICK_MODEL = dict(ensemble=2, num_flows=2, features=16)


def fit_terms(H, states) -> dict:
    """Least squares `H ≈ c E + γ̂ s + h₀` over canonical states `(q, p, s)` of `d = 1`."""
    q, p, s = states[:, 0], states[:, 1], states[:, 2]
    A = np.stack([0.5 * p**2 + 0.5 * q**2, s, np.ones_like(s)], 1)
    (c, gamma, h0), *_ = np.linalg.lstsq(A, H, rcond=None)
    return {"energy_coefficient": float(c), "damping": float(gamma), "offset": float(h0)}


def recovered(model, dataset, states) -> dict:
    """The recovered Hamiltonian at `states` (the data's units) against the true one."""
    damping = float(dataset.meta["damping"])
    norm = dataset.normaliser
    q, p, s = states[:, 0], states[:, 1], states[:, 2]
    true = 0.5 * p**2 + 0.5 * q**2 + damping * s
    members = np.asarray(jax.vmap(model.hamiltonian)(jnp.asarray(states, jnp.float32)))
    # Without the conformal factor: the latent Hamiltonian at the encoding, in the data's units.
    scale = float(1.0 / norm.velocity_scale**2)  # as GCF.hamiltonian scales it
    z = jax.vmap(model.encode_normalised)(jax.vmap(norm.normalise_state)(jnp.asarray(states, jnp.float32)))
    latent = scale * model.config.latent_rate * np.asarray(jax.vmap(jax.vmap(model.latent))(z))
    rms = lambda a: float(np.sqrt(np.mean(a**2)))
    out = {"states": int(len(states))}
    for name, values in [("recovered", members), ("without_conformal_factor", latent)]:
        # A state where a member's map overflows has no value: counted, left out of the scores.
        ok = np.all(np.isfinite(values), axis=1)
        mean = values[ok].mean(1)
        out[name] = {
            "non_finite": int(np.sum(~ok)),
            "relative_rms_error": rms(mean - true[ok]) / rms(true[ok]),
            "members_relative_spread": rms(values[ok].std(1)) / rms(true[ok]),
            "fit": fit_terms(mean, states[ok]),
        }
    return out


def measure(model, dataset) -> dict:
    norm = dataset.normaliser
    demonstrated = np.concatenate([np.asarray(norm.denormalise_state(x)) for x in dataset.states])
    reproduced = np.concatenate([np.asarray(norm.denormalise_state(x)) for x in gcf.evaluate.reproductions(model, dataset)])
    result = gcf.evaluate.evaluate(model, dataset, control=False)
    return {
        "damping_true": float(dataset.meta["damping"]),
        "demonstrations": recovered(model, dataset, demonstrated),
        "reproductions": recovered(model, dataset, reproduced[np.all(np.isfinite(reproduced), axis=1)]),
        "dtwd_mean": result["dtwd_mean"],
    }


# What each training weighs: the demo's fits positions first (`w_p = 0.01`, `w_s = 0.1`); a
# Hamiltonian is a property of the whole field (`H = p·q̇ - ṡ`), so the second weighs the
# momentum and the action as the position.
TRAININGS = {
    "gcf train defaults": {},
    "the whole state (w_p = w_s = 1)": {"w_p": 1.0, "w_s": 1.0},
}


def verdict(row) -> str:
    """One sentence: how close the recovery is along the reproductions, and what the conformal
    factor does there."""
    r, w = row["reproductions"]["recovered"], row["reproductions"]["without_conformal_factor"]
    better = "closer" if r["relative_rms_error"] < w["relative_rms_error"] else "not closer"
    return (
        f"Along the reproductions the recovered H is off by {r['relative_rms_error']:.0%} (RMS), "
        f"with c = {r['fit']['energy_coefficient']:.2f} and γ̂ = {r['fit']['damping']:.2f} against 1 and "
        f"{row['damping_true']}; dividing by the conformal factor makes it {better} to the truth "
        f"than r H(φ(x)) alone ({w['relative_rms_error']:.0%})."
    )


def markdown(rows, settings) -> str:
    damping = next(iter(rows.values()))["damping_true"]
    lines = [
        "# Interpretability: the recovered Hamiltonian",
        "",
        f"`python benchmarks/interpretability.py{' --quick' if settings['quick'] else ''}`: GCF trained on the "
        f"damped oscillator `H = ½p² + ½q² + γ s`, γ = {damping}, with the `gcf train` defaults "
        f"({settings['epochs']} epochs, seed {settings['seed']}) and with the same training weighing the "
        "whole state; each member's ambient Hamiltonian `H_n = r H(φ_n(x)) / a_n(x)` "
        "(`GCF.hamiltonian`), in the data's units, at the demonstrated states and at the model's "
        "reproductions of them (the states its field visits). Fit `H ≈ c·E + γ̂·s + h₀`, "
        "`E = ½p² + ½q²`: the truth is c = 1, γ̂ = γ, h₀ = 0. Without the conformal factor: "
        "`r H(φ(x))` alone. States where a member's map overflows are counted and left out.",
        "",
        "| training | states | Hamiltonian | non-finite | relative RMS error | members' spread | c | γ̂ | h₀ |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| — | — | true | 0 | 0 | 0 | 1 | {damping:.3f} | 0 |",
    ]
    labels = [("recovered", "recovered, members' mean"), ("without_conformal_factor", "without the conformal factor")]
    for training, row in rows.items():
        for where in ("demonstrations", "reproductions"):
            for name, label in labels:
                r, f = row[where][name], row[where][name]["fit"]
                lines.append(
                    f"| {training} | {where} ({row[where]['states']}) | {label} | {r['non_finite']} | "
                    f"{r['relative_rms_error']:.3g} | {r['members_relative_spread']:.3g} | "
                    f"{f['energy_coefficient']:.3f} | {f['damping']:.3f} | {f['offset']:.3f} |"
                )
    lines += [""] + [
        f"DTWD of the reproduced demonstrations, {training}: {row['dtwd_mean']:.4f} (data units); "
        f"training {row['train_seconds']:.0f} s. {verdict(row)}"
        for training, row in rows.items()
    ] + [""]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=None, help="training epochs (default: the demo's)")
    parser.add_argument("--seed", type=int, default=0, help="the training seed")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--quick", action="store_true", help="tiny model, 20 epochs: what the tests run")
    parser.add_argument("--run-dir", default=None, help="keep the trained runs under this folder (default: a temporary one)")
    args = parser.parse_args(argv)
    epochs = 20 if args.quick and args.epochs is None else args.epochs
    base = configuration("demo", epochs=epochs, seed=args.seed)
    model_kwargs = {**DEMO_MODEL, **(QUICK_MODEL if args.quick else {})}  # what train_run builds
    settings = {
        "dataset": SPEC, "epochs": base.epochs, "seed": args.seed, "quick": args.quick, "model": dict(model_kwargs)
    }  # fmt: skip
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (training, changes) in enumerate(TRAININGS.items()):
            run_dir = pathlib.Path(args.run_dir or tmp) / f"training_{i}"
            model, dataset, _, seconds = train_run(
                SPEC, run_dir, config=dataclasses.replace(base, **changes), **model_kwargs
            )
            rows[training] = {**measure(model, dataset), "train_seconds": seconds}
            print(training, rows[training], flush=True)
            write_results(args.out, "interpretability", settings, rows, markdown(rows, settings))
    print(f"wrote {args.out}/interpretability.json and .md")
    return rows


if __name__ == "__main__":
    main()
