"""fit_trials: independent trainings as one vmapped program, the same as one fit per trial,
and the same numbers when the trials (and a GCF's members) are sharded over two devices."""

import dataclasses
import json
import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.random as jr
import numpy as np
import pytest
from jax.sharding import Mesh

import gcf_jax as gcf

from helpers import synthetic, tree_allclose

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = dict(ensemble=2, num_flows=2, features=8)


def separate_fits(models, datasets, config):
    return [
        gcf.fit(m, ds, dataclasses.replace(config, seed=config.seed + t))
        for t, (m, ds) in enumerate(zip(models, datasets))
    ]


@pytest.mark.parametrize("batched", [True, False])
def test_trials_equal_separate_fits(batched):
    # Drawn decoders use each trial's key; keep_best returns each trial's best parameters;
    # 6 epochs in chunks of 4 run past the end in the last chunk. Vmapped or mapped one
    # after another, every trial is its own `fit`.
    datasets = [synthetic(num=2, T=20, seed=s)[0] for s in (0, 1)]
    models = [gcf.GCF(2, key=k, **TINY) for k in jr.split(jr.key(3), 2)]
    config = gcf.TrainConfig(epochs=6, chunk=4, lr=1e-2, decoders="drawn", keep_best=True, seed=5, progress=False)
    trained, history = gcf.fit_trials(models, datasets, config, batched=batched)
    fits = separate_fits(models, datasets, config)
    assert history["loss"].shape == (2, 6) and history["epoch"] == [4, 6]
    for t, (model, fit_history) in enumerate(fits):
        np.testing.assert_allclose(history["loss"][t], fit_history["loss"], rtol=1e-5)
        np.testing.assert_allclose(history["lr"][t], fit_history["lr"], rtol=1e-6)
        assert history["best_epoch"][t] == fit_history["best_epoch"]
        assert tree_allclose(trained[t], model, rtol=1e-4, atol=1e-6)
    # Different data and keys: different trainings.
    assert not np.allclose(history["loss"][0], history["loss"][1])


def test_trials_pad_datasets_of_different_lengths():
    datasets = [synthetic(num=2, T=16, seed=0)[0], synthetic(num=2, T=21, seed=1)[0]]
    models = [gcf.make_model("mlp", 2, key=k, width=8) for k in jr.split(jr.key(0), 2)]
    config = gcf.TrainConfig(epochs=3, chunk=3, lr=1e-2, progress=False)
    _, history = gcf.fit_trials(models, datasets, config, seeds=[7, 9])
    fits = separate_fits(models, datasets, dataclasses.replace(config, seed=7))
    fits[1] = gcf.fit(models[1], datasets[1], dataclasses.replace(config, seed=9))
    for t, (_, fit_history) in enumerate(fits):
        np.testing.assert_allclose(history["loss"][t], fit_history["loss"], rtol=1e-5)


def test_trial_mesh_shapes():
    devices = jax.devices()[:1]
    assert dict(gcf.trial_mesh(3, ensemble=5, devices=devices).shape) == {"trials": 1, "members": 1}
    with pytest.raises(ValueError, match="`trials`"):
        gcf.trial_mesh(0)
    with pytest.raises(ValueError, match="`devices`"):
        gcf.trial_mesh(2, devices=[])


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(models=[]), "`models` must be a non-empty list"),
        (dict(datasets="one"), "`datasets` must be a list of 2"),
        (dict(seeds=[1]), "`seeds` must be a list of 2"),
        (dict(seeds=[1, -1]), "`seeds\\[1\\]`"),
        (dict(mesh="devices"), "`mesh` must be a jax.sharding.Mesh"),
        (dict(mesh=Mesh(np.asarray(jax.devices()[:1]), ("x",))), "axis 'trials'"),
        (dict(batched="yes"), "`batched` must be True, False or None"),
        (dict(batched=False, mesh=gcf.trial_mesh(2, devices=jax.devices()[:1])), "a `mesh` needs `batched=True`"),
    ],
)
def test_bad_arguments(change, match):
    ds = synthetic(num=2, T=8)[0]
    args = dict(models=[gcf.GCF(2, key=jr.key(t), **TINY) for t in range(2)], datasets=[ds, ds])
    args.update(change)
    models, datasets = args.pop("models"), args.pop("datasets")
    with pytest.raises(ValueError, match=match):
        gcf.fit_trials(models, datasets, **args)


