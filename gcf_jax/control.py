"""Uncertainty- and obstacle-aware control of a GCF's latent flow (paper §5, eqs. 15–19).

Everything here works in the model's **normalised units**: latent states `z` live in the
latent space of the ensemble (the image of normalised ambient states), times and step sizes
`dt` are normalised times (`dataset.times`, `Normaliser.normalise_time`), controls `u` are
latent accelerations (`z_{t+1} = step(z_t) + dt · u_t`, so `u` has latent units per unit of
normalised time). Results carry the normaliser to give positions back in the user's units.

- `solve(model, z0, plan, config=...)`: the optimal control problem of eqs. 18–19 over one
  horizon, by differentiable shooting: `jax.grad` through the controlled latent rollout and
  a fixed number of optax iterations, all inside one `eqx.filter_jit`-ed `fori_loop`.
- `rollout(model, x0, steps, ...)`: receding horizon (solve, apply the first control, shift
  the plan, warm-start the next solve), the whole rollout one jitted `lax.scan`.
- `Obstacle`: a smooth Gaussian-kernel density of encoded obstacle states (eq. 19).
- `generalisation(model, dataset, ...)`: convergence ratios of controlled rollouts from a
  grid of starts (paper Table 6).
- `track(model, x0, steps, safe=..., ...)`: the safe-stop experiment (paper Table 5) in
  simulation: a point mass tracks the GCF reference; the actuator's work spends an energy
  budget, and with `safe=True` the reference follows `H_C` and stops when it is spent.

**The cost.** Per step `t` of the horizon,

    c_t = w_sigma · (σ_z(z_t) - σ_0)_+ + w_obstacle · E_obs(z_t) + w_effort · |u_t|²,

summed over the horizon and multiplied by `dt`. `σ_0 = config.sigma_floor` (default 0, the
paper's cost) is the uncertainty the ensemble has on its own demonstrations
(`uncertainty_floor`): below it the control has nothing to reduce, so on the data the
optimal control is exactly zero instead of chasing the members' residual disagreement.
`σ_z` is `GCF.sigma_z`, the ensemble's latent variance summed over components (paper
eq. 14). Eq. 18 writes `σ_z²`; `GCF.sigma_z` is already a variance (a squared spread), so it
is used as it is: the cost is then quadratic in the members' disagreement, like the effort
term is quadratic in `u`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from . import hamiltonians, metrics
from ._integrate import latent_step
from ._model import GCF
from ._state import merge
from .canonical import Normaliser

__all__ = [
    "ControlConfig",
    "Obstacle",
    "RolloutResult",
    "TrackResult",
    "default_optimizer",
    "generalisation",
    "plan_cost",
    "rollout",
    "rollout_many",
    "single_member",
    "solve",
    "track",
    "uncertainty_floor",
    "with_latent",
]


# ---------------------------------------------------------------------------- configuration


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    """Horizon, optimiser budget and cost weights of the optimal control problem.

    Frozen and hashable: it configures the compiled solver, so runs that share a config
    share one compilation.

    **Fields:**

    - `horizon`: steps `H` of the plan (`u` has shape `(H, 2d+1)`).
    - `dt`: step size, normalised time (LASA Leaf_2: 0.0095 per sample after ×4 downsampling).
    - `iterations`: optax steps per solve (receding horizon: per applied control).
    - `lr`: step of the default optimiser (`default_optimizer`: preconditioned gradient
      descent, `lr = 1` a full fixed-point step; Adam's learning rate if `w_effort = 0`).
    - `w_sigma`, `w_obstacle`, `w_effort`: weights `λ_σ`, `λ_o`, `λ_u` of eq. 18, `>= 0`.
    - `cost_stride`: evaluate `σ_z` (the expensive term: it decodes and re-encodes with every
      member) only at every `cost_stride`-th state of the horizon, weighted by the stride so
      that the sum keeps its scale. The obstacle and effort terms are cheap and use every step.
    - `sigma_floor`: `σ_0 >= 0`; only `σ_z` above it is penalised (`uncertainty_floor`
      measures it on the training data).
    - `u_max`: after every iteration each `u_t` is clipped to norm `u_max`, and a non-finite
      gradient counts as zero: far from the data `σ_z`'s gradient can spike (the decoders
      extrapolate), and one huge step would throw the latent state where the maps overflow.

    ```python
    config = gcf.control.ControlConfig(horizon=30, dt=0.0095, iterations=5, cost_stride=5)
    ```
    """

    horizon: int = 20
    dt: float = 0.0095
    iterations: int = 10
    lr: float = 0.5
    w_sigma: float = 1.0
    w_obstacle: float = 1.0
    w_effort: float = 0.05
    cost_stride: int = 1
    sigma_floor: float = 0.0
    u_max: float = 10.0

    def __post_init__(self):
        for name in ("horizon", "iterations", "cost_stride"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"`{name}` must be an int >= 1, got {v!r}.")
        for name in ("dt", "lr", "u_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"`{name}` must be a finite number > 0, got {v!r}.")
        for name in ("w_sigma", "w_obstacle", "w_effort", "sigma_floor"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"`{name}` must be a finite number >= 0, got {v!r}.")
        if self.cost_stride > self.horizon:
            raise ValueError(
                f"`cost_stride` ({self.cost_stride}) must be at most `horizon` ({self.horizon})."
            )


# ---------------------------------------------------------------------------- obstacles


class Obstacle(eqx.Module):
    """An obstacle in the latent space: a Gaussian-kernel density of encoded states (eq. 19).

    An obstacle is a set of ambient positions `q_o`. Each is paired with momenta and actions
    drawn uniformly from the range seen in the data and encoded by every member, so the
    obstacle blocks every momentum and action there. The energy

        E(z) = log(1 + Σ_i exp(-|z - z_i|² / (2 h²)))

    is smooth (the paper bins the points; kernels keep the gradient), about 0 far from the
    points and growing with their density; the logarithm keeps its gradient from vanishing
    inside a dense cloud. Build one with `Obstacle.from_positions` or `Obstacle.disc`.

    **Fields:** `points` `(M, 2d+1)` latent points, `bandwidth` `h` (latent units),
    `positions` `(P, d)` the ambient positions (normalised units, for plots and distances).
    """

    points: Float[Array, "M D"]
    bandwidth: Float[Array, ""]
    positions: Float[Array, "P d"]

    def energy(self, z: Float[Array, " D"]) -> Float[Array, ""]:
        """`E(z)` at one latent state."""
        r2 = jnp.sum((self.points - z) ** 2, axis=-1)
        return jnp.log1p(jnp.sum(jnp.exp(-0.5 * r2 / self.bandwidth**2)))

    def distance(self, q: ArrayLike) -> Array:
        """Distance from normalised positions `q` (`(..., d)`) to the nearest obstacle position."""
        q = jnp.asarray(q)
        return jnp.min(jnp.linalg.norm(q[..., None, :] - self.positions, axis=-1), axis=-1)

    @classmethod
    def from_positions(
        cls,
        model: GCF,
        positions,  # array-like (P, d); unannotated so a bad one gets our ValueError
        *,
        dataset=None,
        momentum_range: tuple | None = None,
        action_range: tuple | None = None,
        samples: int = 16,
        bandwidth: float | int = 0.05,
        key: PRNGKeyArray,
    ) -> Obstacle:
        """Encode obstacle positions paired with sampled momenta and actions.

        **Arguments:**

        - `model`: the `GCF` whose latent space the obstacle lives in.
        - `positions`: `(P, d)` obstacle positions, normalised units.
        - `dataset`: gives the momentum and action ranges (min and max over its normalised
          states); or give `momentum_range = (low, high)` (each `(d,)` or a scalar) and
          `action_range = (low, high)` directly.
        - `samples`: momentum/action draws per position (`P · samples · N` latent points).
        - `bandwidth`: kernel width `h`, latent units.
        - `key`: a `jax.random` key.

        ```python
        obs = gcf.control.Obstacle.from_positions(model, q_o, dataset=dataset, key=jr.key(0))
        ```
        """
        d = model.d
        q = jnp.asarray(positions, dtype=jnp.result_type(float))
        if q.ndim == 1:
            q = q[None]
        if q.ndim != 2 or q.shape[1] != d or q.shape[0] == 0:
            raise ValueError(
                f"`positions` must have shape (P, {d}) to match the model's d = {d}, "
                f"got {tuple(jnp.shape(positions))}."
            )
        if not isinstance(samples, int) or samples < 1:
            raise ValueError(f"`samples` must be an int >= 1, got {samples!r}.")
        if not (isinstance(bandwidth, (int, float)) and bandwidth > 0):
            raise ValueError(f"`bandwidth` must be a number > 0, got {bandwidth!r}.")
        if dataset is not None:
            if dataset.dim != d:
                raise ValueError(f"`dataset` has d = {dataset.dim}, the model d = {d}.")
            states = np.concatenate(dataset.states)
            lo, hi = states.min(0), states.max(0)
            momentum_range = momentum_range or (lo[d : 2 * d], hi[d : 2 * d])
            action_range = action_range or (lo[2 * d], hi[2 * d])
        if momentum_range is None or action_range is None:
            raise ValueError("give `dataset`, or both `momentum_range` and `action_range`.")
        p_lo, p_hi = (jnp.broadcast_to(jnp.asarray(v, q.dtype), (d,)) for v in momentum_range)
        s_lo, s_hi = (jnp.asarray(v, q.dtype).reshape(()) for v in action_range)
        P = q.shape[0]
        kp, ks = jr.split(key)
        p = jr.uniform(kp, (P, samples, d), q.dtype, p_lo, p_hi)
        s = jr.uniform(ks, (P, samples), q.dtype, s_lo, s_hi)
        x = jax.vmap(jax.vmap(merge, (None, 0, 0)))(q, p, s).reshape(P * samples, 2 * d + 1)
        z = _encode_points(model, x)
        return cls(z.reshape(-1, 2 * d + 1), jnp.asarray(bandwidth, q.dtype), q)

    @classmethod
    def disc(
        cls,
        model: GCF,
        centre,  # array-like (d,); unannotated so a bad one gets our ValueError
        radius: float | int,
        *,
        num: int = 64,
        key: PRNGKeyArray,
        **kwargs,
    ) -> Obstacle:
        """An obstacle filling the disc (ball) of `radius` around `centre` (normalised units):
        `num` positions drawn uniformly in it, then `from_positions(..., **kwargs)`.

        ```python
        obs = gcf.control.Obstacle.disc(model, [0.1, 0.2], 0.05, dataset=dataset, key=key)
        ```
        """
        d = model.d
        c = jnp.asarray(centre, dtype=jnp.result_type(float))
        if c.shape != (d,):
            raise ValueError(
                f"`centre` must have shape ({d},) to match the model's d = {d}, got {c.shape}."
            )
        if not (isinstance(radius, (int, float)) and radius > 0):
            raise ValueError(f"`radius` must be a number > 0, got {radius!r}.")
        kd, kr, kf = jr.split(key, 3)
        direction = jr.normal(kd, (num, d))
        direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
        r = radius * jr.uniform(kr, (num, 1)) ** (1.0 / d)
        return cls.from_positions(model, c + r * direction, key=kf, **kwargs)


@eqx.filter_jit
def _encode_points(model: GCF, x):
    return jax.vmap(model.encode_normalised)(x)


# ---------------------------------------------------------------------------- shooting


def _controlled_step(model: GCF, z, u, dt):
    return latent_step(model.latent, z, model.config.latent_rate * dt) + dt * u


def plan_cost(
    model: GCF,
    z0: Float[Array, " D"],
    plan: Float[Array, "H D"],
    config: ControlConfig,
    obstacle: Obstacle | None = None,
) -> Float[Array, ""]:
    """The cost of eq. 18 of the plan `u = plan` from `z0` (see the module docstring)."""
    dt = config.dt

    def step(z, u):
        z = _controlled_step(model, z, u, dt)
        return z, z

    _, zs = jax.lax.scan(step, z0, plan)
    k = config.cost_stride
    # States z_k, z_2k, ...: σ_z costs 2N map evaluations, the rest is cheap.
    excess = jax.nn.relu(jax.vmap(model.sigma_z)(zs[k - 1 :: k]) - config.sigma_floor)
    sigma = k * jnp.sum(excess)
    cost = config.w_sigma * sigma + config.w_effort * jnp.sum(plan**2)
    if obstacle is not None:
        cost = cost + config.w_obstacle * jnp.sum(jax.vmap(obstacle.energy)(zs))
    return cost * dt


def uncertainty_floor(model: GCF, dataset, *, quantile: float = 0.95) -> float:
    """The `quantile` of `σ_z` over the encoded training states (normalised units): the
    ensemble's disagreement on its own demonstrations, a `ControlConfig.sigma_floor`.

    ```python
    config = gcf.control.ControlConfig(sigma_floor=gcf.control.uncertainty_floor(model, data))
    ```
    """
    _check_model(model)
    if not 0.0 <= quantile <= 1.0:
        raise ValueError(f"`quantile` must be in [0, 1], got {quantile!r}.")
    states = jnp.asarray(np.concatenate(dataset.states))
    if states.shape[-1] != 2 * model.d + 1:
        raise ValueError(
            f"`dataset` has states of width {states.shape[-1]}, the model needs {2 * model.d + 1}."
        )
    sigma = _sigma_on_states(model, states)
    return float(np.quantile(np.asarray(sigma), quantile))


@eqx.filter_jit
def _sigma_on_states(model: GCF, states):
    z = jax.vmap(lambda x: _encode_mean(model, x))(states)
    return jax.vmap(model.sigma_z)(z)


def default_optimizer(config: ControlConfig) -> optax.GradientTransformation:
    """Gradient descent preconditioned by the curvature of the effort term.

    The step `u ← u - lr · g / (2 λ_u dt)` is, for `lr = 1`, the exact minimiser of the
    effort term given the rest of the gradient: a fixed-point iteration
    `u = -(λ_σ / 2λ_u) · dt · Σ_{t>s} (∂z_t/∂u_s)ᵀ ∇σ_z(z_t)` (plus the obstacle term), so the
    control scales with the uncertainty's gradient and vanishes where `σ_z` is flat. Adam
    (the brief's first choice) normalises the gradient's scale away and moves `u` by about
    `lr` per iteration even where `σ_z ≈ 0`; pass `optimizer=optax.adam(...)` to use it.
    With `w_effort = 0` there is no curvature to precondition by, and Adam(`lr`) is used.
    """
    if config.w_effort == 0:
        return optax.adam(config.lr)
    return optax.sgd(config.lr / (2.0 * config.w_effort * config.dt))


def _default_optimizer(config: ControlConfig, optimizer):
    return default_optimizer(config) if optimizer is None else optimizer


def _solve(model, z0, plan, config, obstacle, optimizer):
    # Extra-args support lets line-search optimisers (optax.lbfgs) see the cost itself.
    opt = optax.with_extra_args_support(_default_optimizer(config, optimizer))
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
        norm = jnp.linalg.norm(u, axis=-1, keepdims=True)
        u = u * jnp.minimum(1.0, config.u_max / jnp.maximum(norm, 1e-12))
        return u, state

    plan, _ = jax.lax.fori_loop(0, config.iterations, iteration, (plan, opt.init(plan)))
    return plan


@eqx.filter_jit
def _solve_jit(model, z0, plan, config, obstacle, optimizer):
    plan = _solve(model, z0, plan, config, obstacle, optimizer)
    return plan, plan_cost(model, z0, plan, config, obstacle)


def _check_model(model):
    if not isinstance(model, GCF):
        raise ValueError(f"`model` must be a gcf.GCF, got {type(model).__name__}.")


def _check_obstacle(model: GCF, obstacle):
    if obstacle is None:
        return
    if not isinstance(obstacle, Obstacle):
        raise ValueError(f"`obstacle` must be a gcf.control.Obstacle or None, got {type(obstacle).__name__}.")
    D = 2 * model.d + 1
    if obstacle.points.ndim != 2 or obstacle.points.shape[1] != D:
        raise ValueError(
            f"`obstacle` has latent points of shape {obstacle.points.shape}; the model's "
            f"states have {D} components (d = {model.d})."
        )


def _check_vector(v, name, D):
    v = jnp.asarray(v, dtype=jnp.result_type(float))
    if v.shape != (D,):
        raise ValueError(f"`{name}` must have shape ({D},) (a state (q, p, s)), got {v.shape}.")
    return v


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

    Minimises `plan_cost` (eq. 18 subject to `z_{t+1} = step(z_t) + dt · u_t`) with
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
    z0 = model.encode_normalised(x0).mean(0)
    plan, cost = gcf.control.solve(model, z0, config=gcf.control.ControlConfig(horizon=30))
    ```
    """
    _check_model(model)
    if not isinstance(config, ControlConfig):
        raise ValueError(f"`config` must be a ControlConfig, got {type(config).__name__}.")
    _check_obstacle(model, obstacle)
    D = 2 * model.d + 1
    z0 = _check_vector(z0, "z0", D)
    if plan is None:
        plan = jnp.zeros((config.horizon, D), z0.dtype)
    plan = jnp.asarray(plan, z0.dtype)
    if plan.shape != (config.horizon, D):
        raise ValueError(
            f"`plan` must have shape (horizon, 2d+1) = ({config.horizon}, {D}), got {plan.shape}."
        )
    return _solve_jit(model, z0, plan, config, obstacle, optimizer)


# ---------------------------------------------------------------------------- receding horizon


class RolloutResult(eqx.Module):
    """A receding-horizon rollout, in normalised units (`steps + 1` states, `steps` controls).

    **Fields:** `times` `(T,)`, `states` `(T, 2d+1)` ambient (ensemble-mean decode),
    `latents` `(T, 2d+1)`, `controls` `(T-1, 2d+1)` (the applied `u_t`), `sigma` `(T,)`
    (`σ_z` along the way), `normaliser`. `user_states()` / `user_times()` give the user's units.
    """

    times: Float[Array, " T"]
    states: Float[Array, "*batch T D"]
    latents: Float[Array, "*batch T D"]
    controls: Float[Array, "*batch S D"]
    sigma: Float[Array, "*batch T"]
    normaliser: Normaliser

    def user_states(self) -> Array:
        return self.normaliser.denormalise_state(self.states)

    def user_times(self) -> Array:
        return self.normaliser.denormalise_time(self.times)

    @property
    def positions(self) -> Array:
        """Normalised positions `(..., T, d)`."""
        return self.states[..., : (self.states.shape[-1] - 1) // 2]


def _rollout_core(model, z0, plan0, steps, config, obstacle, control, optimizer):
    D = z0.shape[0]

    def body(carry, _):
        z, plan = carry
        if control:
            plan = _solve(model, z, plan, config, obstacle, optimizer)
            u = plan[0]
        else:
            u = jnp.zeros((D,), z.dtype)
        z_next = _controlled_step(model, z, u, config.dt)
        # Shift the plan: its tail is the next solve's warm start, a zero control appended.
        plan = jnp.concatenate([plan[1:], jnp.zeros_like(plan[:1])], axis=0)
        return (z_next, plan), (z_next, u)

    _, (zs, us) = jax.lax.scan(body, (z0, plan0), None, length=steps)
    zs = jnp.concatenate([z0[None], zs], axis=0)
    xs = jax.vmap(lambda z: jnp.mean(model.decode_normalised(z), axis=0))(zs)
    sigma = jax.vmap(model.sigma_z)(zs)
    return xs, zs, us, sigma


def _encode_mean(model, x0):
    return jnp.mean(model.encode_normalised(x0), axis=0)


@eqx.filter_jit
def _rollout_jit(model, x0, plan0, steps, config, obstacle, control, optimizer):
    z0 = _encode_mean(model, x0)
    return _rollout_core(model, z0, plan0, steps, config, obstacle, control, optimizer)


@eqx.filter_jit
def _rollout_many(model, x0s, steps, config, obstacle, control, optimizer):
    def one(x0):
        z0 = _encode_mean(model, x0)
        plan0 = jnp.zeros((config.horizon, z0.shape[0]), z0.dtype)
        return _rollout_core(model, z0, plan0, steps, config, obstacle, control, optimizer)

    return jax.vmap(one)(x0s)


def _check_steps(steps):
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"`steps` must be an int >= 1, got {steps!r}.")


def rollout(
    model: GCF,
    x0: ArrayLike,
    steps: int,
    *,
    config: ControlConfig = ControlConfig(),
    obstacle: Obstacle | None = None,
    control: bool = True,
    plan: ArrayLike | None = None,
    optimizer: optax.GradientTransformation | None = None,
    normalised: bool = True,
) -> RolloutResult:
    """Receding-horizon control of the model's latent flow from the ambient state `x0`.

    Encodes `x0` (mean over members); at each of `steps` steps solves the control problem
    (`solve`) warm-started from the previous plan shifted by one step, applies its first
    control `z ← step(z) + dt · u_0`, and shifts the plan (a zero appended). One compiled
    `lax.scan`. States are decoded with the ensemble mean.

    **Arguments:**

    - `model`: a `GCF`.
    - `x0`: the start `(q, p, s)`, `(2d+1,)`; normalised units, or the user's with
      `normalised=False`.
    - `steps`: number of controlled steps of size `config.dt` (normalised time).
    - `config`: a `ControlConfig`.
    - `obstacle`: an `Obstacle` to avoid, or None.
    - `control`: False gives the uncontrolled latent flow with the same stepping (`u = 0`).
    - `plan`: initial plan `(horizon, 2d+1)` (default zeros).
    - `optimizer`: an optax transformation (default `default_optimizer(config)`).

    **Returns:** a `RolloutResult` (normalised units; `.user_states()` for the user's).

    ```python
    result = gcf.control.rollout(model, dataset.states[0][0], 250)
    result.positions        # (251, 2), normalised
    ```
    """
    _check_model(model)
    if not isinstance(config, ControlConfig):
        raise ValueError(f"`config` must be a ControlConfig, got {type(config).__name__}.")
    _check_steps(steps)
    _check_obstacle(model, obstacle)
    D = 2 * model.d + 1
    x0 = _check_vector(x0, "x0", D)
    if not normalised:
        x0 = model.normaliser.normalise_state(x0)
    plan0 = jnp.zeros((config.horizon, D), x0.dtype) if plan is None else jnp.asarray(plan, x0.dtype)
    if plan0.shape != (config.horizon, D):
        raise ValueError(f"`plan` must have shape ({config.horizon}, {D}), got {plan0.shape}.")
    xs, zs, us, sigma = _rollout_jit(
        model, x0, plan0, steps, config, obstacle, bool(control), optimizer
    )
    times = config.dt * jnp.arange(steps + 1, dtype=xs.dtype)
    return RolloutResult(times, xs, zs, us, sigma, model.normaliser)


def rollout_many(
    model: GCF,
    x0s: ArrayLike,
    steps: int,
    *,
    config: ControlConfig = ControlConfig(),
    obstacle: Obstacle | None = None,
    control: bool = True,
    optimizer: optax.GradientTransformation | None = None,
) -> RolloutResult:
    """`rollout` from a batch of normalised starts `(B, 2d+1)` (vmapped, one compilation);
    the result's arrays gain a leading batch axis."""
    _check_model(model)
    _check_steps(steps)
    _check_obstacle(model, obstacle)
    D = 2 * model.d + 1
    x0s = jnp.asarray(x0s, dtype=jnp.result_type(float))
    if x0s.ndim != 2 or x0s.shape[1] != D:
        raise ValueError(f"`x0s` must have shape (B, {D}), got {x0s.shape}.")
    xs, zs, us, sigma = _rollout_many(model, x0s, steps, config, obstacle, bool(control), optimizer)
    times = config.dt * jnp.arange(steps + 1, dtype=xs.dtype)
    return RolloutResult(times, xs, zs, us, sigma, model.normaliser)


# ---------------------------------------------------------------------------- generalisation


def single_member(model: GCF, n: int = 0) -> GCF:
    """A one-member `GCF` made of member `n` of `model` (same latent and normaliser).

    With one member `σ_z ≡ 0`, so the uncertainty term of the control vanishes: the
    ablation point of paper Table 6.
    """
    _check_model(model)
    member = model.member(n)
    cfg = dataclasses.asdict(model.config)
    d = cfg.pop("d")
    cfg["ensemble"] = 1
    like = GCF(d, normaliser=model.normaliser, key=jr.key(0), **cfg)
    maps = jax.tree.map(lambda a: a[None] if eqx.is_array(a) else a, member)
    return eqx.tree_at(lambda m: m.maps, like, maps)


def generalisation(
    model: GCF,
    dataset,
    *,
    grid: int = 10,
    margin: float = 0.1,
    steps: int | None = None,
    config: ControlConfig = ControlConfig(),
    control: bool = True,
    eps: float = 0.02,
    batch: int = 25,
) -> dict:
    """Convergence ratios of rollouts from a grid of starts (paper Table 6).

    Starts on a `grid × grid` grid over the data's bounding box enlarged by `margin`
    (`p = 0`, `s = 0`; `gcf_jax._evaluate.grid_starts`); each rollout runs `steps` steps
    (default: 1.5 × the longest demonstration) and scores `gcf.metrics.convergence_ratio`
    with `eps` on normalised positions against `dataset.positions`.

    **Returns:** a JSON-ready dict: `ratios` (one per start), `mean`, `std`, `starts`,
    `control`, `ensemble`, `diverged` (rollouts that decode to non-finite states, scored 0)
    and `positions` (the rollouts, a nested list, for plots).

    ```python
    ratios = gcf.control.generalisation(model, dataset, grid=10)["ratios"]
    ```
    """
    from ._evaluate import grid_starts

    _check_model(model)
    starts = grid_starts(dataset, n=grid, margin=margin)
    if steps is None:
        duration = max(float(t[-1] - t[0]) for t in dataset.times)
        steps = int(math.ceil(1.5 * duration / config.dt))
    _check_steps(steps)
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


# ---------------------------------------------------------------------------- safe stop


def with_latent(model: GCF, latent: Callable | str) -> GCF:
    """`model` with its latent Hamiltonian replaced (same contactomorphisms and normaliser).

    A `latent_damping` other than 1 belongs to the damped latent: for any other latent it
    is dropped (the safe `H_C` has no damping parameter).

    ```python
    safe_twin = gcf.control.with_latent(model, gcf.hamiltonians.safe)
    ```
    """
    _check_model(model)
    cfg = dataclasses.asdict(model.config)
    d = cfg.pop("d")
    cfg["latent"] = latent
    if latent not in ("damped", hamiltonians.damped):
        cfg["latent_damping"] = 1.0
    like = GCF(d, normaliser=model.normaliser, key=jr.key(0), **cfg)
    return eqx.tree_at(lambda m: m.maps, like, model.maps)


class TrackResult(eqx.Module):
    """A simulated tracking run (normalised units), `steps + 1` samples.

    **Fields:** `times`; `positions` and `velocities` of the mass `(T, d)`; `forces` `(T, d)`,
    the actuator's (PD) force; `reference` `(T, d)`, the GCF reference positions; `latents`
    `(T, 2d+1)`, the reference's latent states; `budget` `(T,)`, the fraction of the energy
    budget left, `b = max(1 - W⁺/budget, 0)`; `spent` `(T,)`, the actuator's cumulative
    positive work `W⁺`. `work()` is `gcf.metrics.work(positions, forces)`, the actuator's
    (signed) work.
    """

    times: Float[Array, " T"]
    positions: Float[Array, "T d"]
    velocities: Float[Array, "T d"]
    forces: Float[Array, "T d"]
    reference: Float[Array, "T d"]
    latents: Float[Array, "T D"]
    budget: Float[Array, " T"]
    spent: Float[Array, " T"]

    def work(self) -> float:
        return metrics.work(np.asarray(self.positions), np.asarray(self.forces))


@eqx.filter_jit
def _track_jit(model, z0, steps, dt, load, drag, budget, safe, kp, kd):
    d = model.d
    ref = lambda z: jnp.mean(model.decode_normalised(z), axis=0)[:d]
    q0 = ref(z0)
    zero = jnp.zeros((), q0.dtype)

    def left(spent):
        # The fraction of the budget left after spending `spent`.
        return jnp.ones_like(spent) if budget is None else jnp.maximum(1.0 - spent / budget, 0.0)

    def body(carry, _):
        q, v, z, q_ref, spent = carry
        # H_C = s² H_B with the budget in its own coordinate b: the flow of b² H is H's flow
        # with time slowed by b², so the reference stays on the trained latent orbit.
        rate = model.config.latent_rate * (left(spent) ** 2 if safe else 1.0)
        z_next = latent_step(model.latent, z, rate * dt)
        q_ref_next = ref(z_next)
        v_ref = (q_ref_next - q_ref) / dt
        f = kp * (q_ref_next - q) + kd * (v_ref - v)
        speed = jnp.linalg.norm(v)
        # Coulomb drag smoothed near rest, so a mass at rest feels no force.
        resist = -load * v - drag * jnp.tanh(speed / 1e-3) * v / jnp.maximum(speed, 1e-9)
        # Semi-implicit Euler of a unit mass: stable for stiff PD gains at small dt.
        v_new = v + dt * (f + resist)
        q_new = q + dt * v_new
        spent = spent + jnp.maximum(jnp.dot(f, q_new - q), 0.0)
        out = (q_new, v_new, f, q_ref_next, z_next, spent)
        return (q_new, v_new, z_next, q_ref_next, spent), out

    v0 = jnp.zeros((d,), q0.dtype)
    init = (q0, v0, z0, q0, zero)
    _, (qs, vs, fs, refs, zs, spent) = jax.lax.scan(body, init, None, length=steps)
    cat = lambda a, b: jnp.concatenate([a[None], b], axis=0)
    spent = cat(zero, spent)
    return cat(q0, qs), cat(v0, vs), cat(fs[0], fs), cat(q0, refs), cat(z0, zs), left(spent), spent


def track(
    model: GCF,
    x0: ArrayLike,
    steps: int,
    *,
    safe: bool = False,
    dt: float = 0.0095,
    load: float = 0.0,
    drag: float = 0.0,
    budget: float | None = 1.0,
    kp: float = 400.0,
    kd: float = 40.0,
) -> TrackResult:
    """Simulate a unit point mass tracking the GCF reference while the actuator's work
    spends an energy budget; with `safe=True` the reference obeys the safe Hamiltonian
    H_C and stops when the budget is spent (the safe stop of paper Table 5).

    The simplest honest version of the paper's loaded robot, in normalised units:

    1. **Reference.** The model's latent flow from `z_0 = mean_n phi_n(x0)`, one
       `latent_step` per sample, decoded with the ensemble mean: `q_ref(t)`.
    2. **Plant.** A unit mass `q̈ = f + f_load` follows it with the PD force
       `f = kp (q_ref - q) + kd (q̇_ref - q̇)` (`q̇_ref` by finite differences). The load
       resists motion: `f_load = -load · q̇ - drag · q̇/|q̇|` (viscous and constant drag).
       Semi-implicit Euler with step `dt`.
    3. **Energy budget.** The actuator's positive work `W⁺ = Σ max(f · Δq, 0)` (energy it
       spends; braking is not recovered) leaves the fraction `b = max(1 - W⁺/budget, 0)`.
    4. **Safe latent.** `H_C = (½|p|² + ½|q|² + s) s² = s² H_B`: the damped Hamiltonian
       with the conformal factor `s²`, whose flow halts where the budget `s` is spent. A
       trained contactomorphism decodes the latent `s` into positions, so rewriting it
       with the budget would move the reference. The budget therefore gets its own
       coordinate `b`, driven by the plant: the reference follows `b² H` for the model's
       latent `H`. With `b` outside the contact manifold, the contact vector field of
       `b² H` is `b²` times that of `H`: the reference runs along the trained latent
       orbit, slows as the budget runs low, and stops where it is spent. With
       `safe=False` (H_B) it runs to the goal whatever it costs.

    Under load the actuator does more work per unit of path, so H_B completes the task with
    more work and H_C stops early once `budget` is spent. Unloaded, a budget above the
    task's cost lets both finish.

    **Arguments:**

    - `model`: a `GCF`; its latent flow is the reference.
    - `x0`: start `(2d+1,)`, normalised units; the reference starts at its encoding.
    - `steps`, `dt`: number and size (normalised time) of simulation steps.
    - `safe`: weight the latent flow by `b²` (H_C), or not (H_B).
    - `load`, `drag`: viscous and constant resisting loads (`>= 0`).
    - `budget`: the actuator's positive work (normalised units) that the budget allows;
      `None` for no budget (`b = 1` throughout).
    - `kp`, `kd`: PD gains.

    **Returns:** a `TrackResult`; `.work()` is the actuator's work (`gcf.metrics.work`).

    ```python
    loaded = gcf.control.track(model, x0, 400, safe=True, drag=0.5, budget=0.5)
    loaded.work(), loaded.positions[-1]
    ```
    """
    _check_model(model)
    _check_steps(steps)
    for name, v in (("dt", dt), ("kp", kp), ("kd", kd)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"`{name}` must be a finite number > 0, got {v!r}.")
    for name, v in (("load", load), ("drag", drag)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"`{name}` must be a finite number >= 0, got {v!r}.")
    finite = isinstance(budget, (int, float)) and math.isfinite(budget)
    if budget is not None and not (finite and budget > 0):
        raise ValueError(f"`budget` must be a finite number > 0 or None, got {budget!r}.")
    if not isinstance(safe, bool):
        raise ValueError(f"`safe` must be a bool, got {safe!r}.")
    if safe and budget is None:
        raise ValueError("`safe=True` needs a `budget` (a number > 0), got None.")
    x0 = _check_vector(x0, "x0", 2 * model.d + 1)
    z0 = _encode_mean(model, x0)
    # Loads, gains and budget are traced: a sweep over them shares one compilation.
    arr = lambda v: jnp.asarray(v, z0.dtype)
    qs, vs, fs, refs, zs, bs, spent = _track_jit(
        model, z0, steps, float(dt), arr(load), arr(drag),
        None if budget is None else arr(budget), safe, arr(kp), arr(kd),
    )
    times = dt * jnp.arange(steps + 1, dtype=qs.dtype)
    return TrackResult(times, qs, vs, fs, refs, zs, bs, spent)
