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


# ----------------------------------------------------------------------------- robustness

import dataclasses  # noqa: E402
import errno  # noqa: E402
import os  # noqa: E402
import resource  # noqa: E402
import signal  # noqa: E402

from gcf_jax import _checkpoint, _train  # noqa: E402


@pytest.fixture(scope="module")
def oscillator():
    return gcf.data.damped_oscillator(num_trajectories=3, duration=4.0, dt=0.2)


def _tiny(seed=0):
    return gcf.GCF(1, key=jr.key(seed), ensemble=2, num_flows=2, features=8)


def _config(**changes):
    return gcf.TrainConfig(**{"epochs": 30, "chunk": 10, "lr": 1e-2, "progress": False, **changes})


@pytest.fixture(scope="module")
def uninterrupted(oscillator):
    """Uninterrupted runs, one per configuration, shared by the resume tests."""
    cache = {}

    def run(**changes):
        key = tuple(sorted(changes.items()))
        if key not in cache:
            cache[key] = gcf.fit(_tiny(), oscillator, _config(**changes))
        return cache[key]

    return run


# (decoders, chunk, checkpoint_every, epochs of the first run): the first run stops inside a
# chunk (its last chunk has padded epochs), and `checkpoint_every` is no multiple of `chunk`.
RESUMES = [("drawn", 10, 15, 15), ("all", 10, 4, 7), ("own", 7, 10, 12), ("mean", 10, 15, 12)]


@pytest.mark.parametrize("decoders, chunk, every, first", RESUMES)
def test_resume_is_exact(oscillator, uninterrupted, tmp_path, decoders, chunk, every, first):
    full, full_history = uninterrupted(decoders=decoders, chunk=chunk, keep_best=True)
    config = _config(decoders=decoders, chunk=chunk, keep_best=True)
    gcf.fit(_tiny(), oscillator, dataclasses.replace(config, epochs=first), checkpoint=tmp_path,
            checkpoint_every=every)  # fmt: skip
    resumed, history = gcf.fit(_tiny(), oscillator, config, resume=tmp_path, checkpoint=tmp_path,
                               checkpoint_every=every)  # fmt: skip
    assert history["loss"] == full_history["loss"] and history["best_epoch"] == full_history["best_epoch"]
    assert tree_allclose(resumed, full, rtol=0, atol=0)
    assert tree_allclose(gcf.load(tmp_path), full, rtol=0, atol=0)


def test_checkpoint_every_is_no_multiple_of_chunk(oscillator, monkeypatch, tmp_path):
    # Every multiple of `checkpoint_every` is followed by a save at the end of its chunk.
    saved = []
    real = _train.save_state

    def record(path, model, state, history, extra=None):
        saved.append(int(state.epoch))
        return real(path, model, state, history, extra)

    monkeypatch.setattr(_train, "save_state", record)
    gcf.fit(_tiny(), oscillator, _config(epochs=60), checkpoint=tmp_path, checkpoint_every=15)
    assert saved == [20, 30, 50, 60]
    saved.clear()
    gcf.fit(_tiny(), oscillator, _config(epochs=30), checkpoint=tmp_path, checkpoint_every=4)
    assert saved == [10, 20, 30]  # more often than a chunk: at every chunk
    with pytest.raises(ValueError, match="checkpoint_every"):
        gcf.fit(_tiny(), oscillator, _config(), checkpoint=tmp_path, checkpoint_every=0)
    with pytest.raises(ValueError, match="checkpoint_every"):
        gcf.fit(_tiny(), oscillator, _config(), checkpoint_every=5)


def test_interrupt_saves_a_checkpoint_that_resumes_exactly(oscillator, uninterrupted, tmp_path):
    full, full_history = uninterrupted(decoders="drawn", chunk=10)

    def interrupt(model, history):
        if history["epoch"][-1] == 10:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C while the run trains

    # What SIGINT did before: the default handler in a terminal, ignored in a background job.
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(gcf.recipes.TrainingInterrupted) as info:
        gcf.fit(_tiny(), oscillator, _config(decoders="drawn"), checkpoint=tmp_path, callback=interrupt)
    assert (info.value.epoch, info.value.epochs, info.value.signum) == (10, 30, signal.SIGINT)
    assert isinstance(info.value, KeyboardInterrupt)
    assert signal.getsignal(signal.SIGINT) is before  # restored
    resumed, history = gcf.fit(_tiny(), oscillator, _config(decoders="drawn"), resume=tmp_path)
    assert history["loss"] == full_history["loss"]
    assert tree_allclose(resumed, full, rtol=0, atol=0)


