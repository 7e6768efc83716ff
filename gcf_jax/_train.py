"""Training GCF ensembles (paper eq. 10, Algorithms 1–2, App. C.2), checkpoints."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax
from jaxtyping import Array, Bool, Float, PRNGKeyArray

from ._model import GCF, GCFConfig, latent_rollout
from .canonical import Normaliser
from .nn import trainable


# The ways `TrainConfig.decoders` trains an ensemble's members together.
DECODERS = ("drawn", "all", "own")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters of `fit` (defaults: the paper's App. C.2, plus the horizon schedule).

    **Fields:**

    - `epochs`: full-batch optimisation steps (paper: 5000).
    - `lr`: Adam learning rate (paper: 1e-3); `plateau_patience`, `plateau_factor`: the
      learning rate is multiplied by `plateau_factor` after `plateau_patience` epochs
      without improvement (paper: 200, 0.9; `optax.contrib.reduce_on_plateau`).
    - `clip`: global-norm gradient clipping (paper: 0.1). `l2`: L2 penalty (paper: 1e-10).
    - `max_loss`: steps whose loss exceeds it, or is not finite, are skipped (paper: 1e3).
    - `w_x`, `w_z`: weights of the ambient and latent terms of eq. 10 (paper: 1, 0.01).
      The latent term compares every encoded data state with the latent trajectory; with
      `w_z=0` and `horizon=None` only the initial states are encoded, about half an epoch's
      work.
    - `w_q`, `w_p`, `w_s`: relative weights of the position, momentum and action errors
      inside the ambient term (paper: 1, 1, 1). Demonstrations pass the same place at
      different speeds, so the momentum error can dominate eq. 10 and trade position
      accuracy for it; `w_p < 1` puts the weight where DTWD measures.
    - `w_goal`: weight of an extra term `|q(φ⁻¹(0)) - q_goal|² + |p(φ⁻¹(0))|²` per member
      (default 0: the paper's loss). It pins the decoded latent attractor to the goal at
      rest, `q_goal` being the mean final position of the demonstrations. Eq. 10 alone
      only sees the finite demonstrations, which end before the latent state reaches its
      attractor, so rollouts that run longer can settle beside the goal. Only meaningful
      for a latent with an attractor at 0 (`damped`, `Damped`).
    - `decoders`: how the members of an ensemble are trained together.
      `"drawn"` is Algorithm 2: each member's latent trajectory, from its own encoding, is
      decoded by a member drawn with replacement each epoch. `"all"`: the latent flow runs
      once per demonstration from the mean of the members' encodings and every member
      decodes it, the path `GCF.predict` takes; the mean over members of their squared
      errors is the prediction's squared error plus the members' variance about it, so the
      loss ties the members together on the data and leaves them free off it (on Leaf_2 it
      learns about twice as fast per epoch as `"drawn"`, see docs/guide.md). `"own"`: each member
      decodes its own trajectory (N independent copies of Algorithm 1; no shared latent
      space). All three are Algorithm 1 when N = 1.
    - `horizon`, `horizon_final`, `horizon_epochs`: multiple shooting. The latent rollout
      restarts from the encoded data every `horizon` steps at first; the horizon grows
      geometrically to `horizon_final` (default: the whole trajectory) over the first
      `horizon_epochs` epochs. `horizon=None` trains on whole trajectories from the start
      (the paper's setting). The horizon is a traced value: no recompilation.
    - `keep_best`: `fit` returns (and its callback and checkpoints receive) the parameters
      with the lowest loss seen so far, instead of the last ones. Full-batch training makes
      the loss exact, and at large learning rates it jumps now and then; this keeps what
      the run found (Keras's `restore_best_weights`).
    - `chunk`: epochs per compiled `lax.scan` call; between chunks the progress bar updates.
    - `seed`: randomness of the decoder draws.
    - `progress`: show a tqdm bar.
    """

    epochs: int = 5000
    lr: float = 1e-3
    plateau_patience: int = 200
    plateau_factor: float = 0.9
    clip: float = 0.1
    l2: float = 1e-10
    max_loss: float = 1e3
    w_x: float = 1.0
    w_z: float = 0.01
    w_q: float = 1.0
    w_p: float = 1.0
    w_s: float = 1.0
    w_goal: float = 0.0
    decoders: str = "drawn"
    horizon: int | None = None
    horizon_final: int | None = None
    horizon_epochs: int = 0
    keep_best: bool = False
    chunk: int = 50
    seed: int = 0
    progress: bool = True

    def __post_init__(self):
        for name in ("epochs", "chunk"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"`{name}` must be a positive int, got {v!r}.")
        for name in ("lr", "clip", "max_loss", "plateau_factor"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"`{name}` must be a finite number > 0, got {v!r}.")
        for name in ("l2", "w_x", "w_z", "w_q", "w_p", "w_s", "w_goal"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0):
                raise ValueError(f"`{name}` must be a number >= 0, got {v!r}.")
        if self.decoders not in DECODERS:
            raise ValueError(f"`decoders` must be one of {DECODERS}, got {self.decoders!r}.")
        if self.horizon is not None and (not isinstance(self.horizon, int) or self.horizon < 1):
            raise ValueError(f"`horizon` must be None or a positive int, got {self.horizon!r}.")

    def horizon_at(self, epoch: int, length: int) -> int:
        """The shooting horizon (in steps) used at `epoch` for trajectories of `length`."""
        final = length if self.horizon_final is None else min(self.horizon_final, length)
        if self.horizon is None:
            return final
        start = min(self.horizon, final)
        if self.horizon_epochs <= 0 or epoch >= self.horizon_epochs:
            return final
        frac = epoch / self.horizon_epochs
        return int(round(start * (final / start) ** frac))


