"""The "NCDS" baseline: Neural Contractive Dynamical Systems (Mohammadi et al., ICLR 2024).

**The contractive field.** A network gives a `d × d` matrix `J_θ(z)` at each point; the
field's Jacobian is parametrised as `J(z) = -(J_θ(z)ᵀ J_θ(z) + ε I)`, negative definite
everywhere, and the field is its line integral from the equilibrium `z_g`:

    f(z) = ∫₀¹ J(z_g + t (z - z_g)) (z - z_g) dt,

by Gauss–Legendre quadrature. So `f(z_g) = 0`, and since every `J` is negative definite,
`(z - z_g) · f(z) <= -ε |z - z_g|²`: every trajectory of `ż = f(z)` approaches `z_g`
monotonically and exponentially (the quadrature has positive weights, so this holds for the
computed field too). The Jacobian of `f` itself equals `J(z)` exactly in `d = 1` and at
`z_g`; in `d >= 2` it equals `J(z)` only where `J` is integrable (a Jacobian), which this
parametrisation does not force, so contraction between any two trajectories is guaranteed
in `d = 1` and not in general (with enlarged weights, the symmetric part of `jax.jacfwd` of
the field is positive at some points in `d = 2`).

**The learned diffeomorphism (the default).** The authors never run this field on the data
directly: a learned bijection `z = φ(x)` carries positions to a latent space where the
motion is `ż = f(z)`, and the model's field is its pullback

    ẋ = J_φ(x)⁻¹ f(φ(x)),   with the equilibrium z_g = φ(g) of the goal g,

so that `φ(x(t))` follows `ż = f(z)` exactly. Everything above holds for `z`, not for `x`:
in data space the field need be neither contractive nor monotone in `|x - g|` (which is
the point: a demonstration may move away from its goal before it returns). What carries
over is convergence, because `φ` is a C¹ diffeomorphism of all of `R^d` for every value of
its parameters (permutations, invertible LU maps, splines with positive derivatives that
join their identity tails with derivative 1): `|φ(x(t)) - φ(g)| <= exp(-ε t) |φ(x(0)) -
φ(g)|`, so every trajectory of the data-space field tends to the goal `g`, its only
equilibrium, where its Jacobian `J_φ(g)⁻¹ J(φ(g)) J_φ(g)` has the eigenvalues of `J(φ(g))`,
all `<= -ε`. (Contraction between trajectories holds in the metric `J_φᵀ J_φ` pulled back
from the latent space where it holds there: in `d = 1`, and near the goal.) No rate holds
in `|x - g|` itself beyond what the constants of `φ` give, and the rollouts integrate the
field by RK4 in data space, so all of this holds up to the integration error.
`flow_steps = 0` gives `φ = id`: the field on the data, where `(x - g) · f(x) <= -ε |x -
g|²` and every rollout approaches the goal monotonically.

`φ` is the authors' (`utils.py: generate_mf_transform`, `manifold_flow/vector_transforms.py:
create_vector_transform` with `linear_transform_type="lu"`, `base_transform_type=
"rq-coupling"`): `flow_steps` steps of (a random permutation, an LU-parametrised linear map
started at the identity, a rational-quadratic spline coupling), then one more permutation
and LU map. Each coupling transforms half of the coordinates by a monotone spline of
`bins` bins on `[-interval, interval]`, linear (the identity) outside, with widths,
heights and inner knot derivatives given by a residual network (`flow_width` hidden units,
`flow_depth` blocks) of the other half. The spline is FlowJAX's `RationalQuadraticSpline`,
the steps are FlowJAX's `Permute`, chained by its `Chain`. Where we differ:

- The goal is pinned. The authors' NCDS integrates from the latent origin and their
  `set_x_eq` does nothing, so their rollouts end at `φ⁻¹(0)`, wherever that is; we
  integrate from `φ(g)`, as their ELCD (`models/elcd.py: ELCD_Transform`) does with
  `z_eq = φ(x_eq)`, so that rollouts end at the goal.
- `ẋ = J_φ(x)⁻¹ f(φ(x))` uses the Jacobian of `φ⁻¹` at `φ(x)`, as the authors' does, here
  as one Jacobian-vector product through the exact inverse: one tangent where `jax.jacfwd`
  of `φ` and a linear solve would push `d` (32 on the spring mesh).
- The coupling, its network and the LU map are ours (`SplineCoupling`, `ResidualNet`,
  `LULinear`), written on FlowJAX's `AbstractBijection` after nflows, which the authors
  use. FlowJAX's own `Coupling` keeps a fresh closure in each instance, so two identically
  configured models would not compare equal (`gcf.fit_trials` requires that, and a loaded
  model is rebuilt from its configuration); its conditioner is a plain MLP; and it trains
  FlowJAX's spline parametrisation, knot derivatives `softplus(u + softplus⁻¹(1 - δ)) + δ`
  at every knot, where nflows has `softplus(u) + δ` inside and 1 at the two end knots (the
  derivative of the identity tails, so that `φ` stays C¹), which we keep. FlowJAX has no
  LU-parametrised map (its `TriangularAffine` is one triangle).
- Which coordinates a coupling transforms: the last `d - d // 2` after its permutation;
  the authors alternate the mask from step to step, after a random permutation as well.
- `interval` is 10 in the authors' units, positions divided by their standard deviation
  (and not centred); the library's positions are scaled into `[-0.5, 0.5]`, where 2.0 is
  that (see `NCDSConfig`).

Hyperparameters from the authors' port, github.com/seanjaffe1/
Extended-Linearized-Contracting-Dynamics (`models/ncds.py: NCDS_Fast`, `utils.py`):
`J_θ` is `Linear(d, 16) → tanh → Linear(d²)` with Xavier-uniform weights and biases 0.01,
`ε = 0.01`; the flow as above, `flow_steps = 2`. They integrate with a 5-point trapezoidal
rule; here 5 Gauss–Legendre nodes (exact for polynomials of degree 9). Training: their
`lasa_demo.ipynb` trains ELCD (the same flow and loader; it has no NCDS run) by Adam at
1e-3, no weight decay, on the mean squared velocity error, 100 epochs of minibatches of 100
pairs over 3 LASA demonstrations, about 3000 steps; we take that for NCDS, NCDS's own
paper regressing velocities by Adam too. `fit` is full batch: the same 3000 steps, from
1e-2, where 1e-3 leaves the flow unfitted, falling to 1e-4 along a half cosine, where a
constant 1e-2 jumps out of its fit (`NCDS.training` has the figures).

The goal is part of the model, a non-trained leaf (`gcf.nn.Frozen`) saved with it. It
defaults to the origin: the library's recorded datasets (LASA, DigiLeTs)
move every demonstration's last point exactly there, so the origin is their mean final
position (`data_goal`), and the simulated ones have their equilibrium there. Give
`goal=data_goal(dataset)` for data that end elsewhere. (`gcf.fit` only sets a model's
normaliser, so a goal taken from the data at fit time could not be stored in the model.)
First order: positions in, positions out; trained by regression on the data's velocities.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from flowjax.bijections import AbstractBijection, Chain, Permute, RationalQuadraticSpline
from jax.scipy.linalg import solve_triangular
from jaxtyping import Array, Float, PRNGKeyArray

from .._checks import as_int, check_count, check_positive
from .._family import ModelConfig, init_config, register
from .._loss import default_loss
from .._normaliser import Normaliser
from ..nn import Frozen
from ._fields import AbstractFieldModel, DerivativeLoss, authors_training, goal_leaf, reinit_linear

# nflows' floors of the spline's bin widths and heights (as fractions of the interval), of
# its knot derivatives and of the diagonal of the LU map's U, which the authors keep.
_MIN_BIN = 1e-3
_MIN_DERIVATIVE = 1e-3
_MIN_DIAGONAL = 1e-3


@dataclasses.dataclass(frozen=True)
class NCDSConfig(ModelConfig):
    """Hyperparameters of an `NCDS`: `d`; the `width` (16) and `depth` (1, tanh hidden
    layers) of the network for `J_θ`; `eps` (0.01), the margin `ε` of `J = -(J_θᵀJ_θ + εI)`;
    `nodes` (5), the Gauss–Legendre nodes of the line integral. The diffeomorphism `φ`:

    - `flow_steps`: permutation–LU–coupling steps (2, the authors' `flow_steps`); 0 for no
      flow, the contractive field on the data itself.
    - `bins`: bins of each coupling's rational-quadratic spline (10, their `num_bins`).
    - `interval`: the spline acts on `[-interval, interval]`, the identity outside
      (normalised units; 2.0). The authors' tail bound is 10 on positions divided by
      their standard deviation; the library's positions are scaled into `[-0.5, 0.5]`,
      where LASA Leaf_2's standard deviations are 0.22 and 0.16, so their 10 is about 2
      here. On Leaf_2 (seed 0, at a constant 1e-2) the DTWD is 228 mm at 2.0, 882 mm at
      1.0, 3426 mm at 4.0 and 7687 mm at 10, where the data lie in two of the 10 bins.
      With `NCDS.training`'s decaying rate 2.0 still fits best of 1, 1.5, 2 and 4 on
      Leaf_2 (413, 308, 228 mm), Snake (403, 456, 366, 1881 mm) and DigiLeTs `e` (32.5,
      29.3, 27.8, 37.3); the convergence ratio follows no order in the interval (Snake
      0.84, 0.23, 0.21, 0.47).
    - `flow_width`, `flow_depth`: hidden units (30) and residual blocks (2) of each
      coupling's network.

    Saves from before the flow lack `flow_steps`: they load with `flow_steps = 0`, the
    model they ran.
    """

    width: int = 16
    depth: int = 1
    eps: float = 0.01
    nodes: int = 5
    flow_steps: int = 2
    bins: int = 10
    interval: float = 2.0
    flow_width: int = 30
    flow_depth: int = 2

    def __post_init__(self):
        check_count(
            d=self.d, width=self.width, depth=self.depth, nodes=self.nodes,
            flow_width=self.flow_width, flow_depth=self.flow_depth,
        )  # fmt: skip
        as_int("flow_steps", self.flow_steps, minimum=0)
        # The bins' floors take `_MIN_BIN` of the interval each: they must leave some over.
        as_int("bins", self.bins, minimum=1, maximum=int(1 / _MIN_BIN) - 1)
        check_positive(eps=self.eps, interval=self.interval)

    @classmethod
    def from_json(cls, data: dict) -> NCDSConfig:
        """The config of a `to_json` dict; a save without `flow_steps` was written before
        the flow existed, by the field on the data: `flow_steps = 0`."""
        data = dict(data)
        data.setdefault("flow_steps", 0)
        return super().from_json(data)


@functools.cache
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    # Nodes and weights on [0, 1] (numpy's are on [-1, 1]).
    t, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (t + 1.0), 0.5 * w


def data_goal(dataset) -> Float[Array, " d"]:
    """The demonstrations' mean final position, in the dataset's normalised units: the
    goal to give an `NCDS` trained on data whose goal is not the origin.

    ```python
    model = gcf.baselines.NCDS(ds.dim, goal=data_goal(ds), key=jr.key(0))
    ```
    """
    return jnp.asarray(np.mean([np.asarray(q)[-1] for q in dataset.positions], axis=0))


# --------------------------------------------------------------------------- the flow


def _inv_softplus(y: float) -> float:
    return float(np.log(np.expm1(y)))


class LULinear(AbstractBijection):
    """The affine map `y = L U x + b` with `L` unit lower triangular and `U` upper
    triangular with diagonal `softplus(·) + 10⁻³ > 0`: invertible for every parameter
    value, and the identity at construction (nflows' `LULinear(identity_init=True)`, the
    authors' linear step).

    **Arguments:**

    - `d`: the dimension.

    ```python
    lu = LULinear(2)
    x = lu.inverse(lu.transform(jnp.array([0.1, 0.2])))
    ```
    """

    lower: Float[Array, " m"]  # the entries below L's diagonal, m = d (d - 1) / 2
    upper: Float[Array, " m"]  # the entries above U's diagonal
    diagonal: Float[Array, " d"]  # U's diagonal before softplus
    bias: Float[Array, " d"]
    shape: tuple[int, ...] = eqx.field(static=True)
    cond_shape: ClassVar[None] = None

    def __init__(self, d: int):
        m = d * (d - 1) // 2
        dtype = jnp.result_type(float)
        self.lower = jnp.zeros(m, dtype)
        self.upper = jnp.zeros(m, dtype)
        self.diagonal = jnp.full(d, _inv_softplus(1.0 - _MIN_DIAGONAL), dtype)
        self.bias = jnp.zeros(d, dtype)
        self.shape = (d,)

    def factors(self) -> tuple[Float[Array, "d d"], Float[Array, "d d"]]:
        """`(L, U)`."""
        (d,) = self.shape
        eye = jnp.eye(d, dtype=self.bias.dtype)
        L = eye.at[np.tril_indices(d, -1)].set(self.lower)
        U = jnp.diag(jax.nn.softplus(self.diagonal) + _MIN_DIAGONAL)
        return L, U.at[np.triu_indices(d, 1)].set(self.upper)

    def transform_and_log_det(self, x, condition=None):
        L, U = self.factors()
        return L @ (U @ x) + self.bias, jnp.sum(jnp.log(jnp.diag(U)))

    def inverse_and_log_det(self, y, condition=None):
        L, U = self.factors()
        v = solve_triangular(L, y - self.bias, lower=True, unit_diagonal=True)
        return solve_triangular(U, v, lower=False), -jnp.sum(jnp.log(jnp.diag(U)))


class ResidualNet(eqx.Module):
    """nflows' `ResidualNet`, the authors' coupling network: `Linear(n, width)`, then
    `depth` blocks `h + Linear(relu(Linear(relu(h))))` whose last layer starts within
    ±10⁻³ (each block starts near the identity), then `Linear(width, out)`; PyTorch's
    default initialisation otherwise (Equinox's is the same).

    **Arguments:**

    - `in_size`, `out_size`: input and output sizes.
    - `width`, `depth`: hidden units and residual blocks.
    - `key`: a `jax.random` key.

    ```python
    net = ResidualNet(1, 29, width=30, depth=2, key=jr.key(0))
    ```
    """

    first: eqx.nn.Linear
    blocks: tuple[tuple[eqx.nn.Linear, eqx.nn.Linear], ...]
    last: eqx.nn.Linear

    def __init__(
        self, in_size: int, out_size: int, *, width: int, depth: int, key: PRNGKeyArray
    ):
        k_first, k_last, k_blocks = jr.split(key, 3)
        self.first = eqx.nn.Linear(in_size, width, key=k_first)
        self.last = eqx.nn.Linear(width, out_size, key=k_last)
        small = lambda k, shape: jr.uniform(k, shape, minval=-1e-3, maxval=1e-3)
        blocks = []
        for k in jr.split(k_blocks, depth):
            k1, k2, k3, k4 = jr.split(k, 4)
            second = eqx.nn.Linear(width, width, key=k2)
            second = eqx.tree_at(
                lambda l: (l.weight, l.bias), second,
                (small(k3, second.weight.shape), small(k4, second.bias.shape)),
            )  # fmt: skip
            blocks.append((eqx.nn.Linear(width, width, key=k1), second))
        self.blocks = tuple(blocks)

    def __call__(self, x: Float[Array, " n"]) -> Float[Array, " m"]:
        h = self.first(x)
        for a, b in self.blocks:
            h = h + b(jax.nn.relu(a(jax.nn.relu(h))))
        return self.last(h)


def _knot_derivatives(inner: Float[Array, " k"]) -> Float[Array, " k+2"]:
    # nflows' derivatives with linear tails: 1 at both ends, softplus(u) + δ inside.
    one = jnp.ones(1, inner.dtype)
    return jnp.concatenate([one, jax.nn.softplus(inner) + _MIN_DERIVATIVE, one])


class SplineCoupling(AbstractBijection):
    """A rational-quadratic spline coupling (Durkan et al., 2019; nflows'
    `PiecewiseRationalQuadraticCouplingTransform` with linear tails): the first
    `d // 2` coordinates pass through and, through a `ResidualNet`, set the monotone spline
    (FlowJAX's `RationalQuadraticSpline`) of each other coordinate on `[-interval,
    interval]`, the identity outside. For `d = 1` nothing passes through and the spline's
    parameters are trained directly.

    **Arguments:**

    - `d`: the dimension.
    - `bins`: the spline's bins.
    - `interval`: the half-width of the spline's domain.
    - `width`, `depth`: the `ResidualNet`'s hidden units and blocks.
    - `key`: a `jax.random` key.

    ```python
    coupling = SplineCoupling(2, bins=10, interval=2.0, width=30, depth=2, key=jr.key(0))
    ```
    """

    net: ResidualNet | None
    constant: Float[Array, "t p"] | None  # the spline parameters for d = 1
    shape: tuple[int, ...] = eqx.field(static=True)
    bins: int = eqx.field(static=True)
    interval: float = eqx.field(static=True)
    width: int = eqx.field(static=True)
    cond_shape: ClassVar[None] = None

    def __init__(
        self, d: int, *, bins: int, interval: float, width: int, depth: int, key: PRNGKeyArray
    ):
        self.shape, self.bins, self.interval, self.width = (d,), bins, float(interval), width
        passed = d // 2
        # Per transformed coordinate: bin widths, bin heights, inner knot derivatives.
        size = (d - passed) * (3 * bins - 1)
        if passed:
            self.net = ResidualNet(passed, size, width=width, depth=depth, key=key)
            self.constant = None
        else:
            self.net = None
            self.constant = jnp.zeros((d, 3 * bins - 1), jnp.result_type(float))

    def _splines(self, x: Float[Array, " d"]):
        passed = self.shape[0] // 2
        if self.net is None:
            params = self.constant
        else:
            params = self.net(x[:passed]).reshape(self.shape[0] - passed, 3 * self.bins - 1)
        n = self.bins
        # nflows divides the width and height logits by √width so that the spline starts
        # near uniform bins.
        scale = 1.0 if self.net is None else float(np.sqrt(self.width))
        return params[:, :n] / scale, params[:, n : 2 * n] / scale, params[:, 2 * n :]

    def _spline(self, widths, heights, inner) -> RationalQuadraticSpline:
        spline = RationalQuadraticSpline(
            knots=self.bins - 1, interval=self.interval, min_derivative=_MIN_DERIVATIVE,
            min_width=_MIN_BIN * 2 * self.interval,
        )  # fmt: skip
        # FlowJAX's knot positions from our logits (softmax widths above the floor); the
        # derivatives as nflows has them, an array where FlowJAX has its own parametrisation.
        return eqx.tree_at(
            lambda s: (s.x_pos.arr, s.y_pos.arr, s.derivatives), spline,
            (widths, heights, _knot_derivatives(inner)),
        )  # fmt: skip

    def _apply(self, x, inverse: bool):
        passed = self.shape[0] // 2
        widths, heights, inner = self._splines(x)

        def one(w, h, u, v):
            spline = self._spline(w, h, u)
            return spline.inverse_and_log_det(v) if inverse else spline.transform_and_log_det(v)

        # The passed coordinates are the same in x and y, so the inverse reads the same
        # splines from them.
        out, log_det = jax.vmap(one)(widths, heights, inner, x[passed:])
        return jnp.concatenate([x[:passed], out]), jnp.sum(log_det)

    def transform_and_log_det(self, x, condition=None):
        return self._apply(x, inverse=False)

    def inverse_and_log_det(self, y, condition=None):
        return self._apply(y, inverse=True)


def make_flow(d: int, config: NCDSConfig, *, key: PRNGKeyArray) -> Chain:
    """The authors' diffeomorphism `φ` for an `NCDS` of `config`: `config.flow_steps` steps
    of `Permute` (a random permutation), `LULinear`, `SplineCoupling`, then `Permute` and
    `LULinear`, chained by FlowJAX's `Chain` (`transform` is `φ`, `inverse` is `φ⁻¹`).

    ```python
    flow = make_flow(2, NCDSConfig(2), key=jr.key(0))
    ```
    """
    layers = []
    keys = jr.split(key, 2 * config.flow_steps + 1)
    for i in range(config.flow_steps + 1):
        layers += [Permute(jr.permutation(keys[2 * i], d)), LULinear(d)]
        if i < config.flow_steps:
            layers.append(
                SplineCoupling(
                    d, bins=config.bins, interval=config.interval, width=config.flow_width,
                    depth=config.flow_depth, key=keys[2 * i + 1],
                )  # fmt: skip
            )
    return Chain(layers)


# ----------------------------------------------------------------------------- the model


@register
class NCDS(AbstractFieldModel):
    """A neural contractive dynamical system: a first-order field on positions, the pullback
    through a learned diffeomorphism `φ` of a latent field whose Jacobian is parametrised
    negative definite and which is integrated from the goal's image `φ(g)`.

    **Arguments:**

    - `d`: configuration dimension.
    - `config`: an `NCDSConfig`, or its fields (`width`, `depth`, `eps`, `nodes`,
      `flow_steps`, `bins`, `interval`, `flow_width`, `flow_depth`) as keywords.
    - `normaliser`: the data's `Normaliser` (default: identity; `fit` sets it from data).
    - `goal`: the equilibrium `(d,)`, normalised units (default: the origin, see
      `data_goal`).
    - `key`: a `jax.random` key.

    ```python
    model = gcf.baselines.NCDS(2, key=jr.key(0))
    qs = model.predict_normalised(x0, ts)     # (len(ts), 2) positions, towards the goal
    ```
    """

    net: eqx.nn.MLP
    goal: Frozen
    normaliser: Normaliser
    # `φ`; None with `flow_steps = 0` (then the leaves are those of the saves from before
    # the flow, which therefore still load).
    flow: Chain | None
    config: NCDSConfig = eqx.field(static=True)
    family: ClassVar[str] = "ncds"
    order: ClassVar[int] = 1
    config_type: ClassVar[type] = NCDSConfig
    # `gcf train --model ncds`'s training. The authors run 100 epochs of minibatches of 100
    # pairs over 3 LASA demonstrations (about 3000 Adam steps at 1e-3, no weight decay);
    # `fit` is full batch, so the same number of steps. At their rate 3000 full-batch
    # steps leave the flow far from fitted: on LASA Leaf_2 (seed 0, default config) DTWD
    # 1841 mm and convergence ratio 0.32 at 1e-3 (the loss still falling), 559 mm and 0.63
    # at 3e-3, 228 mm and 0.80 at 1e-2 (seed 1: 222 mm, 0.44); hence 1e-2. At a constant
    # 1e-2 the full-batch loss jumps out of where it was going and does not come back: on
    # Snake its best was 0.043 at step 580 and the fit 2408 mm, on DigiLeTs `e` 31.8, where
    # the rate falling along a half cosine to 1e-4 gives 366 mm and 27.8 (best loss 0.012
    # and 0.019) and leaves Leaf_2 at 228 mm (256 at the constant rate); 3e-3 constant gives
    # 771 mm and 28.1. Hence the decay.
    training: ClassVar[dict] = authors_training(epochs=3000, lr=1e-2, l2=0.0, lr_final=1e-4)

    def __init__(
        self, d, *, config=None, normaliser=None, goal=None, key: PRNGKeyArray, **kwargs
    ):  # `goal` unannotated: a bad one gets our ValueError
        self.config = config = init_config(NCDS, d, config, kwargs)
        self.goal = goal_leaf(goal, d)
        net = eqx.nn.MLP(d, d * d, config.width, config.depth, activation=jnp.tanh, key=key)
        # The authors' `init_weights`: Xavier-uniform weights, biases 0.01.
        init = jax.nn.initializers.glorot_uniform()
        self.net = reinit_linear(net, init, key=jax.random.fold_in(key, 1), bias=0.01)
        self.normaliser = Normaliser() if normaliser is None else normaliser
        flow_key = jax.random.fold_in(key, 2)
        self.flow = make_flow(d, config, key=flow_key) if config.flow_steps else None

    def jacobian(self, z: Float[Array, " d"]) -> Float[Array, "d d"]:
        """The parametrised Jacobian `-(J_θ(z)ᵀ J_θ(z) + ε I)` of the latent field at the
        latent point `z`: symmetric negative definite, its eigenvalues at most `-ε`."""
        d = self.d
        A = self.net(z).reshape(d, d)
        return -(A.T @ A) - self.config.eps * jnp.eye(d, dtype=z.dtype)

    def encode(self, q: Float[Array, " d"]) -> Float[Array, " d"]:
        """`φ(q)`, the latent point of the position `q` (`q` itself without a flow)."""
        return q if self.flow is None else self.flow.transform(q)

    def decode(self, z: Float[Array, " d"]) -> Float[Array, " d"]:
        """`φ⁻¹(z)`, the position of the latent point `z`."""
        return z if self.flow is None else self.flow.inverse(z)

    def latent_goal(self) -> Float[Array, " d"]:
        """`φ(g)`, the latent field's equilibrium."""
        return self.encode(self.goal.get())

    def latent_field(self, z: Float[Array, " d"]) -> Float[Array, " d"]:
        """`∫₀¹ J(z_g + t (z - z_g)) (z - z_g) dt` at the latent point `z`, `z_g = φ(g)`."""
        t, w = _gauss_legendre(self.config.nodes)
        g = self.latent_goal()
        u = z - g
        path = g + jnp.asarray(t, z.dtype)[:, None] * u
        Js = jax.vmap(self.jacobian)(path)
        return jnp.einsum("n,nij,j->i", jnp.asarray(w, z.dtype), Js, u)

    def vector_field(self, q: Float[Array, " d"]) -> Float[Array, " d"]:
        """`J_φ(q)⁻¹ f(φ(q))` at the position `q` (normalised units): the latent field
        pulled back; `f(q)` itself without a flow."""
        if self.flow is None:
            return self.latent_field(q)
        # J_φ(q)⁻¹ = J_{φ⁻¹}(φ(q)): one tangent through the exact inverse (`φ` is a bijection
        # of R^d) instead of the d tangents of J_φ and a solve.
        z = self.flow.transform(q)
        return jax.jvp(self.flow.inverse, (z,), (self.latent_field(z),))[1]


@dataclasses.dataclass(frozen=True)
class NCDSLoss(DerivativeLoss):
    """An `NCDS`'s training loss: the mean squared error of its field against the data's
    velocities, the finite differences of the positions (`DerivativeLoss`).

    ```python
    gcf.fit(model, dataset, config, loss=gcf.baselines.NCDSLoss())
    ```
    """


default_loss.register(NCDS, lambda model, config: NCDSLoss())
