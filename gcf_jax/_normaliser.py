"""The data normaliser: the map between the user's units and the model's units."""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._state import merge, state_dim


class Normaliser(eqx.Module):
    """Maps data between the user's units and the normalised units the model works in.

    Positions are scaled by `pos_scale` (never shifted, so the goal stays at the origin) and
    time by `time_scale`: `q' = a q`, `t' = k t`. Velocities and unit-mass momenta therefore
    scale by `a / k` and the action `s` (units of `p·q`) by `a² / k`. Under this map the
    contact form `ds - p·dq` is multiplied by the constant `a² / k`, so contact dynamics in
    one set of units are contact dynamics in the other.

    `Normaliser.fit` picks `a` so that all positions lie in `[-0.5, 0.5]` (one scale for all
    components, jointly over the demonstrations) and `k` so that all velocities lie in
    `[-1, 1]`.

    **Arguments:**

    - `pos_scale`: `a > 0`.
    - `time_scale`: `k > 0`.

    ```python
    norm = Normaliser.fit(positions, velocities)
    x_n = norm.normalise_state(x)      # user units -> model units
    x = norm.denormalise_state(x_n)    # exact inverse
    ```
    """

    pos_scale: Float[Array, ""]
    time_scale: Float[Array, ""]

    def __init__(self, pos_scale: ArrayLike = 1.0, time_scale: ArrayLike = 1.0):
        self.pos_scale = jnp.asarray(pos_scale, dtype=jnp.result_type(float))
        self.time_scale = jnp.asarray(time_scale, dtype=jnp.result_type(float))

    def __check_init__(self):
        for name in ("pos_scale", "time_scale"):
            value = getattr(self, name)
            if not isinstance(value, jnp.ndarray) or value.shape != ():
                continue
            try:
                ok = bool(value > 0) and bool(jnp.isfinite(value))
            except Exception:  # traced inside a transformation: nothing to check now
                continue
            if not ok:
                raise ValueError(f"`{name}` must be finite and > 0, got {value}.")

    @classmethod
    def fit(
        cls,
        positions: Sequence[ArrayLike],
        velocities: Sequence[ArrayLike],
        *,
        pos_range: float = 0.5,
        vel_range: float = 1.0,
    ) -> Normaliser:
        """Choose the scales from the demonstrations (lists of `(T_i, d)` arrays)."""
        if len(positions) == 0 or len(positions) != len(velocities):
            raise ValueError(
                "`positions` and `velocities` must be non-empty lists of the same length, got "
                f"{len(positions)} and {len(velocities)}."
            )
        qmax = max(float(np.max(np.abs(np.asarray(q)))) for q in positions)
        vmax = max(float(np.max(np.abs(np.asarray(v)))) for v in velocities)
        if not (qmax > 0 and np.isfinite(qmax)):
            raise ValueError(f"`positions` must be finite and not all zero, max |q| = {qmax}.")
        if not (vmax > 0 and np.isfinite(vmax)):
            raise ValueError(f"`velocities` must be finite and not all zero, max |v| = {vmax}.")
        # Storing the scales in the default float dtype rounds them; step them by one ulp
        # where that rounding would put the extreme sample just outside its range, so the
        # normalised data lie in [-pos_range, pos_range] and [-vel_range, vel_range] exactly.
        dtype = np.dtype(jnp.result_type(float))

        def extreme(norm: Normaliser, transform: str, arrays) -> float:
            return max(float(jnp.max(jnp.abs(getattr(norm, transform)(x)))) for x in arrays)

        a = np.asarray(pos_range / qmax, dtype=dtype)
        for _ in range(8):
            if extreme(cls(a, 1.0), "normalise_positions", positions) <= pos_range:
                break
            a = np.nextafter(a, dtype.type(0))
        # v' = a v / k: pick k so that max |v'| = vel_range.
        k = np.asarray(float(a) * vmax / vel_range, dtype=dtype)
        for _ in range(8):
            if extreme(cls(a, k), "normalise_velocities", velocities) <= vel_range:
                break
            k = np.nextafter(k, dtype.type(np.inf))
        return cls(a, k)

    # Scale factors of each quantity.
    @property
    def velocity_scale(self) -> Array:
        return self.pos_scale / self.time_scale

    @property
    def action_scale(self) -> Array:
        return self.pos_scale**2 / self.time_scale

    def normalise_time(self, t: ArrayLike) -> Array:
        return jnp.asarray(t) * self.time_scale

    def denormalise_time(self, t: ArrayLike) -> Array:
        return jnp.asarray(t) / self.time_scale

    def normalise_positions(self, q: ArrayLike) -> Array:
        return jnp.asarray(q) * self.pos_scale

    def denormalise_positions(self, q: ArrayLike) -> Array:
        return jnp.asarray(q) / self.pos_scale

    def normalise_velocities(self, v: ArrayLike) -> Array:
        return jnp.asarray(v) * self.velocity_scale

    def denormalise_velocities(self, v: ArrayLike) -> Array:
        return jnp.asarray(v) / self.velocity_scale

    def _state_scales(self, n: int) -> Array:
        d = state_dim(n, name="x")
        ones = jnp.ones((d,), dtype=self.pos_scale.dtype)
        return merge(ones * self.pos_scale, ones * self.velocity_scale, self.action_scale)

    def normalise_state(self, x: Float[ArrayLike, "*batch D"]) -> Float[Array, "*batch D"]:
        """Canonical state(s) `(q, p, s)` (any leading axes) in user units -> model units."""
        x = jnp.asarray(x)
        return x * self._state_scales(x.shape[-1])

    def denormalise_state(self, x: Float[ArrayLike, "*batch D"]) -> Float[Array, "*batch D"]:
        """Exact inverse of `normalise_state`."""
        x = jnp.asarray(x)
        return x / self._state_scales(x.shape[-1])
