"""GCF ensembles: loss, compiled training, prediction structure, checkpoints, bad input."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax
import pytest

import gcf_jax as gcf
from gcf_jax import _train

from helpers import TOY, tree_allclose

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


def test_history_records_the_scheduled_rate(data):
    # What `fit` reports as each epoch's rate is the schedule's (the plateau rule does not
    # bind in 12 epochs), not the starting rate.
    model = gcf.GCF(2, key=jr.key(1), **TOY)
    config = gcf.TrainConfig(epochs=12, chunk=5, lr=1e-2, lr_final=1e-4, progress=False)
    _, history = gcf.fit(model, data, config)
    np.testing.assert_allclose(history["lr"], config.rate_at(np.arange(12)), rtol=1e-6)
    # The optimizer's own schedule, in its float32.
    assert np.isclose(history["lr"][0], 1e-2, rtol=1e-6) and history["lr"][-1] < 0.03 * history["lr"][0]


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


@pytest.mark.parametrize(
    "kwargs, match",
    [({"epochs": 0}, "epochs"), ({"lr": -1.0}, "lr"), ({"w_z": -1.0}, "w_z"), ({"horizon": 0}, "horizon"),
     ({"w_p": -1.0}, "w_p"), ({"w_goal": -0.5}, "w_goal")],
)
def test_bad_train_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gcf.TrainConfig(**kwargs)


def test_lr_final_decays_the_rate_along_a_cosine():
    # Adam's step on a constant gradient is the learning rate itself (m / sqrt(v) = 1),
    # and clipping does not change its direction: the steps read off the schedule.
    epochs = 40
    config = gcf.TrainConfig(epochs=epochs, lr=1e-2, lr_final=1e-3, l2=0.0, clip=1e9)
    optimizer = gcf.make_optimizer(config)
    params = jnp.zeros(3)
    grads = jnp.ones(3)
    state = optimizer.init(params)
    steps = []
    for _ in range(epochs + 1):
        updates, state = optimizer.update(grads, state, params, value=jnp.asarray(1.0))
        steps.append(-float(updates[0]))
    k = np.arange(epochs + 1)
    want = 1e-3 + (1e-2 - 1e-3) * 0.5 * (1 + np.cos(np.pi * np.minimum(k, epochs) / epochs))
    np.testing.assert_allclose(steps, want, rtol=1e-4)
    np.testing.assert_allclose(config.rate_at(k), want, rtol=1e-6)
    # Without `lr_final` the rate is constant, and runs of any length share one optimizer.
    constant = gcf.TrainConfig(epochs=epochs, lr=1e-2, l2=0.0, clip=1e9)
    assert gcf.make_optimizer(constant) is gcf.make_optimizer(dataclasses.replace(constant, epochs=7))
    with pytest.raises(ValueError, match="lr_final"):
        gcf.TrainConfig(lr=1e-3, lr_final=1e-2)





def _weights_sq(model):
    """The squared norm of the maps' weights."""
    return sum(jnp.sum(a**2) for a in jax.tree.leaves(eqx.filter(model.maps, eqx.is_inexact_array)))


class Jumping(eqx.Module):
    """GCF's loss, multiplied by `factor` once the squared norm of the maps' weights passes
    `limit`: with `factor` nan, a run that diverges; with a large one, a loss that jumps."""

    limit: float = eqx.field(static=True)
    factor: float = eqx.field(static=True, default=float("nan"))
    inner: gcf.GCFLoss = gcf.GCFLoss(decoders="all", w_z=0.0)

    def __call__(self, model, batch, key, horizon):
        return jnp.where(_weights_sq(model) > self.limit, self.factor, 1.0) * self.inner(model, batch, key, horizon)


def _jumping_run(factor, optimizer=None, **rules):
    """`fit`'s history on a toy problem whose loss jumps by `factor` a few steps in: training at
    lr 0.05 moves the weights past the limit within a few steps."""
    data = gcf.data.damped_oscillator(num_trajectories=2, duration=2.0, dt=0.1)
    model = gcf.GCF(1, key=jr.key(0), ensemble=2, num_flows=2, features=8)
    config = gcf.TrainConfig(epochs=30, chunk=10, lr=0.05, progress=False, **rules)
    loss = Jumping(limit=float(_weights_sq(model)) * 1.001, factor=factor)
    return gcf.fit(model, data, config, loss=loss, optimizer=optimizer)[1]


