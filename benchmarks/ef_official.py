"""Fidelity of `gcf.baselines.EF` to the official Euclideanizing-Flows code, on the same inputs.

    python benchmarks/ef_official.py --official DIR [--torch-python PY] [--seeds 0 1 2]
        [--epochs 300] [--dataset lasa:Leaf_2] [--out benchmarks/results]

`DIR` is a clone of github.com/mrana6/euclideanizing_flows (its package is imported from
there, not copied); `PY` a Python interpreter with PyTorch (default: this one). For each
seed, in a subprocess of `PY` that imports neither JAX nor this library, the official code
trains its model as its `main.py` does (10 RFF coupling blocks of 200 features, length scale
0.45, the scaled natural-gradient field, SmoothL1, Adam 1e-4, weight decay 1e-10, full batch,
its `train` with gradient clipping and the lowest-loss model kept) on the library's
preprocessing of the demonstrations, with the official loader's targets: forward differences
of the positions, 0 at each demonstration's last sample. Its weights are then copied into
`gcf.baselines.EF` and scored by `gcf.evaluate.evaluate` (DTWD, convergence ratio of the
grid), so both implementations are scored by the same code. Beside them, our port trains
with its own defaults (`gcf.recipes.training("ef")`) and the same seeds and epochs. Writes
`ef_official.{json,md}`.
"""

import argparse
import dataclasses
import json
import pathlib
import subprocess
import sys
import tempfile

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
import numpy as np

import gcf_jax as gcf
from gcf_jax.baselines import EF
from gcf_jax.nn import Frozen
from gcf_jax.recipes import load_dataset, training

from _results import write_results

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Runs under the PyTorch interpreter: numpy, torch and the official package only.
_OFFICIAL = """
import sys, numpy as np, torch, torch.nn as nn, torch.nn.functional as F
from torch.utils.data import TensorDataset
official, data, seed, epochs, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
sys.path.insert(0, official)
from euclideanizing_flows.flows import BijectionNet, NaturalGradientDescentVelNet
from euclideanizing_flows.train_utils import train
torch.manual_seed(seed)
np.random.seed(seed)  # the official code draws its random features with numpy
z = np.load(data)
x, xd = torch.from_numpy(z["x"]), torch.from_numpy(z["xd"])
d = x.shape[1]
taskmap = BijectionNet(num_dims=d, num_blocks=10, num_hidden=200, s_act=None, t_act=None,
                       sigma=0.45, coupling_network_type="rffn")
model = NaturalGradientDescentVelNet(taskmap_fcn=taskmap, grad_potential_fcn=F.normalize,
                                     origin=torch.zeros(1, d), scale_vel=True, is_diffeomorphism=True,
                                     n_dim_x=d, n_dim_y=d, eps=1e-12, device="cpu")
optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-10)
best, loss = train(model, nn.SmoothL1Loss(), optimizer, TensorDataset(x, xd), epochs,
                   batch_size=x.shape[0], stop_threshold=250, log_freq=epochs)
np.savez(out, **{k: v.detach().numpy() for k, v in best.state_dict().items()}, best_loss=float(loss))
assert "jax" not in sys.modules
"""


def official_inputs(dataset):
    """Positions and the official loader's targets: forward differences, 0 at the end."""
    xs, xds = [], []
    for q, t in zip(dataset.positions, dataset.times):
        q, t = np.asarray(q, np.float32), np.asarray(t, np.float32)
        xs.append(q)
        xds.append(np.concatenate([np.diff(q, axis=0) / np.diff(t)[:, None], np.zeros((1, q.shape[1]))]))
    return np.concatenate(xs).astype(np.float32), np.concatenate(xds).astype(np.float32)


def from_official(weights, dataset):
    """`gcf.baselines.EF` holding the official model's weights (`state_dict` arrays)."""
    model = EF(dataset.dim, key=jr.key(0))
    blocks = range(model.flow.layers.weight.shape[0])
    nets = ("scale_net", "translate_net")
    stack = lambda name, f: np.stack([np.stack([f(weights[f"taskmap_fcn.{i}.{n}.network.{name}"]) for n in nets]) for i in blocks])
    omega, phase, weight = stack("0.weight", np.transpose), stack("0.bias", lambda b: b[0]), stack("2.weight", np.transpose)
    layers = model.flow.layers
    for ours, theirs in [(layers.omega.value, omega), (layers.phase.value, phase), (layers.weight, weight)]:
        if ours.shape != theirs.shape:
            raise ValueError(f"the official weights have shape {theirs.shape} where EF has {ours.shape}.")
    model = eqx.tree_at(
        lambda m: (m.flow.layers.omega, m.flow.layers.phase, m.flow.layers.weight), model,
        (Frozen(jnp.asarray(omega)), Frozen(jnp.asarray(phase)), jnp.asarray(weight)),
    )
    speed = list(model.speed.layers)
    for j, k in enumerate((0, 2, 4)):  # the official speed MLP's Linear layers
        w, b = weights[f"log_vel_scalar.network.{k}.weight"], weights[f"log_vel_scalar.network.{k}.bias"]
        speed[j] = eqx.tree_at(lambda lay: (lay.weight, lay.bias), speed[j], (jnp.asarray(w), jnp.asarray(b)))
    model = eqx.tree_at(lambda m: m.speed.layers, model, tuple(speed))
    return eqx.tree_at(lambda m: m.normaliser, model, dataset.normaliser)


