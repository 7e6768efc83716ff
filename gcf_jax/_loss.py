"""Training losses: paper eq. 10 for a GCF ensemble (Algorithms 1–2) and the goal term.

A training loss is a callable `loss(model, batch, key, horizon) -> scalar`; `gcf.fit`
differentiates it with respect to the model. `default_loss(model, config)` gives each model
family's loss from a `TrainConfig` (baselines register theirs).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ._batch import Batch
from ._checks import Integer, Real, check_choice, check_count, check_nonnegative, store_scalars
from ._integrate import latent_rollout, latent_step, shooting_rollout
from ._model import GCF

# How far outside the data's bounding box the reach term draws its starts (normalised).
REACH_MARGIN = 0.1

# The ways `TrainConfig.decoders` trains an ensemble's members together.
DECODERS = ("drawn", "all", "own", "mean")


def _encode(encoder, states: Float[Array, "B T D"]) -> Float[Array, "B T D"]:
    # The maps run on all states as one flat batch: nested vmaps over (B, T) give XLA's CPU
    # backend a layout about twice as slow.
    B, T, D = states.shape
    return jax.vmap(encoder.forward_unchecked)(states.reshape(B * T, D)).reshape(B, T, D)


def _decode(decoder, zs: Float[Array, "B T D"]) -> Float[Array, "B T D"]:
    B, T, D = zs.shape
    return jax.vmap(decoder.inverse_unchecked)(zs.reshape(B * T, D)).reshape(B, T, D)


def _latent(H, rate, zbar, batch: Batch, horizon) -> Float[Array, "B T D"]:
    if horizon is None:
        roll = lambda z0, dt: latent_rollout(H, z0, dt, rate=rate)
        return jax.vmap(roll)(zbar[:, 0], batch.dts)
    step = lambda z, dt: latent_step(H, z, rate * dt)
    return jax.vmap(lambda zb, dt: shooting_rollout(step, zb, dt, horizon))(zbar, batch.dts)


def _scored(length: int, stride: int) -> np.ndarray:
    """The time indices that the error compares: every `stride`-th, and always the last
    (padded steps repeat a demonstration's final state, so every end is scored)."""
    return np.unique(np.append(np.arange(0, length, stride), length - 1))


def _spread(xhat: Float[Array, "N B T D"], mask) -> Float[Array, ""]:
    """The members' variance about their mean decoding, every component alike, mean over
    the unmasked states (`TrainConfig.w_spread`)."""
    spread = jnp.sum(jnp.var(xhat, axis=0), axis=-1)
    return jnp.sum(jnp.where(mask, spread, 0.0)) / jnp.sum(mask)


def _error(xhat, zs, zbar, states, mask, w_x, w_z, parts) -> Float[Array, ""]:
    """Eq. 10 for one decoded trajectory set, mean over the unmasked `states`.
    `parts = (w_q, w_p, w_s)` weighs the components of the ambient error."""
    d = (states.shape[-1] - 1) // 2
    w_q, w_p, w_s = parts
    weights = jnp.concatenate(
        [jnp.full((d,), w_q), jnp.full((d,), w_p), jnp.full((1,), w_s)]
    ).astype(states.dtype)
    err = w_x * jnp.sum(weights * (xhat - states) ** 2, axis=-1)
    if w_z:
        err = err + w_z * jnp.sum((zs - zbar) ** 2, axis=-1)
    return jnp.sum(jnp.where(mask, err, 0.0)) / jnp.sum(mask)


class _Query(NamedTuple):
    """One term's share of a shared pass through the maps (`_ask`): the states whose
    ensemble-mean encoding it needs, the latent states it has decoded (a function of those
    encodings) and the term (a function of every member's decodings `(N, M, D)`)."""

    starts: Float[Array, "S D"]
    latent: Callable[[Array], Array]
    score: Callable[[Array], Array]


def _ask(model: GCF, queries: Sequence[_Query]) -> list[Float[Array, ""]]:
    """The terms of `queries` from one encoding and one decoding per member.

    Every term encodes some starts, runs the latent flow and decodes: all of them share one
    flat batch per member (members outside: nested vmaps over states and members give XLA's
    CPU backend a layout about twice as slow), so that the compiled loss holds the unrolled
    maps twice instead of twice per term, and compiles and runs faster.
    """
    params, static = eqx.partition(model.maps, eqx.is_array)
    maps = lambda p: eqx.combine(p, static)
    members = lambda method, xs: jax.vmap(lambda p: jax.vmap(getattr(maps(p), method))(xs))(params)
    cut = lambda parts: np.cumsum([len(a) for a in parts])[:-1]
    starts = [q.starts for q in queries]
    z = jnp.mean(members("forward_unchecked", jnp.concatenate(starts)), axis=0)
    zs = [q.latent(part) for q, part in zip(queries, jnp.split(z, cut(starts)))]
    x = members("inverse_unchecked", jnp.concatenate(zs))
    return [q.score(part) for q, part in zip(queries, jnp.split(x, cut(zs), axis=1))]


def _path_query(model: GCF, batch: Batch, w_x, parts, w_spread, stride, prediction) -> _Query:
    # Eq. 10 with `decoders=None`, `w_z=0`, whole trajectories: the latent flow from the mean
    # encoding of each first state, every member decoding it; scored member by member, or
    # as their mean (`prediction`).
    B, T, D = batch.states.shape
    scored = _scored(T, stride)
    states, mask = batch.states[:, scored], batch.mask[:, scored]
    H, rate = model.latent, model.config.latent_rate

    def latent(z0):
        return _latent(H, rate, z0[:, None], batch, None)[:, scored].reshape(-1, D)

    def score(x):
        xhat = x.reshape(x.shape[0], B, len(scored), D)
        error = lambda xh: _error(xh, None, None, states, mask, w_x, 0.0, parts)
        loss = error(jnp.mean(xhat, axis=0)) if prediction else jnp.mean(jax.vmap(error)(xhat))
        return loss + w_spread * _spread(xhat, mask) if w_spread else loss

    return _Query(batch.states[:, 0], latent, score)


def _shared_eq10(model: GCF, batch: Batch, decoders, horizon, w_x, w_z, parts, w_goal, w_spread, stride, prediction):
    """Eq. 10 (and the goal term) as weighted queries of the shared pass, where it can be one:
    the prediction path (`decoders=None`) on whole trajectories without the latent term,
    which encodes only the first states. `None` otherwise."""
    if decoders is not None or horizon is not None or w_z:
        return None
    shared = [(1.0, _path_query(model, batch, w_x, parts, w_spread, stride, prediction))]
    return shared + [(w_goal, _goal_query(model, batch))] if w_goal else shared


def _weighted(model: GCF, shared) -> Float[Array, ""]:
    terms = _ask(model, [query for _, query in shared])
    return sum(weight * term for (weight, _), term in zip(shared, terms))


def gcf_loss(
    model: GCF,
    batch: Batch,
    decoders: Array | None,
    horizon: Array | None,
    *,
    w_x: Real = 1.0,
    w_z: Real = 0.01,
    parts: tuple[float, float, float] = (1.0, 1.0, 1.0),
    w_goal: Real = 0.0,
    w_spread: Real = 0.0,
    stride: int = 1,
    prediction: bool = False,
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
    attractor term (`TrainConfig.w_goal`); `w_spread` (with `decoders=None`) the members'
    variance about their mean decoding of the latent path, every component weighed alike
    (`TrainConfig.w_spread`). `stride` compares every `stride`-th state and the last of
    each padded trajectory (`TrainConfig.stride`); the latent flow still steps through all.
    `prediction` (with `decoders=None`) scores the members' mean decoding, the prediction
    itself, instead of each member's (`TrainConfig.decoders="mean"`): the squared errors
    then leave out the members' variance about their mean, and the latent term compares the
    path with the mean encoding.
    """
    if prediction and decoders is not None:
        raise ValueError("`prediction=True` scores the prediction path: `decoders` must be None.")
    shared = _shared_eq10(model, batch, decoders, horizon, w_x, w_z, parts, w_goal, w_spread, stride, prediction)
    if shared is not None:
        return _weighted(model, shared)
    params, static = eqx.partition(model.maps, eqx.is_array)
    H, rate = model.latent, model.config.latent_rate
    maps = lambda p: eqx.combine(p, static)
    # The maps are nearly all of an epoch's work: a stride thins them, after the latent
    # flow has run at the data's own steps.
    scored = _scored(batch.states.shape[1], stride)
    thin = lambda a: a if stride == 1 else a[:, scored]
    states, mask = thin(batch.states), thin(batch.mask)
    # What is encoded: every state for shooting (the rollouts restart from them), the
    # scored ones for the latent term, else only the initial states (index 0 is scored).
    if horizon is not None:
        encoded, thin_zbar = batch.states, thin
    else:
        encoded, thin_zbar = (states if w_z else batch.states[:, :1]), (lambda a: a)
    error = lambda xhat, zs, zbar: _error(xhat, zs, thin_zbar(zbar), states, mask, w_x, w_z, parts)

    if decoders is None:
        zbar = jax.vmap(lambda p: _encode(maps(p), encoded))(params)
        zs = thin(_latent(H, rate, jnp.mean(zbar, axis=0), batch, horizon))
        if not (prediction or w_spread):
            losses = jax.vmap(lambda p, zb: error(_decode(maps(p), zs), zs, zb))(params, zbar)
        else:
            xhat = jax.vmap(lambda p: _decode(maps(p), zs))(params)
            if prediction:
                losses = error(jnp.mean(xhat, axis=0), zs, jnp.mean(zbar, axis=0))
            else:
                losses = jax.vmap(lambda xh, zb: error(xh, zs, zb))(xhat, zbar)
            if w_spread:
                losses = losses + w_spread * _spread(xhat, mask)
    else:

        def member_loss(enc_p, dec_p):
            zbar = _encode(maps(enc_p), encoded)
            zs = thin(_latent(H, rate, zbar, batch, horizon))
            return error(_decode(maps(dec_p), zs), zs, zbar)

        dec_params = jax.tree.map(lambda a: a[decoders], params)
        losses = jax.vmap(member_loss)(params, dec_params)
    loss = jnp.mean(losses)
    if w_goal:
        loss = loss + w_goal * goal_loss(model, batch)
    return loss


def _start_states(batch: Batch, q: Float[Array, "S d"]) -> Float[Array, "S D"]:
    # Start states built like data states: at rest, with the demonstrations' mean initial action.
    s0 = jnp.broadcast_to(jnp.mean(batch.states[:, 0, -1]), (q.shape[0], 1))
    return jnp.concatenate([q, jnp.zeros_like(q), s0], axis=-1)


def _reach_score(dist2, scale):
    # The squared distance, or with `scale > 0` its pseudo-Huber form `2δ²(√(1 + d²/δ²) - 1)`:
    # the same near the data, growing only as `2δ d` far from them, so that the steps just
    # outside the convergence band weigh as much against the long way in as they do in
    # the convergence ratio.
    if not scale:
        return dist2
    return 2 * scale**2 * (jnp.sqrt(1 + dist2 / scale**2) - 1)


def _reach_query(model: GCF, batch: Batch, key, starts, steps, margin, scale=0.0) -> _Query:
    d, D = model.d, batch.states.shape[-1]
    q_data = batch.states[..., :d].reshape(-1, d)
    valid = batch.mask.reshape(-1)
    lo = jnp.min(jnp.where(valid[:, None], q_data, jnp.inf), axis=0) - margin
    hi = jnp.max(jnp.where(valid[:, None], q_data, -jnp.inf), axis=0) + margin
    q0 = lo + jr.uniform(key, (starts, d), q_data.dtype) * (hi - lo)
    duration = 1.5 * jnp.max(jnp.sum(batch.dts, axis=1))
    dts = jnp.full((steps,), duration / steps, q_data.dtype)
    H, rate = model.latent, model.config.latent_rate

    def latent(z0):
        return jax.vmap(lambda z: latent_rollout(H, z, dts, rate=rate))(z0).reshape(-1, D)

    def score(x):
        q = jnp.mean(x, axis=0)[:, :d]
        dist2 = jnp.sum((q[:, None, :] - q_data[None, :, :]) ** 2, axis=-1)
        return jnp.mean(_reach_score(jnp.min(jnp.where(valid[None, :], dist2, jnp.inf), axis=1), scale))

    return _Query(_start_states(batch, q0), latent, score)


def reach_loss(
    model: GCF, batch: Batch, key: PRNGKeyArray, *, starts: Integer = 16, steps: Integer = 60,
    margin: Real = REACH_MARGIN, scale: Real = 0.0,
) -> Float[Array, ""]:
    """Mean squared distance to the nearest demonstration position along the model's
    predictions from random starts (`TrainConfig.w_reach`); with `scale = δ > 0` its
    pseudo-Huber form `2δ²(√(1 + d²/δ²) - 1)`, the same near the data and linear far from
    them (`TrainConfig.reach_scale`).

    `starts` positions are drawn uniformly in the data's bounding box enlarged by `margin`,
    at rest and with the demonstrations' mean initial action (start states built like
    data states), and predicted as `GCF.predict` does over 1.5× the longest demonstration in
    `steps` steps. The term is small when rollouts from anywhere near the data join it soon
    and stay on it: a smooth stand-in for the convergence ratio.
    """
    check_nonnegative(scale=scale)
    return _ask(model, [_reach_query(model, batch, key, starts, steps, margin, scale)])[0]


def _agreement_query(model: GCF, batch: Batch, key, starts) -> _Query:
    states = batch.states.reshape(-1, batch.states.shape[-1])
    p = batch.mask.reshape(-1) / jnp.sum(batch.mask)
    q = states[jr.choice(key, states.shape[0], (starts,), p=p), : model.d]
    # `GCF.sigma_x_normalised` at every start.
    return _Query(_start_states(batch, q), lambda z: z, lambda x: jnp.mean(jnp.sum(jnp.var(x, axis=0), axis=-1)))


def agreement_loss(model: GCF, batch: Batch, key: PRNGKeyArray, *, starts: Integer = 64) -> Float[Array, ""]:
    """Mean `σ_x` over start states at demonstration positions (`TrainConfig.w_agree`).

    `starts` positions are drawn from the batch's unmasked states and made start states as
    the data's are (at rest, the demonstrations' mean initial action): the members are tied
    where a user starts the skill on the data and left free away from it, so that `σ_x` on
    the start manifold says how far a start is from the demonstrations.
    """
    return _ask(model, [_agreement_query(model, batch, key, starts)])[0]


def _goal_query(model: GCF, batch: Batch) -> _Query:
    # Padded steps repeat the final state, so the last column holds every final state.
    d, D = model.d, batch.states.shape[-1]
    goal = jnp.mean(batch.states[:, -1, :d], axis=0)
    rest = jnp.zeros((1, D), batch.states.dtype)

    def score(x):
        x = x[:, 0]
        return jnp.mean(jnp.sum((x[:, :d] - goal) ** 2 + x[:, d : 2 * d] ** 2, axis=-1))

    return _Query(jnp.zeros((0, D), batch.states.dtype), lambda z: rest, score)


def goal_loss(model: GCF, batch: Batch) -> Float[Array, ""]:
    """`|q(φ_n⁻¹(0)) - q_goal|² + |p(φ_n⁻¹(0))|²`, mean over members: the decoded latent
    attractor at the demonstrations' mean final position, at rest (`TrainConfig.w_goal`)."""
    return _ask(model, [_goal_query(model, batch)])[0]


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """The terms of GCF's training loss, written once: `GCFLoss` and `gcf.TrainConfig` (which
    documents them) both carry these fields."""

    w_x: Real = 1.0
    w_z: Real = 0.01
    w_q: Real = 1.0
    w_p: Real = 1.0
    w_s: Real = 1.0
    w_goal: Real = 0.0
    decoders: str = "drawn"
    w_reach: Real = 0.0
    reach_starts: Integer = 16
    reach_steps: Integer = 60
    reach_scale: Real = 0.0
    w_spread: Real = 0.0
    w_agree: Real = 0.0
    agree_starts: Integer = 64
    stride: Integer = 1

    def __post_init__(self):
        store_scalars(self)
        check_nonnegative(
            w_x=self.w_x, w_z=self.w_z, w_q=self.w_q, w_p=self.w_p, w_s=self.w_s,
            w_goal=self.w_goal, w_reach=self.w_reach, w_spread=self.w_spread,
            w_agree=self.w_agree, reach_scale=self.reach_scale,
        )
        check_choice("decoders", self.decoders, DECODERS)
        check_count(
            reach_starts=self.reach_starts, reach_steps=self.reach_steps,
            agree_starts=self.agree_starts, stride=self.stride,
        )


