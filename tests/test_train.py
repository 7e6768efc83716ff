"""GCF ensembles: loss, compiled training, prediction structure, checkpoints, bad input."""

import dataclasses
import json

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax import _flow, _train
from gcf_jax.canonical import Normaliser

from helpers import synthetic, tree_allclose

TOY = dict(ensemble=2, num_flows=2, features=16)


@pytest.fixture(scope="module")
def data():
    return synthetic()[0]


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    """One toy run shared by the tests below, with a checkpoint half way."""
    model = gcf.GCF(2, key=jr.key(0), **TOY)
    config = gcf.TrainConfig(epochs=120, chunk=20, lr=1e-2, progress=False)
    # Count the traces of the compiled chunk: wrap the function that `fit` compiles.
    traces = {"n": 0}

    def counted(*args):
        traces["n"] += 1
        return _train.train_chunk(*args)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_train, "_run_chunk", eqx.filter_jit(counted))
        fitted, history = gcf.fit(model, data, config)
    return model, fitted, history, traces["n"], config


def test_loss_falls(trained):
    _, _, history, _, config = trained
    loss = np.asarray(history["loss"])
    assert len(loss) == config.epochs
    assert np.all(np.isfinite(loss))
    assert loss[-10:].mean() < 0.3 * loss[:10].mean()


def test_no_recompilation_after_first_chunk(trained):
    *_, traces, config = trained
    assert config.epochs // config.chunk == 6
    assert traces == 1


def test_fitted_model_reproduces_the_system(trained, data):
    model, fitted, *_ = trained
    errors = {}
    for name, m in [("initial", model), ("fitted", fitted)]:
        preds = [m.predict_normalised(jnp.asarray(x[0]), jnp.asarray(t)) for x, t in zip(data.states, data.times)]
        errors[name] = float(np.mean([np.abs(np.asarray(p)[:, :2] - x[:, :2]).mean() for p, x in zip(preds, data.states)]))
    assert errors["fitted"] < 0.25 * errors["initial"], errors
    assert errors["fitted"] < 0.02, errors