# ---------------------------------------------------------------------------- batches


class Batch(eqx.Module):
    """Demonstrations padded to one length: states, step sizes and a mask (normalised)."""

    states: Float[Array, "B T D"]
    dts: Float[Array, "B S"]
    mask: Bool[Array, "B T"]


def make_batch(states: Sequence, times: Sequence) -> Batch:
    """Pad demonstrations of different lengths; padded steps have `dt = 0` and are masked.

    Raises `ValueError` naming the trajectory and time index of a non-finite value or a
    wrong state width.
    """
    if len(states) == 0 or len(states) != len(times):
        raise ValueError(
            f"`states` and `times` must be non-empty and of equal length, got {len(states)} "
            f"and {len(times)}."
        )
    width = np.asarray(states[0]).shape[-1]
    if width < 3 or width % 2 != 1:
        raise ValueError(f"trajectory 0: states must have width 2d+1 (odd, >= 3), got {width}.")
    T = max(len(x) for x in states)
    B = len(states)
    X = np.zeros((B, T, width), np.float32)
    dts = np.zeros((B, T - 1), np.float32)
    mask = np.zeros((B, T), bool)
    for b, (x, t) in enumerate(zip(states, times)):
        x = np.asarray(x, np.float64)
        t = np.asarray(t, np.float64)
        if x.ndim != 2 or x.shape[1] != width:
            raise ValueError(
                f"trajectory {b}: states must have shape (T, {width}), got {x.shape}."
            )
        if t.shape != (x.shape[0],):
            raise ValueError(f"trajectory {b}: times must have shape ({x.shape[0]},), got {t.shape}.")
        bad = ~np.all(np.isfinite(x), axis=1) | ~np.isfinite(t)
        if bad.any():
            raise ValueError(
                f"trajectory {b}: non-finite value at time index {int(np.argmax(bad))}."
            )
        if np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(f"trajectory {b}: times must increase, not at time index {i + 1}.")
        n = x.shape[0]
        X[b, :n] = x
        X[b, n:] = x[-1]
        dts[b, : n - 1] = np.diff(t)
        mask[b, :n] = True
    return Batch(jnp.asarray(X), jnp.asarray(dts), jnp.asarray(mask))


# ---------------------------------------------------------------------------- loss


