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
import math
import pathlib
import signal
import sys
import threading
import time
from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax
from jaxtyping import Array

from ._batch import make_batch
from ._checkpoint import load_state, save_state
from ._checks import (
    Integer, Real, as_bool, as_float, as_int, as_seed, check_choice, python_scalars,
)  # fmt: skip
from ._loss import LossWeights, default_loss
from .nn import trainable

# What a skipped step goes back to (`TrainConfig.rollback`).
ROLLBACKS = ("params", "state")


@dataclasses.dataclass(frozen=True)
class TrainConfig(LossWeights):
    """Hyperparameters of `fit` (defaults: the paper's App. C.2, plus the horizon schedule).

    **Fields:**

    - `epochs`: full-batch optimisation steps (paper: 5000).
    - `lr`: Adam learning rate (paper: 1e-3); `plateau_patience`, `plateau_factor`: the
      learning rate is multiplied by `plateau_factor` after `plateau_patience` epochs
      without improvement (paper: 200, 0.9; `optax.contrib.reduce_on_plateau`).
    - `lr_final`: None (default: the paper's constant rate, cut only by the plateau rule),
      or the rate at the last epoch: the rate then falls from `lr` to `lr_final` along a
      half cosine over `epochs` (`optax.cosine_decay_schedule`), the plateau rule acting
      on top. A run that resumes keeps its schedule: the step count is in the optimiser's
      state.
    - `clip`: global-norm gradient clipping (paper: 0.1). `l2`: L2 penalty (paper: 1e-10).
    - `max_loss`: steps whose loss exceeds it, or is not finite, are skipped (paper: 1e3;
      `inf` skips only non-finite losses), and the next step starts from the best
      parameters so far: a run that diverges goes back to them instead of staying stuck.
    - `max_rise`: steps whose loss exceeds `max_rise` times the lowest loss so far are
      skipped in the same way (default `inf`: only `max_loss` applies, the paper's rule).
      At large learning rates a full-batch loss can climb over a few dozen steps to
      hundreds of times its best before it falls back; wherever such an excursion ends, it
      has thrown the parameters away from what the run had found (docs/guide.md).
    - `skip_factor`: each skipped step also multiplies the learning rate by it (default 1:
      the rate stays). A step from the best parameters at the rate that left them can
      climb the same way: without a cut, a run can alternate between them and a skipped
      step. It scales the plateau rule's factor in the optimiser's state (`make_optimizer`).
    - `rollback`: what a skipped step goes back to. `"params"` (default): the best
      parameters, with the optimiser's current state. `"state"`: the best parameters with
      the optimiser's state they had (Adam's moments and the plateau rule's state). After
      an excursion Adam's moments point along it, so from the best parameters with the
      current state the next steps climb the same way again (docs/guide.md).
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
      space). `"mean"`: the path of `"all"`, with the error of the members' mean decoding,
      the prediction itself, in place of the mean of the members' errors: it leaves out the
      members' variance about the prediction, so that nothing but the fit is asked of the
      path (the agreement term ties the members where a user starts; docs/guide.md has
      the measurements). All four are Algorithm 1 when N = 1.
    - `w_reach`, `reach_starts`, `reach_steps`: weight of the reach term (`gcf.reach_loss`,
      default 0): each epoch, the predictions from `reach_starts` random start states in the
      data's box, over 1.5× the longest demonstration in `reach_steps` steps, are pulled
      towards the nearest demonstration position.
    - `reach_scale`: the reach term scores the squared distance (default 0), or with `δ > 0`
      its pseudo-Huber form `2δ²(√(1 + d²/δ²) - 1)`: the same near the data, linear beyond
      `δ`, so that steps just outside the data weigh more against the way in.
    - `w_spread` (with `decoders="all"` or `"mean"`): weight of the members' variance about their mean
      decoding of the latent path (default 0).
    - `w_agree`, `agree_starts`: weight of the agreement term (`gcf.agreement_loss`, default
      0): the mean `σ_x` over `agree_starts` start states (at rest, the data's initial action)
      at demonstration positions drawn each epoch. It ties the members where a user starts
      the skill on the data and leaves them free elsewhere, so that `σ_x` on the start
      manifold grows with the distance from the demonstrations (docs/guide.md).
    - `stride`: the ambient and latent terms compare every `stride`-th state of each
      demonstration and its last (default 1: every state, the paper's). The latent flow
      still steps through every state; only the decodings, nearly all of an epoch's work,
      are thinned. Densely sampled demonstrations (LASA's 250 states each) lose little
      with a stride of 2 or 3 (docs/guide.md).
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
    - `seed`: randomness of the decoder draws, an int in `[0, 2**32)`.
    - `progress`: show a tqdm bar.

    Numbers may be Python numbers, NumPy scalars or 0-d arrays; they are stored as Python
    numbers (a config is hashable and saved as JSON).
    """

    epochs: Integer = 5000
    lr: Real = 1e-3
    lr_final: Real | None = None
    plateau_patience: Integer = 200
    plateau_factor: Real = 0.9
    clip: Real = 0.1
    l2: Real = 1e-10
    max_loss: Real = 1e3
    max_rise: Real = math.inf
    skip_factor: Real = 1.0
    rollback: str = "params"
    horizon: Integer | None = None
    horizon_final: Integer | None = None
    horizon_epochs: Integer = 0
    keep_best: bool = False
    chunk: Integer = 50
    seed: Integer = 0
    progress: bool = True

    def __post_init__(self):
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        checked = python_scalars(fields)
        for name in ("epochs", "chunk", "plateau_patience"):
            checked[name] = as_int(name, checked[name])
        for name in ("horizon", "horizon_final"):
            if checked[name] is not None:
                checked[name] = as_int(name, checked[name])
        checked["horizon_epochs"] = as_int("horizon_epochs", checked["horizon_epochs"], minimum=0)
        checked["lr"] = as_float("lr", checked["lr"], low=0.0)
        if checked["lr_final"] is not None:
            checked["lr_final"] = as_float("lr_final", checked["lr_final"], low=0.0, open_low=False)
            if checked["lr_final"] > checked["lr"]:
                raise ValueError(f"`lr_final` must be <= `lr` ({checked['lr']}), got {checked['lr_final']}.")
        checked["clip"] = as_float("clip", checked["clip"], low=0.0)
        checked["l2"] = as_float("l2", checked["l2"], low=0.0, open_low=False)
        checked["plateau_factor"] = as_float("plateau_factor", checked["plateau_factor"], low=0.0, high=1.0)
        checked["skip_factor"] = as_float("skip_factor", checked["skip_factor"], low=0.0, high=1.0)
        for name, low in (("max_loss", 0), ("max_rise", 1)):  # limits: `inf` is none
            value = checked[name]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > low:
                raise ValueError(f"`{name}` must be a number > {low} (inf: no limit), got {getattr(self, name)!r}.")
            checked[name] = float(value)
        check_choice("rollback", checked["rollback"], ROLLBACKS)
        checked["seed"] = as_seed("seed", checked["seed"])
        for name in ("keep_best", "progress"):
            checked[name] = as_bool(name, checked[name])
        for name, value in checked.items():
            object.__setattr__(self, name, value)
        super().__post_init__()

    def rate_at(self, epochs) -> np.ndarray:
        """The learning rate `make_optimizer`'s schedule gives the step of each epoch in
        `epochs` (an array of ints), before the plateau rule scales it: `lr`, or the half
        cosine from `lr` to `lr_final` (`optax.cosine_decay_schedule`, evaluated as the
        optimizer evaluates it, in JAX's default float)."""
        epochs = np.asarray(epochs)
        if self.lr_final is None:
            return np.full(epochs.shape, self.lr)
        # The optimizer's own schedule, evaluated on the host: one formula for both.
        return np.asarray(_rate_schedule(self.lr, self.lr_final, self.epochs)(epochs), float)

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