def test_part_weights_and_goal_term(data):
    model = gcf.GCF(2, key=jr.key(3), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    decoders, horizon = jnp.arange(2), jnp.asarray(batch.states.shape[1])
    loss = lambda **kw: float(gcf.gcf_loss(model, batch, decoders, horizon, w_z=0.0, **kw))
    # The ambient term is the sum of its parts: weights (1,0,0)+(0,1,0)+(0,0,1) give it back.
    parts = [loss(parts=w) for w in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]
    assert min(parts) > 0 and np.isclose(sum(parts), loss(), rtol=1e-5)
    # The goal term: the decoded attractor's distance to the mean final position, at rest.
    x = model.decode_normalised(jnp.zeros(5))
    goal = np.mean([s[-1, :2] for s in data.states], axis=0)
    expected = np.mean(np.sum((x[:, :2] - goal) ** 2 + x[:, 2:4] ** 2, axis=-1))
    assert np.isclose(loss(w_goal=2.0) - loss(), 2.0 * expected, rtol=1e-4)
    config = gcf.TrainConfig(epochs=60, chunk=30, lr=1e-2, w_goal=1.0, progress=False)
    fitted, _ = gcf.fit(model, data, config)
    after = gcf.goal_loss(fitted, batch)
    assert float(after) < 0.5 * float(gcf.goal_loss(model, batch))


def test_all_decoders_follow_the_prediction(data):
    """`decoders=None` is the error of `predict`'s path: with every member decoding the latent
    trajectory from the mean encoding, the mean of the members' squared errors is the
    prediction's squared error plus the members' variance about it."""
    model = gcf.GCF(2, key=jr.key(5), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    horizon = jnp.asarray(batch.states.shape[1])
    loss = float(gcf.gcf_loss(model, batch, None, horizon, w_z=0.0))
    terms = []
    for x, t in zip(data.states, data.times):
        x, t = jnp.asarray(x), jnp.asarray(t)
        mean = model.predict_normalised(x[0], t)
        z0 = jnp.mean(model.encode_normalised(x[0]), axis=0)
        members = jax.vmap(model.decode_normalised)(model.latent_trajectory(z0, t))
        spread = jnp.sum(jnp.var(members, axis=1), axis=-1)
        terms.append(jnp.sum((mean - x) ** 2, axis=-1) + spread)
    assert np.isclose(loss, float(jnp.mean(jnp.concatenate(terms))), rtol=1e-4)
    # Drawn decoders use each member's own encoding: a different loss for different members.
    drawn = float(gcf.gcf_loss(model, batch, jnp.asarray([1, 0]), horizon, w_z=0.0))
    assert not np.isclose(drawn, loss, rtol=1e-3)
    # With one member all three ways are Algorithm 1.
    one = gcf.GCF(2, key=jr.key(5), **{**TOY, "ensemble": 1})
    a = gcf.gcf_loss(one, batch, None, horizon)
    b = gcf.gcf_loss(one, batch, jnp.arange(1), horizon)
    assert np.isclose(float(a), float(b), rtol=1e-6)


def test_whole_trajectories_without_latent_term_encode_only_the_starts(data):
    # `horizon=None` with `w_z=0` encodes only the initial states: the loss is unchanged.
    model = gcf.GCF(2, key=jr.key(7), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    full = jnp.asarray(batch.states.shape[1])
    for decoders in (None, jnp.asarray([1, 1])):
        a = gcf.gcf_loss(model, batch, decoders, None, w_z=0.0)
        b = gcf.gcf_loss(model, batch, decoders, full, w_z=0.0)
        assert np.isclose(float(a), float(b), rtol=1e-5)
    # With the latent term every state is encoded, and the term counts.
    c = gcf.gcf_loss(model, batch, None, None, w_z=1.0)
    assert float(c) > float(gcf.gcf_loss(model, batch, None, None, w_z=0.0))


def test_fit_with_all_decoders_keeps_the_best(data):
    model = gcf.GCF(2, key=jr.key(6), **TOY)
    config = gcf.TrainConfig(
        epochs=60, chunk=30, lr=1e-2, decoders="all", keep_best=True, progress=False
    )
    fitted, history = gcf.fit(model, data, config)
    loss = np.asarray(history["loss"])
    assert np.all(np.isfinite(loss)) and loss[-5:].mean() < 0.5 * loss[:5].mean()
    # `keep_best` returns the parameters whose loss was the lowest of the run.
    batch = gcf.make_batch(data.states, data.times)
    again = float(gcf.gcf_loss(fitted, batch, None, None))
    assert history["best_epoch"] == int(np.argmin(loss))
    assert np.isclose(again, loss.min(), rtol=1e-5)
    with pytest.raises(ValueError, match="decoders"):
        gcf.TrainConfig(decoders="mixed")


def test_exact_epoch_count_with_partial_chunk(data):
    model = gcf.GCF(2, key=jr.key(1), **TOY)
    _, history = gcf.fit(model, data, gcf.TrainConfig(epochs=30, chunk=20, progress=False))
    assert len(history["loss"]) == 30
    assert history["epoch"] == [20, 30]


def test_same_seed_same_result(data):
    config = gcf.TrainConfig(epochs=20, chunk=20, progress=False)
    a, _ = gcf.fit(gcf.GCF(2, key=jr.key(3), **TOY), data, config)
    b, _ = gcf.fit(gcf.GCF(2, key=jr.key(3), **TOY), data, config)
    assert tree_allclose(a, b, rtol=0, atol=0)


def test_resume_matches_uninterrupted(data, tmp_path):
    model = gcf.GCF(2, key=jr.key(4), **TOY)
    full_cfg = gcf.TrainConfig(epochs=40, chunk=10, progress=False)
    full, full_hist = gcf.fit(model, data, full_cfg)
    half_cfg = dataclasses.replace(full_cfg, epochs=20)
    gcf.fit(model, data, half_cfg, checkpoint=tmp_path / "ckpt")
    resumed, hist = gcf.fit(model, data, full_cfg, resume=tmp_path / "ckpt")
    assert len(hist["loss"]) == 40
    assert np.allclose(hist["loss"], full_hist["loss"], rtol=1e-6)
    assert tree_allclose(resumed, full, rtol=1e-6, atol=1e-7)


def test_save_load_predicts_the_same(trained, tmp_path, data):
    _, fitted, *_ = trained
    gcf.save(tmp_path / "run", fitted)
    hyper = json.loads((tmp_path / "run" / "model.json").read_text())
    assert hyper["ensemble"] == 2 and hyper["num_flows"] == 2 and hyper["latent"] == "damped"
    loaded = gcf.load(tmp_path / "run")
    x0, t = jnp.asarray(data.states[0][0]), jnp.asarray(data.times[0])
    assert np.array_equal(np.asarray(fitted.predict(x0, t)), np.asarray(loaded.predict(x0, t)))
    with pytest.raises(FileNotFoundError, match="path"):
        gcf.load(tmp_path / "nothing")


def test_predict_calls_networks_once_each_way(monkeypatch):
    model = gcf.GCF(2, key=jr.key(5), **TOY)
    calls = {"forward": 0, "inverse": 0}
    for name in calls:
        original = getattr(_flow.ContactFlow, name)

        def counted(self, x, _original=original, _name=name):
            calls[_name] += 1
            return _original(self, x)

        monkeypatch.setattr(_flow.ContactFlow, name, counted)
    ts = jnp.linspace(0.0, 1.0, 50)
    jax.make_jaxpr(model.latent_trajectory)(jnp.zeros(5), ts)
    assert calls == {"forward": 0, "inverse": 0}  # the latent flow never touches the networks
    jax.make_jaxpr(model.predict_normalised)(jnp.zeros(5), ts)
    # The scan over flows traces its body once: one forward trace encodes x0 (all members,
    # by vmap) and one inverse trace decodes all latent states (vmapped over time).
    assert calls == {"forward": 1, "inverse": 1}


def test_predict_shapes_and_units():
    norm = Normaliser(0.01, 0.5)
    model = gcf.GCF(2, key=jr.key(6), normaliser=norm, **TOY)
    x0 = jnp.array([30.0, -20.0, 1.0, 1.0, 5.0])
    ts = jnp.linspace(0.0, 2.0, 11)
    xs = model.predict(x0, ts)
    assert xs.shape == (11, 5)
    # Encode, average over members, decode, average: close to x0 but not exact (members differ).
    assert np.allclose(xs[0], x0, rtol=1e-2, atol=5e-2)
    assert model.encode(x0).shape == (2, 5) and model.decode(jnp.zeros(5)).shape == (2, 5)
    assert model.sigma_x(x0).shape == () and model.sigma_z(jnp.zeros(5)) >= 0


def test_bad_trajectories_are_named():
    good = np.zeros((5, 5))
    bad = good.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"trajectory 1: non-finite value at time index 3"):
        gcf.make_batch([good, bad], [np.arange(5.0), np.arange(5.0)])
    with pytest.raises(ValueError, match=r"trajectory 1: states must have shape \(T, 5\)"):
        gcf.make_batch([good, np.zeros((5, 7))], [np.arange(5.0), np.arange(5.0)])
    with pytest.raises(ValueError, match="trajectory 0: states must have width"):
        gcf.make_batch([np.zeros((5, 4))], [np.arange(5.0)])


@pytest.mark.parametrize(
    "kwargs, match",
    [({"ensemble": 0}, "ensemble"), ({"latent": "nope"}, "latent"), ({"latent_rate": -1.0}, "latent_rate"),
     ({"tau": 0.0}, "tau"), ({"num_flows": 0}, "num_flows")],
)
def test_bad_model_hyperparameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gcf.GCF(2, key=jr.key(0), **{**TOY, **kwargs})


@pytest.mark.parametrize(
    "kwargs, match",
    [({"epochs": 0}, "epochs"), ({"lr": -1.0}, "lr"), ({"w_z": -1.0}, "w_z"), ({"horizon": 0}, "horizon"),
     ({"w_p": -1.0}, "w_p"), ({"w_goal": -0.5}, "w_goal")],
)
def test_bad_train_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gcf.TrainConfig(**kwargs)


def test_bad_state_at_call_time():
    model = gcf.GCF(2, key=jr.key(0), **TOY)
    with pytest.raises(ValueError, match="x0"):
        model.predict(jnp.zeros(4), jnp.linspace(0, 1, 3))
    with pytest.raises(Exception, match="x0.*NaN"):
        model.predict(jnp.full(5, jnp.nan), jnp.linspace(0, 1, 3))
