"""The compiled training loop: one `fit` for every model of the library.

`fit(model, dataset, config, *, loss=None, optimizer=None)` trains any Equinox model whose
training loss is a callable `loss(model, batch, key, horizon)`: GCF (paper eq. 10,
Algorithms 1–2, App. C.2) and the baselines. Epochs run a chunk at a time inside one
`lax.scan` in one `eqx.filter_jit` call; between chunks the host shows progress, calls the
callback and checkpoints.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import optax
from jaxtyping import Array

from ._batch import make_batch
from ._checkpoint import load_state, save_state
from ._checks import check_count, check_nonnegative, check_positive
from ._loss import LossWeights, default_loss
from .nn import trainable


@dataclasses.dataclass(frozen=True)
class TrainConfig(LossWeights):
    """Hyperparameters of `fit` (defaults: the paper's App. C.2, plus the horizon schedule).

    **Fields:**

    - `epochs`: full-batch optimisation steps (paper: 5000).
    - `lr`: Adam learning rate (paper: 1e-3); `plateau_patience`, `plateau_factor`: the
      learning rate is multiplied by `plateau_factor` after `plateau_patience` epochs
      without improvement (paper: 200, 0.9; `optax.contrib.reduce_on_plateau`).
    - `clip`: global-norm gradient clipping (paper: 0.1). `l2`: L2 penalty (paper: 1e-10).
    - `max_loss`: steps whose loss exceeds it, or is not finite, are skipped (paper: 1e3;
      `inf` skips only non-finite losses).
    - `w_x`, `w_z`, `w_q`, `w_p`, `w_s`, `w_goal`, `decoders`: the terms of GCF's loss
      (`gcf.GCFLoss`; other models' losses ignore them).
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
    horizon: int | None = None
    horizon_final: int | None = None
    horizon_epochs: int = 0
    keep_best: bool = False
    chunk: int = 50
    seed: int = 0
    progress: bool = True

    def __post_init__(self):
        check_count(epochs=self.epochs, chunk=self.chunk, plateau_patience=self.plateau_patience)
        check_positive(lr=self.lr, clip=self.clip, plateau_factor=self.plateau_factor)
        if not (isinstance(self.max_loss, (int, float)) and self.max_loss > 0):
            raise ValueError(f"`max_loss` must be a number > 0 (inf: no limit), got {self.max_loss!r}.")
        super().__post_init__()
        check_nonnegative(l2=self.l2, horizon_epochs=self.horizon_epochs)
        for name in ("horizon", "horizon_final"):
            if getattr(self, name) is not None:
                check_count(**{name: getattr(self, name)})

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


@functools.lru_cache(maxsize=None)
def _cached_optimizer(lr, clip, l2, plateau_factor, plateau_patience):
    return optax.chain(
        optax.add_decayed_weights(l2),
        optax.clip_by_global_norm(clip),
        optax.adam(lr),
        optax.contrib.reduce_on_plateau(factor=plateau_factor, patience=plateau_patience),
    )


def make_optimizer(config: TrainConfig) -> optax.GradientTransformationExtraArgs:
    """Adam with L2, global-norm clipping and a reduce-on-plateau schedule (App. C.2):
    `fit`'s default optimizer. Equal settings give the same object, so runs share one
    compilation of the training step.

    ```python
    optimizer = gcf.make_optimizer(gcf.TrainConfig(lr=1e-2))
    ```
    """
    return _cached_optimizer(
        config.lr, config.clip, config.l2, config.plateau_factor, config.plateau_patience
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


def train_chunk(state: TrainState, static, batch, horizons, epochs, loss, optimizer, max_loss, shooting):
    """`len(horizons)` epochs of `fit`, as one `lax.scan` (compiled by `fit`).

    `loss`, `optimizer`, `max_loss` and `shooting` are static: runs that share them (and the
    model's structure and the data's shapes) share one compilation.
    """

    def loss_fn(params, key, horizon):
        # Without shooting the horizon is static: the loss then skips what it does not need.
        return loss(eqx.combine(params, static), batch, key, horizon if shooting else None)

    def epoch(state: TrainState, horizon):
        # Epochs past `epochs` (the tail of the last chunk) change nothing, not even the key:
        # every chunk keeps one length, so nothing recompiles, and resuming stays exact.
        active = state.epoch < epochs
        key, sub = jr.split(state.key)
        key = jnp.where(active, key, state.key)
        value, grads = eqx.filter_value_and_grad(loss_fn)(state.params, sub, horizon)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params, value=value)
        params = eqx.apply_updates(state.params, updates)
        ok = jnp.isfinite(value) & (value <= max_loss) & active
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)
        params = keep(params, state.params)
        opt_state = keep(opt_state, state.opt_state)
        lr_scale = optax.tree_utils.tree_get(opt_state, "scale", jnp.ones((), value.dtype))
        # `value` is the loss of the parameters before this step's update.
        better = ok & (value < state.best_loss)
        best = jax.tree.map(lambda a, b: jnp.where(better, a, b), state.params, state.best)
        new = TrainState(
            params, opt_state, key, state.epoch + active.astype(state.epoch.dtype), best,
            jnp.where(better, value, state.best_loss),
            jnp.where(better, state.epoch, state.best_epoch),
        )  # fmt: skip
        return new, (value, ok, lr_scale)

    return jax.lax.scan(epoch, state, horizons)


_run_chunk = eqx.filter_jit(train_chunk)


def _init_state(model, optimizer, seed: int):
    # A normaliser is part of a model but is fitted to the data, never trained.
    spec = trainable(model)
    if hasattr(model, "normaliser"):
        spec = eqx.tree_at(lambda m: m.normaliser, spec, replace=False)
    params, static = eqx.partition(model, spec)
    opt_state = optimizer.init(params)
    zero = jnp.zeros((), jnp.int32)
    inf = jnp.asarray(jnp.inf, jax.tree.leaves(params)[0].dtype)
    state = TrainState(params, opt_state, jr.PRNGKey(seed), zero, params, inf, zero - 1)
    return state, static


def fit(
    model,
    dataset,
    config: TrainConfig = TrainConfig(),
    *,
    loss=None,
    optimizer: optax.GradientTransformation | None = None,
    resume: str | pathlib.Path | None = None,
    checkpoint: str | pathlib.Path | None = None,
    checkpoint_every: int | None = None,
    callback=None,
):
    """Train `model` on `dataset` (a `gcf.data.Dataset`, in normalised units).

    A model with a `normaliser` takes the dataset's. Epochs run `config.chunk` at a time
    inside one `lax.scan` inside one `eqx.filter_jit` call (compiled once); between chunks
    a tqdm bar shows the epoch, the loss and the learning rate, `callback(model, history)`
    runs if given, and a checkpoint is written every `checkpoint_every` epochs.

    **Arguments:**

    - `model`: a `gcf.GCF`, or any Equinox model with a `d` and a training loss.
    - `dataset`: the demonstrations (`dataset.states`, `dataset.times`, `dataset.normaliser`).
    - `config`: a `gcf.TrainConfig`.
    - `loss`: a hashable callable `loss(model, batch, key, horizon) -> scalar` (default:
      the model family's, `gcf.GCFLoss` of `config` for a GCF).
    - `optimizer`: an optax transformation (default `gcf.make_optimizer(config)`).
    - `resume`: a checkpoint directory written by this function: training continues from
      its epoch, optimiser state and random key to `config.epochs`, ending where an
      uninterrupted run ends.
    - `checkpoint`, `checkpoint_every`: where and how often (in epochs) to save; the end
      of training is always saved there.

    **Returns:** `(model, history)`; `history` has per-epoch `loss`, `skipped`, `lr`, the
    wall-clock `time` and `epoch` at the end of each chunk, and `best_epoch` (the epoch
    whose starting parameters had the lowest loss; those are returned with `keep_best`).

    ```python
    model, history = gcf.fit(gcf.GCF(2, key=jr.key(0)), gcf.data.lasa("Leaf_2"),
                             gcf.TrainConfig(epochs=500))
    ```
    """
    from tqdm.auto import tqdm

    if not isinstance(model, eqx.Module):
        raise ValueError(f"`model` must be an equinox Module (a gcf.GCF), got {type(model).__name__}.")
    if not isinstance(config, TrainConfig):
        raise ValueError(f"`config` must be a gcf.TrainConfig, got {type(config).__name__}.")
    if dataset.dim != model.d:
        raise ValueError(f"`dataset` has d = {dataset.dim}, the model has d = {model.d}.")
    if checkpoint_every is not None:
        check_count(checkpoint_every=checkpoint_every)
    loss = default_loss(model, config) if loss is None else loss
    optimizer = make_optimizer(config) if optimizer is None else optimizer
    batch = make_batch(dataset.states, dataset.times)
    if hasattr(model, "normaliser"):
        model = eqx.tree_at(lambda m: m.normaliser, model, dataset.normaliser)
    state, static = _init_state(model, optimizer, config.seed)
    history = {"loss": [], "skipped": [], "lr": [], "time": [], "epoch": []}
    if resume is not None:
        state, history = load_state(resume, state)
    length = int(batch.states.shape[1])
    start = int(state.epoch)
    bar = tqdm(total=config.epochs, initial=start, disable=not config.progress, desc="fit")
    t0 = time.perf_counter() - (history["time"][-1] if history["time"] else 0.0)
    epoch = start
    current = lambda: eqx.combine(state.best if config.keep_best else state.params, static)
    statics = (loss, optimizer, float(config.max_loss), config.horizon is not None)
    while epoch < config.epochs:
        n = config.chunk
        run = min(n, config.epochs - epoch)
        horizons = jnp.asarray(
            [config.horizon_at(e, length) for e in range(epoch, epoch + n)], jnp.int32
        )
        state, (values, ok, scale) = _run_chunk(
            state, static, batch, horizons, jnp.asarray(config.epochs, jnp.int32), *statics
        )
        values, ok, scale = jax.device_get((values, ok, scale))
        values, ok, scale = values[:run], ok[:run], scale[:run]
        history["loss"] += [float(v) for v in values]
        history["skipped"] += [bool(not v) for v in ok]
        history["lr"] += [float(config.lr * s) for s in scale]
        history["time"].append(time.perf_counter() - t0)
        history["epoch"].append(epoch + run)
        previous, epoch = epoch, epoch + run
        bar.update(run)
        bar.set_postfix(loss=f"{values[-1]:.3g}", lr=f"{config.lr * scale[-1]:.2g}")
        history["best_epoch"] = int(state.best_epoch)
        if callback is not None:
            callback(current(), history)
        # Save whenever the run passes a multiple of `checkpoint_every`, whatever the chunk.
        due = checkpoint_every and epoch // checkpoint_every > previous // checkpoint_every
        if checkpoint is not None and due and epoch < config.epochs:
            save_state(checkpoint, current(), state, history)
    bar.close()
    trained = current()
    if checkpoint is not None:
        save_state(checkpoint, trained, state, history)
    return trained, history
