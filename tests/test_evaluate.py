"""Scoring a model on its data: start states, the grid, control, the uncertainty map."""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf

from helpers import synthetic


@pytest.fixture(scope="module")
def lasa():
    return gcf.data.lasa("Leaf_2")


def test_grid_starts_lie_on_the_start_manifold(lasa):
    starts = gcf.evaluate.grid_starts(lasa, n=4)
    d = lasa.dim
    assert starts.shape == (16, 2 * d + 1)
    # At rest, with the action every demonstration starts with: not s = 0.
    assert np.all(starts[:, d : 2 * d] == 0.0)
    assert np.allclose(starts[:, -1], [x[0, -1] for x in lasa.states][0])  # as the data's
    assert np.all(starts[:, -1] == lasa.meta["s0"]) and lasa.meta["s0"] > 0


def test_evaluate_with_and_without_control():
    dataset, _ = synthetic()
    model = gcf.GCF(2, key=jr.key(0), ensemble=2, num_flows=2, features=16)
    model, _ = gcf.fit(model, dataset, gcf.TrainConfig(epochs=20, chunk=10, lr=1e-2, progress=False))
    plain = gcf.evaluate.evaluate(model, dataset, grid=2, control=False)
    assert "convergence_ratio_control" not in plain
    config = gcf.evaluate.control_config(model, dataset, iterations=1)
    assert config.dt == pytest.approx(gcf.evaluate.rollout_duration(dataset) / 299)
    both = gcf.evaluate.evaluate(model, dataset, grid=2, control=config)
    assert both["dtwd"] == plain["dtwd"] and both["convergence_ratio"] == plain["convergence_ratio"]
    assert 0.0 <= both["convergence_ratio_control"] <= 1.0
    assert len(both["convergence_ratios_control"]) == 4
    with pytest.raises(ValueError, match="control"):
        gcf.evaluate.evaluate(model, dataset, grid=2, control="yes")
    # From each demonstration's first position, at rest: the same rollouts as the grid's.
    starts = gcf.evaluate.data_starts(dataset)
    d = dataset.dim
    assert starts.shape == (len(dataset.positions), 2 * d + 1) and np.all(starts[:, d : 2 * d] == 0.0)
    assert np.allclose(starts[:, :d], [p[0] for p in dataset.positions])
    ts = jnp.linspace(0.0, gcf.evaluate.rollout_duration(dataset), 300)
    rollouts = np.asarray(gcf.evaluate.predict_many(model, jnp.asarray(starts), ts))
    expected = np.mean([gcf.metrics.convergence_ratio(r[:, :d], dataset.positions) for r in rollouts])
    assert plain["convergence_ratio_data_starts"] == pytest.approx(expected)
    # The grid's steps off the data, split at each rollout's arrival.
    grid = np.asarray(gcf.evaluate.predict_many(model, jnp.asarray(gcf.evaluate.grid_starts(dataset, n=2)), ts))
    arrivals = [gcf.metrics.arrival(r[:, :d], dataset.positions) for r in grid]
    assert plain["convergence_arrival"] == pytest.approx(np.mean(arrivals))
    assert 0.0 <= plain["convergence_arrival"] <= 1.0 - plain["convergence_ratio"] + 1e-12
    # Where the steps off the data after arriving are, from the same rollouts.
    distances, progress = [], []
    for r in grid:
        distance, along = gcf.metrics.nearest(r[:, :d], dataset.positions)
        near = distance <= 0.02
        if near.any():
            off = (np.arange(len(r)) >= np.argmax(near)) & ~near
            distances.append(distance[off])
            progress.append(along[off])
    assert plain["off_data_after_arrival"] == pytest.approx(
        gcf.evaluate.off_data_after_arrival(distances, progress), nan_ok=True
    )


def test_off_data_after_arrival_summarises_the_steps():
    summary = gcf.evaluate.off_data_after_arrival([np.array([0.03, 0.05]), np.array([0.04])], [np.array([0.95, 0.2]), np.array([0.5])])
    assert summary["distance_median"] == pytest.approx(0.04)
    assert summary["distance_p90"] == pytest.approx(np.quantile([0.03, 0.04, 0.05], 0.9))
    assert summary["near_end_fraction"] == pytest.approx(1 / 3)
    assert all(np.isnan(v) for v in gcf.evaluate.off_data_after_arrival([], []).values())
    assert all(np.isnan(v) for v in gcf.evaluate.off_data_after_arrival([np.zeros(0)], [np.zeros(0)]).values())


def test_uncertainty_contrast_compares_start_states_on_and_off_the_data():
    dataset, _ = synthetic()
    model = gcf.GCF(2, key=jr.key(1), ensemble=3, num_flows=2, features=16)
    unc = gcf.evaluate.uncertainty_contrast(model, dataset, n=4)
    # On the data: the mean at the start states of every demonstration position.
    positions = np.concatenate(dataset.positions).astype(np.float32)
    starts = gcf.canonical.start_state(positions, dataset=dataset, units="normalised")
    expected = np.mean(gcf.evaluate.sigma_x_many(model, jnp.asarray(starts)))
    assert unc["sigma_x_starts"] == pytest.approx(float(expected), rel=1e-5)
    assert unc["start_ratio"] == pytest.approx(unc["sigma_x_outside"] / unc["sigma_x_starts"])
    assert unc["ratio"] == pytest.approx(unc["sigma_x_train"] / unc["sigma_x_outside"])
    # A one-member model has no spread anywhere.
    one = gcf.GCF(2, key=jr.key(1), ensemble=1, num_flows=2, features=16)
    assert gcf.evaluate.uncertainty_contrast(one, dataset, n=4)["sigma_x_starts"] == 0.0


