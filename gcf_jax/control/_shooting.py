"""The optimal control problem over one horizon, solved by differentiable shooting."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optax
from jaxtyping import Array, ArrayLike, Float

from .._checks import check_type, check_vector
from .._integrate import latent_step
from .._model import GCF
from ._config import ControlConfig
from ._obstacle import Obstacle, check_obstacle
from ._uncertainty import uncertainty


def controlled_step(model: GCF, z: Float[Array, " D"], u: Float[Array, " D"], dt) -> Float[Array, " D"]:
    """One controlled latent step `z ← step(z) + dt · u`, `dt` in normalised time.

    The latent flow runs `model.config.latent_rate` times faster than normalised data time,
    as in `GCF.latent_trajectory`, so that `u = 0` reproduces the model's own rollout.
    """
    return latent_step(model.latent, z, model.config.latent_rate * dt) + dt * u


def plan_cost(
    model: GCF,
    z0: Float[Array, " D"],
    plan: Float[Array, "H D"],
    config: ControlConfig,
    obstacle: Obstacle | None = None,
) -> Float[Array, ""]:
    """The cost (paper eq. 18) of the controls `u = plan` from the latent state `z0`.

    **Arguments:**

    - `model`: a `GCF`.
    - `z0`: the latent start `(2d+1,)`.
    - `plan`: the controls `(horizon, 2d+1)`.
    - `config`: a `ControlConfig` (weights, `dt`, `cost_stride`, `sigma_floor`).
    - `obstacle`: an `Obstacle`, or None for no obstacle term.

    **Returns:** the scalar cost, `dt · Σ_t c_t` (see `gcf.control`).

    ```python
    cost = gcf.control.plan_cost(model, z0, jnp.zeros((config.horizon, 5)), config)
    ```
    """
    dt = config.dt

    def step(z, u):
        z = controlled_step(model, z, u, dt)
        return z, z

    _, zs = jax.lax.scan(step, z0, plan)
    k = config.cost_stride
    # States z_k, z_2k, ...: the uncertainty costs 2N-3N map evaluations, the rest is cheap.
    excess = jax.nn.relu(jax.vmap(lambda z: uncertainty(model, z, config))(zs[k - 1 :: k]) - config.sigma_floor)
    sigma = k * jnp.sum(excess)
    cost = config.w_sigma * sigma + config.w_effort * jnp.sum(plan**2)
    if obstacle is not None:
        cost = cost + config.w_obstacle * jnp.sum(jax.vmap(obstacle.energy)(zs))
    return cost * dt


def default_optimizer(config: ControlConfig) -> optax.GradientTransformation:
    """Gradient descent preconditioned by the curvature of the effort term.

    The step `u ← u - lr · g / (2 λ_u dt)` is, for `lr = 1`, the exact minimiser of the
    effort term given the rest of the gradient: a fixed-point iteration
    `u = -(λ_σ / 2λ_u) · dt · Σ_{t>s} (∂z_t/∂u_s)ᵀ ∇σ_z(z_t)` (plus the obstacle term), so the
    control scales with the uncertainty's gradient and vanishes where `σ_z` is flat. Adam
    normalises the gradient's scale away and moves `u` by about `lr` per iteration even where
    `σ_z ≈ 0`; pass `optimizer=optax.adam(...)` to use it. With `w_effort = 0` there is no
    curvature to precondition by, and Adam(`lr`) is used.

    **Returns:** an optax transformation.

    ```python
    optimizer = gcf.control.default_optimizer(config)
    ```
    """
    if config.w_effort == 0:
        return optax.adam(config.lr)
    return optax.sgd(config.lr / (2.0 * config.w_effort * config.dt))


def shoot(model: GCF, z0, plan, config: ControlConfig, obstacle, optimizer):
    """`config.iterations` optimiser steps on `plan_cost` from `plan`; unchecked and unjitted,
    for use inside compiled code (`solve`, the receding horizon). `optimizer` None is
    `default_optimizer(config)`."""
    if optimizer is None:
        optimizer = default_optimizer(config)
    # Extra-args support lets line-search optimisers (optax.lbfgs) see the cost itself.
    opt = optax.with_extra_args_support(optimizer)
    cost = lambda u: plan_cost(model, z0, u, config, obstacle)
    grad = jax.value_and_grad(cost)

    def iteration(_, carry):
        u, state = carry
        value, g = grad(u)
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        updates, state = opt.update(g, state, u, value=value, grad=g, value_fn=cost)
        u = optax.apply_updates(u, updates)
        # A finite but huge gradient (far off the data) can overflow the update to inf, and
        # the norm clip below would turn inf into NaN: clip each component first.
        u = jnp.clip(jnp.where(jnp.isnan(u), 0.0, u), -config.u_max, config.u_max)
        return clip_norm(u, config.u_max), state

    plan, _ = jax.lax.fori_loop(0, config.iterations, iteration, (plan, opt.init(plan)))
    return plan


def clip_norm(u, bound):
    """`u` scaled along itself to norm at most `bound` (over its last axis)."""
    norm = jnp.linalg.norm(u, axis=-1, keepdims=True)
    return u * jnp.minimum(1.0, bound / jnp.maximum(norm, 1e-12))


def applied_control(plan, flow, config: ControlConfig):
    """The control that a step applies from its solved `plan`, where the latent flow's
    velocity is `flow` (`GCF.latent_velocity(z)`): the plan's first control, scaled down to
    at most `config.u_relative · |flow|` when that bound is set. Unchecked, for compiled code."""
    if config.u_relative is None:
        return plan[0]
    # The control may turn the latent flow but not outrun it: where the flow is slow (near
    # its attractor) so is the control.
    return clip_norm(plan[0], config.u_relative * jnp.linalg.norm(flow))


@eqx.filter_jit
def _solve_jit(model, z0, plan, config, obstacle, optimizer):
    plan = shoot(model, z0, plan, config, obstacle, optimizer)
    return plan, plan_cost(model, z0, plan, config, obstacle)


def check_plan(plan, config: ControlConfig, D: int, dtype) -> Array:
    """`plan` as a `(horizon, D)` array of `dtype`; None gives zeros (no control)."""
    if plan is None:
        return jnp.zeros((config.horizon, D), dtype)
    plan = jnp.asarray(plan, dtype)
    if plan.shape != (config.horizon, D):
        raise ValueError(
            f"`plan` must have shape (horizon, 2d+1) = ({config.horizon}, {D}), got {plan.shape}."
        )
    return plan


def check_problem(model, z0, plan, config, obstacle) -> tuple[Array, Array]:
    """Validate one horizon's problem (as `solve` takes it); returns `z0` and `plan` as arrays."""
    check_type("model", model, GCF, "gcf.GCF")
    check_type("config", config, ControlConfig, "gcf.control.ControlConfig")
    check_obstacle(model, obstacle)
    z0 = check_vector(z0, "z0", 2 * model.d + 1)
    return z0, check_plan(plan, config, z0.shape[0], z0.dtype)


