"""The latent contact Hamiltonians of GCF (paper eq. 7): final modules of one state.

- `harmonic = Harmonic()`: `H_A = ½|p|² + ½|q|²`, periodic orbits, `H` conserved.
- `damped = Damped()`: `H_B = ½|p|² + ½|q|² + s`, every orbit converges to the attractor `0`.
  `Damped(gamma)` is the damped family `½|p|² + ½|q|² + γ s`.
- `safe = Safe()`: `H_C = (½|p|² + ½|q|² + s) s²`, the flow stops where `s` reaches 0.

Along any contact flow `dH/dt = -H dH/ds`, so `H(t) = H(0) exp(-∫ dH/ds dt)`.

Each Hamiltonian says whether it splits exactly: `AbstractSplitHamiltonian`s are
`½|p|² + U(q, s)` with a closed-form contact flow of `U` (`potential_flow`), which gives
`gcf.splitting_step` its exact, contact-preserving Strang step. Any other callable of one
state is a Hamiltonian too (`gcf.integrate` with an adaptive solver, `gcf.rk4_step`).
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._checks import check_positive
from ._state import merge, split


def _oscillator_energy(x: Float[Array, " D"]) -> Float[Array, ""]:
    q, p, _ = split(x)
    return 0.5 * jnp.sum(p**2) + 0.5 * jnp.sum(q**2)


class AbstractHamiltonian(eqx.Module):
    """A latent contact Hamiltonian `H(x)` of one state `x = (q, p, s)`.

    `name` identifies the family in saved models (`gcf.save`); `params()` gives the
    keyword arguments that rebuild it with `get(name, **params)`.
    """

    name: ClassVar[str]

    @abc.abstractmethod
    def __call__(self, x: Float[Array, " D"]) -> Float[Array, ""]:
        """The Hamiltonian's value at one state."""

    def params(self) -> dict:
        return {}


class AbstractSplitHamiltonian(AbstractHamiltonian):
    """`H = ½|p|² + U(q, s)` where the contact flow of `U` is known in closed form."""

    @abc.abstractmethod
    def potential_flow(self, x: Float[Array, " D"], t) -> Float[Array, " D"]:
        """The exact time-`t` contact flow of `U` from `x`."""


def kinetic_flow(x: Float[Array, " D"], t) -> Float[Array, " D"]:
    """Exact time-`t` contact flow of `T = ½|p|²`: `q` moves with `p`, `s` gains `t·½|p|²`."""
    q, p, s = split(x)
    return merge(q + t * p, p, s + 0.5 * t * jnp.sum(p**2))


class Harmonic(AbstractSplitHamiltonian):
    """`H_A(q, p, s) = ½|p|² + ½|q|²`: periodic orbits.

    ```python
    gcf.integrate(gcf.hamiltonians.harmonic, x0, ts)
    ```
    """

    name: ClassVar[str] = "harmonic"

    def __call__(self, x: Float[Array, " D"]) -> Float[Array, ""]:
        return _oscillator_energy(x)

    def potential_flow(self, x, t):
        # U = ½|q|²: q fixed, p pushed back, s loses t·U.
        q, p, s = split(x)
        return merge(q, p - t * q, s - 0.5 * t * jnp.sum(q**2))


class Damped(AbstractSplitHamiltonian):
    """`H(q, p, s) = ½|p|² + ½|q|² + γ s`: the damped oscillator (`γ = 1`: the paper's `H_B`).

    The `γ s` term gives `dH/ds = γ`, so `H(t) = H(0) e^{-γ t}`. Near the attractor the flow
    is `q'' + γ q' + q = 0`, damping ratio `γ/2`. A contactomorphism conjugates flows without
    changing time, so it cannot change the eigenvalues of the linearisation at the
    attractor: `γ` (with a time rate) sets how a learned system approaches its goal — `γ = 1`
    spirals in, `γ = 2` approaches without overshoot, as handwriting does.

    **Arguments:**

    - `gamma`: the damping `γ > 0` (default 1).

    ```python
    gcf.integrate(gcf.hamiltonians.Damped(2.0), x0, ts, solver="splitting")
    ```
    """

    name: ClassVar[str] = "damped"
    gamma: float = eqx.field(static=True, default=1.0)

    def __check_init__(self):
        check_positive(gamma=self.gamma)

    def __call__(self, x: Float[Array, " D"]) -> Float[Array, ""]:
        _, _, s = split(x)
        return _oscillator_energy(x) + self.gamma * s

    def params(self) -> dict:
        return {"gamma": float(self.gamma)}

    def potential_flow(self, x, t):
        # U = ½|q|² + γ s with q fixed: pdot = -q - γ p, sdot = -U, linear, closed form.
        q, p, s = split(x)
        gamma = self.gamma
        half_q2 = 0.5 * jnp.sum(q**2)
        decay = jnp.exp(-gamma * t)
        p_t = -q / gamma + (p + q / gamma) * decay
        s_t = -half_q2 / gamma + (s + half_q2 / gamma) * decay
        return merge(q, p_t, s_t)


class Safe(AbstractHamiltonian):
    """`H_C(q, p, s) = (½|p|² + ½|q|² + s) s²`: the flow stops where `s` reaches 0.

    The action `s` is an energy budget: on `s = 0` every component of the vector field
    vanishes, so a system that spends its budget comes to rest. No exact splitting: the
    latent flow takes RK4 steps.

    ```python
    gcf.integrate(gcf.hamiltonians.safe, x0, ts)
    ```
    """

    name: ClassVar[str] = "safe"

    def __call__(self, x: Float[Array, " D"]) -> Float[Array, ""]:
        _, _, s = split(x)
        return (_oscillator_energy(x) + s) * s**2


harmonic = Harmonic()
damped = Damped()
safe = Safe()

LATENTS: dict[str, type[AbstractHamiltonian]] = {
    cls.name: cls for cls in (Harmonic, Damped, Safe)
}


def get(name: str, **params) -> AbstractHamiltonian:
    """The latent Hamiltonian of family `name` (`"harmonic"`, `"damped"`, `"safe"`).

    ```python
    gcf.hamiltonians.get("damped", gamma=2.0)   # Damped(2.0)
    ```
    """
    if name not in LATENTS:
        raise ValueError(f"`latent` must be one of {sorted(LATENTS)}, got {name!r}.")
    return LATENTS[name](**params)
