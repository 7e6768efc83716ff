"""The GCF model: prediction structure, units, bad input."""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax import _flow
from gcf_jax.canonical import Normaliser

from helpers import TOY, tree_allclose

def test_predict_calls_networks_once_each_way(monkeypatch):
    model = gcf.GCF(2, key=jr.key(5), **TOY)
    calls = {"forward": 0, "inverse": 0}
    for name in calls:
        original = getattr(_flow.ContactFlow, name)

        def counted(self, x, _original=original, _name=name):
            calls[_name] += 1
            return _original(self, x)

        monkeypatch.setattr(_flow.ContactFlow, name, counted)
    ts = jnp.linspace(0.0, 1.0, 50)
    jax.make_jaxpr(model.latent_trajectory)(jnp.zeros(5), ts)
    assert calls == {"forward": 0, "inverse": 0}  # the latent flow never touches the networks
    jax.make_jaxpr(model.predict_normalised)(jnp.zeros(5), ts)
    # The scan over flows traces its body once: one forward trace encodes x0 (all members,
    # by vmap) and one inverse trace decodes all latent states (vmapped over time).
    assert calls == {"forward": 1, "inverse": 1}


def test_predict_shapes_and_units():
    norm = Normaliser(0.01, 0.5)
    model = gcf.GCF(2, key=jr.key(6), normaliser=norm, **TOY)
    x0 = jnp.array([30.0, -20.0, 1.0, 1.0, 5.0])
    ts = jnp.linspace(0.0, 2.0, 11)
    xs = model.predict(x0, ts)
    assert xs.shape == (11, 5)
    # Encode, average over members, decode, average: close to x0 but not exact (members differ).
    assert np.allclose(xs[0], x0, rtol=1e-2, atol=5e-2)
    assert model.encode(x0).shape == (2, 5) and model.decode(jnp.zeros(5)).shape == (2, 5)
    assert model.sigma_x(x0).shape == () and model.sigma_z(jnp.zeros(5)) >= 0


@pytest.mark.parametrize(
    "kwargs, match",
    [({"ensemble": 0}, "ensemble"), ({"latent": "nope"}, "latent"), ({"latent_rate": -1.0}, "latent_rate"),
     ({"tau": 0.0}, "tau"), ({"num_flows": 0}, "num_flows")],
)
def test_bad_model_hyperparameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gcf.GCF(2, key=jr.key(0), **{**TOY, **kwargs})




def test_bad_state_at_call_time():
    model = gcf.GCF(2, key=jr.key(0), **TOY)
    with pytest.raises(ValueError, match="x0"):
        model.predict(jnp.zeros(4), jnp.linspace(0, 1, 3))
    with pytest.raises(Exception, match="x0.*NaN"):
        model.predict(jnp.full(5, jnp.nan), jnp.linspace(0, 1, 3))


def test_single_member_is_that_member(data):
    model = gcf.GCF(2, key=jr.key(8), **{**TOY, "ensemble": 3})
    one = gcf.single_member(model, 1)
    x = jnp.asarray(data.states[0][5])
    assert one.ensemble == 1 and one.config.flow == model.config.flow
    assert np.allclose(one.encode_normalised(x)[0], model.encode_normalised(x)[1], atol=1e-6)
    assert float(one.sigma_x_normalised(x)) == 0.0
    with pytest.raises(ValueError, match="n"):
        gcf.single_member(model, 3)


def test_config_object_or_keywords():
    config = gcf.GCFConfig.make(2, **TOY)
    a = gcf.GCF(2, config=config, key=jr.key(0))
    b = gcf.GCF(2, key=jr.key(0), **TOY)
    assert a.config == b.config and tree_allclose(a, b, rtol=0, atol=0)
    with pytest.raises(ValueError, match="not both"):
        gcf.GCF(2, config=config, key=jr.key(0), ensemble=3)
    with pytest.raises(ValueError, match="d = 3"):
        gcf.GCF(3, config=config, key=jr.key(0))
    with pytest.raises(ValueError, match="not both"):
        gcf.ContactFlow(2, config=gcf.FlowConfig(), features=3, key=jr.key(0))


def test_ambient_hamiltonian_generates_each_members_field(x64, getkey):
    # H_n = r H(phi_n(x)) / a_n(x) is member n's contact Hamiltonian: -eta(X_n) for the
    # latent field pulled back through phi_n (autodiff), to rounding in float64.
    model = gcf.GCF(1, ensemble=2, num_flows=3, features=16, init_scale=0.3, latent_rate=1.7, key=getkey())
    x = jnp.array([0.3, -0.2, 0.6])
    field = gcf.contact_vector_field(model.latent)
    got = model.hamiltonian_normalised(x)
    for n in range(2):
        member = model.member(n)
        z = member.forward_unchecked(x)
        xdot = jax.jvp(member.inverse_unchecked, (z,), (1.7 * field(0.0, z, None),))[1]
        np.testing.assert_allclose(got[n], -gcf.contact_form(x) @ xdot, rtol=1e-10)
    assert not np.allclose(got[0], got[1])  # the members differ, so the check can fail


def test_ambient_hamiltonian_in_user_units_is_p_qdot_minus_sdot():
    # One member, on a normaliser that scales positions and time: H = p·q̇ - ṡ of the field
    # that `vector_field` returns in the same units.
    model = gcf.GCF(2, ensemble=1, num_flows=2, features=8, init_scale=0.3, key=jr.key(1))
    model = eqx.tree_at(lambda m: m.normaliser, model, Normaliser(pos_scale=0.05, time_scale=0.3))
    x = jnp.array([4.0, -3.0, 1.5, 0.5, 2.0])
    xdot = model.vector_field(x)
    expected = jnp.dot(x[2:4], xdot[:2]) - xdot[-1]
    np.testing.assert_allclose(model.hamiltonian(x), [expected], rtol=1e-4)
    with pytest.raises(ValueError, match="contact maps"):
        gcf.GCF(2, ensemble=1, num_flows=2, features=8, maps="diffeo", key=jr.key(0)).hamiltonian(x)