def test_a_failed_checkpoint_keeps_the_previous_one(oscillator, uninterrupted, monkeypatch, tmp_path):
    full, _ = uninterrupted(decoders="drawn", chunk=10)
    calls = {"n": 0}
    real = _checkpoint.write_files

    def disk_full_at_second_save(directory, files):
        calls["n"] += 1
        if calls["n"] == 2:
            files = dict(files)
            blob = files[_checkpoint.STATE]

            def half(f):
                f.write(blob[: len(blob) // 2])
                raise OSError(errno.ENOSPC, "No space left on device")

            files[_checkpoint.STATE] = half
        return real(directory, files)

    monkeypatch.setattr(_checkpoint, "write_files", disk_full_at_second_save)
    with pytest.raises(OSError, match="No space"):
        gcf.fit(_tiny(), oscillator, _config(decoders="drawn"), checkpoint=tmp_path, checkpoint_every=10)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "history.json", "model.eqx", "model.json", "train_state.eqx"
    ]  # fmt: skip
    assert json.loads((tmp_path / "history.json").read_text())["epoch"] == [10]
    resumed, _ = gcf.fit(_tiny(), oscillator, _config(decoders="drawn"), resume=tmp_path)
    assert tree_allclose(resumed, full, rtol=0, atol=0)


def test_a_file_size_limit_mid_save_keeps_the_previous_model(tmp_path):
    # A real write error (EFBIG, as on a full disk): Python ignores SIGXFSZ, so the write raises.
    old = gcf.GCF(2, key=jr.key(2), **TOY)
    gcf.save(tmp_path, old)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    new = gcf.GCF(2, key=jr.key(3), **{**TOY, "ensemble": 4})
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (len(before["model.eqx"]) // 2, hard))
    try:
        with pytest.raises(OSError) as info:
            gcf.save(tmp_path, new)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert info.value.errno == errno.EFBIG
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert tree_allclose(gcf.load(tmp_path), old, rtol=0, atol=0)


def test_corrupt_and_mismatched_files(tmp_path):
    model = gcf.GCF(2, key=jr.key(4), **TOY)
    gcf.save(tmp_path, model)
    weights = tmp_path / "model.eqx"
    good = weights.read_bytes()
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0x10
    weights.write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match="model.eqx.*checksum"):
        gcf.load(tmp_path)
    weights.write_bytes(good)
    # A model.json of another configuration beside these weights.
    other = tmp_path / "other"
    gcf.save(other, gcf.GCF(2, key=jr.key(4), **{**TOY, "num_flows": 3}))
    (tmp_path / "model.json").write_bytes((other / "model.json").read_bytes())
    with pytest.raises(ValueError, match="model.eqx"):
        gcf.load(tmp_path)
    hyper = json.loads((other / "model.json").read_text())
    del hyper["sha256"]  # a first-format save has no checksum: the structure still decides
    (tmp_path / "model.json").write_text(json.dumps(hyper))
    with pytest.raises(ValueError, match="another configuration"):
        gcf.load(tmp_path)
    (tmp_path / "model.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="model.json.*JSON object"):
        gcf.load(tmp_path)
    (tmp_path / "model.json").write_text(json.dumps({"model": "gcf", "d": 2, "ensemble": "many"}))
    with pytest.raises(ValueError, match="model.json.*does not describe"):
        gcf.load(tmp_path)


def test_corrupt_train_state(oscillator, tmp_path):
    gcf.fit(_tiny(), oscillator, _config(epochs=10), checkpoint=tmp_path)
    state = tmp_path / "train_state.eqx"
    blob = state.read_bytes()
    for bad in (blob[: len(blob) - 7], blob[:30], blob[:-1] + bytes([blob[-1] ^ 1])):
        state.write_bytes(bad)
        with pytest.raises(ValueError, match="train_state.eqx.*(truncated|corrupt)"):
            gcf.fit(_tiny(), oscillator, _config(epochs=20), resume=tmp_path)
    state.write_bytes(blob)
    with pytest.raises(ValueError, match="past `config.epochs`"):
        gcf.fit(_tiny(), oscillator, _config(epochs=5), resume=tmp_path)
    with pytest.raises(ValueError, match="another configuration|does not hold"):
        gcf.fit(gcf.GCF(1, key=jr.key(0), ensemble=3, num_flows=2, features=8), oscillator,
                _config(epochs=20), resume=tmp_path)  # fmt: skip
