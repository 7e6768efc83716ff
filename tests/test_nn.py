import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax.nn import MLP, RBF, RFF, Frozen, cos_sin, poly_cos_sin, trainable


def _nets(key):
    k1, k2, k3 = jr.split(key, 3)
    return {
        "rff": RFF(3, features=16, init_scale=1.0, key=k1),
        "rbf": RBF(3, features=16, init_scale=1.0, key=k2),
        "mlp": MLP(3, width=8, depth=2, init_scale=1.0, key=k3),
    }


@pytest.mark.parametrize("name", ["rff", "rbf", "mlp"])
def test_value_and_grad_matches_autodiff(name, x64, getkey):
    net = _nets(getkey())[name]
    xs = jr.normal(getkey(), (5, 3), dtype=jnp.float64)
    for x in xs:
        f, g = net.value_and_grad(x)
        assert f.dtype == jnp.float64
        f_ref, g_ref = jax.value_and_grad(lambda y: net.value_and_grad(y)[0])(x)
        np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12)
        assert jnp.abs(f) > 1e-6 and jnp.linalg.norm(g) > 1e-6  # nontrivial
        np.testing.assert_allclose(net(x), f, rtol=0, atol=0)


def test_rff_formula(x64, getkey):
    net = RFF(2, features=8, bandwidth=0.5, bound=3.0, init_scale=1.0, key=getkey())
    x = jnp.array([0.3, -0.7])
    omega, beta, a = net.omega.value, net.phase.value, net.weight
    ref = 3.0 * jnp.tanh(math.sqrt(2 / 8) * jnp.sum(a * jnp.cos(omega @ x + beta)))
    np.testing.assert_allclose(net(x), ref, rtol=1e-14)
    # Frequencies ~ N(0, 1/l^2): bandwidth 0.5 gives std 2.
    big = RFF(2, features=4000, bandwidth=0.5, key=getkey())
    assert 1.9 < float(jnp.std(big.omega.value)) < 2.1
    assert 0.0 <= float(big.phase.value.min()) and float(big.phase.value.max()) < 2 * math.pi


def test_rff_bounded(getkey):
    net = RFF(2, features=32, bound=2.0, init_scale=100.0, key=getkey())
    xs = jr.normal(getkey(), (100, 2)) * 5
    f = jax.vmap(net)(xs)
    assert jnp.all(jnp.abs(f) <= 2.0) and jnp.max(jnp.abs(f)) > 1.9


def test_poly_cos_sin_accuracy():
    theta = jnp.linspace(-50.0, 50.0, 200_001, dtype=jnp.float32)
    c, s = jax.jit(poly_cos_sin)(theta)
    assert c.dtype == jnp.float32
    assert float(jnp.max(jnp.abs(c - jnp.cos(theta)))) <= 5e-6
    assert float(jnp.max(jnp.abs(s - jnp.sin(theta)))) <= 5e-6


@pytest.mark.parametrize("trig", ["native", "poly"])
def test_cos_sin_dispatch(trig):
    theta = jnp.linspace(-5.0, 5.0, 101)
    c, s = cos_sin(theta, trig)
    np.testing.assert_allclose(c, jnp.cos(theta), atol=5e-6)
    np.testing.assert_allclose(s, jnp.sin(theta), atol=5e-6)


def test_poly_and_native_rff_agree(getkey):
    key = getkey()
    native = RFF(2, features=32, init_scale=1.0, trig="native", key=key)
    poly = RFF(2, features=32, init_scale=1.0, trig="poly", key=key)
    x = jnp.array([1.5, -2.5])
    for a, b in zip(native.value_and_grad(x), poly.value_and_grad(x)):
        np.testing.assert_allclose(a, b, atol=1e-5)


def test_elementwise_contraction_is_the_same_function(x64, getkey):
    net = RFF(3, features=16, init_scale=1.0, key=getkey())
    fast = gcf.nn.with_contraction(net, "elementwise")
    assert (net.contraction, fast.contraction) == ("matmul", "elementwise")
    assert fast.weight is net.weight  # arrays shared, only the summation changes
    xs = jr.normal(getkey(), (7, 3), dtype=jnp.float64)
    for a, b in zip(jax.vmap(net.value_and_grad)(xs), jax.vmap(fast.value_and_grad)(xs)):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13)
    # Through a whole model, and back.
    model = gcf.GCF(2, ensemble=2, num_flows=2, features=8, key=getkey())
    x = jr.normal(getkey(), (5,), dtype=jnp.float64) * 0.3
    converted = gcf.nn.with_contraction(model, "elementwise")
    nets = [n for n in jax.tree.leaves(converted, is_leaf=lambda n: isinstance(n, RFF)) if isinstance(n, RFF)]
    assert nets and all(n.contraction == "elementwise" for n in nets)
    np.testing.assert_allclose(converted.vector_field(x), model.vector_field(x), rtol=1e-12, atol=1e-13)
    back = gcf.nn.with_contraction(converted, "matmul")
    assert eqx.tree_equal(back, model)
    with pytest.raises(ValueError, match="contraction"):
        gcf.nn.with_contraction(model, "einsum")


def test_trainable_and_count(getkey):
    net = RFF(2, features=200, key=getkey())
    assert gcf.count_params(net) == 200
    spec = trainable(net)
    assert spec.weight is True and spec.omega is False and spec.phase is False
    params, static = eqx.partition(net, spec)
    assert params.omega.value is None and params.phase.value is None
    assert eqx.tree_equal(eqx.combine(params, static), net)
    assert gcf.count_params(RBF(3, features=10, key=getkey())) == 10
    mlp = MLP(2, width=4, depth=1, key=getkey())
    assert gcf.count_params(mlp) == 2 * 4 + 4 + 4 + 1


def test_frozen_gets_no_gradient(getkey):
    net = RFF(2, features=8, init_scale=1.0, key=getkey())
    x = jnp.array([0.2, 0.4])
    grads = eqx.filter_grad(lambda n: n(x))(net)
    assert jnp.all(grads.omega.value == 0) and jnp.all(grads.phase.value == 0)
    assert jnp.any(grads.weight != 0)
    frozen = Frozen(jnp.ones(3))
    assert jnp.all(jax.grad(lambda f: jnp.sum(f.get() ** 2))(frozen).value == 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(features=0), "features"),
        (dict(bandwidth=0.0), "bandwidth"),
        (dict(bandwidth=float("nan")), "bandwidth"),
        (dict(bound=-1.0), "bound"),
        (dict(init_scale=-0.1), "init_scale"),
        (dict(trig="fast"), "trig"),
        (dict(contraction="dot"), "contraction"),
    ],
)
def test_rff_bad_hyperparameters(kwargs, match, key):
    with pytest.raises(ValueError, match=match):
        RFF(2, key=key, **kwargs)


def test_bad_in_dim(key):
    for cls in (RFF, RBF, MLP):
        with pytest.raises(ValueError, match="in_dim"):
            cls(0, key=key)
    with pytest.raises(ValueError, match="radius"):
        RBF(2, radius=0.0, key=key)
    with pytest.raises(ValueError, match="width"):
        MLP(2, width=0, key=key)
