"""Contact Hamiltonian vector fields and checks that a map preserves the contact structure."""

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._checks import check_state
from ._state import contact_form, merge, split


def contact_vector_field(H) -> Callable:  # `H` unannotated: a non-callable gets our ValueError
    """The contact Hamiltonian vector field of `H`, as `f(t, x, args)` for `diffrax.ODETerm`.

        qdot = dH/dp,   pdot = -dH/dq - p dH/ds,   sdot = p·dH/dp - H

    **Arguments:**

    - `H`: a function of one state `(2d+1,)` returning a scalar.

    **Returns:** `f(t, x, args) -> (2d+1,)`; `t` and `args` are ignored (autonomous `H`).

    ```python
    term = diffrax.ODETerm(gcf.contact_vector_field(gcf.hamiltonians.damped))
    ```
    """
    if not callable(H):
        raise ValueError(f"`H` must be a callable H(x) -> scalar, got {type(H).__name__}.")

    def f(t, x: Float[Array, " D"], args) -> Float[Array, " D"]:
        h, dh = jax.value_and_grad(H)(x)
        h_q, h_p, h_s = split(dh)
        _, p, _ = split(x)
        return merge(h_p, -h_q - p * h_s, jnp.dot(p, h_p) - h)

    return f


def _pullback(phi: Callable, x: Array) -> tuple[Array, Array]:
    """`eta(phi(x)) · Dphi(x)` and `eta(x)`: the pulled-back and the original contact forms."""
    z = phi(x)
    jac = jax.jacfwd(phi)(x)
    return contact_form(z) @ jac, contact_form(x)


def image_and_conformal_factor(phi: Callable[[Array], Array], x: ArrayLike) -> tuple[Array, Float[Array, ""]]:
    """`(phi(x), a(x))`: the image and the conformal factor (`phi*η = a η`) from one JVP,
    for callers that need both (see `conformal_factor`)."""
    x = jnp.asarray(x)
    z, dz = jax.jvp(phi, (x,), (jnp.zeros_like(x).at[-1].set(1.0),))
    return z, contact_form(z) @ dz


def conformal_factor(phi: Callable[[Array], Array], x: ArrayLike) -> Float[Array, ""]:
    """The conformal factor `a(x)` of a contact map, `phi*η = a η`, from one JVP.

    Since `η(∂_s) = 1`, `a = (phi*η)(∂_s) = η(phi(x)) · ∂phi/∂s`: the `s`-component of the
    pulled-back form of `contact_conditions`, without its full Jacobian. Meaningful only for
    a contact map (`contact_residual` ≈ 0).

    ```python
    a = gcf.conformal_factor(phi.forward_unchecked, x)
    ```
    """
    return image_and_conformal_factor(phi, x)[1]


def contact_residual(phi: Callable[[Array], Array], x: ArrayLike) -> Float[Array, ""]:
    """How far `phi` is from a contact map at `x`.

    `phi` is contact iff the pulled-back form `v = eta(phi(x)) · Dphi(x)` is a multiple
    `a(x) eta(x)` of the contact form `eta = ds - p·dq`. Returns the norm of the part of `v`
    orthogonal to `eta(x)`, relative to `|v|`: 0 for an exact contactomorphism (about 1e-12
    in float64 for the exact flows of this package), larger for approximate ones.

    **Arguments:**

    - `phi`: a map of one state `(2d+1,) -> (2d+1,)`, e.g. `model.forward`.
    - `x`: the state at which to check.

    ```python
    r = gcf.contact_residual(phi.forward, x)
    ```
    """
    x = check_state(x)
    v, eta = _pullback(phi, x)
    v_perp = v - (v @ eta) / (eta @ eta) * eta
    return jnp.linalg.norm(v_perp) / jnp.linalg.norm(v)


def contact_conditions(
    phi: Callable[[Array], Array], x: ArrayLike
) -> tuple[Float[Array, ""], Float[Array, " d"], Float[Array, " d"]]:
    """The componentwise contact conditions for `(Q, P, S) = phi(q, p, s)` (paper App. B.4).

    `phi` is contact with conformal factor `a` iff `dS - P·dQ = a (ds - p·dq)`, i.e.

        a   = dS/ds - P·dQ/ds
        r_q = dS/dq - P·dQ/dq + a p  = 0
        r_p = dS/dp - P·dQ/dp        = 0

    **Returns:** `(a, r_q, r_p)`. For a contactomorphism `a != 0` and both residuals vanish.

    ```python
    a, r_q, r_p = gcf.contact_conditions(phi.forward, x)
    ```
    """
    x = check_state(x)
    v, _ = _pullback(phi, x)
    _, p, _ = split(x)
    v_q, v_p, a = split(v)  # v = [dS/dq - P dQ/dq, dS/dp - P dQ/dp, dS/ds - P dQ/ds]
    return a, v_q + a * p, v_p
