"""Evaluation metrics: DTW distance, convergence ratio, arrival and the nearest data point, work and
control energy.

All metrics take NumPy-compatible arrays and return Python floats; they are evaluation code,
not part of any traced computation.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from dtaidistance import dtw, dtw_ndim
from jaxtyping import ArrayLike
from scipy.spatial import cKDTree


def _as_sequence(x: ArrayLike, name: str, d: int | None = None) -> np.ndarray:
    x = np.asarray(x, dtype=np.double)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] == 0 or (d is not None and x.shape[1] != d):
        want = f"(T, {d})" if d is not None else "(T, d)"
        raise ValueError(f"`{name}` must have shape {want} with T >= 1, got {x.shape}.")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"`{name}` contains NaN or inf.")
    # dtaidistance's C code wants C-contiguous doubles.
    return np.ascontiguousarray(x)


def dtwd(a: ArrayLike, b: ArrayLike, *, per_point: bool = False) -> float:
    """Dynamic time warping distance between two trajectories of positions.

    Classic DTW: local cost the Euclidean distance `|a_i - b_j|`, summed along the optimal
    warping path (steps (1,0), (0,1), (1,1), no window). Computed by dtaidistance's C
    implementation with `inner_dist="euclidean"`, which sums Euclidean costs (its default,
    "squared euclidean", would instead return the square root of summed squared distances,
    a different path and value).

    **Arguments:**

    - `a`, `b`: `(T1, d)` and `(T2, d)` arrays (lengths may differ); `(T,)` means `d = 1`.
    - `per_point`: divide the total by the length of the optimal path (the per-point mean).

    **Returns:** a float, 0 for identical inputs, symmetric in `a` and `b`.

    ```python
    gcf.metrics.dtwd(rollout[:, :2], demo)
    ```
    """
    a = _as_sequence(a, "a")
    b = _as_sequence(b, "b", d=a.shape[1])
    total = float(dtw_ndim.distance(a, b, use_c=True, inner_dist="euclidean"))
    if not per_point:
        return total
    # `dtw_ndim.warping_path(..., use_c=True)` ignores `inner_dist` (dtaidistance 2.5.1) and
    # returns the squared-Euclidean path; the full table with the Euclidean cost does not.
    _, table = dtw_ndim.warping_paths(a, b, use_c=True, inner_dist="euclidean")
    return total / len(dtw.best_path(table))


def dtwd_per_point(a: ArrayLike, b: ArrayLike) -> float:
    """`dtwd(a, b, per_point=True)`: the DTW total divided by the optimal path's length."""
    return dtwd(a, b, per_point=True)


def _dtw_reference(a: ArrayLike, b: ArrayLike) -> tuple[float, int]:
    """Plain NumPy DTW (Euclidean local cost, summed), for tests: `(total, path length)`.

    Fills the cost table one anti-diagonal at a time, where every cell only depends on the
    two previous anti-diagonals, so each diagonal is one vectorised step.
    """
    a = _as_sequence(a, "a")
    b = _as_sequence(b, "b", d=a.shape[1])
    n, m = len(a), len(b)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    acc = np.full((n + 1, m + 1), np.inf)
    steps = np.zeros((n + 1, m + 1), dtype=np.int64)
    acc[0, 0] = 0.0
    for k in range(2, n + m + 1):  # cells (i, j), 1-based, with i + j = k
        i = np.arange(max(1, k - m), min(n, k - 1) + 1)
        j = k - i
        prev = np.stack([acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]])
        prev_steps = np.stack([steps[i - 1, j - 1], steps[i - 1, j], steps[i, j - 1]])
        best = np.argmin(prev, axis=0)
        acc[i, j] = cost[i - 1, j - 1] + prev[best, np.arange(len(i))]
        steps[i, j] = prev_steps[best, np.arange(len(i))] + 1
    return float(acc[n, m]), int(steps[n, m])


def _positions(trajectory: ArrayLike, d: int) -> np.ndarray:
    x = np.asarray(trajectory, dtype=np.double)
    if x.ndim != 2 or x.shape[1] not in (d, 2 * d + 1):
        raise ValueError(
            f"`trajectory` must have shape (T, {d}) (positions) or (T, {2 * d + 1}) (states) "
            f"to match the demonstrations' d = {d}, got {x.shape}."
        )
    return x[:, :d]