def test_uncertainty_map_ranks_distance():
    dataset, _ = synthetic()
    model = gcf.GCF(2, key=jr.key(1), ensemble=3, num_flows=2, features=16)
    unc = gcf.evaluate.uncertainty_map(model, dataset, n=8)
    assert unc["sigma_x"].shape == (64,) and unc["distance"].shape == (64,)
    assert -1.0 <= unc["spearman"] <= 1.0
    # The distances are those of the grid positions to the nearest demonstration sample.
    positions = np.concatenate(dataset.positions)
    i = int(np.argmax(unc["distance"]))
    nearest = np.min(np.linalg.norm(positions - unc["positions"][i], axis=1))
    assert unc["distance"][i] == pytest.approx(nearest, rel=1e-5)


def test_rollout_uncertainty_splits_the_grid_rollouts_at_the_data():
    dataset, _ = synthetic()
    model = gcf.GCF(2, key=jr.key(1), ensemble=3, num_flows=2, features=16)
    unc = gcf.evaluate.rollout_uncertainty(model, dataset, grid=3)
    config = gcf.evaluate.control_config(model, dataset)
    steps = int(round(gcf.evaluate.rollout_duration(dataset) / config.dt))
    gen = gcf.evaluate.generalisation(model, dataset, grid=3, steps=steps, config=config, control=False)
    # Every rollout has the same number of steps: the mean convergence ratio is the
    # fraction of all steps on the data.
    assert gen["diverged"] == 0
    assert 1.0 - unc["off_data_fraction"] == pytest.approx(gen["mean"], abs=1e-9)
    assert unc["sigma_floor"] == config.sigma_floor
    assert 0.0 <= unc["off_data_above_floor"] <= 1.0
    assert -1.0 <= unc["distance_spearman"] <= 1.0
    with pytest.raises(ValueError, match="eps"):
        gcf.evaluate.rollout_uncertainty(model, dataset, grid=3, eps=0.0)
    # Another controller's floor splits the same steps against its own floor.
    higher = gcf.evaluate.control_config(model, dataset, floor_quantile=0.9)
    other = gcf.evaluate.rollout_uncertainty(model, dataset, grid=3, control=higher)
    assert other["sigma_floor"] == higher.sigma_floor > config.sigma_floor
    assert other["off_data_median"] == unc["off_data_median"] and other["off_data_above_floor"] <= unc["off_data_above_floor"]
    with pytest.raises(ValueError, match="control"):
        gcf.evaluate.rollout_uncertainty(model, dataset, grid=3, control="median")


def test_the_evaluated_controller_takes_another_quantile_for_its_floor():
    dataset, _ = synthetic()
    model = gcf.GCF(2, key=jr.key(1), ensemble=3, num_flows=2, features=16)
    default = gcf.evaluate.control_config(model, dataset)
    higher = gcf.evaluate.control_config(model, dataset, floor_quantile=0.9)
    quantile = gcf.evaluate.CONTROL_FLOOR_QUANTILE["position"]
    assert default.sigma_floor == gcf.control.uncertainty_floor(model, dataset, quantile=quantile, uncertainty="position")
    assert higher.sigma_floor == gcf.control.uncertainty_floor(model, dataset, quantile=0.9, uncertainty="position")
    assert higher.sigma_floor > default.sigma_floor
    with pytest.raises(ValueError, match="floor_quantile"):
        gcf.evaluate.control_config(model, dataset, floor_quantile=0.9, sigma_floor=1.0)
    with pytest.raises(ValueError, match="quantile"):
        gcf.evaluate.control_config(model, dataset, floor_quantile=1.5)
    with pytest.raises(ValueError, match="uncertainty"):
        gcf.evaluate.control_config(model, dataset, uncertainty="speed")


def test_many_starts_are_scored_in_batches_of_one_program(monkeypatch):
    from gcf_jax import evaluate

    dataset, _ = synthetic()
    model = gcf.GCF(2, key=jr.key(2), ensemble=2, num_flows=2, features=8)
    ts = np.linspace(0.0, 1.0, 5, dtype=np.float32)
    states = np.concatenate(dataset.states)
    starts = np.resize(states, (evaluate.BATCH + 7, states.shape[1]))  # two batches, one padded
    paths = np.asarray(evaluate.predict_many(model, starts, ts))
    sigma = np.asarray(evaluate.sigma_x_many(model, starts))
    assert paths.shape == (len(starts), 5, 5) and sigma.shape == (len(starts),)
    path_one = eqx.filter_jit(lambda x: model.predict_normalised(x, jnp.asarray(ts)))
    sigma_one = eqx.filter_jit(model.sigma_x_normalised)
    for i in (0, evaluate.BATCH - 1, evaluate.BATCH, len(starts) - 1):  # both batches, the padded one
        np.testing.assert_allclose(paths[i], path_one(jnp.asarray(starts[i])), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(sigma[i], sigma_one(jnp.asarray(starts[i])), rtol=1e-4, atol=1e-9)
    # Any number of starts runs batches of one shape: one trace, one compilation.
    shapes = []

    def counted(model, x0s, ts):
        shapes.append(x0s.shape)
        return jax.vmap(model.predict_normalised, in_axes=(0, None))(x0s, ts)

    monkeypatch.setattr(evaluate, "_predict_batch", eqx.filter_jit(counted))
    evaluate.predict_many(model, starts, ts)
    evaluate.predict_many(model, starts[:3], ts)
    assert shapes == [(evaluate.BATCH, 5)]
