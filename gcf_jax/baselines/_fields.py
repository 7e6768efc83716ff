"""What the vector-field baselines (HNN, DHNN, NCDS) share: a model that is one autonomous
vector field, rolled out by RK4 at the data's steps, and trained by regression on the
data's finite-difference time derivatives rather than through rollouts.

- `AbstractFieldModel`: `vector_field` is abstract; `step`, `rollout` and
  `predict_normalised` are written here once, for first- and second-order models.
- `interval_derivatives`: the derivative targets of a `Batch`.
- `DerivativeLoss`: the mean squared error between the field and those targets.
- `hamiltonian_field`, `gradient_field`: the two parts of a (dissipative) Hamiltonian field
  on canonical states, which leave the action `s` constant.
- `reinit_linear`, `authors_training`: initialisation and training settings in the form
  the three modules take from their authors' code.
- `goal_leaf`: the checked, non-trained goal of the goal-directed baselines (EF, NCDS).
"""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, PRNGKeyArray

from .._batch import Batch
from .._checks import check_state
from .._family import AbstractModel
from .._integrate import rk4
from ..nn import Frozen


class AbstractFieldModel(AbstractModel):
    """A model that is one autonomous vector field `xdot = f(x)` on its own state: the
    canonical state `(q, p, s)` of shape `(2d+1,)` for `order == 2`, the position `(d,)` for
    `order == 1`.

    Subclasses define `vector_field`. Rollouts take one classical RK4 step per interval of
    the requested times (the data are sampled finely enough for that, as for
    `gcf.baselines.MLPField`); a step of size 0 is the identity, so padded steps change
    nothing.
    """

    @abc.abstractmethod
    def vector_field(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        """The time derivative of the model's state `x` (normalised units)."""

    def step(self, x: Float[Array, " n"], dt) -> Float[Array, " n"]:
        """One RK4 step of size `dt` (normalised time)."""
        return rk4(self.vector_field, x, dt)

    def rollout(self, x0: Float[Array, " n"], dts: Float[Array, " S"]) -> Float[Array, "S+1 n"]:
        """The model's states after each step in `dts`, first row `x0`."""

        def body(x, dt):
            x = self.step(x, dt)
            return x, x

        _, xs = jax.lax.scan(body, x0, dts)
        return jnp.concatenate([x0[None], xs], axis=0)

    def predict_normalised(self, x0: ArrayLike, ts: ArrayLike) -> Float[Array, "T n"]:
        """The trajectory from the canonical state `x0` at the times `ts` (both normalised;
        `ts[0]` is `x0`'s).

        **Arguments:**

        - `x0`: a canonical state `(2d+1,)`; a first-order model reads its position.
        - `ts`: increasing times `(T,)`.

        **Returns:** the states `(T, 2d+1)`, or the positions `(T, d)` for `order == 1`.

        ```python
        xs = model.predict_normalised(dataset.states[0][0], dataset.times[0])
        ```
        """
        x0 = check_state(x0, name="x0", d=self.d)
        ts = jnp.asarray(ts, dtype=x0.dtype)
        if ts.ndim != 1 or ts.shape[0] < 1:
            raise ValueError(f"`ts` must be a 1-D array of times, got shape {ts.shape}.")
        x = x0 if self.order == 2 else x0[: self.d]
        return self.rollout(x, jnp.diff(ts))


# ----------------------------------------------------------------------- canonical fields


def _phase_gradient(f: Callable, x: Float[Array, " D"]) -> Float[Array, " D-1"]:
    # The gradient with respect to (q, p) only: these networks never see the action s.
    d = (x.shape[0] - 1) // 2
    return jax.grad(f)(x[: 2 * d])


def hamiltonian_field(H: Callable, x: Float[Array, " D"]) -> Float[Array, " D"]:
    """The symplectic gradient `(dH/dp, -dH/dq, 0)` of `H(q, p)` (a function of the
    `(2d,)` phase-space point) at the canonical state `x`: a Hamiltonian field, with the
    action `s` constant."""
    g = _phase_gradient(H, x)
    d = g.shape[0] // 2
    return jnp.concatenate([g[d:], -g[:d], jnp.zeros(1, x.dtype)])


def gradient_field(D: Callable, x: Float[Array, " D"]) -> Float[Array, " D"]:
    """The gradient `(dD/dq, dD/dp, 0)` of `D(q, p)` at the canonical state `x`: an
    irrotational field on phase space, with the action `s` constant."""
    return jnp.concatenate([_phase_gradient(D, x), jnp.zeros(1, x.dtype)])


# ------------------------------------------------------------------------------ training


def interval_derivatives(
    batch: Batch,
) -> tuple[Float[Array, "N D"], Float[Array, "N D"], Bool[Array, " N"]]:
    """Finite-difference time derivatives of a batch's states, one per time interval.

    Interval `k` of a demonstration gives the midpoint state `(x_k + x_{k+1}) / 2` and the
    rate `(x_{k+1} - x_k) / dt_k`: the derivative there to second order in `dt`, where a
    one-sided difference at `x_k` is only first order. Intervals that touch padding are
    not valid (padded steps have `dt = 0`).

    **Returns:** `(points, rates, valid)`, flattened over demonstrations and intervals:
    shapes `(N, 2d+1)`, `(N, 2d+1)`, `(N,)` with `N = B (T - 1)`.
    """
    x = batch.states
    valid = batch.mask[:, 1:] & batch.mask[:, :-1] & (batch.dts > 0)
    # A safe divisor, so that padded intervals give 0 rather than NaN (even in gradients).
    dt = jnp.where(valid, batch.dts, 1.0)[..., None]
    rates = jnp.where(valid[..., None], (x[:, 1:] - x[:, :-1]) / dt, 0.0)
    points = 0.5 * (x[:, 1:] + x[:, :-1])
    D = x.shape[-1]
    return points.reshape(-1, D), rates.reshape(-1, D), valid.reshape(-1)


@dataclasses.dataclass(frozen=True)
class DerivativeLoss:
    """Mean squared error between a field model's vector field and the data's
    finite-difference derivatives (`interval_derivatives`), over the valid intervals of a
    batch, as a training loss of `gcf.fit`.

    The error is the mean over the components the model has dynamics for: `(q, p)` for a
    second-order model (its field keeps `s` constant, so `s`'s rate is no target), `q` for
    a first-order one. The loss needs no rollout, so the shooting `horizon` is ignored.
    """

    def __call__(self, model: AbstractFieldModel, batch: Batch, key, horizon) -> Float[Array, ""]:
        del key, horizon  # deterministic, and no rollout
        d = model.d
        points, rates, valid = interval_derivatives(batch)
        k = 2 * d if model.order == 2 else d
        states = points if model.order == 2 else points[:, :d]
        pred = jax.vmap(model.vector_field)(states)[:, :k]
        err = jnp.mean((pred - rates[:, :k]) ** 2, axis=-1)
        return jnp.sum(jnp.where(valid, err, 0.0)) / jnp.maximum(jnp.sum(valid), 1)


# ------------------------------------------------------------------- authors' settings


def reinit_linear(
    mlp: eqx.nn.MLP, weight_init: Callable, *, key: PRNGKeyArray, bias: float | None = None
) -> eqx.nn.MLP:
    """`mlp` with every layer's weights drawn anew from the `jax.nn.initializers` function
    `weight_init` (and, with `bias`, every bias set to that constant): how PyTorch code
    that re-initialises its `nn.Linear` layers is written in Equinox."""
    keys = jr.split(key, len(mlp.layers))
    layers = []
    for layer, k in zip(mlp.layers, keys):
        layer = eqx.tree_at(
            lambda l: l.weight, layer, weight_init(k, layer.weight.shape, layer.weight.dtype)
        )
        if bias is not None and layer.bias is not None:
            layer = eqx.tree_at(lambda l: l.bias, layer, jnp.full_like(layer.bias, bias))
        layers.append(layer)
    return eqx.tree_at(lambda m: m.layers, mlp, tuple(layers))


def authors_training(*, epochs: int, lr: float, l2: float, lr_final: float | None = None) -> dict:
    """A baseline's `training` (`gcf.TrainConfig` fields) from its authors' Adam run: full
    batch for `epochs` steps at the constant rate `lr` with L2 weight decay `l2` (PyTorch's
    `Adam(weight_decay=...)` adds `l2 · θ` to the gradient, as `TrainConfig.l2` does).

    None of the three clips gradients or decays the learning rate: `clip` is set where it
    never binds (`TrainConfig` needs a finite one) and the plateau patience past any run.
    `lr_final` departs from the authors where their constant rate was measured not to
    settle in full batch (NCDS): the rate then falls to it along a half cosine.
    """
    return dict(
        epochs=epochs, lr=lr, lr_final=lr_final, l2=l2, clip=1e6, plateau_patience=1_000_000,
        max_loss=math.inf, keep_best=True, chunk=50,
    )  # fmt: skip


def goal_leaf(goal, d: int) -> Frozen:
    """The equilibrium of a goal-directed model as a non-trained leaf: `goal` `(d,)` in
    normalised units, None for the origin (where the library's loaders put every
    demonstration's end). A `ValueError` names a bad one."""
    dtype = jnp.result_type(float)
    goal = jnp.zeros(d, dtype) if goal is None else jnp.asarray(goal, dtype)
    # A goal traced by a transformation of the constructor is checked for its shape only.
    # Checked in NumPy: inside a trace, jnp on a concrete goal would give a tracer.
    concrete = not isinstance(goal, jax.core.Tracer)
    if goal.shape != (d,) or (concrete and not np.all(np.isfinite(np.asarray(goal)))):
        raise ValueError(f"`goal` must be a finite position of shape ({d},), got {goal!r}.")
    return Frozen(goal)