def _shooting(H, rate, zbar, dts, horizon):
    """Latent trajectory from `zbar[0]`, restarted from the encoded data every `horizon` steps."""
    T = zbar.shape[0]
    restart = (jnp.arange(1, T) % horizon) == 0

    def step(z, inputs):
        dt, zb, r = inputs
        z = jnp.where(r, zb, latent_rollout(H, z, dt[None], rate=rate)[1])
        return z, z

    _, zs = jax.lax.scan(step, zbar[0], (dts, zbar[1:], restart))
    return jnp.concatenate([zbar[:1], zs], axis=0)


def _encode(encoder, batch: Batch, first: bool) -> Float[Array, "B T D"]:
    # The maps run on all states as one flat batch: nested vmaps over (B, T) give XLA's CPU
    # backend a layout about twice as slow. `first`: only the initial states (`T = 1`).
    states = batch.states[:, :1] if first else batch.states
    B, T, D = states.shape
    return jax.vmap(encoder._forward)(states.reshape(B * T, D)).reshape(B, T, D)


def _decode(decoder, zs: Float[Array, "B T D"]) -> Float[Array, "B T D"]:
    B, T, D = zs.shape
    return jax.vmap(decoder._inverse)(zs.reshape(B * T, D)).reshape(B, T, D)


def _latent(H, rate, zbar, batch: Batch, horizon) -> Float[Array, "B T D"]:
    if horizon is None:
        roll = lambda z0, dt: latent_rollout(H, z0, dt, rate=rate)
        return jax.vmap(roll)(zbar[:, 0], batch.dts)
    return jax.vmap(lambda zb, dt: _shooting(H, rate, zb, dt, horizon))(zbar, batch.dts)


def _error(xhat, zs, zbar, batch: Batch, w_x, w_z, parts) -> Float[Array, ""]:
    """Eq. 10 for one decoded trajectory set, mean over the unmasked states of the batch.
    `parts = (w_q, w_p, w_s)` weighs the components of the ambient error."""
    d = (batch.states.shape[-1] - 1) // 2
    w_q, w_p, w_s = parts
    weights = jnp.concatenate(
        [jnp.full((d,), w_q), jnp.full((d,), w_p), jnp.full((1,), w_s)]
    ).astype(batch.states.dtype)
    err = w_x * jnp.sum(weights * (xhat - batch.states) ** 2, axis=-1)
    if w_z:
        err = err + w_z * jnp.sum((zs - zbar) ** 2, axis=-1)
    return jnp.sum(jnp.where(batch.mask, err, 0.0)) / jnp.sum(batch.mask)


def gcf_loss(
    model: GCF,
    batch: Batch,
    decoders: Array | None,
    horizon: Array | None,
    *,
    w_x: float = 1.0,
    w_z: float = 0.01,
    parts: tuple[float, float, float] = (1.0, 1.0, 1.0),
    w_goal: float = 0.0,
) -> Float[Array, ""]:
    """The loss of paper eq. 10, mean over time steps, trajectories and members.

    With `decoders` an index array `(N,)`, member `n` encodes the data and runs the latent
    flow and member `decoders[n]` decodes it (Algorithm 2; `arange(N)` is N independent
    copies of Algorithm 1). With `decoders=None`, the latent flow runs once per trajectory
    from the mean of the members' encodings and every member decodes it: the path that
    `GCF.predict` takes (`TrainConfig.decoders="all"`). The latent rollout restarts from the
    encoded data every `horizon` steps (multiple shooting; `None` or a horizon at least the
    trajectory length is the plain eq. 10). With `horizon=None` and `w_z=0` only the initial
    states are encoded: nothing else needs them. `parts` weighs the position, momentum and
    action errors of the ambient term (`TrainConfig.w_q/w_p/w_s`); `w_goal` weighs the
    attractor term (`TrainConfig.w_goal`).
    """
    params, static = eqx.partition(model.maps, eqx.is_array)
    H, rate = model.latent, model.config.latent_rate
    maps = lambda p: eqx.combine(p, static)
    error = lambda xhat, zs, zbar: _error(xhat, zs, zbar, batch, w_x, w_z, parts)
    first = horizon is None and not w_z

    if decoders is None:
        zbar = jax.vmap(lambda p: _encode(maps(p), batch, first))(params)
        zs = _latent(H, rate, jnp.mean(zbar, axis=0), batch, horizon)
        losses = jax.vmap(lambda p, zb: error(_decode(maps(p), zs), zs, zb))(params, zbar)
    else:

        def member_loss(enc_p, dec_p):
            zbar = _encode(maps(enc_p), batch, first)
            zs = _latent(H, rate, zbar, batch, horizon)
            return error(_decode(maps(dec_p), zs), zs, zbar)

        dec_params = jax.tree.map(lambda a: a[decoders], params)
        losses = jax.vmap(member_loss)(params, dec_params)
    loss = jnp.mean(losses)
    if w_goal:
        loss = loss + w_goal * _goal_loss(model, batch)
    return loss


