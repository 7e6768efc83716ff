"""Eq. 10 and the goal term: parts, decoders, what is encoded."""

import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf

from helpers import TOY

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


def test_mean_decoders_score_the_prediction_itself(data):
    """`prediction=True` (`decoders="mean"`) is the squared error of `predict`'s path, the
    members' variance left out; the shared pass and the shooting path agree on it."""
    model = gcf.GCF(2, key=jr.key(5), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    full = jnp.asarray(batch.states.shape[1])
    errors = []
    for x, t in zip(data.states, data.times):
        x, t = jnp.asarray(x), jnp.asarray(t)
        errors.append(jnp.sum((model.predict_normalised(x[0], t) - x) ** 2, axis=-1))
    expected = float(jnp.mean(jnp.concatenate(errors)))
    shared = float(gcf.gcf_loss(model, batch, None, None, w_z=0.0, prediction=True))
    shooting = float(gcf.gcf_loss(model, batch, None, full, w_z=0.0, prediction=True))
    assert np.isclose(shared, expected, rtol=1e-4) and np.isclose(shooting, expected, rtol=1e-4)
    # Below the members' own errors by their variance about the prediction.
    members = float(gcf.gcf_loss(model, batch, None, None, w_z=0.0))
    assert members > shared * (1 + 1e-3)
    with pytest.raises(ValueError, match="decoders"):
        gcf.gcf_loss(model, batch, jnp.arange(2), None, prediction=True)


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




def test_reach_term_is_the_distance_of_predictions_to_the_data(data):
    model = gcf.GCF(2, key=jr.key(11), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    key = jr.key(3)
    value = float(gcf.reach_loss(model, batch, key, starts=3, steps=5, margin=0.1))
    # The same by hand: starts drawn in the box, at rest with the data's s0, predicted.
    q = np.concatenate(data.positions)
    lo, hi = q.min(0) - 0.1, q.max(0) + 0.1
    q0 = lo + np.asarray(jr.uniform(key, (3, 2))) * (hi - lo)
    s0 = np.mean([x[0, -1] for x in data.states])
    duration = 1.5 * max(float(t[-1] - t[0]) for t in data.times)
    ts = jnp.linspace(0.0, duration, 6)
    expected = []
    for start in q0:
        x0 = jnp.asarray(np.concatenate([start, [0.0, 0.0, s0]]), jnp.float32)
        path = np.asarray(model.predict_normalised(x0, ts))[:, :2]
        expected.append(np.min(np.sum((path[:, None] - q[None]) ** 2, -1), axis=1))
    assert np.isclose(value, np.mean(expected), rtol=1e-4)
    # Its pseudo-Huber form: the same distances, scored 2δ²(√(1 + d²/δ²) - 1).
    delta = 0.05
    huber = float(gcf.reach_loss(model, batch, key, starts=3, steps=5, margin=0.1, scale=delta))
    d2 = np.concatenate(expected)
    assert np.isclose(huber, np.mean(2 * delta**2 * (np.sqrt(1 + d2 / delta**2) - 1)), rtol=1e-4)
    assert huber < value
    with pytest.raises(ValueError, match="scale"):
        gcf.reach_loss(model, batch, key, scale=-1.0)
    with pytest.raises(ValueError, match="reach_scale"):
        gcf.GCFLoss(reach_scale=-0.1)
    # As a term of the training loss: `w_reach` adds it.
    plain = gcf.GCFLoss(decoders="all", w_z=0.0)
    with_reach = gcf.GCFLoss(decoders="all", w_z=0.0, w_reach=2.0)
    full = jnp.asarray(batch.states.shape[1])
    assert float(with_reach(model, batch, key, full)) > float(plain(model, batch, key, full))


def test_spread_term_is_the_members_variance(data):
    model = gcf.GCF(2, key=jr.key(12), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    full = jnp.asarray(batch.states.shape[1])
    base = float(gcf.gcf_loss(model, batch, None, full, w_z=0.0, parts=(1.0, 0.01, 0.1)))
    spread = float(gcf.gcf_loss(model, batch, None, full, w_z=0.0, parts=(1.0, 0.01, 0.1), w_spread=1.0))
    # With unit part weights the mean squared error over members is the prediction's error
    # plus the members' variance: the spread term is that variance, every component alike.
    unit = float(gcf.gcf_loss(model, batch, None, full, w_z=0.0))
    prediction = []
    for x, t in zip(data.states, data.times):
        x, t = jnp.asarray(x), jnp.asarray(t)
        prediction.append(jnp.sum((model.predict_normalised(x[0], t) - x) ** 2, axis=-1))
    variance = unit - float(jnp.mean(jnp.concatenate(prediction)))
    assert np.isclose(spread - base, variance, rtol=1e-3)


def test_stride_scores_every_kth_state_and_the_last(data):
    """A stride is the loss of a batch whose other states are masked out: the latent flow
    still steps through every state, only the comparisons are thinned."""
    model = gcf.GCF(2, key=jr.key(13), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    T = batch.states.shape[1]
    kept = np.zeros(T, bool)
    kept[::3] = True
    kept[-1] = True
    masked = gcf.Batch(batch.states, batch.dts, batch.mask & jnp.asarray(kept))
    full = jnp.asarray(T)
    cases = ((None, None, 0.0), (None, None, 0.5), (jnp.asarray([1, 0]), None, 0.5), (jnp.asarray([1, 0]), full, 0.5))
    for decoders, horizon, w_z in cases:
        a = gcf.gcf_loss(model, batch, decoders, horizon, w_z=w_z, stride=3)
        b = gcf.gcf_loss(model, masked, decoders, horizon, w_z=w_z)
        assert np.isclose(float(a), float(b), rtol=1e-5)
    assert not np.isclose(float(gcf.gcf_loss(model, batch, None, None, w_z=0.0)), float(a), rtol=1e-3)
    with pytest.raises(ValueError, match="stride"):
        gcf.TrainConfig(stride=0)


def test_agreement_term_is_the_mean_sigma_x_at_data_starts(data):
    model = gcf.GCF(2, key=jr.key(14), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    key = jr.key(4)
    value = float(gcf.agreement_loss(model, batch, key, starts=5))
    # The same by hand: positions drawn from the unmasked states, at rest, the data's s0.
    states = batch.states.reshape(-1, 5)
    p = batch.mask.reshape(-1) / jnp.sum(batch.mask)
    q = states[jr.choice(key, states.shape[0], (5,), p=p), :2]
    s0 = float(np.mean([x[0, -1] for x in data.states]))
    x0 = jnp.concatenate([q, jnp.zeros_like(q), jnp.full((5, 1), s0)], axis=-1)
    assert np.isclose(value, float(jnp.mean(jax.vmap(model.sigma_x_normalised)(x0))), rtol=1e-4)


def test_the_training_loss_is_the_sum_of_its_terms(data):
    """`GCFLoss` evaluates its terms in one shared pass through the maps: the same value as
    the public terms one by one, on the prediction path and with Algorithm 2's decoders."""
    model = gcf.GCF(2, key=jr.key(15), **TOY)
    batch = gcf.make_batch(data.states, data.times)
    key = jr.key(6)
    k_decoders, k_reach = jr.split(key)
    k_agree = jr.fold_in(key, 1)
    weights = dict(w_goal=0.3, w_reach=0.5, reach_starts=3, reach_steps=4, w_agree=0.7, agree_starts=5, stride=2)
    for decoders, w_z in (("all", 0.0), ("mean", 0.0), ("drawn", 0.01)):
        loss = gcf.GCFLoss(decoders=decoders, w_z=w_z, w_p=0.1, **weights)
        drawn = jr.randint(k_decoders, (2,), 0, 2) if decoders == "drawn" else None
        expected = (
            gcf.gcf_loss(model, batch, drawn, None, w_z=w_z, parts=(1.0, 0.1, 1.0), w_goal=0.3, stride=2,
                         prediction=decoders == "mean")  # fmt: skip
            + 0.5 * gcf.reach_loss(model, batch, k_reach, starts=3, steps=4)
            + 0.7 * gcf.agreement_loss(model, batch, k_agree, starts=5)
        )
        assert np.isclose(float(loss(model, batch, key, None)), float(expected), rtol=1e-5)
    # The reach term's pseudo-Huber form goes through the same shared pass.
    loss = gcf.GCFLoss(decoders="mean", w_z=0.0, w_p=0.1, reach_scale=0.03, **weights)
    expected = (
        gcf.gcf_loss(model, batch, None, None, w_z=0.0, parts=(1.0, 0.1, 1.0), w_goal=0.3, stride=2, prediction=True)
        + 0.5 * gcf.reach_loss(model, batch, k_reach, starts=3, steps=4, scale=0.03)
        + 0.7 * gcf.agreement_loss(model, batch, k_agree, starts=5)
    )
    assert np.isclose(float(loss(model, batch, key, None)), float(expected), rtol=1e-5)