@pytest.mark.parametrize("factor, rules", [
    (float("nan"), {}),  # a non-finite loss is always skipped
    (100.0, {"max_loss": float("inf"), "max_rise": 10.0}),  # a finite jump, by the rise rule
])  # fmt: skip
def test_a_skipped_step_goes_back_to_the_best_parameters(factor, rules):
    # A step from past the limit is skipped, and without going back every later step would
    # be skipped too.
    history = _jumping_run(factor, **rules)
    skipped = np.asarray(history["skipped"])
    first = int(np.argmax(skipped))
    assert skipped.any() and not skipped[0], skipped
    assert not skipped[first + 1 :].all(), skipped  # it trains on after the first skip
    losses = np.asarray(history["loss"])
    assert np.all(losses[~skipped] < 10 * losses[0])  # no jumped loss was accepted


@pytest.mark.parametrize("rollback", ["params", "state"])
def test_rollback_state_goes_back_to_the_optimiser_state_of_the_best_parameters(rollback):
    # After a skip both rollbacks evaluate the best parameters again. With "state" the next
    # step is the one that first left them (the same moments; this loss draws nothing),
    # with "params" it is taken with the excursion's moments.
    rules = {"max_loss": float("inf"), "max_rise": 10.0, "rollback": rollback}
    history = _jumping_run(100.0, **rules)
    skipped = np.asarray(history["skipped"])
    losses = np.asarray(history["loss"])
    first = int(np.argmax(skipped))
    assert skipped.any() and first + 2 < len(losses), skipped
    best = int(np.argmin(np.where(skipped[:first], np.inf, losses[:first])))
    np.testing.assert_allclose(losses[first + 1], losses[best], rtol=1e-6)
    replayed = np.isclose(losses[first + 2], losses[best + 1], rtol=1e-6)
    assert replayed == (rollback == "state"), (losses[first + 2], losses[best + 1])


def test_a_run_with_rollback_state_resumes_exactly(tmp_path):
    # The optimiser state kept beside the best parameters is part of the checkpoint.
    data = gcf.data.damped_oscillator(num_trajectories=2, duration=2.0, dt=0.1)
    model = gcf.GCF(1, key=jr.key(0), ensemble=2, num_flows=2, features=8)
    rules = dict(max_loss=float("inf"), max_rise=10.0, skip_factor=0.5, rollback="state")
    config = gcf.TrainConfig(epochs=30, chunk=10, lr=0.05, progress=False, **rules)
    loss = Jumping(limit=float(_weights_sq(model)) * 1.001, factor=100.0)
    full, full_hist = gcf.fit(model, data, config, loss=loss)
    gcf.fit(model, data, dataclasses.replace(config, epochs=10), loss=loss, checkpoint=tmp_path / "ckpt")
    resumed, hist = gcf.fit(model, data, config, loss=loss, resume=tmp_path / "ckpt")
    assert np.any(full_hist["skipped"][10:])
    np.testing.assert_allclose(hist["loss"], full_hist["loss"], rtol=1e-6)
    assert tree_allclose(resumed, full, rtol=1e-6, atol=1e-7)


def test_each_skipped_step_cuts_the_rate_by_skip_factor():
    rules = {"max_loss": float("inf"), "max_rise": 10.0, "skip_factor": 0.5}
    history = _jumping_run(100.0, **rules)
    skipped = np.asarray(history["skipped"])
    # The rate reported at each epoch is the one the run goes on with: halved once per skip.
    cuts = np.cumsum(skipped)
    assert skipped.sum() >= 2, skipped
    np.testing.assert_allclose(history["lr"], 0.05 * 0.5**cuts, rtol=1e-6)
    with pytest.raises(ValueError, match="`skip_factor`"):
        _jumping_run(100.0, optimizer=optax.adam(1e-3), **rules)


def test_without_the_rise_rule_a_finite_jump_is_a_step():
    history = _jumping_run(100.0, max_loss=float("inf"))
    losses = np.asarray(history["loss"])
    assert not np.any(history["skipped"]) and losses.max() > 10 * losses[0], losses