def _goal_loss(model: GCF, batch: Batch) -> Float[Array, ""]:
    # Padded steps repeat the final state, so the last column holds every final state.
    d = model.d
    goal = jnp.mean(batch.states[:, -1, :d], axis=0)
    rest = jnp.zeros(2 * d + 1, batch.states.dtype)
    x = model.decode_normalised(rest)
    return jnp.mean(jnp.sum((x[:, :d] - goal) ** 2 + x[:, d : 2 * d] ** 2, axis=-1))


# ---------------------------------------------------------------------------- optimiser


@dataclasses.dataclass(frozen=True)
class _StepSpec:
    # The part of a TrainConfig that shapes the compiled step: runs that share it (and the
    # model's structure and the data's shapes) share one compilation.
    lr: float
    plateau_patience: int
    plateau_factor: float
    clip: float
    l2: float
    max_loss: float
    w_x: float
    w_z: float
    w_q: float
    w_p: float
    w_s: float
    w_goal: float
    decoders: str
    shooting: bool

    @classmethod
    def of(cls, config: TrainConfig) -> _StepSpec:
        fields = [f.name for f in dataclasses.fields(cls) if f.name != "shooting"]
        kwargs = {name: getattr(config, name) for name in fields}
        return cls(**kwargs, shooting=config.horizon is not None)


def make_optimizer(config: TrainConfig) -> optax.GradientTransformationExtraArgs:
    """Adam with global-norm clipping, L2 and a reduce-on-plateau schedule (App. C.2)."""
    return _optimizer(_StepSpec.of(config))


@functools.lru_cache(maxsize=None)
def _optimizer(config: _StepSpec) -> optax.GradientTransformationExtraArgs:
    return optax.chain(
        optax.add_decayed_weights(config.l2),
        optax.clip_by_global_norm(config.clip),
        optax.adam(config.lr),
        optax.contrib.reduce_on_plateau(
            factor=config.plateau_factor, patience=config.plateau_patience
        ),
    )


class TrainState(eqx.Module):
    """Everything that a run carries from epoch to epoch (checkpointed as one pytree)."""

    params: eqx.Module
    opt_state: tuple
    key: Array  # a raw uint32 key, so that checkpoints serialise it as plain data
    epoch: Array
    best: eqx.Module  # the parameters with the lowest loss so far, that loss and its epoch
    best_loss: Array
    best_epoch: Array


# Counts traces of the compiled chunk: tests use it to check for recompilation.
TRACE_COUNT = {"chunk": 0}