def score(model, dataset) -> dict:
    r = gcf.evaluate.evaluate(model, dataset, control=False)
    return {"dtwd_mean": r["dtwd_mean"], "dtwd_std": r["dtwd_std"], "convergence_ratio": r["convergence_ratio"], "units": r["units"]}


def markdown(rows, settings) -> str:
    lines = [
        "# EF: our port against the official code",
        "",
        f"`python benchmarks/ef_official.py --official DIR`: on {settings['dataset']} (the library's preprocessing), "
        f"{settings['epochs']} epochs, seeds {settings['seeds']}. `official`: the authors' code "
        "(github.com/mrana6/euclideanizing_flows, trained as its `main.py` does, on the official loader's "
        "targets), its weights copied into `gcf.baselines.EF`; `port`: `gcf.baselines.EF` trained by "
        "`gcf.fit` with its defaults. Both scored by `gcf.evaluate.evaluate` (DTWD; convergence ratio of "
        "the 10 × 10 grid).",
        "",
        "| implementation | seed | DTWD | convergence ratio |",
        "|---|---|---|---|",
    ]
    for key, r in rows.items():
        lines.append(f"| {r['implementation']} | {r['seed']} | {r['dtwd_mean']:.1f} ± {r['dtwd_std']:.1f} {r['units']} | {r['convergence_ratio']:.3f} |")
    means = {}
    for impl in ("official", "port"):
        rs = [r for r in rows.values() if r["implementation"] == impl]
        if rs:
            means[impl] = d, c = np.mean([r["dtwd_mean"] for r in rs]), np.mean([r["convergence_ratio"] for r in rs])
            lines.append(f"| {impl}, mean | {len(rs)} seeds | {d:.1f} {rs[0]['units']} | {c:.3f} |")
    if len(means) == 2:
        (d0, c0), (d1, c1) = means["official"], means["port"]
        lines += ["", f"The port's means against the official code's: DTWD {d1 / d0 - 1:+.1%}, convergence ratio {c1 / c0 - 1:+.1%}."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--official", required=True, help="a clone of github.com/mrana6/euclideanizing_flows")
    parser.add_argument("--torch-python", default=sys.executable, help="a Python with PyTorch (default: this one)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, default=300, help="training epochs of both (the official run: 300)")
    parser.add_argument("--dataset", default="lasa:Leaf_2")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    package = pathlib.Path(args.official) / "euclideanizing_flows"
    if not (package / "flows.py").is_file():
        parser.error(f"--official {args.official!r} holds no euclideanizing_flows/flows.py: expected a clone of the official repository.")
    if args.epochs < 1:
        parser.error(f"--epochs must be >= 1, got {args.epochs}")

    dataset = load_dataset(args.dataset)
    if dataset.dim != 2:
        raise ValueError(f"--dataset {args.dataset!r} has d = {dataset.dim}; the official script is set up for d = 2.")
    settings = {"dataset": args.dataset, "epochs": args.epochs, "seeds": args.seeds}
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        x, xd = official_inputs(dataset)
        data = pathlib.Path(tmp) / "inputs.npz"
        np.savez(data, x=x, xd=xd)
        for seed in args.seeds:
            out = pathlib.Path(tmp) / f"official_{seed}.npz"
            cmd = [args.torch_python, "-c", _OFFICIAL, str(args.official), str(data), str(seed), str(args.epochs), str(out)]
            subprocess.run(cmd, check=True)
            rows[f"official_{seed}"] = {"implementation": "official", "seed": seed, **score(from_official(np.load(out), dataset), dataset)}
            print(json.dumps(rows[f"official_{seed}"]), flush=True)
            config = dataclasses.replace(training("ef", epochs=args.epochs, seed=seed), progress=False)
            # As `gcf train --model ef --seed SEED` builds and trains it.
            model, _ = gcf.fit(gcf.baselines.EF(dataset.dim, key=jr.key(seed)), dataset, config)
            rows[f"port_{seed}"] = {"implementation": "port", "seed": seed, **score(model, dataset)}
            print(json.dumps(rows[f"port_{seed}"]), flush=True)
            write_results(args.out, "ef_official", settings, rows, markdown(rows, settings))
    print(f"wrote {args.out}/ef_official.json and .md")
    return rows


if __name__ == "__main__":
    main()
