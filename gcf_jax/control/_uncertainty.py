"""The uncertainty that the controller penalises, and its level on the data."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._checks import check_type
from .._model import GCF
from ..canonical import start_state
from ._config import UNCERTAINTIES, ControlConfig


def uncertainty(model: GCF, z: Float[Array, " D"], config: ControlConfig) -> Float[Array, ""]:
    """The ensemble's uncertainty at the latent state `z`, as `config.uncertainty` measures it.

    - `"latent"`: `GCF.sigma_z(z)`, the members' disagreement on the re-encoding of the
      ensemble's decoding of `z` (paper eq. 14).
    - `"position"`: `GCF.sigma_x_normalised` at the start state of the position that `z`
      decodes to, `(q, 0, config.start_action)`: the uncertainty map's `σ_x` on the start
      manifold. It asks how far the position is from the data, whatever the motion there:
      the members agree on the momenta of moving states only along the demonstrations'
      own path, so `σ_z` along a rollout measures its speed as much as its place.

    ```python
    sigma = gcf.control.uncertainty(model, z, config)
    ```
    """
    if config.uncertainty == "latent":
        return model.sigma_z(z)
    d = model.d
    q = jnp.mean(model.decode_normalised(z), axis=0)[:d]
    x = jnp.concatenate([q, jnp.zeros(d, q.dtype), jnp.full((1,), config.start_action, q.dtype)])
    return model.sigma_x_normalised(x)


def uncertainty_floor(model: GCF, dataset, *, quantile: float = 0.95, uncertainty: str = "latent") -> float:
    """The ensemble's uncertainty on its own demonstrations, a `ControlConfig.sigma_floor`.

    **Arguments:**

    - `model`: a `GCF`.
    - `dataset`: its training data (normalised states).
    - `quantile`: which quantile over the data, in `[0, 1]`.
    - `uncertainty`: the measure (`ControlConfig.uncertainty`): `"latent"`, `σ_z` at the
      encodings of the data's states; `"position"`, `σ_x` at start states
      (`gcf.canonical.start_state`) on every demonstration position.

    **Returns:** that quantile, a float (normalised units).

    ```python
    config = gcf.control.ControlConfig(sigma_floor=gcf.control.uncertainty_floor(model, data))
    ```
    """
    check_type("model", model, GCF, "gcf.GCF")
    if not 0.0 <= quantile <= 1.0:
        raise ValueError(f"`quantile` must be in [0, 1], got {quantile!r}.")
    if uncertainty not in UNCERTAINTIES:
        raise ValueError(f"`uncertainty` must be one of {UNCERTAINTIES}, got {uncertainty!r}.")
    states = np.concatenate(dataset.states)
    if states.shape[-1] != 2 * model.d + 1:
        raise ValueError(
            f"`dataset` must have states of width {2 * model.d + 1} like the model, "
            f"got {states.shape[-1]}."
        )
    if uncertainty == "position":
        # The uncertainty map's own batched program: the floor compiles nothing new.
        from ..evaluate import position_starts, sigma_x_many

        sigma = np.asarray(sigma_x_many(model, jnp.asarray(position_starts(dataset))))
    else:
        sigma = np.asarray(_sigma_z_on_states(model, jnp.asarray(states)))
    finite = np.isfinite(sigma)
    if not finite.any():
        raise ValueError("`model`'s uncertainty is not finite on any state of `dataset`.")
    # States where the maps overflow say nothing about the ensemble's level on the data.
    return float(np.quantile(sigma[finite], quantile))


def data_start_action(dataset) -> float:
    """The action of the dataset's start states (`gcf.canonical.start_state`, normalised
    units): `ControlConfig.start_action` for `uncertainty="position"`."""
    return float(start_state(np.zeros(dataset.dim), dataset=dataset, units="normalised")[-1])


@eqx.filter_jit
def _sigma_z_on_states(model: GCF, states):
    z = jax.vmap(model.encode_mean_normalised)(states)
    return jax.vmap(model.sigma_z)(z)