@eqx.filter_jit
def _run_chunk(state: TrainState, static, batch, horizons, epochs, config: _StepSpec):
    TRACE_COUNT["chunk"] += 1
    optimizer = _optimizer(config)

    def loss_fn(params, decoders, horizon):
        model = eqx.combine(params, static)
        # Without shooting the horizon is static: `gcf_loss` then skips what it does not need.
        horizon = horizon if config.shooting else None
        return gcf_loss(
            model, batch, decoders, horizon, w_x=config.w_x, w_z=config.w_z,
            parts=(config.w_q, config.w_p, config.w_s), w_goal=config.w_goal,
        )

    def epoch(state: TrainState, horizon):
        key, sub = jr.split(state.key)
        N = static.config.ensemble
        if config.decoders == "drawn":
            decoders = jr.randint(sub, (N,), 0, N)
        else:
            decoders = jnp.arange(N) if config.decoders == "own" else None
        loss, grads = eqx.filter_value_and_grad(loss_fn)(state.params, decoders, horizon)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params, value=loss)
        params = eqx.apply_updates(state.params, updates)
        # Epochs past `config.epochs` (the tail of the last chunk) change nothing: every
        # chunk keeps one length, so nothing recompiles.
        active = state.epoch < epochs
        ok = jnp.isfinite(loss) & (loss <= config.max_loss) & active
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)
        params = keep(params, state.params)
        opt_state = keep(opt_state, state.opt_state)
        lr_scale = opt_state[-1].scale
        # `loss` is that of the parameters before this step's update.
        better = ok & (loss < state.best_loss)
        best = jax.tree.map(lambda a, b: jnp.where(better, a, b), state.params, state.best)
        new = TrainState(
            params, opt_state, key, state.epoch + active.astype(state.epoch.dtype), best,
            jnp.where(better, loss, state.best_loss),
            jnp.where(better, state.epoch, state.best_epoch),
        )
        return new, (loss, ok, lr_scale)

    return jax.lax.scan(epoch, state, horizons)


def _init_state(model: GCF, optimizer, config: TrainConfig) -> tuple[TrainState, GCF]:
    # The normaliser is part of the model but is fitted to the data, never trained.
    spec = eqx.tree_at(lambda m: m.normaliser, trainable(model), replace=False)
    params, static = eqx.partition(model, spec)
    opt_state = optimizer.init(params)
    zero = jnp.zeros((), jnp.int32)
    inf = jnp.asarray(jnp.inf, jax.tree.leaves(params)[0].dtype)
    state = TrainState(params, opt_state, jr.PRNGKey(config.seed), zero, params, inf, zero - 1)
    return state, static


def fit(
    model: GCF,
    dataset,
    config: TrainConfig = TrainConfig(),
    *,
    resume: str | pathlib.Path | None = None,
    checkpoint: str | pathlib.Path | None = None,
    checkpoint_every: int | None = None,
    callback=None,
) -> tuple[GCF, dict]:
    """Train `model` on `dataset` (a `gcf.data.Dataset`, in normalised units).

    The model takes the dataset's normaliser. Epochs run `config.chunk` at a time inside one
    `lax.scan` inside one `eqx.filter_jit` call (compiled once); between chunks a tqdm bar
    shows the epoch, the loss and the learning rate, `callback(model, history)` runs if
    given, and a checkpoint is written every `checkpoint_every` epochs to `checkpoint`.

    **Arguments:**

    - `model`: a `gcf.GCF`.
    - `dataset`: the demonstrations (`dataset.states`, `dataset.times`, `dataset.normaliser`).
    - `config`: a `gcf.TrainConfig`.
    - `resume`: a checkpoint directory written by this function: training continues from
      its epoch, optimiser state and random key to `config.epochs`, ending where an
      uninterrupted run ends.
    - `checkpoint`, `checkpoint_every`: where and how often to save.

    **Returns:** `(model, history)`; `history` has per-epoch `loss`, `skipped`, `lr`, the
    wall-clock `time` and `epoch` at the end of each chunk, and `best_epoch` (the epoch
    whose starting parameters had the lowest loss; those are returned with `keep_best`).

    ```python
    model, history = gcf.fit(gcf.GCF(2, key=jr.key(0)), gcf.data.lasa("Leaf_2"),
                             gcf.TrainConfig(epochs=500))
    ```
    """
    from tqdm.auto import tqdm

    if not isinstance(model, GCF):
        raise ValueError(f"`model` must be a gcf.GCF, got {type(model).__name__}.")
    if dataset.dim != model.d:
        raise ValueError(f"`dataset` has d = {dataset.dim}, the model has d = {model.d}.")
    batch = make_batch(dataset.states, dataset.times)
    model = eqx.tree_at(lambda m: m.normaliser, model, dataset.normaliser)
    spec = _StepSpec.of(config)
    state, static = _init_state(model, _optimizer(spec), config)
    history = {"loss": [], "skipped": [], "lr": [], "time": [], "epoch": []}
    if resume is not None:
        state, history = _load_state(resume, state)
    length = int(batch.states.shape[1])
    start = int(state.epoch)
    bar = tqdm(total=config.epochs, initial=start, disable=not config.progress, desc="fit")
    t0 = time.perf_counter() - (history["time"][-1] if history["time"] else 0.0)
    epoch = start
    current = lambda: eqx.combine(state.best if config.keep_best else state.params, static)
    while epoch < config.epochs:
        n = config.chunk
        run = min(n, config.epochs - epoch)
        horizons = jnp.asarray(
            [config.horizon_at(e, length) for e in range(epoch, epoch + n)], jnp.int32
        )
        state, (loss, ok, scale) = _run_chunk(
            state, static, batch, horizons, jnp.asarray(config.epochs, jnp.int32), spec
        )
        loss, ok, scale = jax.device_get((loss, ok, scale))
        loss, ok, scale = loss[:run], ok[:run], scale[:run]
        history["loss"] += [float(v) for v in loss]
        history["skipped"] += [bool(not v) for v in ok]
        history["lr"] += [float(config.lr * s) for s in scale]
        history["time"].append(time.perf_counter() - t0)
        history["epoch"].append(epoch + run)
        epoch += run
        bar.update(run)
        bar.set_postfix(loss=f"{loss[-1]:.3g}", lr=f"{config.lr * scale[-1]:.2g}")
        history["best_epoch"] = int(state.best_epoch)
        if callback is not None:
            callback(current(), history)
        if checkpoint is not None and checkpoint_every and epoch % checkpoint_every == 0:
            _save_state(checkpoint, current(), state, history)
    bar.close()
    trained = current()
    if checkpoint is not None:
        _save_state(checkpoint, trained, state, history)
    return trained, history


