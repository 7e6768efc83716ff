"""Training losses: paper eq. 10 for a GCF ensemble (Algorithms 1–2) and the goal term.

A training loss is a callable `loss(model, batch, key, horizon) -> scalar`; `gcf.fit`
differentiates it with respect to the model. `default_loss(model, config)` gives each model
family's loss from a `TrainConfig` (baselines register theirs).
"""

from __future__ import annotations

import dataclasses
import functools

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

# The ways `TrainConfig.decoders` trains an ensemble's members together.
DECODERS = ("drawn", "all", "own")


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
    """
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
        if not w_spread:
            losses = jax.vmap(lambda p, zb: error(_decode(maps(p), zs), zs, zb))(params, zbar)
        else:
            xhat = jax.vmap(lambda p: _decode(maps(p), zs))(params)
            losses = jax.vmap(lambda xh, zb: error(xh, zs, zb))(xhat, zbar)
            spread = jnp.sum(jnp.var(xhat, axis=0), axis=-1)
            losses = losses + w_spread * jnp.sum(jnp.where(mask, spread, 0.0)) / jnp.sum(mask)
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


def reach_loss(
    model: GCF, batch: Batch, key: PRNGKeyArray, *, starts: Integer = 16, steps: Integer = 60,
    margin: Real = 0.1,
) -> Float[Array, ""]:
    """Mean squared distance to the nearest demonstration position along the model's
    predictions from random starts (`TrainConfig.w_reach`).

    `starts` positions are drawn uniformly in the data's bounding box enlarged by `margin`,
    at rest and with the demonstrations' mean initial action (start states built like
    data states), and predicted as `GCF.predict` does over 1.5× the longest demonstration in
    `steps` steps. The term is small when rollouts from anywhere near the data join it soon
    and stay on it: a smooth stand-in for the convergence ratio.
    """
    d = model.d
    q_data = batch.states[..., :d].reshape(-1, d)
    valid = batch.mask.reshape(-1)
    lo = jnp.min(jnp.where(valid[:, None], q_data, jnp.inf), axis=0) - margin
    hi = jnp.max(jnp.where(valid[:, None], q_data, -jnp.inf), axis=0) + margin
    q0 = lo + jr.uniform(key, (starts, d), q_data.dtype) * (hi - lo)
    s0 = jnp.broadcast_to(jnp.mean(batch.states[:, 0, -1]), (starts, 1))
    x0 = jnp.concatenate([q0, jnp.zeros_like(q0), s0], axis=-1)
    duration = 1.5 * jnp.max(jnp.sum(batch.dts, axis=1))
    dts = jnp.full((steps,), duration / steps, q_data.dtype)
    H, rate = model.latent, model.config.latent_rate
    z0 = jax.vmap(model.encode_mean_normalised)(x0)
    zs = jax.vmap(lambda z: latent_rollout(H, z, dts, rate=rate))(z0)
    # Members outside, one flat batch of states inside: the layout `gcf_loss` decodes with.
    params, static = eqx.partition(model.maps, eqx.is_array)
    decoded = jax.vmap(lambda p: _decode(eqx.combine(p, static), zs))(params)
    q = jnp.mean(decoded, axis=0)[..., :d].reshape(-1, d)
    dist2 = jnp.sum((q[:, None, :] - q_data[None, :, :]) ** 2, axis=-1)
    return jnp.mean(jnp.min(jnp.where(valid[None, :], dist2, jnp.inf), axis=1))


def agreement_loss(model: GCF, batch: Batch, key: PRNGKeyArray, *, starts: Integer = 64) -> Float[Array, ""]:
    """Mean `σ_x` over start states at demonstration positions (`TrainConfig.w_agree`).

    `starts` positions are drawn from the batch's unmasked states and made start states as
    the data's are (at rest, the demonstrations' mean initial action): the members are tied
    where a user starts the skill on the data and left free away from it, so that `σ_x` on
    the start manifold says how far a start is from the demonstrations.
    """
    d = model.d
    states = batch.states.reshape(-1, batch.states.shape[-1])
    p = batch.mask.reshape(-1) / jnp.sum(batch.mask)
    q = states[jr.choice(key, states.shape[0], (starts,), p=p), :d]
    s0 = jnp.broadcast_to(jnp.mean(batch.states[:, 0, -1]), (starts, 1))
    x0 = jnp.concatenate([q, jnp.zeros_like(q), s0], axis=-1)
    # `GCF.sigma_x_normalised` of every start, with the members outside and the starts as
    # one flat batch inside (the layout of `gcf_loss`: about twice as fast as a vmap of it).
    params, static = eqx.partition(model.maps, eqx.is_array)
    maps = lambda p: eqx.combine(p, static)
    z = jnp.mean(jax.vmap(lambda p: jax.vmap(maps(p).forward_unchecked)(x0))(params), axis=0)
    x = jax.vmap(lambda p: jax.vmap(maps(p).inverse_unchecked)(z))(params)
    return jnp.mean(jnp.sum(jnp.var(x, axis=0), axis=-1))


def goal_loss(model: GCF, batch: Batch) -> Float[Array, ""]:
    """`|q(φ_n⁻¹(0)) - q_goal|² + |p(φ_n⁻¹(0))|²`, mean over members: the decoded latent
    attractor at the demonstrations' mean final position, at rest (`TrainConfig.w_goal`)."""
    # Padded steps repeat the final state, so the last column holds every final state.
    d = model.d
    goal = jnp.mean(batch.states[:, -1, :d], axis=0)
    rest = jnp.zeros(2 * d + 1, batch.states.dtype)
    x = model.decode_normalised(rest)
    return jnp.mean(jnp.sum((x[:, :d] - goal) ** 2 + x[:, d : 2 * d] ** 2, axis=-1))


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
    w_spread: Real = 0.0
    w_agree: Real = 0.0
    agree_starts: Integer = 64
    stride: Integer = 1

    def __post_init__(self):
        store_scalars(self)
        check_nonnegative(
            w_x=self.w_x, w_z=self.w_z, w_q=self.w_q, w_p=self.w_p, w_s=self.w_s,
            w_goal=self.w_goal, w_reach=self.w_reach, w_spread=self.w_spread,
            w_agree=self.w_agree,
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
    `decoders`, `w_reach`, `w_spread`, `w_agree`, `stride` and their sizes). With `decoders="drawn"` each call draws the decoders from `key`.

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
        loss = gcf_loss(
            model, batch, decoders, horizon, w_x=self.w_x, w_z=self.w_z,
            parts=(self.w_q, self.w_p, self.w_s), w_goal=self.w_goal, w_spread=self.w_spread,
            stride=self.stride,
        )  # fmt: skip
        if self.w_reach:
            loss = loss + self.w_reach * reach_loss(
                model, batch, k_reach, starts=self.reach_starts, steps=self.reach_steps
            )
        if self.w_agree:
            loss = loss + self.w_agree * agreement_loss(model, batch, k_agree, starts=self.agree_starts)
        return loss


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
