"""Receding-horizon control: solve, apply the first control, shift the plan, repeat."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optax
from jaxtyping import Array, ArrayLike, Float

from .._checks import Integer, as_int, check_type, check_vector
from .._model import GCF
from .._normaliser import Normaliser
from ._config import ControlConfig
from ._obstacle import Obstacle, check_obstacle
from ._shooting import applied_control, check_plan, check_problem, controlled_step, shoot
from ._uncertainty import uncertainty


class RolloutResult(eqx.Module):
    """A receding-horizon rollout, in normalised units (`steps + 1` states, `steps` controls).

    **Fields:** `times` `(T,)`, `states` `(T, 2d+1)` ambient (ensemble-mean decode),
    `latents` `(T, 2d+1)`, `controls` `(T-1, 2d+1)` (the applied `u_t`), `sigma` `(T,)`
    (the controller's uncertainty along the way, `gcf.control.uncertainty`), `normaliser`.
    `user_states()` / `user_times()` give the user's units.
    """

    times: Float[Array, " T"]
    states: Float[Array, "*batch T D"]
    latents: Float[Array, "*batch T D"]
    controls: Float[Array, "*batch S D"]
    sigma: Float[Array, "*batch T"]
    normaliser: Normaliser

    def user_states(self) -> Array:
        """`states` in the user's units."""
        return self.normaliser.denormalise_state(self.states)

    def user_times(self) -> Array:
        """`times` in the user's units."""
        return self.normaliser.denormalise_time(self.times)

    @property
    def positions(self) -> Array:
        """Normalised positions `(..., T, d)`."""
        return self.states[..., : (self.states.shape[-1] - 1) // 2]


def _advance(model, z, plan, config, obstacle, control, optimizer):
    if control:
        plan = shoot(model, z, plan, config, obstacle, optimizer)
        u = applied_control(plan, model.latent_velocity(z), config)
    else:
        u = jnp.zeros(z.shape, z.dtype)
    z_next = controlled_step(model, z, u, config.dt)
    # Shift the plan: its tail is the next solve's warm start, a zero control appended.
    plan = jnp.concatenate([plan[1:], jnp.zeros_like(plan[:1])], axis=0)
    return z_next, u, plan


_advance_jit = eqx.filter_jit(_advance)


def receding_step(
    model: GCF,
    z: ArrayLike,
    plan: ArrayLike | None = None,
    *,
    config: ControlConfig = ControlConfig(),
    obstacle: Obstacle | None = None,
    optimizer: optax.GradientTransformation | None = None,
) -> tuple[Float[Array, " D"], Float[Array, " D"], Float[Array, "H D"]]:
    """One step of the receding horizon, as `rollout` takes it, in one compiled call:
    solve from `z` warm-started at `plan`, apply the first control, shift the plan.

    **Arguments:** as `solve`; `z` is the current latent state `(2d+1,)`.

    **Returns:** `(z_next, u, plan)`: the next latent state, the applied control and the
    shifted plan (the next step's warm start).

    ```python
    z = model.encode_mean_normalised(x0)
    plan = None
    for _ in range(100):
        z, u, plan = gcf.control.receding_step(model, z, plan, config=config)
    ```
    """
    z, plan = check_problem(model, z, plan, config, obstacle)
    return _advance_jit(model, z, plan, config, obstacle, True, optimizer)


def _rollout_core(model, z0, plan0, steps, config, obstacle, control, optimizer):
    def body(carry, _):
        z, plan = carry
        z_next, u, plan = _advance(model, z, plan, config, obstacle, control, optimizer)
        return (z_next, plan), (z_next, u)

    _, (zs, us) = jax.lax.scan(body, (z0, plan0), None, length=steps)
    zs = jnp.concatenate([z0[None], zs], axis=0)
    xs = jax.vmap(lambda z: jnp.mean(model.decode_normalised(z), axis=0))(zs)
    sigma = jax.vmap(lambda z: uncertainty(model, z, config))(zs)
    return xs, zs, us, sigma


@eqx.filter_jit
def _rollout_jit(model, x0, plan0, steps, config, obstacle, control, optimizer):
    z0 = model.encode_mean_normalised(x0)
    return _rollout_core(model, z0, plan0, steps, config, obstacle, control, optimizer)


@eqx.filter_jit
def _rollout_many(model, x0s, steps, config, obstacle, control, optimizer):
    def one(x0):
        z0 = model.encode_mean_normalised(x0)
        plan0 = jnp.zeros((config.horizon, z0.shape[0]), z0.dtype)
        return _rollout_core(model, z0, plan0, steps, config, obstacle, control, optimizer)

    return jax.vmap(one)(x0s)


def _check_rollout(model, steps, config, obstacle) -> int:
    # The arguments that `rollout` and `rollout_many` share; `steps` as a Python int (static).
    check_type("model", model, GCF, "gcf.GCF")
    check_type("config", config, ControlConfig, "gcf.control.ControlConfig")
    steps = as_int("steps", steps)
    check_obstacle(model, obstacle)
    return steps


def rollout(
    model: GCF,
    x0: ArrayLike,
    steps: Integer,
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
    control `z ← step(z) + dt · u_0` (bounded by `config.u_relative`), and shifts the plan
    (a zero appended). One compiled `lax.scan`. States are decoded with the ensemble mean.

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
    - `normalised`: whether `x0` is in normalised units.

    **Returns:** a `RolloutResult` (normalised units; `.user_states()` for the user's).

    ```python
    result = gcf.control.rollout(model, dataset.states[0][0], 250)
    result.positions        # (251, 2), normalised
    ```
    """
    steps = _check_rollout(model, steps, config, obstacle)
    D = 2 * model.d + 1
    x0 = check_vector(x0, "x0", D)
    if not normalised:
        x0 = model.normaliser.normalise_state(x0)
    plan0 = check_plan(plan, config, D, x0.dtype)
    xs, zs, us, sigma = _rollout_jit(
        model, x0, plan0, steps, config, obstacle, bool(control), optimizer
    )
    times = config.dt * jnp.arange(steps + 1, dtype=xs.dtype)
    return RolloutResult(times, xs, zs, us, sigma, model.normaliser)


def rollout_many(
    model: GCF,
    x0s: ArrayLike,
    steps: Integer,
    *,
    config: ControlConfig = ControlConfig(),
    obstacle: Obstacle | None = None,
    control: bool = True,
    optimizer: optax.GradientTransformation | None = None,
) -> RolloutResult:
    """`rollout` from a batch of normalised starts, vmapped in one compilation.

    **Arguments:** as `rollout`, with `x0s` `(B, 2d+1)` normalised starts (each plan starts
    at zeros).

    **Returns:** a `RolloutResult` whose arrays (but `times`) gain a leading batch axis.

    ```python
    results = gcf.control.rollout_many(model, starts, 250, config=config)
    results.positions       # (B, 251, 2)
    ```
    """
    steps = _check_rollout(model, steps, config, obstacle)
    D = 2 * model.d + 1
    x0s = jnp.asarray(x0s, dtype=jnp.result_type(float))
    if x0s.ndim != 2 or x0s.shape[1] != D:
        raise ValueError(f"`x0s` must have shape (B, {D}), got {x0s.shape}.")
    xs, zs, us, sigma = _rollout_many(model, x0s, steps, config, obstacle, bool(control), optimizer)
    times = config.dt * jnp.arange(steps + 1, dtype=xs.dtype)
    return RolloutResult(times, xs, zs, us, sigma, model.normaliser)