def _rate_schedule(lr, lr_final, epochs):
    """The half cosine from `lr` to `lr_final` over `epochs` steps."""
    return optax.cosine_decay_schedule(lr, max(epochs, 1), alpha=lr_final / lr)


@functools.lru_cache(maxsize=None)
def _cached_optimizer(lr, lr_final, epochs, clip, l2, plateau_factor, plateau_patience):
    if lr_final is not None:  # the epoch count sets the schedule's length
        lr = _rate_schedule(lr, lr_final, epochs)
    return optax.chain(
        optax.add_decayed_weights(l2),
        optax.clip_by_global_norm(clip),
        optax.adam(lr),
        optax.contrib.reduce_on_plateau(factor=plateau_factor, patience=plateau_patience),
    )


def make_optimizer(config: TrainConfig) -> optax.GradientTransformationExtraArgs:
    """Adam with L2, global-norm clipping and a reduce-on-plateau schedule (App. C.2), the
    rate decaying to `lr_final` over the run when that is set: `fit`'s default optimizer.
    Equal settings give the same object, so runs share one compilation of the training step.

    ```python
    optimizer = gcf.make_optimizer(gcf.TrainConfig(lr=1e-2))
    ```
    """
    # Without a decay the schedule does not depend on the run's length: runs of any length
    # share one optimizer (and one compilation).
    epochs = None if config.lr_final is None else config.epochs
    return _cached_optimizer(
        config.lr, config.lr_final, epochs, config.clip, config.l2, config.plateau_factor,
        config.plateau_patience,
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
    # The optimiser's state beside `best` (`rollback="state"`), else None.
    best_opt_state: tuple | None = None


def train_chunk(state: TrainState, static, batch, horizons, epochs, loss, optimizer, limits, shooting):
    """`len(horizons)` epochs of `fit`, as one `lax.scan` (compiled by `fit`).

    `loss`, `optimizer`, `limits` (`(max_loss, max_rise, skip_factor)` of `TrainConfig`)
    and `shooting` are static: runs that share them (and the model's structure and the
    data's shapes) share one compilation.
    """
    max_loss, max_rise, skip_factor = limits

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
        if math.isfinite(max_rise):  # `best_loss` starts at inf: the rule waits for a finite loss
            ok = ok & (value <= max_rise * state.best_loss)
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, old)
        # A skipped step says the parameters it started from have diverged (an accepted step
        # below `max_loss` can already have thrown them there): go back to the best ones,
        # or every later step would start from them and be skipped too.
        back = active & (state.best_epoch >= 0)
        back_to = lambda best, now: jax.tree.map(lambda b, n: jnp.where(back, b, n), best, now)
        params = keep(params, back_to(state.best, state.params))
        # With `rollback="state"` the best parameters' optimiser state is carried: the
        # moments of an excursion point along it, so go back to that state too.
        opt_from = state.opt_state if state.best_opt_state is None else back_to(state.best_opt_state, state.opt_state)
        opt_state = keep(opt_state, opt_from)
        lr_scale = optax.tree_utils.tree_get(opt_state, "scale")
        if skip_factor != 1.0:
            if lr_scale is None:  # raised while tracing: once, before the first step
                raise ValueError(
                    f"`skip_factor` = {skip_factor} scales the learning rate through the state of "
                    "`optax.contrib.reduce_on_plateau` (as in `make_optimizer`); the optimizer has none."
                )
            lr_scale = jnp.where(active & ~ok, skip_factor * lr_scale, lr_scale)
            opt_state = optax.tree_utils.tree_set(opt_state, scale=lr_scale)
        if lr_scale is None:
            lr_scale = jnp.ones((), value.dtype)
        # `value` is the loss of the parameters before this step's update.
        better = ok & (value < state.best_loss)
        if_better = lambda now, best: jax.tree.map(lambda a, b: jnp.where(better, a, b), now, best)
        best = if_better(state.params, state.best)
        best_opt = None if state.best_opt_state is None else if_better(state.opt_state, state.best_opt_state)
        new = TrainState(
            params, opt_state, key, state.epoch + active.astype(state.epoch.dtype), best,
            jnp.where(better, value, state.best_loss),
            jnp.where(better, state.epoch, state.best_epoch), best_opt,
        )  # fmt: skip
        return new, (value, ok, lr_scale)

    return jax.lax.scan(epoch, state, horizons)


