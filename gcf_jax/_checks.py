"""The one set of argument validators: every public boundary checks its inputs with these.

Messages name the argument, show the value and say what was expected:
``ValueError("`steps` must be an int >= 1, got 0.")``. Checks on traced values go through
`eqx.error_if` (`check_finite`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from ._state import state_dim


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_count(**kwargs) -> None:
    """Each keyword must be an `int >= 1` (not a bool)."""
    for name, value in kwargs.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"`{name}` must be an int >= 1, got {value!r}.")


def check_positive(**kwargs) -> None:
    """Each keyword must be a finite number `> 0`."""
    for name, value in kwargs.items():
        if not (_is_number(value) and math.isfinite(value) and value > 0):
            raise ValueError(f"`{name}` must be a finite number > 0, got {value!r}.")


def check_nonnegative(**kwargs) -> None:
    """Each keyword must be a finite number `>= 0`."""
    for name, value in kwargs.items():
        if not (_is_number(value) and math.isfinite(value) and value >= 0):
            raise ValueError(f"`{name}` must be a finite number >= 0, got {value!r}.")


def check_choice(name: str, value, choices: Iterable) -> None:
    """`value` must be one of `choices`."""
    choices = tuple(choices)
    if value not in choices:
        raise ValueError(f"`{name}` must be one of {choices}, got {value!r}.")


def check_type(name: str, value, cls: type, what: str) -> None:
    """`value` must be an instance of `cls` (`what` names it for the user, e.g. `gcf.GCF`)."""
    if not isinstance(value, cls):
        raise ValueError(f"`{name}` must be a {what}, got {type(value).__name__}.")


def check_state(x, *, name: str = "x", d: int | None = None) -> Array:
    """One state: a 1-D inexact array of odd length `2d+1` (and of the given `d`)."""
    x = jnp.asarray(x)
    if x.ndim != 1:
        raise ValueError(f"`{name}` must be one state of shape (2d+1,), got shape {x.shape}.")
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        raise ValueError(
            f"`{name}` must have a floating dtype (float32 or float64), got {x.dtype}."
        )
    got = state_dim(x.shape[0], name=name)
    if d is not None and got != d:
        raise ValueError(
            f"`{name}` must have shape ({2 * d + 1},) for d = {d}, got shape {x.shape}."
        )
    return x


def check_vector(v, name: str, size: int) -> Array:
    """A float array of shape `(size,)` (e.g. a state given as a list)."""
    v = jnp.asarray(v, dtype=jnp.result_type(float))
    if v.shape != (size,):
        raise ValueError(f"`{name}` must have shape ({size},) (a state (q, p, s)), got {v.shape}.")
    return v


def check_finite(x: Array, *, name: str = "x") -> Array:
    """Raise at run time (through `eqx.error_if`) when `x` holds a NaN or an infinity."""
    return eqx.error_if(x, ~jnp.all(jnp.isfinite(x)), f"`{name}` contains NaN or inf.")
