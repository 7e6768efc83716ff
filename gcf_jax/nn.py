"""Scalar networks `R^n -> R` with analytic value-and-gradient, for the contact flows.

The flows of `gcf_jax.ContactFlow` need each network's value and gradient at once, so every
network here provides `value_and_grad(x) -> (f(x), ∇f(x))` without nested autodiff. Arrays
that must not train (random frequencies, phases, centres) are wrapped in `Frozen`; the
`trainable` filter and `gcf_jax.count_params` leave them out.
"""

from __future__ import annotations

import abc
import copy
import math
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, Float, PRNGKeyArray, PyTree

from ._checks import check_count, check_positive

# ----------------------------------------------------------------------------- freezing


class Frozen(eqx.Module):
    """An array that is part of a model but never trained (gradient stopped, not counted).

    ```python
    omega = Frozen(jr.normal(key, (200, 2)))
    omega.get()   # the array, behind `lax.stop_gradient`
    ```
    """

    value: Array

    def get(self) -> Array:
        return jax.lax.stop_gradient(self.value)


def _is_frozen(x) -> bool:
    return isinstance(x, Frozen)


def trainable(tree: PyTree) -> PyTree:
    """A filter spec for `eqx.partition`: `True` on trainable float arrays, `False` elsewhere.

    ```python
    params, static = eqx.partition(model, gcf.nn.trainable(model))
    ```
    """
    return jax.tree.map(
        lambda x: False if _is_frozen(x) else eqx.is_inexact_array(x), tree, is_leaf=_is_frozen
    )


def count_params(tree: PyTree) -> int:
    """The number of trainable scalars in `tree` (frozen arrays excluded).

    ```python
    gcf.count_params(gcf.Contactomorphism(2, key=key))   # 7200 at paper size
    ```
    """
    params = eqx.filter(tree, trainable(tree))
    return sum(x.size for x in jax.tree.leaves(params))


# ----------------------------------------------------------------------------- trigonometry

Trig = Literal["auto", "native", "poly"]

# Taylor coefficients of sin and cos on [-pi/2, pi/2], enough for float32 (error < 1e-6
# after the double-angle step).
_SIN = (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800, 1 / 6227020800)
_COS = (1.0, -1 / 2, 1 / 24, -1 / 720, 1 / 40320, -1 / 3628800, 1 / 479001600)


def _horner(coeffs, y):
    out = jnp.full_like(y, coeffs[-1])
    for c in coeffs[-2::-1]:
        out = out * y + c
    return out


@jax.custom_jvp
def poly_cos_sin(theta: Array) -> tuple[Array, Array]:
    """`(cos θ, sin θ)` by range reduction and polynomials: plain multiply-adds.

    XLA's CPU `cos`/`sin` cost about 18× a polynomial of this accuracy; this is what the
    flows use on the CPU in float32 (max error ~1e-6). `θ` is reduced to `[-π, π]`, halved
    into `[-π/2, π/2]`, both half-angle functions come from Taylor polynomials, and the
    double-angle formulas give the result.
    """
    two_pi = 2 * math.pi
    r = theta - two_pi * jnp.round(theta * (1 / two_pi))
    h = 0.5 * r
    h2 = h * h
    s = h * _horner(_SIN, h2)
    c = _horner(_COS, h2)
    return c * c - s * s, 2 * s * c


@poly_cos_sin.defjvp
def _poly_cos_sin_jvp(primals, tangents):
    # d cos = -sin dθ, d sin = cos dθ from the values already computed: differentiating the
    # polynomial chain instead would cost several times the forward pass and its memory.
    (theta,), (dtheta,) = primals, tangents
    c, s = poly_cos_sin(theta)
    return (c, s), (-s * dtheta, c * dtheta)


def _use_poly(trig: Trig, dtype) -> bool:
    if trig == "auto":
        # Polynomials are much faster on the CPU and accurate enough for float32; in
        # float64 (exactness claims) and on accelerators the native functions are used.
        return jax.default_backend() == "cpu" and dtype == jnp.float32
    return trig == "poly"


def cos_sin(theta: Array, trig: Trig = "auto") -> tuple[Array, Array]:
    """`(cos θ, sin θ)`, by `poly_cos_sin` or `jnp.cos`/`jnp.sin` as `trig` says."""
    if _use_poly(trig, theta.dtype):
        return poly_cos_sin(theta)
    return jnp.cos(theta), jnp.sin(theta)


# ----------------------------------------------------------------------------- networks


