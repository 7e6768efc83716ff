"""Metrics: DTW distance against a NumPy reference, convergence ratio, work, energy."""

import numpy as np
import pytest

from gcf_jax import metrics
from gcf_jax.metrics import _dtw_reference


def _loop_dtw(a, b):
    """Textbook DTW recursion with explicit loops (checks the vectorised reference too)."""
    n, m = len(a), len(b)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = np.linalg.norm(a[i - 1] - b[j - 1])
            acc[i, j] = c + min(acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
    return acc[n, m]


@pytest.mark.parametrize("seed", range(6))
def test_dtwd_matches_reference(seed):
    rng = np.random.default_rng(seed)
    d = int(rng.integers(1, 4))
    a = np.cumsum(rng.normal(size=(int(rng.integers(3, 40)), d)), axis=0)
    b = np.cumsum(rng.normal(size=(int(rng.integers(3, 40)), d)), axis=0)
    total, length = _dtw_reference(a, b)
    assert abs(total - _loop_dtw(a, b)) < 1e-9
    assert abs(metrics.dtwd(a, b) - total) < 1e-9
    assert abs(metrics.dtwd(b, a) - metrics.dtwd(a, b)) < 1e-9
    assert abs(metrics.dtwd_per_point(a, b) - total / length) < 1e-9
    assert max(len(a), len(b)) <= length <= len(a) + len(b) - 1


def test_dtwd_identical_and_known():
    a = np.random.default_rng(0).normal(size=(25, 2))
    assert metrics.dtwd(a, a) == 0.0 and metrics.dtwd(a, a, per_point=True) == 0.0
    # A time-stretched copy has zero DTW distance too: the warping absorbs it.
    assert metrics.dtwd(a, np.repeat(a, 2, axis=0)) == 0.0
    # A constant offset costs |offset| per aligned pair.
    assert np.isclose(metrics.dtwd(a[:, :1] * 0, a[:, :1] * 0 + 0.5), 0.5 * 25)


def test_dtwd_bad_shapes():
    with pytest.raises(ValueError, match="`b`"):
        metrics.dtwd(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="`a`"):
        metrics.dtwd(np.zeros((2, 2, 2)), np.zeros((5, 2)))


def test_convergence_ratio():
    t = np.linspace(0, 1, 50)
    demos = [np.stack([t, t**2], 1), np.stack([t, -t], 1)]
    assert metrics.convergence_ratio(demos[0], demos) == 1.0
    assert metrics.convergence_ratio(demos[1] + 10.0, demos) == 0.0
    # States (T, 2d+1) are accepted: only q is used.
    states = np.concatenate([demos[1], np.ones((50, 3))], axis=1)
    assert metrics.convergence_ratio(states, demos) == 1.0
    half = np.concatenate([demos[0][:25], demos[0][25:] + 1.0])
    assert metrics.convergence_ratio(half, demos, eps=0.02) == 0.5
    with pytest.raises(ValueError, match="trajectory"):
        metrics.convergence_ratio(np.zeros((5, 3)), demos)
    with pytest.raises(ValueError, match="eps"):
        metrics.convergence_ratio(demos[0], demos, eps=0.0)


def test_arrival_splits_the_steps_off_the_data():
    t = np.linspace(0, 1, 40)
    demos = [np.stack([t, t**2], 1)]
    # 10 steps far away, 20 on the data, 10 off it again: arrival 0.25, ratio 0.5.
    path = np.concatenate([demos[0][:10] + 10.0, demos[0][10:30], demos[0][30:] + 10.0])
    assert metrics.arrival(path, demos) == 0.25
    assert metrics.convergence_ratio(path, demos) == 0.5
    assert 1.0 - metrics.convergence_ratio(path, demos) - metrics.arrival(path, demos) == 0.25
    assert metrics.arrival(demos[0], demos) == 0.0
    assert metrics.arrival(demos[0] + 10.0, demos) == 1.0
    with pytest.raises(ValueError, match="eps"):
        metrics.arrival(path, demos, eps=-1.0)


def test_nearest_gives_distance_and_place_along_the_demonstration():
    t = np.linspace(0, 1, 11)
    demos = [np.stack([t, 0 * t], 1), np.stack([t, 1 + 0 * t], 1)[:6]]
    # Beside the first demonstration's third sample, past the second's end, and on the first's last.
    path = np.array([[0.2, 0.1], [0.9, 1.3], [1.0, 0.0]])
    distance, progress = metrics.nearest(path, demos)
    assert np.allclose(distance, [0.1, np.hypot(0.4, 0.3), 0.0])
    assert np.allclose(progress, [0.2, 1.0, 1.0])
    # States are accepted; the distances are those `convergence_ratio` thresholds.
    states = np.concatenate([path, np.zeros((3, 3))], axis=1)
    assert np.allclose(metrics.nearest(states, demos)[0], distance)
    assert metrics.convergence_ratio(path, demos, eps=0.05) == np.mean(distance <= 0.05)
    # One sample: its place is 0.
    assert metrics.nearest(path, [np.zeros((1, 2))])[1].tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="demos"):
        metrics.nearest(path, [])
    with pytest.raises(ValueError, match="trajectory"):
        metrics.nearest(np.zeros((3, 4)), demos)


def test_work_and_energy():
    q = np.linspace([0.0, 1.0, 2.0], [3.0, -1.0, 2.5], 17)
    f = np.array([0.5, 2.0, -1.0])
    assert np.isclose(metrics.work(q, np.tile(f, (17, 1))), f @ (q[-1] - q[0]), atol=1e-12)
    t = np.linspace(0.0, 2.0, 11)
    assert np.isclose(metrics.energy(np.tile([3.0, 4.0], (11, 1)), t), 25.0 * 2.0)
    with pytest.raises(ValueError, match="forces"):
        metrics.work(q, np.zeros((16, 3)))
    with pytest.raises(ValueError, match="times"):
        metrics.energy(np.zeros((11, 2)), t[::-1])