_run_chunk = eqx.filter_jit(train_chunk)


def init_state(model, optimizer, seed, rollback: str = "params") -> tuple[TrainState, eqx.Module]:
    """The train state of `model` at epoch 0 and the model's static part: what `fit` (and
    `fit_trials`, vmapped over trials) carries through `train_chunk`. `seed` may be traced;
    `rollback="state"` carries the optimiser's state beside the best parameters."""
    # A normaliser is part of a model but is fitted to the data, never trained.
    spec = trainable(model)
    if hasattr(model, "normaliser"):
        spec = eqx.tree_at(lambda m: m.normaliser, spec, replace=False)
    params, static = eqx.partition(model, spec)
    opt_state = optimizer.init(params)
    zero = jnp.zeros((), jnp.int32)
    inf = jnp.asarray(jnp.inf, jax.tree.leaves(params)[0].dtype)
    best_opt = opt_state if rollback == "state" else None
    state = TrainState(params, opt_state, jr.PRNGKey(seed), zero, params, inf, zero - 1, best_opt)
    return state, static


class TrainingInterrupted(KeyboardInterrupt):
    """Raised by `fit` when an interrupt (Ctrl-C: SIGINT, or SIGTERM) stopped a run that
    checkpoints: the last finished chunk is saved in `checkpoint`, and `fit(...,
    resume=checkpoint)` continues it exactly. Fields: `checkpoint`, `epoch`, `epochs`,
    `signum`."""

    def __init__(self, checkpoint, epoch: int, epochs: int, signum: int):
        super().__init__(
            f"training interrupted at epoch {epoch} of {epochs}; checkpoint saved in {str(checkpoint)!r}"
        )
        self.checkpoint, self.epoch, self.epochs, self.signum = pathlib.Path(checkpoint), epoch, epochs, signum