class AbstractScalarNet(eqx.Module):
    """A scalar network `R^in_dim -> R` with an analytic `value_and_grad`."""

    in_dim: eqx.AbstractVar[int]

    @abc.abstractmethod
    def value_and_grad(self, x: Float[Array, " n"]) -> tuple[Float[Array, ""], Float[Array, " n"]]:
        """`(f(x), ∇f(x))` for one input."""

    def __call__(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        return self.value_and_grad(x)[0]


class RFF(AbstractScalarNet):
    """Random-Fourier-feature network, bounded by `bound · tanh` (paper App. B.2).

        f(x) = b · tanh( sqrt(2/n_f) · Σ_i a_i cos(ω_i·x + β_i) )
        ω_i ~ N(0, I/ℓ²),  β_i ~ U[0, 2π),  a trainable,  b = bound,  ℓ = bandwidth

    Frequencies and phases are drawn once and frozen; only the output weights `a` train.
    They start at `N(0, init_scale²)`, so `f` starts at about `b · N(0, init_scale²)`.

    **Arguments:**

    - `in_dim`: input dimension.
    - `features`: `n_f`, the number of random features (paper: 200).
    - `bandwidth`: `ℓ` (paper: 1).
    - `bound`: `b` (paper: 2).
    - `init_scale`: standard deviation of the initial output weights.
    - `trig`: `"auto"` (polynomial cos/sin on the CPU in float32, native otherwise),
      `"native"` or `"poly"`.
    - `contraction`: how `ω x` and the gradient's `Σ a_i sin(θ_i) ω_i` are summed:
      `"matmul"` (matrix products, the fastest for batches: training) or `"elementwise"`
      (products and sums that XLA fuses with the cos/sin: fewer, larger kernels for one
      state, about a fifth faster for a single call on the CPU; `gcf.export_field` uses
      it, via `with_contraction`). Both compute the same function to rounding.
    - `key`: a `jax.random` key.

    ```python
    net = gcf.nn.RFF(2, key=jr.key(0))
    f, g = net.value_and_grad(jnp.ones(2))
    ```
    """

    omega: Frozen
    phase: Frozen
    weight: Float[Array, " features"]
    in_dim: int = eqx.field(static=True)
    bound: float = eqx.field(static=True)
    trig: str = eqx.field(static=True)
    contraction: str = eqx.field(static=True)

    def __init__(
        self,
        in_dim: int,
        *,
        features: int = 200,
        bandwidth: float = 1.0,
        bound: float = 2.0,
        init_scale: float = 0.1,
        trig: str = "auto",  # a `Trig`; plain `str` so a bad value gets our ValueError
        contraction: str = "matmul",
        key: PRNGKeyArray,
    ):
        check_count(in_dim=in_dim, features=features)
        check_positive(bandwidth=bandwidth, bound=bound)
        if not (isinstance(init_scale, (int, float)) and init_scale >= 0):
            raise ValueError(f"`init_scale` must be a number >= 0, got {init_scale!r}.")
        if trig not in ("auto", "native", "poly"):
            raise ValueError(f"`trig` must be 'auto', 'native' or 'poly', got {trig!r}.")
        _check_contraction(contraction)
        k_omega, k_phase, k_weight = jr.split(key, 3)
        self.omega = Frozen(jr.normal(k_omega, (features, in_dim)) / bandwidth)
        self.phase = Frozen(jr.uniform(k_phase, (features,), maxval=2 * math.pi))
        self.weight = init_scale * jr.normal(k_weight, (features,))
        self.in_dim = in_dim
        self.bound = float(bound)
        self.trig = trig
        self.contraction = contraction

    def features(self, x: Float[Array, " n"]) -> tuple[Float[Array, " f"], Float[Array, " f"]]:
        """`(cos θ, sin θ)` with `θ = ω x + β`: the part another head may share."""
        omega = self.omega.get()
        if self.contraction == "elementwise":
            theta = jnp.sum(omega * x, axis=-1) + self.phase.get()
        else:
            theta = omega @ x + self.phase.get()
        return cos_sin(theta, self.trig)

    def head(
        self, cos: Float[Array, " f"], sin: Float[Array, " f"]
    ) -> tuple[Float[Array, ""], Float[Array, " n"]]:
        """Value and gradient from precomputed features (see `features`)."""
        scale = math.sqrt(2.0 / self.weight.shape[0])
        omega = self.omega.get()
        if self.contraction == "elementwise":
            u = scale * jnp.sum(self.weight * cos)
            du = -scale * jnp.sum((self.weight * sin)[:, None] * omega, axis=0)
        else:
            u = scale * (self.weight @ cos)
            du = -scale * ((self.weight * sin) @ omega)
        t = jnp.tanh(u)
        return self.bound * t, self.bound * (1 - t * t) * du

    def value_and_grad(self, x):
        return self.head(*self.features(x))


_CONTRACTIONS = ("matmul", "elementwise")


def _check_contraction(contraction):
    if contraction not in _CONTRACTIONS:
        raise ValueError(f"`contraction` must be one of {_CONTRACTIONS}, got {contraction!r}.")


def with_contraction(tree: PyTree, contraction: str) -> PyTree:
    """`tree` with every `RFF` in it set to `contraction` (`"matmul"` or `"elementwise"`,
    see `RFF`): the same function, compiled for batches or for single calls.

    ```python
    fast_single = gcf.nn.with_contraction(model, "elementwise")
    ```
    """
    _check_contraction(contraction)

    def convert(node):
        if isinstance(node, RFF) and node.contraction != contraction:
            # A static field, which `eqx.tree_at` cannot reach: a shallow copy shares the
            # arrays and changes only the field.
            node = copy.copy(node)
            object.__setattr__(node, "contraction", contraction)
        return node

    return jax.tree.map(convert, tree, is_leaf=lambda n: isinstance(n, RFF))


class RBF(AbstractScalarNet):
    """Radial-basis-function network with frozen centres, bounded by `bound · tanh`.

        f(x) = b · tanh( sqrt(1/n_f) · Σ_i a_i exp(-|x - c_i|² / (2ℓ²)) )

    Centres are drawn uniformly in `[-radius, radius]^n` and frozen; only `a` trains.
    Same interface as `RFF` (paper Table 10 ablation).

    ```python
    net = gcf.nn.RBF(2, key=jr.key(0))
    ```
    """

    centres: Frozen
    weight: Float[Array, " features"]
    in_dim: int = eqx.field(static=True)
    bandwidth: float = eqx.field(static=True)
    bound: float = eqx.field(static=True)

    def __init__(
        self,
        in_dim: int,
        *,
        features: int = 200,
        bandwidth: float = 1.0,
        bound: float = 2.0,
        radius: float = 2.0,
        init_scale: float = 0.1,
        key: PRNGKeyArray,
    ):
        check_count(in_dim=in_dim, features=features)
        check_positive(bandwidth=bandwidth, bound=bound, radius=radius)
        k_c, k_w = jr.split(key)
        self.centres = Frozen(jr.uniform(k_c, (features, in_dim), minval=-radius, maxval=radius))
        self.weight = init_scale * jr.normal(k_w, (features,))
        self.in_dim = in_dim
        self.bandwidth = float(bandwidth)
        self.bound = float(bound)

    def value_and_grad(self, x):
        diff = x - self.centres.get()
        phi = jnp.exp(-jnp.sum(diff**2, axis=-1) / (2 * self.bandwidth**2))
        scale = math.sqrt(1.0 / self.weight.shape[0])
        t = jnp.tanh(scale * (self.weight @ phi))
        du = -scale * ((self.weight * phi) @ diff) / self.bandwidth**2
        return self.bound * t, self.bound * (1 - t * t) * du


class MLP(AbstractScalarNet):
    """A tanh multilayer perceptron, bounded by `bound · tanh`, all weights trainable.

    The gradient comes from `jax.value_and_grad` (an MLP has no cheaper closed form).
    Same interface as `RFF` (paper Table 10 ablation).

    ```python
    net = gcf.nn.MLP(2, width=32, depth=2, key=jr.key(0))
    ```
    """

    mlp: eqx.nn.MLP
    in_dim: int = eqx.field(static=True)
    bound: float = eqx.field(static=True)

    def __init__(
        self,
        in_dim: int,
        *,
        width: int = 64,
        depth: int = 2,
        bound: float = 2.0,
        init_scale: float = 0.1,
        key: PRNGKeyArray,
    ):
        check_count(in_dim=in_dim, width=width, depth=depth)
        check_positive(bound=bound)
        mlp = eqx.nn.MLP(in_dim, "scalar", width, depth, activation=jnp.tanh, key=key)
        # Small last layer: the flows start near (not at) the identity, as with RFF.
        last = mlp.layers[-1]
        mlp = eqx.tree_at(lambda m: m.layers[-1].weight, mlp, last.weight * init_scale)
        self.mlp = mlp
        self.in_dim = in_dim
        self.bound = float(bound)

    def __call__(self, x):
        return self.bound * jnp.tanh(self.mlp(x))

    def value_and_grad(self, x):
        return jax.value_and_grad(self.__call__)(x)