# ---------------------------------------------------------------------------- checkpoints

_WEIGHTS, _HYPER, _STATE, _HISTORY = "model.eqx", "model.json", "train_state.eqx", "history.json"


def save(path: str | pathlib.Path, model: GCF) -> pathlib.Path:
    """Save `model` to the directory `path`: Equinox-serialised leaves plus a JSON of its
    hyperparameters, so that `gcf.load(path)` rebuilds it without its configuration.

    ```python
    gcf.save("run/", model); model = gcf.load("run/")
    ```
    """
    if not isinstance(model, GCF):
        raise ValueError(f"`model` must be a gcf.GCF, got {type(model).__name__}.")
    path = pathlib.Path(path)
    path.mkdir(parents=True, exist_ok=True)
    hyper = dataclasses.asdict(model.config)
    hyper["format"] = 1
    (path / _HYPER).write_text(json.dumps(hyper, indent=2))
    eqx.tree_serialise_leaves(path / _WEIGHTS, model)
    return path


def load(path: str | pathlib.Path) -> GCF:
    """Rebuild a model saved by `gcf.save` (or a `fit` checkpoint)."""
    path = pathlib.Path(path)
    if not (path / _HYPER).exists():
        raise FileNotFoundError(f"`path` {str(path)!r} has no {_HYPER}: not a saved gcf model.")
    hyper = json.loads((path / _HYPER).read_text())
    hyper.pop("format", None)
    config = GCFConfig(**hyper)
    fields = dataclasses.asdict(config)
    d = fields.pop("d")
    like = GCF(d, key=jr.key(0), normaliser=Normaliser(), **fields)
    return eqx.tree_deserialise_leaves(path / _WEIGHTS, like)


def _save_state(path, model, state: TrainState, history):
    path = save(path, model)
    eqx.tree_serialise_leaves(path / _STATE, state)
    (path / _HISTORY).write_text(json.dumps(history))


def _load_state(path, like: TrainState) -> tuple[TrainState, dict]:
    path = pathlib.Path(path)
    if not (path / _STATE).exists():
        raise FileNotFoundError(f"`resume` {str(path)!r} has no {_STATE}: not a fit checkpoint.")
    state = eqx.tree_deserialise_leaves(path / _STATE, like)
    history = json.loads((path / _HISTORY).read_text())
    return state, history
