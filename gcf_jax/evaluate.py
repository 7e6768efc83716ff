"""Evaluating a trained model on its data: DTWD, convergence from a grid, uncertainty.

Every model of the library (`gcf.AbstractModel`: GCF and the baselines) is scored alike,
from the same start states, on positions; the uncertainty and the uncertainty-aware control
are GCF's.

- `evaluate(model, dataset)`: what `gcf evaluate` prints: DTWD per demonstration and the
  convergence ratio of rollouts from a grid of starts.
- `reproductions`, `grid_starts`, `data_starts`, `grid_finite`, `uncertainty_contrast`: its parts.
- `generalisation`: convergence ratios of rollouts with the uncertainty-aware control of
  `gcf.control` (paper Table 6).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import metrics
from ._checks import as_float, check_count, check_type
from ._family import AbstractModel
from ._model import GCF
from .canonical import start_state
from .control import ControlConfig, rollout_many


# Starts per compiled call of `predict_many` and `sigma_x_many`: every grid, map and contrast
# of a model then shares one program per function (and per time grid), so that scoring pays
# each compilation of the unrolled maps once, whatever the number of starts.
BATCH = 100


def _in_batches(fn, model, xs, *args):
    """`fn(model, chunk, *args)` over chunks of `BATCH` rows of `xs` (the last one padded
    with copies of its first row), concatenated and cut back to `len(xs)` rows."""
    xs = jnp.asarray(xs)
    n = len(xs)
    if n == 0:
        return fn(model, xs, *args)
    pad = -n % BATCH
    if pad:
        xs = jnp.concatenate([xs, jnp.broadcast_to(xs[:1], (pad, *xs.shape[1:]))])
    return jnp.concatenate([fn(model, xs[i : i + BATCH], *args) for i in range(0, len(xs), BATCH)])[:n]


@eqx.filter_jit
def _predict_batch(model, x0s, ts):
    return jax.vmap(model.predict_normalised, in_axes=(0, None))(x0s, ts)


@eqx.filter_jit
def _sigma_x_batch(model, xs):
    return jax.vmap(model.sigma_x_normalised)(xs)


def predict_many(model: AbstractModel, x0s, ts):
    """`model.predict_normalised` from each of the starts `x0s` `(B, 2d+1)`: `(B, T, 2d+1)`
    (compiled once per model and time grid, for any `B`)."""
    return _in_batches(_predict_batch, model, x0s, jnp.asarray(ts))


def sigma_x_many(model: GCF, xs):
    """`model.sigma_x_normalised` at each of the states `xs` `(B, 2d+1)`: `(B,)` (compiled
    once per model, for any `B`)."""
    return _in_batches(_sigma_x_batch, model, xs)


@eqx.filter_jit
def _predict_one(model: AbstractModel, x0, ts):
    return model.predict_normalised(x0, ts)


def reproductions(model: AbstractModel, dataset) -> list[np.ndarray]:
    """The model's trajectory from each demonstration's first state, over its times
    (normalised units), one `(T_i, 2d+1)` array per demonstration."""
    return [
        np.asarray(_predict_one(model, jnp.asarray(x[0]), jnp.asarray(t - t[0])))
        for x, t in zip(dataset.states, dataset.times)
    ]


def grid_positions(dataset, *, n: int = 10, margin: float = 0.1, span=None) -> np.ndarray:
    """Positions `(n^2, 2)` on an `n × n` grid over the data's bounding box enlarged by
    `margin` on every side (or over the box `span = (low, high)`), normalised units. For
    `d != 2`, `n` points on the diagonal of the box."""
    d = dataset.dim
    pos = np.concatenate(dataset.positions)
    lo, hi = (pos.min(0) - margin, pos.max(0) + margin) if span is None else span
    lo, hi = np.broadcast_to(lo, (d,)), np.broadcast_to(hi, (d,))
    if d == 2:
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
        return np.stack([gx.ravel(), gy.ravel()], axis=1)
    return lo + np.linspace(0, 1, n)[:, None] * (hi - lo)


def grid_starts(dataset, *, n: int = 10, margin: float = 0.1, span=None) -> np.ndarray:
    """Start states on `grid_positions`, at rest and with the action a start gets from the
    dataset's conversion (`gcf.canonical.start_state`), normalised units: the start manifold
    of the convergence ratio and of the uncertainty maps."""
    q = grid_positions(dataset, n=n, margin=margin, span=span)
    return start_state(q.astype(np.float32), dataset=dataset, units="normalised")


def rollout_duration(dataset) -> float:
    """How long grid rollouts run: 1.5× the longest demonstration (normalised time)."""
    return 1.5 * max(float(t[-1] - t[0]) for t in dataset.times)


GRID_STEPS = 300  # samples of every grid rollout, over `rollout_duration`
CONVERGENCE_EPS = 0.02  # the convergence ratio's band around the data (normalised units)


# The quantile of the controller's uncertainty on the data above which it is penalised
# (`gcf.control.uncertainty_floor`), per measure. The position's at its 0.75 quantile: at the
# 95th percentile the rollouts' uncertainty stays under the floor off the data as well, and
# the control does nothing; at the median it acts on half of the data's own states, and on
# the symbols it pushes rollouts off them (DigiLeTs `a`: 0.921 without control, 0.902 with it
# at the median, 0.920 at 0.75), while on the benchmark's six datasets the two floors differ
# by at most 0.007 (docs/guide.md, "Fit and reach"). `σ_z` at its 95th percentile: lower
# floors pull the latent state towards rest.
CONTROL_FLOOR_QUANTILE = {"position": 0.75, "latent": 0.95}

# The evaluated controller's bound on `|u|` (normalised latent units per unit time), below
# the latent flow's own median speed on the data (1.5 on Leaf_2, 1.8 on GShape, 4.5 on DigiLeTs
# `e`): with `ControlConfig`'s 10 the first solve from a state where `σ_x` is steep can
# throw the latent state off the maps' domain, and the rollout jumps from there on (GShape's
# worst grid start: 0.32 with a bound of 10, 0.74 with 1; docs/guide.md, "Fit and reach").
CONTROL_U_MAX = 1.0

# The evaluated controller's bound on the applied control relative to the latent flow's own
# speed (`ControlConfig.u_relative`): `|u| <= 0.5 |f(z)|`, so the control turns the flow
# and cannot hold it in place. Without it, GShape's grid starts in the G's opening stay
# tangled there under control on one seed of six (0.924 without control, 0.805 with it;
# 0.942 with the bound); docs/guide.md, "Fit and reach".
CONTROL_U_RELATIVE = 0.5


def control_config(model: GCF, dataset, *, floor_quantile: float | None = None, **changes) -> ControlConfig:
    """The uncertainty-aware controller that `evaluate` scores: `gcf.control.ControlConfig`'s
    default weights, penalising the uncertainty at the position a latent state decodes to
    (`uncertainty="position"`: `σ_x` on the start manifold, the uncertainty map's measure)
    above a quantile of the ensemble's level on its own demonstrations
    (`gcf.control.uncertainty_floor` at `CONTROL_FLOOR_QUANTILE`: the 0.75 quantile for
    the position, the 95th percentile for `σ_z`), its norm bounded by `CONTROL_U_MAX` and the
    applied control by `CONTROL_U_RELATIVE` times the latent flow's speed, at the step of
    the grid rollouts, with a short horizon and two solver iterations per step so that a
    grid of rollouts takes about a minute on two cores. `floor_quantile` takes another
    quantile of the data's level for the floor (`gcf evaluate --floor-quantile`). `changes`
    replace any field; the floor follows the measure unless `sigma_floor` is among them.

    Why the position's uncertainty: along the grid's rollouts `σ_z` does not rank with the
    distance to the data (the members disagree on the momenta of moving states), and
    lowering it pulls rollouts towards rest; `σ_x` on the start manifold rises with the
    distance from the demonstrations (docs/guide.md, "Fit and reach").

    ```python
    config = gcf.evaluate.control_config(model, dataset, iterations=5)
    ```
    """
    from .control import data_start_action, uncertainty_floor

    if floor_quantile is not None and "sigma_floor" in changes:
        raise ValueError(
            f"`floor_quantile` ({floor_quantile!r}) and `sigma_floor` ({changes['sigma_floor']!r}) "
            "both set the floor: give one."
        )
    fields = dict(
        horizon=16, iterations=2, cost_stride=4, dt=rollout_duration(dataset) / (GRID_STEPS - 1),
        uncertainty="position", start_action=data_start_action(dataset), u_max=CONTROL_U_MAX,
        u_relative=CONTROL_U_RELATIVE,
    )  # fmt: skip
    config = ControlConfig(**{**fields, **changes})  # checks every field, the measure included
    if "sigma_floor" in changes or model.ensemble == 1:  # one member has no uncertainty: floor 0
        return config
    quantile = CONTROL_FLOOR_QUANTILE[config.uncertainty] if floor_quantile is None else floor_quantile
    floor = uncertainty_floor(model, dataset, quantile=quantile, uncertainty=config.uncertainty)
    return dataclasses.replace(config, sigma_floor=floor)


def evaluate(
    model: AbstractModel,
    dataset,
    *,
    grid: int = 10,
    margin: float = 0.1,
    control=True,  # a ControlConfig or a bool; unannotated so a bad one gets our ValueError
) -> dict:
    """DTWD per demonstration (data units and normalised), their means, per-point DTWD, and
    the mean convergence ratio of rollouts from a grid of starts, without and with the
    uncertainty-aware control.

    **Arguments:**

    - `model`, `dataset`: a trained model (`gcf.GCF` or a baseline) and its data.
    - `grid`, `margin`: the `grid × grid` starts of `grid_starts`.
    - `control`: `True` scores the rollouts of `control_config(model, dataset)` too, a
      `ControlConfig` scores that controller, `False` skips it.

    **Returns:** a JSON-ready dict with keys `dtwd`, `dtwd_mean`, `dtwd_std`,
    `dtwd_normalised`, `dtwd_per_point`, `convergence_ratio`, `convergence_ratios`,
    `convergence_arrival` (the grid rollouts' mean `gcf.metrics.arrival`: the fraction of
    their steps spent on the way to the data; `1 - convergence_ratio - convergence_arrival`
    is spent off the data after reaching them), `off_data_after_arrival` (where those steps
    are: `off_data_after_arrival`'s dict),
    `convergence_ratio_data_starts` (the same rollouts from `data_starts`: the
    demonstrations' first positions, at rest),
    `grid_rollouts_finite` (whether all are), `grid_rollouts_diverged` (how many are not:
    each scores 0), `reproductions_diverged` (non-finite reproductions: their DTWD is NaN),
    `model` (its family) and, with control, `convergence_ratio_control` and
    `convergence_ratios_control` (`None` for a model without GCF's latent system). Non-finite
    numbers stay NaN here; `gcf evaluate --json` writes them as `null`.

    ```python
    result = gcf.evaluate.evaluate(model, dataset)
    result["dtwd_mean"], result["convergence_ratio"], result["convergence_ratio_control"]
    ```
    """
    check_type("model", model, AbstractModel, "a model of the library (gcf.GCF or a gcf.baselines model)")
    check_count(grid=grid)
    as_float("margin", margin)
    norm = dataset.normaliser
    units = dataset.meta.get("units", "data units")
    dtw_user, dtw_norm, dtw_point = [], [], []
    for xs, x in zip(reproductions(model, dataset), dataset.states):
        d = dataset.dim
        a, b = xs[:, :d], x[:, :d]
        if not np.all(np.isfinite(a)):
            # A reproduction that leaves the maps' domain has no DTWD: NaN (null in JSON),
            # and it is counted; the means over the demonstrations are NaN too.
            for scores in (dtw_norm, dtw_user, dtw_point):
                scores.append(float("nan"))
            continue
        dtw_norm.append(metrics.dtwd(a, b))
        ua = np.asarray(norm.denormalise_positions(a))
        ub = np.asarray(norm.denormalise_positions(b))
        dtw_user.append(metrics.dtwd(ua, ub))
        dtw_point.append(metrics.dtwd(ua, ub, per_point=True))
    ratios, arrivals, finite_each, off_after = _rollout_ratios(model, dataset, grid_starts(dataset, n=grid, margin=margin))
    finite = bool(np.all(finite_each))
    # The same rollouts from where the demonstrations start (at rest): the grid's ratio
    # cannot be expected above what the model scores from the data's own starts.
    data_ratios, _, _, _ = _rollout_ratios(model, dataset, data_starts(dataset))
    extra = {}
    if control is not False and not isinstance(model, GCF):
        # The same keys for every model; the controller needs GCF's latent system.
        extra = {
            "convergence_ratio_control": None,
            "convergence_ratios_control": None,
            "grid_rollouts_control_diverged": None,
        }
    elif control is not False:
        config = control_config(model, dataset) if control is True else control
        check_type("control", config, ControlConfig, "gcf.control.ControlConfig or a bool")
        steps = int(round(rollout_duration(dataset) / config.dt))
        gen = generalisation(model, dataset, grid=grid, margin=margin, steps=steps, config=config)
        extra = {
            "convergence_ratio_control": gen["mean"],
            "convergence_ratios_control": gen["ratios"],
            "grid_rollouts_control_diverged": gen["diverged"],
        }
    return {**extra,
        "model": model.family,
        "units": units,
        "dtwd": dtw_user,
        "dtwd_mean": float(np.mean(dtw_user)),
        "dtwd_std": float(np.std(dtw_user)),
        "dtwd_normalised": dtw_norm,
        "dtwd_normalised_mean": float(np.mean(dtw_norm)),
        "dtwd_per_point": dtw_point,
        "dtwd_per_point_mean": float(np.mean(dtw_point)),
        "convergence_ratio": float(np.mean(ratios)),
        "convergence_ratios": [float(r) for r in ratios],
        "convergence_arrival": float(np.mean(arrivals)),
        "off_data_after_arrival": off_after,
        "convergence_ratio_data_starts": float(np.mean(data_ratios)),
        "grid_rollouts_finite": finite,
        "grid_rollouts_diverged": int(np.sum(~finite_each)),
        "reproductions_diverged": int(np.sum(~np.isfinite(dtw_user))),
        "grid": int(grid),
    }


def after_arrival(result: dict) -> float:
    """The share of the grid rollouts' steps off the data after they first reached them:
    `1 - convergence_ratio - convergence_arrival` of an `evaluate` result (or of a row with
    those two keys)."""
    return 1.0 - result["convergence_ratio"] - result["convergence_arrival"]


def data_starts(dataset) -> np.ndarray:
    """Start states at each demonstration's first position, at rest, with the action `s0`
    (`gcf.canonical.start_state`, normalised units): `(num_demonstrations, 2d+1)`."""
    first = np.stack([np.asarray(p)[0] for p in dataset.positions]).astype(np.float32)
    return start_state(first, dataset=dataset, units="normalised")


def position_starts(dataset) -> np.ndarray:
    """Start states at every demonstration position, at rest, with the action `s0`
    (`gcf.canonical.start_state`, normalised units): where the ensemble's uncertainty on the
    data is measured. `(total samples, 2d+1)`."""
    return start_state(np.concatenate(dataset.positions).astype(np.float32), dataset=dataset, units="normalised")


def _rollout_ratios(model, dataset, starts) -> tuple[list[float], list[float], np.ndarray, dict]:
    """Convergence ratios and arrivals (`gcf.metrics.arrival`) of `evaluate`'s rollouts (no
    control) from `starts`, whether each rollout is finite, and where the finite ones are
    off the data after they first reached them (`off_data_after_arrival`)."""
    ts = jnp.linspace(0.0, rollout_duration(dataset), GRID_STEPS)
    rollouts = np.asarray(predict_many(model, jnp.asarray(starts), ts))
    finite_each = np.all(np.isfinite(rollouts.reshape(len(rollouts), -1)), axis=1)
    # A rollout that leaves the maps' domain converges nowhere: ratio 0, never arrives.
    ratios, arrivals, distances, progress = [], [], [], []
    for r, ok in zip(rollouts, finite_each):
        q = r[:, : dataset.dim]
        ratios.append(metrics.convergence_ratio(q, dataset.positions, eps=CONVERGENCE_EPS) if ok else 0.0)
        arrivals.append(metrics.arrival(q, dataset.positions, eps=CONVERGENCE_EPS) if ok else 1.0)
        if ok and arrivals[-1] < 1.0:
            distance, along = metrics.nearest(q, dataset.positions)
            near = distance <= CONVERGENCE_EPS
            off = (np.arange(len(q)) >= np.argmax(near)) & ~near
            distances.append(distance[off])
            progress.append(along[off])
    return ratios, arrivals, finite_each, off_data_after_arrival(distances, progress)


def off_data_after_arrival(distances, progress, *, end: float = 0.9) -> dict:
    """Where rollouts are off the data after they first reached them, from their off-data
    steps' distances to the nearest demonstration point and that point's place along its
    demonstration (`gcf.metrics.nearest`, one array per rollout).

    **Returns:** a JSON-ready dict: `distance_median` and `distance_p90` of those steps
    (normalised units) and `near_end_fraction`, the share of them whose nearest point lies in
    the last `1 - end` of its demonstration: near 1 when the rollouts leave the data by
    running on past their end, low when they run beside them. NaN where there are none.
    """
    distance = np.concatenate([np.zeros(0), *map(np.ravel, distances)])
    along = np.concatenate([np.zeros(0), *map(np.ravel, progress)])
    if len(distance) == 0:
        return {"distance_median": float("nan"), "distance_p90": float("nan"), "near_end_fraction": float("nan")}
    return {
        "distance_median": float(np.median(distance)),
        "distance_p90": float(np.quantile(distance, 0.9)),
        "near_end_fraction": float(np.mean(along >= end)),
    }


def grid_finite(model: AbstractModel, dataset, *, n: int = 20, low: float = -1.0, high: float = 1.0) -> dict:
    """Whether predictions from an `n × n` grid of start positions over `[low, high]^2`
    (`grid_starts`, normalised units), over 1.5× the longest demonstration, are finite:
    where users will start a trained model, it must not blow up."""
    starts = grid_starts(dataset, n=n, span=(low, high))
    ts = jnp.linspace(0.0, rollout_duration(dataset), GRID_STEPS)  # the grid's program
    rollouts = np.asarray(predict_many(model, jnp.asarray(starts), ts))
    finite = np.all(np.isfinite(rollouts.reshape(len(starts), -1)), axis=1)
    return {"starts": int(len(starts)), "finite": int(finite.sum()), "all_finite": bool(finite.all())}


def uncertainty_contrast(model: GCF, dataset, *, offset: float = 0.5, n: int = 64) -> dict:
    """Mean `sigma_x` at start states on the demonstration positions and on the training
    states themselves, against its mean at start states `offset` (normalised units) outside
    the data's bounding box.

    Start states (`gcf.canonical.start_state`: at rest, `s = s0`) are where a user starts a
    skill and where the agreement term ties the members; the training states move, and with
    the demo's training nothing ties the members there, so their `sigma_x` says nothing
    about where the data are.

    **Returns:** a JSON-ready dict: `sigma_x_starts` (on the demonstration positions),
    `sigma_x_outside`, `start_ratio` (outside over on the data: above 1 when the uncertainty
    rises away from them), `sigma_x_train` and `ratio` (training states over outside).

    ```python
    gcf.evaluate.uncertainty_contrast(model, dataset)["start_ratio"]
    ```
    """
    train = np.concatenate(dataset.states)
    on = float(jnp.mean(sigma_x_many(model, jnp.asarray(train))))
    pos = np.concatenate(dataset.positions)
    on_starts = float(jnp.mean(sigma_x_many(model, jnp.asarray(position_starts(dataset)))))
    lo, hi = pos.min(0) - offset, pos.max(0) + offset
    # Points on the boundary of the box enlarged by `offset`.
    u = np.linspace(0.0, 1.0, n, endpoint=False)
    d = dataset.dim
    if d == 2:
        edges = [
            np.stack([lo[0] + u * (hi[0] - lo[0]), np.full(n, lo[1])], 1),
            np.stack([np.full(n, hi[0]), lo[1] + u * (hi[1] - lo[1])], 1),
            np.stack([hi[0] - u * (hi[0] - lo[0]), np.full(n, hi[1])], 1),
            np.stack([np.full(n, lo[0]), hi[1] - u * (hi[1] - lo[1])], 1),
        ]
        q = np.concatenate(edges)
    else:
        q = np.concatenate([lo[None] * np.ones((n, d)), hi[None] * np.ones((n, d))])
    off = start_state(q.astype(np.float32), dataset=dataset, units="normalised")
    out = float(jnp.mean(sigma_x_many(model, jnp.asarray(off))))
    return {
        "sigma_x_starts": on_starts,
        "sigma_x_outside": out,
        "start_ratio": out / on_starts if on_starts > 0 else float("inf"),
        "sigma_x_train": on,
        "ratio": on / out if out > 0 else float("inf"),
    }


def generalisation(
    model: AbstractModel,
    dataset,
    *,
    grid: int = 10,
    margin: float = 0.1,
    steps: int | None = None,
    config: ControlConfig | None = None,
    control: bool = True,
    eps: float = CONVERGENCE_EPS,
    batch: int = 25,
) -> dict:
    """Convergence ratios of rollouts from a grid of starts (paper Table 6).

    Starts on a `grid × grid` grid over the data's bounding box enlarged by `margin`
    (`grid_starts`: at rest, `s = s0`); each rollout runs `steps` steps
    (default: 1.5 × the longest demonstration) and scores `gcf.metrics.convergence_ratio`
    with `eps` on normalised positions against `dataset.positions`.

    **Returns:** a JSON-ready dict: `ratios` (one per start), `mean`, `std`, `starts`,
    `control`, `ensemble`, `diverged` (rollouts that decode to non-finite states, scored 0)
    and `positions` (the rollouts, a nested list, for plots).

    ```python
    ratios = gcf.evaluate.generalisation(model, dataset, grid=10)["ratios"]
    ```
    """
    check_type("model", model, GCF, "gcf.GCF")
    check_count(grid=grid, batch=batch)
    config = ControlConfig() if config is None else config
    starts = grid_starts(dataset, n=grid, margin=margin)
    if steps is None:
        steps = int(math.ceil(rollout_duration(dataset) / config.dt))
    check_count(steps=steps)
    d = dataset.dim
    positions = []
    for i in range(0, len(starts), batch):
        chunk = starts[i : i + batch]
        # Pad the last chunk to `batch` starts so every chunk shares one compilation.
        padded = np.concatenate([chunk, np.repeat(chunk[-1:], batch - len(chunk), 0)])
        result = rollout_many(model, padded, steps, config=config, control=control)
        positions.append(np.asarray(result.states[: len(chunk), :, :d]))
    positions = np.concatenate(positions)
    # A rollout that leaves the maps' domain decodes to non-finite states: it converges
    # nowhere (ratio 0) and is counted.
    finite = np.all(np.isfinite(positions.reshape(len(positions), -1)), axis=1)
    ratios = [
        metrics.convergence_ratio(q, dataset.positions, eps=eps) if ok else 0.0
        for q, ok in zip(positions, finite)
    ]
    return {
        "ratios": ratios,
        "mean": float(np.mean(ratios)),
        "std": float(np.std(ratios)),
        "starts": starts[:, :d].tolist(),
        "control": bool(control),
        "ensemble": model.ensemble,
        "steps": steps,
        "diverged": int(np.sum(~finite)),
        "positions": positions.tolist(),
    }


def uncertainty_map(model: GCF, dataset, *, n: int = 60, margin: float = 0.25) -> dict:
    """`sigma_x` on the start manifold (`grid_starts`, `n × n`, margin `margin`) and its
    Spearman rank correlation with the distance of each grid position to the nearest
    demonstration position: near 1 when the uncertainty rises with the distance from the
    data, as it should.

    **Returns:** a dict with `positions` `(n², d)`, `sigma_x` `(n²,)`, `distance` `(n²,)` and
    `spearman` (a float).
    """
    from scipy.stats import spearmanr

    starts = grid_starts(dataset, n=n, margin=margin)
    sigma = np.asarray(sigma_x_many(model, jnp.asarray(starts)))
    d = dataset.dim
    distance, _ = metrics.nearest(starts[:, :d], dataset.positions)
    finite = np.isfinite(sigma)
    rho = spearmanr(sigma[finite], distance[finite]).statistic if finite.sum() > 2 else float("nan")
    return {"positions": starts[:, :d], "sigma_x": sigma, "distance": distance, "spearman": float(rho)}


def rollout_uncertainty(
    model: GCF,
    dataset,
    *,
    grid: int = 10,
    margin: float = 0.1,
    eps: float = CONVERGENCE_EPS,
    control=None,  # a ControlConfig or None; unannotated so a bad one gets our ValueError
) -> dict:
    """Whether the uncertainty-aware control can pull the grid's rollouts towards the data:
    the controller's uncertainty (`control_config`'s measure, `gcf.control.uncertainty`)
    along the rollouts of the convergence grid without control, split into the steps on the
    data (within `eps` of a demonstration position, normalised) and off it.

    The controller penalises that uncertainty above `control_config`'s floor; it helps only
    where the rollouts' steps off the data lie above the floor and above the steps on it.
    When `off_data_median <= on_data_median`, lowering it does not lead towards the data.

    **Arguments:**

    - `model`, `dataset`: a trained ensemble and its data.
    - `grid`, `margin`: the `grid × grid` starts of `grid_starts`.
    - `eps`: the band around the data (normalised units).
    - `control`: the controller whose measure, floor and step are used (default
      `control_config(model, dataset)`, the one `evaluate` scores).

    **Returns:** a JSON-ready dict: `on_data_median`, `off_data_median`, `sigma_floor` (the
    controller's), `off_data_above_floor` (fraction of the off-data steps above it),
    `off_data_fraction` (of all steps), and `distance_spearman`: the rank correlation of that uncertainty
    with the step's distance to the nearest demonstration position, over all steps (near 1
    when lowering it leads towards the data; NaN when either is constant).

    ```python
    gcf.evaluate.rollout_uncertainty(model, dataset)["off_data_median"]
    ```
    """
    from scipy.stats import spearmanr

    check_type("model", model, GCF, "gcf.GCF")
    check_count(grid=grid)
    as_float("eps", eps, low=0.0)
    config = control_config(model, dataset) if control is None else control
    check_type("control", config, ControlConfig, "gcf.control.ControlConfig or None")
    steps = int(round(rollout_duration(dataset) / config.dt))
    result = rollout_many(model, grid_starts(dataset, n=grid, margin=margin), steps, config=config, control=False)
    d = dataset.dim
    q = np.asarray(result.states[..., :d]).reshape(-1, d)
    sigma = np.asarray(result.sigma).reshape(-1)
    ok = np.all(np.isfinite(q), axis=1) & np.isfinite(sigma)
    distance, _ = metrics.nearest(q[ok], dataset.positions)
    on, off = sigma[ok][distance <= eps], sigma[ok][distance > eps]
    median = lambda a: float(np.median(a)) if len(a) else float("nan")
    varies = len(distance) > 1 and np.ptp(distance) > 0 and np.ptp(sigma[ok]) > 0
    rho = float(spearmanr(sigma[ok], distance).statistic) if varies else float("nan")
    return {
        "on_data_median": median(on),
        "off_data_median": median(off),
        "sigma_floor": config.sigma_floor,
        "off_data_above_floor": float(np.mean(off > config.sigma_floor)) if len(off) else float("nan"),
        "off_data_fraction": float(len(off) / max(int(ok.sum()), 1)),
        "distance_spearman": rho,
    }
