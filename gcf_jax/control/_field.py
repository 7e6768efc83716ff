"""The controlled field: the uncertainty-aware control as a vector field of the state, for a
controller that calls the skill at its own rate instead of rolling it out."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._checks import check_type
from .._model import GCF
from ._config import ControlConfig
from ._obstacle import Obstacle, check_obstacle
from ._shooting import applied_control, shoot


def controlled_field_normalised(
    model: GCF,
    x: Float[Array, " D"],
    config: ControlConfig,
    obstacle: Obstacle | None = None,
    optimizer=None,
) -> Float[Array, " D"]:
    """`dx/dt` at the normalised state `x` under the uncertainty-aware control: the plan of
    `config.horizon` controls is solved from `x`'s latent image (from zeros, with
    `config.iterations` optimiser steps: the field has no memory of an earlier plan), and its
    first control `u_0` (`applied_control`: bounded by `config.u_relative`) is added to the
    latent field before the push-forward through the maps, as `rollout` applies it over one
    step. Unchecked, for compiled code
    (`GCF.vector_field(x, control=config)` is the checked, user-unit call).

    **Arguments:**

    - `model`: a `GCF`.
    - `x`: a normalised canonical state `(2d+1,)`.
    - `config`: a `ControlConfig`.
    - `obstacle`: an `Obstacle`, or None.
    - `optimizer`: an optax transformation, or None for `default_optimizer(config)`.

    **Returns:** `dx/dt` `(2d+1,)`, normalised units and time.

    ```python
    xdot = gcf.control.controlled_field_normalised(model, x, gcf.control.ControlConfig())
    ```
    """
    z = model.encode_mean_normalised(x)
    plan = shoot(model, z, jnp.zeros((config.horizon, z.shape[0]), z.dtype), config, obstacle, optimizer)
    flow = model.latent_velocity(z)
    return model.pushforward_normalised(z, flow + applied_control(plan, flow, config))


def check_field_control(model: GCF, config, obstacle) -> None:
    """The checks of `GCF.vector_field(x, control=config, obstacle=obstacle)`."""
    check_type("model", model, GCF, "gcf.GCF")
    check_type("control", config, ControlConfig, "gcf.control.ControlConfig")
    check_obstacle(model, obstacle)