def test_bad_models_and_datasets():
    ds = synthetic(num=2, T=8)[0]
    small, wide = gcf.GCF(2, key=jr.key(0), **TINY), gcf.GCF(2, key=jr.key(1), **{**TINY, "features": 9})
    with pytest.raises(ValueError, match="`models\\[1\\]` .* differs from `models\\[0\\]`"):
        gcf.fit_trials([small, wide], [ds, ds])
    with pytest.raises(ValueError, match="`models\\[1\\]` .* differs"):
        gcf.fit_trials([small, gcf.make_model("mlp", 2, key=jr.key(0))], [ds, ds])
    three = synthetic(num=3, T=8)[0]
    with pytest.raises(ValueError, match="`datasets\\[1\\]` gives a batch of shape"):
        gcf.fit_trials([small, small], [ds, three])
    with pytest.raises(ValueError, match="`datasets\\[0\\]` has d = 2"):
        gcf.fit_trials([gcf.GCF(3, key=jr.key(0), **TINY)] * 2, [ds, ds])


# Runs `benchmarks/spring_mesh.py --quick` as the command line does, then the sharded run on a
# 2-device mesh (trials over devices), then GCF with its members over the devices.
SCRIPT = textwrap.dedent(
    """
    import json, runpy, sys
    import jax, jax.random as jr, numpy as np
    from jax.sharding import Mesh
    import gcf_jax as gcf
    from gcf_jax import _trials

    bench, out = sys.argv[1], sys.argv[2]
    assert jax.device_count() == 2, jax.devices()
    seen = []
    run = _trials._run_trials
    def spy(state, *args):
        specs = {tuple(x.sharding.spec) for x in jax.tree.leaves(state) if hasattr(x.sharding, "spec")}
        seen.append([len(state.epoch.sharding.device_set), ("trials", "members") in specs])
        return run(state, *args)
    _trials._run_trials = spy

    sys.path.insert(0, bench)
    sys.argv = ["spring_mesh.py", "--quick", "--out", out + "/one"]
    g = runpy.run_path(bench + "/spring_mesh.py", run_name="__main__")
    single = len(seen)
    g["main"](["--quick", "--devices", "2", "--methods", "gcf", "--out", out + "/two"])
    from _runs import config_of, model_fields
    data = g["EXPERIMENT"].datasets(2, True)
    models = [gcf.make_model("gcf", data[0].dim, key=k, **model_fields("gcf", True)) for k in jr.split(jr.key(0), 2)]
    mesh = Mesh(np.asarray(jax.devices()).reshape(1, 2), ("trials", "members"))
    _, history = gcf.fit_trials(models, data, config_of("gcf", None, True), mesh=mesh)
    json.dump({"single": seen[:single], "sharded": seen[single:], "members_loss": history["loss"][:, -1].tolist()},
              open(out + "/seen.json", "w"))
    """
)


def test_spring_mesh_quick_runs_and_sharded_gives_the_same_numbers(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(ROOT / "benchmarks"), str(tmp_path)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=900,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    # The command line's run: both files, every method scored.
    one = json.loads((tmp_path / "one" / "spring_mesh.json").read_text())
    text = (tmp_path / "one" / "spring_mesh.md").read_text()
    assert list(one["results"]) == ["gcf", "dhnn", "hnn", "ef", "ncds", "mlp"]
    for name, row in one["results"].items():
        assert row["trials"] == 2 and row["mesh"] is None, row
        assert np.all(np.isfinite(row["dtwd_per_trial"])) and row["dtwd_mean"] > 0, row
    assert "| GCF |" in text and "not given here" in text and "on spring-mesh DTWD" in text
    # Sharded over two devices: the same numbers.
    two = json.loads((tmp_path / "two" / "spring_mesh.json").read_text())
    a, b = one["results"]["gcf"], two["results"]["gcf"]
    assert b["mesh"] == {"trials": 2, "members": 1}
    np.testing.assert_allclose(b["final_loss"], a["final_loss"], rtol=1e-5)
    np.testing.assert_allclose(b["dtwd_per_trial"], a["dtwd_per_trial"], rtol=1e-5)
    seen = json.loads((tmp_path / "seen.json").read_text())
    # Every chunk ran on one device, then on both; the members' axis was sharded last.
    single, sharded = seen["single"], seen["sharded"]
    assert single and all(n == 1 for n, _ in single), seen
    assert sharded and all(n == 2 for n, _ in sharded), seen
    assert not any(m for _, m in sharded[:-2]) and all(m for _, m in sharded[-2:]), seen
    # GCF's members over the two devices: the same numbers again.
    np.testing.assert_allclose(seen["members_loss"], one["results"]["gcf"]["final_loss"], rtol=1e-5)