@dataclasses.dataclass(frozen=True)
class GCFLoss(LossWeights):
    """Eq. 10 as a training loss of `gcf.fit` (hashable: it is part of the compiled step).

    **Fields:** the terms of `gcf.TrainConfig` (`w_x`, `w_z`, `w_q`, `w_p`, `w_s`, `w_goal`,
    `decoders`, `w_reach`, `w_spread`, `w_agree`, `stride` and their sizes). With
    `decoders="drawn"` each call draws the decoders from `key`.

    ```python
    loss = gcf.GCFLoss(decoders="all", w_z=0.0)
    gcf.fit(model, dataset, config, loss=loss)
    ```
    """

    def __call__(
        self, model: GCF, batch: Batch, key: PRNGKeyArray, horizon: Array | None
    ) -> Float[Array, ""]:
        N = model.ensemble
        # Split only when both need randomness: Algorithm 2's draws stay those of `key`.
        k_decoders, k_reach = jr.split(key) if self.w_reach else (key, None)
        # A key of its own, folded in: the other terms' draws stay those they had without it.
        k_agree = jr.fold_in(key, 1)
        if self.decoders == "drawn":
            decoders = jr.randint(k_decoders, (N,), 0, N)
        else:
            decoders = jnp.arange(N) if self.decoders == "own" else None
        parts = (self.w_q, self.w_p, self.w_s)
        # The terms that share one pass through the maps (`_ask`), with their weights.
        weights = dict(
            w_x=self.w_x, w_z=self.w_z, parts=parts, w_goal=self.w_goal, w_spread=self.w_spread,
            stride=self.stride, prediction=self.decoders == "mean",
        )  # fmt: skip
        shared = _shared_eq10(model, batch, decoders, horizon, **weights)
        loss = 0.0
        if shared is None:  # eq. 10 on its own pass; the other terms still share theirs
            shared, loss = [], gcf_loss(model, batch, decoders, horizon, **weights)
        if self.w_reach:
            query = _reach_query(model, batch, k_reach, self.reach_starts, self.reach_steps, REACH_MARGIN, self.reach_scale)
            shared.append((self.w_reach, query))
        if self.w_agree:
            shared.append((self.w_agree, _agreement_query(model, batch, k_agree, self.agree_starts)))
        return loss + _weighted(model, shared) if shared else loss


@functools.singledispatch
def default_loss(model, config):
    """The training loss of `model`'s family for a `TrainConfig` (`fit`'s default)."""
    raise ValueError(
        f"`model` of type {type(model).__name__} has no default training loss; pass `loss=`."
    )


@default_loss.register
def _(model: GCF, config) -> GCFLoss:
    names = [f.name for f in dataclasses.fields(LossWeights)]
    return GCFLoss(**{name: getattr(config, name) for name in names})