class _Interrupts:
    """While active (in the main thread), SIGINT and SIGTERM only set `signum`: the chunk in
    flight finishes and `fit` saves before it stops. A second interrupt stops at once,
    except during a save, which is never cut short."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signum = None
        self.saving = False
        self._previous = {}

    def _handle(self, signum, frame):
        if self.signum is not None and not self.saving:
            raise KeyboardInterrupt
        if self.signum is None:
            print(
                f"\nfit: {signal.Signals(signum).name} received; saving a checkpoint after this chunk "
                "(interrupt again to stop at once, without saving)",
                file=sys.stderr, flush=True,
            )  # fmt: skip
        self.signum = signum

    def __enter__(self):
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous = signal.getsignal(sig)
                self._previous[sig] = signal.SIG_DFL if previous is None else previous
                signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc):
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        return False


def check_dataset(dataset, model, name: str = "dataset") -> None:
    """`ValueError` unless `dataset` is a `gcf.data.Dataset` that `fit` can train `model` on
    (`name`: the argument in the messages)."""
    for field in ("states", "times", "normaliser", "dim"):
        if not hasattr(dataset, field):
            raise ValueError(f"`{name}` must be a gcf.data.Dataset, got {type(dataset).__name__}.")
    if len(dataset.states) == 0:
        raise ValueError(f"`{name}` has no demonstrations.")
    for i, x in enumerate(dataset.states):
        if len(x) < 2:
            raise ValueError(
                f"`{name}` demonstration {i} has {len(x)} state(s); `fit` needs at least 2 per "
                "demonstration (a start and one step)."
            )
    if dataset.dim != model.d:
        raise ValueError(f"`{name}` has d = {dataset.dim}, the model has d = {model.d}.")


def prepare(model, dataset, config: TrainConfig, loss=None, optimizer=None, *, length=None):
    """What `fit` trains: `(model, batch, loss, optimizer)`, the model with the dataset's
    normaliser (if it has one), the dataset as one padded `Batch` (of `length` time steps;
    default: the longest demonstration's), the family's default loss and
    `make_optimizer(config)` where none are given."""
    loss = default_loss(model, config) if loss is None else loss
    optimizer = make_optimizer(config) if optimizer is None else optimizer
    batch = make_batch(dataset.states, dataset.times, length=length)
    if hasattr(model, "normaliser"):
        model = eqx.tree_at(lambda m: m.normaliser, model, dataset.normaliser)
    return model, batch, loss, optimizer


def chunk_horizons(config: TrainConfig, epoch: int, length: int) -> Array:
    """The shooting horizons of the `config.chunk` epochs from `epoch` (trajectories of
    `length` steps): the scanned input of one `train_chunk`."""
    return jnp.asarray(
        [config.horizon_at(e, length) for e in range(epoch, epoch + config.chunk)], jnp.int32
    )


def chunk_statics(config: TrainConfig, loss, optimizer) -> tuple:
    """The static arguments of `train_chunk` after `epochs`: runs that share them share one
    compilation."""
    limits = (float(config.max_loss), float(config.max_rise), float(config.skip_factor))
    return (loss, optimizer, limits, config.horizon is not None)


def fit(
    model,
    dataset,
    config: TrainConfig = TrainConfig(),
    *,
    loss=None,
    optimizer: optax.GradientTransformation | None = None,
    resume: str | pathlib.Path | None = None,
    checkpoint: str | pathlib.Path | None = None,
    checkpoint_every: Integer | None = None,
    checkpoint_files: Mapping[str, bytes] | None = None,
    callback=None,
):
    """Train `model` on `dataset` (a `gcf.data.Dataset`, in normalised units).

    A model with a `normaliser` takes the dataset's. Epochs run `config.chunk` at a time
    inside one `lax.scan` inside one `eqx.filter_jit` call (compiled once); between chunks
    a tqdm bar shows the epoch, the loss and the learning rate, `callback(model, history)`
    runs if given, and a checkpoint is written at the end of every chunk that passes a
    multiple of `checkpoint_every` epochs (whatever the chunk).

    **Arguments:**

    - `model`: a `gcf.GCF`, or any Equinox model with a `d` and a training loss.
    - `dataset`: the demonstrations (`dataset.states`, `dataset.times`, `dataset.normaliser`),
      each of at least two states.
    - `config`: a `gcf.TrainConfig`.
    - `loss`: a hashable callable `loss(model, batch, key, horizon) -> scalar` (default:
      the model family's, `gcf.GCFLoss` of `config` for a GCF).
    - `optimizer`: an optax transformation (default `gcf.make_optimizer(config)`).
    - `resume`: a checkpoint directory written by this function: training continues from
      its epoch, optimiser state and random key to `config.epochs`, ending where an
      uninterrupted run ends (for any `chunk` and `checkpoint_every`).
    - `checkpoint`, `checkpoint_every`: where and how often (in epochs) to save; the end
      of training is always saved there. Each save is staged (`gcf.save`): a failed one
      leaves the previous checkpoint whole. With a `checkpoint`, an interrupt (Ctrl-C,
      SIGTERM) lets the chunk in flight finish, saves, and raises `TrainingInterrupted`.
    - `checkpoint_files`: more files (name -> bytes) saved with every checkpoint, in the
      same staged save (e.g. a run's description).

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
    check_dataset(dataset, model)
    if checkpoint_every is not None:
        checkpoint_every = as_int("checkpoint_every", checkpoint_every)
    if checkpoint_every is not None and checkpoint is None:
        raise ValueError("`checkpoint_every` needs `checkpoint`, the directory to save to.")
    model, batch, loss, optimizer = prepare(model, dataset, config, loss, optimizer)
    state, static = init_state(model, optimizer, config.seed, config.rollback)
    history = {"loss": [], "skipped": [], "lr": [], "time": [], "epoch": []}
    if resume is not None:
        state, history = load_state(resume, state)
        if int(state.epoch) > config.epochs:
            raise ValueError(
                f"`resume` {str(resume)!r} is at epoch {int(state.epoch)}, past `config.epochs` = "
                f"{config.epochs}."
            )
        if len(history.get("loss", ())) != int(state.epoch):
            raise ValueError(
                f"`resume` {str(resume)!r}: its history has {len(history.get('loss', ()))} epochs, "
                f"its train state {int(state.epoch)} (not written by one `fit` checkpoint)."
            )
    length = int(batch.states.shape[1])
    start = int(state.epoch)
    t0 = time.perf_counter() - (history["time"][-1] if history["time"] else 0.0)
    epoch = start
    current = lambda: eqx.combine(state.best if config.keep_best else state.params, static)
    statics = chunk_statics(config, loss, optimizer)

    with _Interrupts(checkpoint is not None) as interrupts:

        def save():
            interrupts.saving = True
            try:
                save_state(checkpoint, current(), state, history, extra=checkpoint_files)
            finally:
                interrupts.saving = False

        bar = tqdm(total=config.epochs, initial=start, disable=not config.progress, desc="fit")
        try:
            while epoch < config.epochs:
                run = min(config.chunk, config.epochs - epoch)
                horizons = chunk_horizons(config, epoch, length)
                state, (values, ok, scale) = _run_chunk(
                    state, static, batch, horizons, jnp.asarray(config.epochs, jnp.int32), *statics
                )
                values, ok, scale = jax.device_get((values, ok, scale))
                values, ok, scale = values[:run], ok[:run], scale[:run]
                history["loss"] += [float(v) for v in values]
                history["skipped"] += [bool(not v) for v in ok]
                rates = config.rate_at(np.arange(epoch, epoch + run)) * scale
                history["lr"] += [float(r) for r in rates]
                history["time"].append(time.perf_counter() - t0)
                history["epoch"].append(epoch + run)
                previous, epoch = epoch, epoch + run
                bar.update(run)
                bar.set_postfix(loss=f"{values[-1]:.3g}", lr=f"{rates[-1]:.2g}")
                history["best_epoch"] = int(state.best_epoch)
                if callback is not None:
                    callback(current(), history)
                if epoch >= config.epochs:
                    break
                if interrupts.signum is not None:
                    save()
                    raise TrainingInterrupted(checkpoint, epoch, config.epochs, interrupts.signum)
                # Save whenever the run passes a multiple of `checkpoint_every`, whatever the chunk.
                if checkpoint_every and epoch // checkpoint_every > previous // checkpoint_every:
                    save()
        finally:
            bar.close()
        trained = current()
        if checkpoint is not None:
            save()
    return trained, history
