"""Eq. 10 and the goal term: parts, decoders, what is encoded."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf

from helpers import synthetic

TOY = dict(ensemble=2, num_flows=2, features=16)


@pytest.fixture(scope="module")
def data():
    return synthetic()[0]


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


