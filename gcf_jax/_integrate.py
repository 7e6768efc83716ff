"""Integrating latent contact dynamics: diffrax solves, the exact splitting and RK4 steps,
and the fixed-step latent rollout that training and prediction share."""

from collections.abc import Callable

import diffrax
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .hamiltonians import AbstractSplitHamiltonian, kinetic_flow
from ._contact import contact_vector_field
from ._checks import check_finite, check_state

_SOLVERS = {
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
}


def has_splitting(H: Callable) -> bool:
    """Whether `H` has the exact splitting integrator (an `AbstractSplitHamiltonian`)."""
    return isinstance(H, AbstractSplitHamiltonian)


def splitting_step(H: Callable, x: Float[Array, " D"], dt) -> Float[Array, " D"]:
    """One Strang step `U(dt/2) ∘ T(dt) ∘ U(dt/2)` for `H = ½|p|² + U(q, s)`.

    Each factor is the exact flow of its own contact Hamiltonian, so the step is an exact
    contactomorphism (up to rounding) and second-order accurate for the full flow.

    **Arguments:**

    - `H`: `gcf.hamiltonians.harmonic`, `damped` or `Damped(gamma)`.
    - `x`: one state.
    - `dt`: the step size.

    ```python
    x1 = gcf.splitting_step(gcf.hamiltonians.damped, x0, 0.01)
    ```
    """
    if not has_splitting(H):
        raise ValueError(
            "solver='splitting' needs `H` to be a gcf.hamiltonians.AbstractSplitHamiltonian "
            f"(harmonic, damped, Damped(gamma)), got {getattr(H, '__name__', H)!r}; use "
            "solver='tsit5' for other Hamiltonians."
        )
    x = H.potential_flow(x, 0.5 * dt)
    x = kinetic_flow(x, dt)
    return H.potential_flow(x, 0.5 * dt)


def rk4(f: Callable, x: Float[Array, " D"], dt) -> Float[Array, " D"]:
    """One classical Runge–Kutta step of the autonomous vector field `f(x)`."""
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4_step(H: Callable, x: Float[Array, " D"], dt) -> Float[Array, " D"]:
    """One classical Runge–Kutta step of the contact vector field of any `H`."""
    f = contact_vector_field(H)
    return rk4(lambda y: f(None, y, None), x, dt)


def latent_step(H: Callable, x: Float[Array, " D"], dt) -> Float[Array, " D"]:
    """One fixed step of the latent flow: exact splitting where `H` has it, RK4 otherwise."""
    return splitting_step(H, x, dt) if has_splitting(H) else rk4_step(H, x, dt)


def latent_rollout(
    H: Callable, z0: Float[Array, " D"], dts: Float[Array, " S"], *, rate: float = 1.0
) -> Float[Array, "S+1 D"]:
    """States of the latent flow of `H` from `z0` after each step in `dts` (first row `z0`).

    One `latent_step` per interval, at latent time `rate · dt`. A step of size 0 is the
    identity, so padded steps are free.

    ```python
    zs = gcf.latent_rollout(gcf.hamiltonians.damped, z0, jnp.full(100, 0.01))   # (101, D)
    ```
    """

    def step(z, dt):
        z = latent_step(H, z, rate * dt)
        return z, z

    _, zs = jax.lax.scan(step, z0, dts)
    return jnp.concatenate([z0[None], zs], axis=0)


def shooting_rollout(
    step: Callable, data: Float[Array, "T D"], dts: Float[Array, " T-1"], horizon
) -> Float[Array, "T D"]:
    """Multiple shooting: `step(x, dt)` from `data[0]`, restarted from `data` every `horizon`
    steps (a traced int; `horizon >= T` is one rollout from `data[0]`)."""
    T = data.shape[0]
    restart = (jnp.arange(1, T) % horizon) == 0

    def body(x, inputs):
        dt, target, r = inputs
        x = jnp.where(r, target, step(x, dt))
        return x, x

    _, xs = jax.lax.scan(body, data[0], (dts, data[1:], restart))
    return jnp.concatenate([data[:1], xs], axis=0)


def _check_times(ts) -> Array:
    ts = jnp.asarray(ts)
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise ValueError(f"`ts` must be a 1-D array of at least one time, got shape {ts.shape}.")
    if not jnp.issubdtype(ts.dtype, jnp.floating):
        ts = ts.astype(jnp.result_type(float))
    return ts


def integrate(
    H,  # a callable; unannotated so a bad `H` gets our ValueError
    x0: ArrayLike,
    ts: ArrayLike,
    *,
    solver: str = "tsit5",
    substeps: int = 1,
    rtol: float | None = None,
    atol: float | None = None,
    dt0: float | None = None,
    max_steps: int = 16_384,
    adjoint: diffrax.AbstractAdjoint | None = None,
) -> Float[Array, "T D"]:
    """The flow of the contact Hamiltonian `H` from `x0`, saved at the times `ts`.

    **Arguments:**

    - `H`: a function of one state returning a scalar, e.g. `gcf.hamiltonians.damped`.
    - `x0`: the initial state `(2d+1,)` at time `ts[0]`.
    - `ts`: increasing save times `(T,)`.
    - `solver`: `"tsit5"` (default; adaptive, `diffrax.diffeqsolve`), `"dopri5"`, `"dopri8"`,
      or `"splitting"` (the exact second-order splitting for `harmonic` / `damped`, with
      `substeps` Strang steps between consecutive save times).
    - `rtol`, `atol`: tolerances of the adaptive solvers (default 1e-6 / 1e-8 in float32,
      1e-10 / 1e-12 in float64).
    - `dt0`: initial step of the adaptive solvers (default: chosen by diffrax).
    - `max_steps`: step budget of the adaptive solvers.
    - `adjoint`: a diffrax adjoint (default `RecursiveCheckpointAdjoint`, differentiable).

    **Returns:** the states at `ts`, shape `(T, 2d+1)`.

    ```python
    ts = jnp.linspace(0.0, 5.0, 100)
    xs = gcf.integrate(gcf.hamiltonians.damped, jnp.array([1.0, 0.0, 0.0]), ts)
    ```
    """
    x0 = check_state(x0, name="x0")
    x0 = check_finite(x0, name="x0")
    ts = _check_times(ts).astype(x0.dtype)
    if not callable(H):
        raise ValueError(f"`H` must be a callable H(x) -> scalar, got {type(H).__name__}.")
    if solver == "splitting":
        if not has_splitting(H):
            splitting_step(H, x0, 0.0)  # raises the explanatory error
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"`substeps` must be a positive int, got {substeps!r}.")

        def interval(x, dt):
            h = dt / substeps
            x = jax.lax.fori_loop(0, substeps, lambda _, y: splitting_step(H, y, h), x)
            return x, x

        _, xs = jax.lax.scan(interval, x0, jnp.diff(ts))
        return jnp.concatenate([x0[None], xs], axis=0)
    if solver not in _SOLVERS:
        raise ValueError(
            f"`solver` must be one of {sorted([*_SOLVERS, 'splitting'])}, got {solver!r}."
        )
    double = x0.dtype == jnp.float64
    rtol = (1e-10 if double else 1e-6) if rtol is None else rtol
    atol = (1e-12 if double else 1e-8) if atol is None else atol
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(contact_vector_field(H)),
        _SOLVERS[solver](),
        t0=ts[0],
        t1=ts[-1],
        dt0=dt0,
        y0=x0,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
    )
    return sol.ys