def solve(
    model: GCF,
    z0: ArrayLike,
    plan: ArrayLike | None = None,
    *,
    config: ControlConfig = ControlConfig(),
    obstacle: Obstacle | None = None,
    optimizer: optax.GradientTransformation | None = None,
) -> tuple[Float[Array, "H D"], Float[Array, ""]]:
    """Optimal controls over one horizon from the latent state `z0`, by shooting.

    Minimises `plan_cost` (subject to `z_{t+1} = step(z_t) + dt · u_t`) with
    `config.iterations` steps of `optimizer` from `plan`, in one compiled call.

    **Arguments:**

    - `model`: a `GCF`.
    - `z0`: the current latent state `(2d+1,)`.
    - `plan`: the initial guess `(horizon, 2d+1)` (warm start: the previous plan shifted by
      one step); default zeros.
    - `config`: a `ControlConfig`.
    - `obstacle`: an `Obstacle`, or None for no obstacle term.
    - `optimizer`: an optax transformation (default `default_optimizer(config)`); create it once
      and reuse it, since it is part of what is compiled.

    **Returns:** `(plan, cost)`: the optimised `(horizon, 2d+1)` controls and their cost.

    ```python
    z0 = model.encode_mean_normalised(x0)
    plan, cost = gcf.control.solve(model, z0, config=gcf.control.ControlConfig(horizon=30))
    ```
    """
    z0, plan = check_problem(model, z0, plan, config, obstacle)
    return _solve_jit(model, z0, plan, config, obstacle, optimizer)
