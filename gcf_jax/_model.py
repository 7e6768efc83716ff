"""The GCF model: an ensemble of contactomorphisms over one latent contact system (paper §4–5)."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
from jaxtyping import Array, ArrayLike, Float, PRNGKeyArray

from . import hamiltonians
from ._coupling import CouplingMap, check_coupling_config
from ._flow import AbstractComposition, Contactomorphism, FlowConfig
from ._contact import contact_vector_field, image_and_conformal_factor
from ._integrate import latent_rollout
from ._checks import (
    Integer, Real, check_choice, check_count, check_finite, check_positive, check_state,
    check_type, store_scalars,
)
from ._family import AbstractModel, ModelConfig, init_config, register, skeleton
from ._normaliser import Normaliser

# The kinds of member map (`GCFConfig.maps`): one constructor signature, and the interface
# of `AbstractComposition` that encoding, decoding and the losses use.
MAPS: dict[str, type] = {"contact": Contactomorphism, "diffeo": CouplingMap}


@dataclasses.dataclass(frozen=True)
class GCFConfig(ModelConfig):
    """The hyperparameters that rebuild a `GCF`, written once (saved beside its weights).

    **Fields:**

    - `d`: configuration dimension.
    - `ensemble`: number of members `N` (1 = Algorithm 1, no uncertainty).
    - `num_flows`: flows `K` per member's map (paper 12).
    - `latent`: the latent Hamiltonian, a `gcf.hamiltonians.AbstractHamiltonian`
      (default `damped`, the paper's `H_B`; `Damped(gamma)`, `harmonic`, `safe`), or its name.
    - `latent_rate`: latent time per unit of normalised data time.
    - `flow`: each flow's `gcf.FlowConfig`.
    - `maps`: each member's map: `"contact"` (default, a `gcf.Contactomorphism`) or
      `"diffeo"` (the ablation: a `gcf.CouplingMap`, invertible but not contact; the
      contact-only fields of `flow` must keep their defaults).
    """

    ensemble: Integer = 5
    num_flows: Integer = 12
    latent: hamiltonians.AbstractHamiltonian | str = hamiltonians.damped
    latent_rate: Real = 1.0
    flow: FlowConfig = FlowConfig()
    maps: str = "contact"

    def __post_init__(self):
        store_scalars(self)
        check_count(d=self.d, ensemble=self.ensemble, num_flows=self.num_flows)
        if isinstance(self.latent, str):
            object.__setattr__(self, "latent", hamiltonians.get(self.latent))
        if not isinstance(self.latent, hamiltonians.AbstractHamiltonian):
            raise ValueError(
                f"`latent` must be a gcf.hamiltonians.AbstractHamiltonian or one of "
                f"{sorted(hamiltonians.LATENTS)}, got {self.latent!r}."
            )
        check_positive(latent_rate=self.latent_rate)
        object.__setattr__(self, "latent_rate", float(self.latent_rate))
        if not isinstance(self.flow, FlowConfig):
            raise ValueError(f"`flow` must be a gcf.FlowConfig, got {self.flow!r}.")
        check_choice("maps", self.maps, tuple(MAPS))
        if self.maps == "diffeo":
            check_coupling_config(self.flow)

    @classmethod
    def make(cls, d: int, **kwargs) -> GCFConfig:
        """A config from keyword arguments: its own fields and `FlowConfig`'s, flat."""
        own = {f.name for f in dataclasses.fields(cls)} - {"d", "flow"}
        flow = {k: v for k, v in kwargs.items() if k not in own}
        return cls(d, flow=FlowConfig(**flow), **{k: v for k, v in kwargs.items() if k in own})

    def to_json(self) -> dict:
        """A JSON-ready dict; `from_json` inverts it."""
        return {
            "d": self.d,
            "ensemble": self.ensemble,
            "num_flows": self.num_flows,
            "latent": self.latent.name,
            "latent_params": self.latent.params(),
            "latent_rate": self.latent_rate,
            "flow": dataclasses.asdict(self.flow),
            "maps": self.maps,
        }

    @classmethod
    def from_json(cls, data: dict) -> GCFConfig:
        """The config of a `to_json` dict (or of the flat dict of the first save format).

        Fields that an older save lacks (`maps`, new `FlowConfig` fields) take their
        defaults, which are what those saves ran."""
        data = dict(data)
        params = data.pop("latent_params", {})
        if "latent_damping" in data:  # first format: the damping of `damped`, flat
            damping = data.pop("latent_damping")
            params = {"gamma": damping} if data.get("latent", "damped") == "damped" else {}
        latent = hamiltonians.get(data.pop("latent", "damped"), **params)
        flow = data.pop("flow", None)
        if flow is None:
            names = {f.name for f in dataclasses.fields(FlowConfig)}
            flow = {k: data.pop(k) for k in list(data) if k in names}
        return cls(latent=latent, flow=FlowConfig(**flow), **data)


def _members(fn):
    # Apply `fn(member, x)` with every ensemble member to one shared state.
    def apply(maps: AbstractComposition, x: Array) -> Array:
        return eqx.filter_vmap(fn, in_axes=(eqx.if_array(0), None))(maps, x)

    return apply


_encode_all = _members(lambda m, x: m.forward_unchecked(x))
_decode_all = _members(lambda m, z: m.inverse_unchecked(z))


@eqx.filter_jit
def _compiled(model: "GCF", method: str, x: Array) -> Array:
    # The user-unit methods after their checks: one compilation per model structure and
    # method (`method` is static), so that a host loop calling `vector_field` does not
    # re-trace the members' vmapped inverses op by op at every call.
    return getattr(model, method)(x)


@eqx.filter_jit
def _compiled_controlled(model: "GCF", x: Array, control, obstacle) -> Array:
    # `vector_field` with control: the plan's solve is compiled with the field.
    return model.vector_field_unchecked(x, control=control, obstacle=obstacle)


@register
class GCF(AbstractModel):
    """Geometric Contact Flow: an ensemble of learned contactomorphisms over a latent system.

    The ensemble is **one** `Contactomorphism` (or, with `maps="diffeo"`, one
    `CouplingMap`) whose array leaves carry a leading member axis (built by
    `eqx.filter_vmap` over keys). Every member maps ambient states (normalised
    units) to one shared latent space where the simple contact Hamiltonian `latent` runs.
    Public methods take and return data in the user's units; the normaliser converts.

    - `predict(x0, ts)`: encode `x0` with every member and average, run the latent flow once,
      decode every latent state with every member and average. The networks run once
      forward and once backward per output state, never inside the latent integration.
    - `sigma_x(x)`, `sigma_z(z)`: the ensemble's disagreement (paper eq. 14), summed
      variances in normalised units.

    **Arguments:**

    - `d`: configuration dimension.
    - `config`: a `GCFConfig`, or its fields and `FlowConfig`'s as keyword arguments:
      `ensemble` (5), `num_flows` (12), `latent` (`gcf.hamiltonians.damped`), `latent_rate`
      (1), `maps` (`"contact"`), `features` (200), `tau` (0.2), `bandwidth`, `bound`,
      `fstep`, `init_scale`, `shared_features`, `trig`, `mass`, `potential_f`, `network`.
    - `normaliser`: the data's `Normaliser` (default: identity; `fit` sets it from data).
    - `key`: a `jax.random` key.

    ```python
    model = gcf.GCF(2, ensemble=5, key=jr.key(0))
    xs = model.predict(x0, ts)        # (len(ts), 5)
    gcf.GCF(2, mass=False, potential_f=False, network="mlp", key=jr.key(0))  # ablations
    gcf.GCF(2, maps="diffeo", key=jr.key(0))  # members are general diffeomorphisms
    ```
    """

    maps: AbstractComposition
    normaliser: Normaliser
    config: GCFConfig = eqx.field(static=True)
    family: ClassVar[str] = "gcf"
    config_type: ClassVar[type] = GCFConfig

    def __init__(
        self,
        d: int,
        *,
        config: GCFConfig | None = None,
        normaliser: Normaliser | None = None,
        key: PRNGKeyArray,
        **kwargs,
    ):
        self.config = config = init_config(GCF, d, config, kwargs)
        cls = MAPS[config.maps]
        make = lambda k: cls(d, num_flows=config.num_flows, config=config.flow, key=k)
        self.maps = eqx.filter_vmap(make)(jr.split(key, config.ensemble))
        self.normaliser = Normaliser() if normaliser is None else normaliser

    @property
    def ensemble(self) -> int:
        return self.config.ensemble

    @property
    def latent(self) -> hamiltonians.AbstractHamiltonian:
        """The latent Hamiltonian."""
        return self.config.latent

    def member(self, n: int) -> AbstractComposition:
        """The `n`-th member's map (a contactomorphism unless `maps="diffeo"`)."""
        if not 0 <= n < self.ensemble:
            raise ValueError(f"`n` must be in [0, {self.ensemble}), got {n}.")
        params, static = eqx.partition(self.maps, eqx.is_array)
        return eqx.combine(jax.tree.map(lambda a: a[n], params), static)

    # ------------------------------------------------------------------ normalised units

    def encode_normalised(self, x: Float[Array, " D"]) -> Float[Array, "N D"]:
        """Every member's latent image of one normalised state."""
        return _encode_all(self.maps, x)

    def encode_mean_normalised(self, x: Float[Array, " D"]) -> Float[Array, " D"]:
        """The ensemble's latent image of one normalised state: the mean of the members'."""
        return jnp.mean(self.encode_normalised(x), axis=0)

    def decode_normalised(self, z: Float[Array, " D"]) -> Float[Array, "N D"]:
        """Every member's ambient (normalised) preimage of one latent state."""
        return _decode_all(self.maps, z)

    def latent_trajectory(self, z0: Float[Array, " D"], ts: Float[Array, " T"]) -> Float[Array, "T D"]:
        """The latent flow from `z0` at the normalised times `ts` (networks not involved)."""
        return latent_rollout(self.latent, z0, jnp.diff(ts), rate=self.config.latent_rate)

    def predict_normalised(self, x0: Float[Array, " D"], ts: Float[Array, " T"]) -> Float[Array, "T D"]:
        """`predict` in normalised units and times."""
        z0 = self.encode_mean_normalised(x0)
        zs = self.latent_trajectory(z0, ts)
        return jnp.mean(jax.vmap(self.decode_normalised)(zs), axis=1)

    def latent_velocity(self, z: Float[Array, " D"]) -> Float[Array, " D"]:
        """The latent contact field at `z`, at the latent clock (`latent_rate`), per unit of
        normalised time: what `latent_trajectory` integrates."""
        return self.config.latent_rate * contact_vector_field(self.latent)(0.0, z, None)

    def pushforward_normalised(self, z: Float[Array, " D"], zdot: Float[Array, " D"]) -> Float[Array, " D"]:
        """The ambient velocity of the ensemble-mean decoding along a latent velocity `zdot`
        at `z` (normalised units): `d/dt mean_n phi_n^{-1}(z(t))`."""
        decode_mean = lambda z: jnp.mean(self.decode_normalised(z), axis=0)
        return jax.jvp(decode_mean, (z,), (zdot,))[1]

    def vector_field_normalised(self, x: Float[Array, " D"]) -> Float[Array, " D"]:
        """`vector_field` in normalised units and time: the time derivative of
        `predict_normalised(x, ts)` at `ts[0]`."""
        zbar = self.encode_mean_normalised(x)
        return self.pushforward_normalised(zbar, self.latent_velocity(zbar))

    def hamiltonian_normalised(self, x: Float[Array, " D"]) -> Float[Array, " N"]:
        """`hamiltonian` in normalised units and time, unchecked."""
        if self.config.maps != "contact":
            raise ValueError(
                f"`hamiltonian` needs contact maps; this model's maps are {self.config.maps!r} "
                "(their pulled-back field is not a contact Hamiltonian field)."
            )

        def one(member, x):
            # The JVP's primal is the encoding: one pass through the map gives both.
            z, a = image_and_conformal_factor(member.forward_unchecked, x)
            return self.config.latent_rate * self.latent(z) / a

        return _members(one)(self.maps, x)

    def hamiltonian(self, x: ArrayLike) -> Float[Array, " N"]:
        """Every member's ambient contact Hamiltonian at a state in the user's units: what the
        trained model says the demonstrated system's `H(q, p, s)` is.

        A contactomorphism `phi` with `phi*η = a η` (`a`: its conformal factor) pulls the
        latent contact field of `H` back to the contact field of `(H ∘ phi) / a`. Member `n`'s
        ambient Hamiltonian is therefore `H_n(x) = r H(phi_n(x)) / a_n(x)`, `r` the latent
        clock (`latent_rate`), and its field is `X_{H_n}`; equivalently
        `H_n = p·q̇ - ṡ` along that field (`-η(X)`, for any contact field). In the user's
        units (`H` scales as `p²`). The members' mean is the ensemble's estimate, their
        spread its uncertainty. Only for contact maps (`maps="contact"`).

        **Arguments:**

        - `x`: a canonical state `(q, p, s)` `(2d+1,)`, in the user's units.

        **Returns:** `(N,)`, one value per member.

        ```python
        H = model.hamiltonian(x).mean()   # e.g. ½p² + ½q² + γ s for the damped oscillator
        ```
        """
        x = self._check(x, "x")
        norm = self.normaliser
        # eta_user = eta / action_scale and d/dt_user = time_scale d/dt: H scales as a
        # velocity squared (see Normaliser).
        H = _compiled(self, "hamiltonian_normalised", norm.normalise_state(x))
        return H / norm.velocity_scale**2

    def sigma_x_normalised(self, x: Float[Array, " D"]) -> Float[Array, ""]:
        """`Var_n[phi_n^{-1}(mean_m phi_m(x))]`, summed over components (normalised `x`)."""
        z = self.encode_mean_normalised(x)
        return jnp.sum(jnp.var(self.decode_normalised(z), axis=0))

    def sigma_z(self, z: Float[Array, " D"]) -> Float[Array, ""]:
        """`Var_n[phi_n(mean_m phi_m^{-1}(z))]`, summed over components (latent `z`)."""
        x = jnp.mean(self.decode_normalised(z), axis=0)
        return jnp.sum(jnp.var(self.encode_normalised(x), axis=0))

    # ------------------------------------------------------------------ user units

    def _check(self, x, name):
        return check_finite(check_state(x, name=name, d=self.d), name=name)

    def encode(self, x: ArrayLike) -> Float[Array, "N D"]:
        """Every member's latent image of one state given in the user's units."""
        x = self._check(x, "x")
        return _compiled(self, "encode_normalised", self.normaliser.normalise_state(x))

    def decode(self, z: ArrayLike) -> Float[Array, "N D"]:
        """Every member's preimage of one latent state, in the user's units."""
        z = self._check(z, "z")
        return self.normaliser.denormalise_state(_compiled(self, "decode_normalised", z))

    def vector_field(self, x: ArrayLike, *, control=None, obstacle=None) -> Float[Array, " D"]:
        """The learned field at one state, in the user's units: the latent contact field at
        the ensemble's encoding of `x`, pushed through the members' maps and averaged, so
        that following it with small steps is what `predict` integrates. What a controller
        calls at its own rate (`gcf export` serialises it).

        **Arguments:**

        - `x`: a canonical state `(q, p, s)` `(2d+1,)`, in the user's units.
        - `control`: None (the learned field), or a `gcf.control.ControlConfig`: the field
          of the uncertainty-aware control, the first control of the plan solved from `x`
          added to the latent field (`gcf.control.controlled_field_normalised`).
        - `obstacle`: with `control`, a `gcf.control.Obstacle` to avoid, or None.

        **Returns:** `dx/dt` `(2d+1,)`, in the user's units per unit of the user's time.

        ```python
        xdot = model.vector_field(gcf.canonical.start_state([-20.0, 15.0], dataset=ds))
        ```
        """
        if control is None and obstacle is not None:
            raise ValueError("`obstacle` needs `control`: a gcf.control.ControlConfig.")
        if isinstance(x, jax.core.Tracer):  # inside jit: checked at run time
            x = eqx.error_if(x, ~jnp.all(jnp.isfinite(x)), "`x` must be finite.")
            return self.vector_field_unchecked(x, control=control, obstacle=obstacle)
        x = self._check(x, "x")
        if control is None:
            return _compiled(self, "vector_field_unchecked", x)
        from .control import check_field_control

        check_field_control(self, control, obstacle)
        return _compiled_controlled(self, x, control, obstacle)

    def vector_field_unchecked(self, x: Float[Array, " D"], *, control=None, obstacle=None) -> Float[Array, " D"]:
        """`vector_field` without the input checks (what `gcf.export_field` serialises: an
        exported program carries no host callbacks)."""
        norm = self.normaliser
        if control is None:
            xdot = self.vector_field_normalised(norm.normalise_state(x))
        else:
            from .control import controlled_field_normalised

            xdot = controlled_field_normalised(self, norm.normalise_state(x), control, obstacle)
        # The normaliser scales each component and the time: d/dt_user = time_scale d/dt.
        return norm.denormalise_state(xdot) * norm.normalise_time(1.0)

    def sigma_x(self, x: ArrayLike) -> Float[Array, ""]:
        """Ambient uncertainty at a state given in the user's units (normalised variance)."""
        x = self.normaliser.normalise_state(self._check(x, "x"))
        return _compiled(self, "sigma_x_normalised", x)


def single_member(model: GCF, n: int = 0) -> GCF:
    """A one-member `GCF` made of member `n` of `model` (same latent and normaliser).

    With one member `σ_z ≡ 0`, so the uncertainty term of the control vanishes: the
    ablation point of paper Table 6.

    ```python
    one = gcf.single_member(model, 0)
    ```
    """
    check_type("model", model, GCF, "gcf.GCF")
    member = model.member(n)
    maps = jax.tree.map(lambda a: a[None] if eqx.is_array(a) else a, member)
    like = skeleton("gcf", dataclasses.replace(model.config, ensemble=1))
    return eqx.tree_at(lambda m: (m.maps, m.normaliser), like, (maps, model.normaliser))
