"""Saving and loading models: round trips, atomic writes, clear errors."""

import json

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf

from helpers import TOY, tree_allclose

def test_save_load_predicts_the_same(tmp_path, data):
    fitted = gcf.GCF(2, key=jr.key(9), **TOY)
    gcf.save(tmp_path / "run", fitted)
    hyper = json.loads((tmp_path / "run" / "model.json").read_text())
    assert hyper["ensemble"] == 2 and hyper["num_flows"] == 2 and hyper["latent"] == "damped"
    loaded = gcf.load(tmp_path / "run")
    x0, t = jnp.asarray(data.states[0][0]), jnp.asarray(data.times[0])
    assert np.array_equal(np.asarray(fitted.predict(x0, t)), np.asarray(loaded.predict(x0, t)))
    with pytest.raises(FileNotFoundError, match="path"):
        gcf.load(tmp_path / "nothing")




def test_first_format_loads(tmp_path):
    # A model.json of the first save format (flat flow fields, `latent_damping`) still loads.
    model = gcf.GCF(2, key=jr.key(1), latent=gcf.hamiltonians.Damped(2.0), **TOY)
    gcf.save(tmp_path, model)
    flat = {"d": 2, "ensemble": 2, "num_flows": 2, "features": 16, "tau": 0.2, "bandwidth": 1.0,
            "bound": 2.0, "fstep": "exact", "latent": "damped", "latent_rate": 1.0,
            "latent_damping": 2.0, "init_scale": None, "shared_features": False, "format": 1}
    (tmp_path / "model.json").write_text(json.dumps(flat))
    loaded = gcf.load(tmp_path)
    assert loaded.latent == gcf.hamiltonians.Damped(2.0)
    assert tree_allclose(loaded, model, rtol=0, atol=0)


def test_config_json_round_trip():
    config = gcf.GCFConfig.make(3, ensemble=4, latent="safe", latent_rate=2.0, features=8, tau=0.1)
    assert gcf.GCFConfig.from_json(json.loads(json.dumps(config.to_json()))) == config


def test_failed_save_keeps_the_previous_model(tmp_path, monkeypatch, data):
    old = gcf.GCF(2, key=jr.key(2), **TOY)
    gcf.save(tmp_path, old)

    def broken(f, tree):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(eqx, "tree_serialise_leaves", broken)
    new = gcf.GCF(2, key=jr.key(3), **{**TOY, "ensemble": 3})
    with pytest.raises(OSError, match="disk full"):
        gcf.save(tmp_path, new)
    monkeypatch.undo()
    assert tree_allclose(gcf.load(tmp_path), old, rtol=0, atol=0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.eqx", "model.json"]


def test_corrupt_files_name_themselves(tmp_path):
    gcf.save(tmp_path, gcf.GCF(2, key=jr.key(4), **TOY))
    weights = tmp_path / "model.eqx"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(ValueError, match="model.eqx.*truncated"):
        gcf.load(tmp_path)
    (tmp_path / "model.json").write_text("{not json")
    with pytest.raises(ValueError, match="model.json.*not valid JSON"):
        gcf.load(tmp_path)
    with pytest.raises(ValueError, match="is a file"):
        gcf.save(weights, gcf.GCF(2, key=jr.key(4), **TOY))
