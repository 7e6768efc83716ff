"""State layout helpers: a state is one flat array `(q, p, s)` of shape `(2d+1,)`.

Shape names used in annotations throughout the package: `d` is the configuration
dimension and `D = 2d + 1` the state dimension.
"""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def state_dim(size: int, *, name: str = "x") -> int:
    """The configuration dimension `d` of a state of length `size = 2d + 1`.

    Raises a `ValueError` naming `name` when `size` is not odd and at least 3.
    """
    if size < 3 or size % 2 != 1:
        raise ValueError(
            f"`{name}` must be a state of shape (2d+1,) with d >= 1 (an odd length >= 3), "
            f"got length {size}."
        )
    return (size - 1) // 2


def split(
    x: Float[Array, "*batch D"],
) -> tuple[Float[Array, "*batch d"], Float[Array, "*batch d"], Float[Array, "*batch"]]:
    """Split one state into position `q`, momentum `p` and action `s`.

    **Arguments:**

    - `x`: a state of shape `(2d+1,)`.

    **Returns:** `(q, p, s)` with shapes `(d,)`, `(d,)`, `()`.

    ```python
    q, p, s = gcf.split(jnp.array([1.0, 2.0, 0.5]))   # d = 1
    ```
    """
    d = state_dim(x.shape[-1])
    return x[..., :d], x[..., d : 2 * d], x[..., 2 * d]


def merge(
    q: Float[Array, "*batch d"], p: Float[Array, "*batch d"], s: Float[ArrayLike, "*batch"]
) -> Float[Array, "*batch D"]:
    """Inverse of `split`: concatenate `q`, `p` and the scalar `s` into one state.

    ```python
    x = gcf.merge(q, p, s)
    ```
    """
    s = jnp.asarray(s)
    return jnp.concatenate([q, p, s[..., None]], axis=-1)


def contact_form(x: Float[Array, " D"]) -> Float[Array, " D"]:
    """The contact form `eta = ds - p·dq` at `x`, as a row vector `[-p, 0, 1]`.

    ```python
    eta = gcf.contact_form(x)   # eta @ v is the form applied to a tangent vector v
    ```
    """
    _, p, s = split(x)
    return merge(-p, jnp.zeros_like(p), jnp.ones_like(s))
