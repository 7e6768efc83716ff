"""Recipes: named configurations, dataset specs, run directories."""

import dataclasses
import json
import shutil

import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax import recipes


def test_named_configurations():
    demo = recipes.configuration("demo")
    assert demo.epochs == recipes.DEMO_EPOCHS and demo.decoders == "mean"
    assert recipes.configuration("algorithm2").decoders == "drawn"
    assert recipes.configuration("paper") == gcf.TrainConfig()
    assert recipes.configuration("demo", epochs=7, seed=3).epochs == 7
    with pytest.raises(ValueError, match="epochs"):
        recipes.configuration("demo", epochs=0)
    with pytest.raises(ValueError, match="name"):
        recipes.configuration("nope")


@pytest.mark.parametrize("spec", ["nope", "digilets:", "coupled_system:x", "lasa:NoSuchShape"])
def test_bad_dataset_specs(spec):
    with pytest.raises(ValueError):
        recipes.load_dataset(spec)


def test_run_round_trip(tmp_path):
    dataset = recipes.load_dataset("damped_oscillator")
    model = gcf.GCF(dataset.dim, key=jr.key(0), ensemble=2, num_flows=2, features=8)
    recipes.save_run(tmp_path / "run", model, "damped_oscillator")
    loaded, data = recipes.load_run(tmp_path / "run")
    assert data.name == dataset.name
    x0, ts = jnp.asarray(dataset.states[0][0]), jnp.asarray(dataset.times[0][:5])
    assert np.allclose(loaded.predict_normalised(x0, ts), model.predict_normalised(x0, ts))
    with pytest.raises(FileNotFoundError, match="dataset.json"):
        recipes.load_run(tmp_path)


def test_default_run_dir_is_under_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert recipes.default_run_dir("x") == tmp_path / "gcf_runs" / "x"


def test_an_unwritable_run_directory_fails_before_training(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for out in (blocker, blocker / "run"):
        with pytest.raises(ValueError, match="out"):
            recipes.train_run("damped_oscillator", out, ensemble=1, num_flows=1, features=4,
                              config=gcf.TrainConfig(epochs=10**6))


TINY = dict(ensemble=1, num_flows=1, features=4)
TINY_CONFIG = gcf.TrainConfig(epochs=2, chunk=1, progress=False)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A two-epoch run of a one-flow model (`TINY`, `TINY_CONFIG`), trained once per module."""
    out = tmp_path_factory.mktemp("tiny") / "run"
    recipes.train_run("damped_oscillator", out, config=TINY_CONFIG, **TINY)
    return out


def test_run_differences_names_what_changed(tiny_run, tmp_path):
    out = tiny_run
    assert recipes.run_differences(out, "damped_oscillator", config=TINY_CONFIG, **TINY) == []
    other = recipes.run_differences(out, "damped_oscillator", config=TINY_CONFIG, seed=1, latent="safe", **TINY)
    assert any(line.startswith("seed:") for line in other)
    assert any(line.startswith("model_config.latent:") for line in other)
    with pytest.raises(ValueError, match="directory"):
        recipes.run_differences(tmp_path, "damped_oscillator")
    with pytest.raises(ValueError, match="model"):
        recipes.run_differences(out, "damped_oscillator", model="nope")


def test_run_recorded_before_a_field_existed_is_the_same_run(tiny_run, tmp_path):
    # A run.json written before `max_rise` existed trained as its default does.
    out = tmp_path / "run"
    shutil.copytree(tiny_run, out)
    record = json.loads((out / "run.json").read_text())
    del record["train"]["max_rise"]
    (out / "run.json").write_text(json.dumps(record))
    assert recipes.run_differences(out, "damped_oscillator", config=TINY_CONFIG, **TINY) == []
    changed = dataclasses.replace(TINY_CONFIG, max_rise=10.0)
    assert recipes.run_differences(out, "damped_oscillator", config=changed, **TINY) == [
        "train.max_rise: inf there, 10.0 here"
    ]