def convergence_ratio(
    trajectory: ArrayLike, demos: Sequence[ArrayLike] | np.ndarray, *, eps: float = 0.02
) -> float:
    """Fraction of a rollout's time steps whose position lies within `eps` of the nearest
    demonstration point.

    **Arguments:**

    - `trajectory`: `(T, d)` positions or `(T, 2d+1)` states (then `q = x[:, :d]` is used).
    - `demos`: list of `(T_i, d)` demonstration positions (or one `(T, d)` array).
    - `eps`: radius, in the units of the data (default 0.02, for normalised data).

    **Returns:** a float in `[0, 1]`.

    ```python
    gcf.metrics.convergence_ratio(rollout, dataset.positions)
    ```
    """
    return float(np.mean(_near_data(trajectory, demos, eps)))


def arrival(trajectory: ArrayLike, demos: Sequence[ArrayLike] | np.ndarray, *, eps: float = 0.02) -> float:
    """Fraction of a rollout's time steps before its position first comes within `eps` of a
    demonstration point (1 if it never does).

    With `convergence_ratio` it splits the steps off the data in two: `arrival` of them on
    the way to the data, `1 - convergence_ratio - arrival` after the rollout has reached
    them and left the band again. Arguments as `convergence_ratio`'s.

    **Returns:** a float in `[0, 1]`.

    ```python
    gcf.metrics.arrival(rollout, dataset.positions)
    ```
    """
    near = _near_data(trajectory, demos, eps)
    return float(np.argmax(near) / len(near)) if near.any() else 1.0


def nearest(trajectory: ArrayLike, demos: Sequence[ArrayLike] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each step of a rollout, the distance to the nearest demonstration point and where
    that point lies along its demonstration.

    **Arguments:**

    - `trajectory`: `(T, d)` positions or `(T, 2d+1)` states (then `q = x[:, :d]` is used).
    - `demos`: list of `(T_i, d)` demonstration positions (or one `(T, d)` array).

    **Returns:** `(distance, progress)`, two `(T,)` arrays: the Euclidean distance to the
    nearest demonstration point, and that point's index over its demonstration's last index
    (0 at its first sample, 1 at its last; 0 for a one-sample demonstration). Where a rollout
    leaves the data, `progress` near 1 says it runs on past their end, lower values that it
    runs beside them.

    ```python
    distance, progress = gcf.metrics.nearest(rollout, dataset.positions)
    ```
    """
    if isinstance(demos, np.ndarray) and demos.ndim == 2:
        demos = [demos]
    if len(demos) == 0:
        raise ValueError("`demos` must hold at least one demonstration.")
    first = np.asarray(demos[0])
    if first.ndim != 2:
        raise ValueError(f"`demos[0]` must have shape (T_i, d), got {first.shape}.")
    d = first.shape[1]
    demos = [_as_sequence(x, f"demos[{i}]", d=d) for i, x in enumerate(demos)]
    along = np.concatenate([np.arange(len(x)) / max(len(x) - 1, 1) for x in demos])
    q = _positions(trajectory, d)
    distance, index = cKDTree(np.concatenate(demos)).query(q)
    return distance, along[index]


def _near_data(trajectory: ArrayLike, demos: Sequence[ArrayLike] | np.ndarray, eps: float) -> np.ndarray:
    """Whether each step of `trajectory` lies within `eps` of the nearest demonstration point."""
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"`eps` must be finite and > 0, got {eps}.")
    distance, _ = nearest(trajectory, demos)
    return distance <= eps


def work(positions: ArrayLike, forces: ArrayLike) -> float:
    """Work `∫ f · dq` done by the forces along a path (trapezoid rule over the samples).

    **Arguments:**

    - `positions`: `(T, d)` positions along the path.
    - `forces`: `(T, d)` forces at those positions.

    **Returns:** a float.

    ```python
    gcf.metrics.work(q, f)    # constant f along a line: f · (q[-1] - q[0])
    ```
    """
    q = _as_sequence(positions, "positions")
    f = _as_sequence(forces, "forces", d=q.shape[1])
    if len(f) != len(q):
        raise ValueError(f"`forces` must have shape {q.shape} like `positions`, got {f.shape}.")
    return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(q, axis=0)))


def energy(controls: ArrayLike, times: ArrayLike) -> float:
    """Control energy `∫ |u(t)|² dt` of a control signal (trapezoid rule).

    **Arguments:**

    - `controls`: `(T, m)` controls (forces) applied at `times`.
    - `times`: `(T,)` increasing times.

    ```python
    gcf.metrics.energy(u, ts)
    ```
    """
    u = _as_sequence(controls, "controls")
    t = np.asarray(times, dtype=np.double)
    if t.shape != (len(u),) or np.any(np.diff(t) <= 0):
        raise ValueError(
            f"`times` must be increasing with shape ({len(u)},) like `controls`, got {t.shape}."
        )
    return float(np.trapezoid(np.sum(u**2, axis=-1), t))


__all__ = ["arrival", "convergence_ratio", "dtwd", "dtwd_per_point", "energy", "nearest", "work"]
