import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax import hamiltonians as hams
from helpers import max_abs, tree_allclose


def to64(tree):
    return jax.tree.map(lambda a: a.astype(jnp.float64) if eqx.is_inexact_array(a) else a, tree)


@eqx.filter_jit
def map_and_round_trip(phi, xs):
    """`(phi(x), phi^{-1}(phi(x)))` for a batch, by the unchecked private maps."""
    zs = jax.vmap(phi.forward_unchecked)(xs)
    return zs, jax.vmap(phi.inverse_unchecked)(zs)


@eqx.filter_jit
def public_round_trip(phi, x):
    return phi.inverse(phi.forward(x))


@pytest.fixture(scope="module")
def paper():
    """Paper-size random maps (K=12, tau=0.2, n_f=200), float32, one per F-step variant."""
    return {f: gcf.Contactomorphism(2, fstep=f, key=jr.key(7)) for f in ("exact", "euler")}


def _states(key, n, d=2, radius=3.0):
    return jr.uniform(key, (n, 2 * d + 1), minval=-radius, maxval=radius, dtype=float)


@pytest.fixture(scope="module")
def paper_rolled():
    """The same maps as `paper` (same keys) under a rolled scan: identical maths (see
    `test_unrolled_equals_rolled`), several times faster to compile; used in float64."""
    return {
        f: gcf.Contactomorphism(2, fstep=f, unroll=1, key=jr.key(7)) for f in ("exact", "euler")
    }


@pytest.fixture(scope="module")
def paper_float32(paper):
    """`(x, phi(x), phi^{-1}(phi(x)))` on 10,000 states in [-3, 3]^5, per variant."""
    xs = _states(jr.key(0), 10_000)
    return {f: (xs, *map_and_round_trip(phi, xs)) for f, phi in paper.items()}


# ----------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("fstep", ["exact", "euler"])
def test_round_trip_float32(paper_float32, fstep):
    xs, zs, back = paper_float32[fstep]
    assert back.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(zs)))
    assert max_abs(zs, xs) > 0.5  # the map does something
    assert max_abs(back, xs) <= 1e-5


def test_public_round_trip(paper, paper_float32):
    xs, zs, _ = paper_float32["exact"]
    back = jax.vmap(lambda x: public_round_trip(paper["exact"], x))(xs[:3])
    assert max_abs(back, xs[:3]) <= 1e-5


@pytest.mark.parametrize("fstep", ["exact", "euler"])
def test_round_trip_float64(paper_rolled, fstep, x64):
    phi = to64(paper_rolled[fstep])
    xs = _states(jr.key(0), 10_000)
    assert xs.dtype == jnp.float64
    zs, back = map_and_round_trip(phi, xs)
    assert back.dtype == jnp.float64 and max_abs(zs, xs) > 0.5
    assert max_abs(back, xs) <= 1e-11
    assert max_abs(public_round_trip(phi, xs[0]), xs[0]) <= 1e-11


def test_euler_and_exact_differ(paper_float32):
    z_exact, z_euler = paper_float32["exact"][1], paper_float32["euler"][1]
    # Same key, same networks: only the F-step differs (at second order in F tau).
    assert 1e-3 < max_abs(z_exact, z_euler) < 1.0


# ----------------------------------------------------------------------------- conditioning


def test_unit_scale_weights_overflow():
    # Why the default initialisation is small: unit-scale output weights make twelve
    # composed flows blow up on [-1, 1]^5 (the T-step is cubic in p, the F-step exponential).
    phi = gcf.Contactomorphism(2, init_scale=1.0, key=jr.key(7))
    zs, _ = map_and_round_trip(phi, _states(jr.key(2), 10_000, radius=1.0))  # cached compile
    finite = jnp.isfinite(zs).all(axis=1)
    assert (not bool(jnp.all(finite))) or float(jnp.max(jnp.abs(zs))) > 1e10
    assert float(jnp.max(jnp.where(finite[:, None], jnp.abs(zs), 0.0))) > 1e10


@pytest.mark.parametrize("d", [1, 2, 24, 50])
def test_default_init_is_well_conditioned(d):
    # unroll=1: the same maths as the default (checked below), faster to compile.
    phi = gcf.Contactomorphism(d, unroll=1, key=jr.key(d))
    assert gcf.default_init_scale(d) == (0.1 if d == 1 else 0.1 / d**1.5)
    xs = _states(jr.key(3), 500, d=d, radius=2.0)
    zs, back = map_and_round_trip(phi, xs)
    assert bool(jnp.all(jnp.isfinite(zs)))
    assert max_abs(zs, xs) > 0.1  # not the identity
    assert max_abs(back, xs) <= 2e-5
    other = gcf.Contactomorphism(d, unroll=1, key=jr.key(100 + d))
    z_other, _ = map_and_round_trip(other, xs)
    assert max_abs(zs, z_other) > 0.05  # members with different keys differ


def test_unrolled_equals_rolled(getkey):
    key = getkey()
    a = gcf.Contactomorphism(2, num_flows=3, features=8, init_scale=0.5, key=key)
    b = gcf.Contactomorphism(2, num_flows=3, features=8, init_scale=0.5, unroll=1, key=key)
    xs = _states(getkey(), 20, radius=1.0)
    for u, v in zip(map_and_round_trip(a, xs), map_and_round_trip(b, xs)):
        np.testing.assert_allclose(u, v, rtol=1e-6, atol=1e-6)


def test_composition_of_flows(getkey):
    # The stacked module equals a Python loop over its flows (and reversed for the inverse).
    phi = gcf.Contactomorphism(2, num_flows=3, features=8, init_scale=0.5, key=getkey())
    params, static = eqx.partition(phi.flows, eqx.is_array)
    flows = [eqx.combine(jax.tree.map(lambda a: a[k], params), static) for k in range(3)]
    x = _states(getkey(), 1, radius=1.0)[0]
    y = x
    for flow in flows:
        y = flow.forward(y)
    np.testing.assert_allclose(phi.forward(x), y, rtol=1e-5, atol=1e-6)
    for flow in reversed(flows):
        y = flow.inverse(y)
    np.testing.assert_allclose(y, x, atol=1e-5)


# ----------------------------------------------------------------------------- parameters


def test_count_params_and_frozen(paper):
    phi = paper["exact"]
    assert gcf.count_params(phi) == 12 * 3 * 200 == 7200
    params, static = eqx.partition(phi, gcf.nn.trainable(phi))
    leaves = jax.tree.leaves(params)
    assert len(leaves) == 3 and all(a.shape == (12, 200) for a in leaves)
    assert params.flows.kinetic.omega.value is None and params.flows.friction.phase.value is None
    assert tree_allclose(eqx.combine(params, static), phi)
    assert gcf.count_params(gcf.Contactomorphism(3, num_flows=2, features=10, key=jr.key(0))) == 60


def test_no_gradient_into_frozen(getkey):
    phi = gcf.Contactomorphism(2, num_flows=2, features=8, init_scale=0.5, key=getkey())
    x = _states(getkey(), 1, radius=1.0)[0]
    grads = eqx.filter_grad(lambda m: jnp.sum(m.forward(x) ** 2))(phi)
    for net in (grads.flows.kinetic, grads.flows.potential, grads.flows.friction):
        assert jnp.all(net.omega.value == 0) and jnp.all(net.phase.value == 0)
        assert jnp.any(net.weight != 0)


def test_shared_features(getkey):
    key = getkey()
    shared = gcf.ContactFlow(2, features=16, init_scale=0.5, shared_features=True, key=key)
    assert jnp.array_equal(shared.friction.omega.value, shared.potential.omega.value)
    assert not jnp.array_equal(shared.friction.weight, shared.potential.weight)
    plain = gcf.ContactFlow(2, features=16, init_scale=0.5, key=key)
    copied = eqx.tree_at(
        lambda f: (f.friction.omega, f.friction.phase),
        plain,
        (plain.potential.omega, plain.potential.phase),
    )
    x = _states(getkey(), 1, radius=1.5)[0]
    np.testing.assert_allclose(shared.forward(x), copied.forward(x), rtol=1e-6)
    np.testing.assert_allclose(shared.inverse(shared.forward(x)), x, atol=1e-5)
    assert max_abs(shared.forward(x), plain.forward(x)) > 1e-4
    phi = gcf.Contactomorphism(2, num_flows=2, features=16, shared_features=True, key=key)
    assert gcf.count_params(phi) == 2 * 3 * 16


# ----------------------------------------------------------------------------- sub-flows


def _only(flow, keep):
    """`flow` with every network but `keep` zeroed (a zero network has the identity sub-flow)."""
    nets = {"kinetic": lambda f: f.kinetic, "potential": lambda f: f.potential,
            "friction": lambda f: f.friction}
    for name, get in nets.items():
        if name != keep:
            flow = eqx.tree_at(lambda f: get(f).weight, flow, jnp.zeros_like(get(flow).weight))
    return flow


def _sub_hamiltonian(flow, keep):
    def H(x):
        q, p, s = gcf.split(x)
        if keep == "friction":
            return flow.friction(q) * s
        if keep == "potential":
            return flow.potential(q)
        return 0.5 * flow.kinetic(p) * jnp.sum(p**2)

    return H


@pytest.mark.parametrize("keep", ["friction", "potential", "kinetic"])
def test_sub_flow_is_exact_flow_of_its_hamiltonian(keep, x64, getkey):
    key = getkey()
    flow = gcf.ContactFlow(2, features=32, init_scale=1.0, key=key)
    assert flow.kinetic.weight.dtype == jnp.float64
    sub = _only(flow, keep)
    H = _sub_hamiltonian(sub, keep)
    ts = jnp.array([0.0, sub.tau])
    solve = eqx.filter_jit(jax.vmap(lambda x: gcf.integrate(H, x, ts, rtol=1e-10, atol=1e-12)[-1]))
    xs = _states(getkey(), 4, radius=1.5)
    ref = solve(xs)
    got = jax.vmap(sub.forward)(xs)
    assert max_abs(got, xs) > 1e-2  # the sub-flow moves the states
    assert max_abs(got, ref) <= 1e-8
    np.testing.assert_allclose(jax.vmap(sub.inverse)(ref), xs, atol=1e-8)
    if keep == "friction":
        # The paper's Euler F-step is only first-order accurate for the same flow.
        euler = _only(gcf.ContactFlow(2, features=32, init_scale=1.0, fstep="euler", key=key), keep)
        assert max_abs(jax.vmap(euler.forward)(xs), ref) > 1e-3


# ----------------------------------------------------------------------------- contact


@pytest.mark.parametrize("fstep", ["exact", "euler"])
def test_contact_at_paper_size(paper_rolled, fstep, x64):
    phi = to64(paper_rolled[fstep])
    xs = _states(jr.key(4), 4, radius=2.0)
    res = eqx.filter_jit(jax.vmap(lambda x: gcf.contact_residual(phi.forward_unchecked, x)))(xs)
    assert float(jnp.max(res)) <= 1e-10
    a, r_q, r_p = eqx.filter_jit(jax.vmap(lambda x: gcf.contact_conditions(phi.forward_unchecked, x)))(xs)
    assert float(jnp.max(jnp.abs(r_q))) <= 1e-10 and float(jnp.max(jnp.abs(r_p))) <= 1e-10
    assert float(jnp.min(jnp.abs(a))) > 0.1
    # The conformal factor: each F-step rescales the contact form by exp(-F tau) (exact)
    # or by 1 - F tau (Euler); V- and T-steps preserve it. So a is a product over flows.


# ----------------------------------------------------------------------------- gradients


def _weights(phi):
    return eqx.partition(phi, gcf.nn.trainable(phi))


def _check_directional(loss, params, key, n=3, eps=1e-5):
    grad = jax.grad(loss)(params)
    for k in jr.split(key, n):
        leaves, treedef = jax.tree.flatten(params)
        ks = jr.split(k, len(leaves))
        v = jax.tree.unflatten(treedef, [jr.normal(kk, a.shape, a.dtype) for kk, a in zip(ks, leaves)])
        shift = lambda t: jax.tree.map(lambda a, b: a + t * b, params, v)
        fd = (loss(shift(eps)) - loss(shift(-eps))) / (2 * eps)
        an = sum(jnp.vdot(g, b) for g, b in zip(jax.tree.leaves(grad), jax.tree.leaves(v)))
        assert abs(float(fd)) > 1e-6
        np.testing.assert_allclose(an, fd, rtol=1e-6)


@pytest.mark.parametrize("fstep", ["exact"])  # Euler: same code path but for the F-step
def test_gradients_forward_inverse(fstep, x64, getkey):
    phi = gcf.Contactomorphism(2, num_flows=2, features=8, init_scale=0.5, fstep=fstep, key=getkey())
    params, static = _weights(phi)
    xs = _states(getkey(), 3, radius=1.0)

    @jax.jit
    def loss(params):
        m = eqx.combine(params, static)
        z = jax.vmap(m.forward)(xs)
        return jnp.sum(z**2) + jnp.sum(jnp.sin(jax.vmap(m.inverse)(xs)))

    _check_directional(loss, params, getkey())


@pytest.mark.parametrize("solver", ["tsit5", "splitting"])
def test_gradients_through_integrate(solver, x64, getkey):
    phi = gcf.Contactomorphism(2, num_flows=2, features=8, init_scale=0.5, key=getkey())
    params, static = _weights(phi)
    x0 = _states(getkey(), 1, radius=1.0)[0]
    ts = jnp.linspace(0.0, 1.0, 4)

    @jax.jit
    def loss(args):  # decode(latent flow(encode(x0))), differentiated in weights and start
        params, x0 = args
        m = eqx.combine(params, static)
        zs = gcf.integrate(hams.damped, m.forward(x0), ts, solver=solver, substeps=3)
        return jnp.sum(jax.vmap(m.inverse)(zs) ** 2)

    _check_directional(loss, (params, x0), getkey(), n=3)


def test_jit_vmap_public_maps(getkey):
    phi = gcf.Contactomorphism(2, num_flows=2, features=8, key=getkey())
    xs = _states(getkey(), 6, radius=1.0)
    zs = eqx.filter_jit(lambda m, x: jax.vmap(m.forward)(x))(phi, xs)
    back = eqx.filter_jit(lambda m, z: jax.vmap(m.inverse)(z))(phi, zs)
    np.testing.assert_allclose(back, xs, atol=1e-6)
    np.testing.assert_allclose(zs[2], phi.forward(xs[2]), rtol=1e-6)


# ----------------------------------------------------------------------------- bad input


@pytest.fixture(scope="module")
def small():
    return gcf.Contactomorphism(2, num_flows=2, features=8, key=jr.key(0))


@pytest.mark.parametrize("method, name", [("forward", "x"), ("inverse", "z")])
@pytest.mark.parametrize("size", [3, 4, 6, 7])
def test_wrong_length(small, method, name, size):
    with pytest.raises(ValueError, match=rf"`{name}`"):
        getattr(small, method)(jnp.zeros(size))


@pytest.mark.parametrize("method, name", [("forward", "x"), ("inverse", "z")])
def test_bad_dtype_and_rank(small, method, name):
    with pytest.raises(ValueError, match=rf"`{name}` must have a floating dtype"):
        getattr(small, method)(jnp.arange(5))
    with pytest.raises(ValueError, match=rf"`{name}` must be one state"):
        getattr(small, method)(jnp.zeros((3, 5)))


@pytest.mark.parametrize("method, name", [("forward", "x"), ("inverse", "z")])
def test_non_finite_state(small, method, name):
    bad = jnp.array([0.0, jnp.nan, 0.0, 0.0, 0.0])
    with pytest.raises(RuntimeError, match=rf"`{name}` contains NaN or inf"):
        jax.block_until_ready(getattr(small, method)(bad))
    jitted = eqx.filter_jit(lambda m, x: getattr(m, method)(x))
    with pytest.raises(RuntimeError, match=rf"`{name}` contains NaN or inf"):
        jax.block_until_ready(jitted(small, bad.at[1].set(jnp.inf)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(num_flows=0), "num_flows"),
        (dict(num_flows=-2), "num_flows"),
        (dict(tau=0.0), "tau"),
        (dict(tau=-0.2), "tau"),
        (dict(bound=0.0), "bound"),
        (dict(bandwidth=-1.0), "bandwidth"),
        (dict(features=0), "features"),
        (dict(fstep="foo"), "fstep"),
        (dict(trig="foo"), "trig"),
        (dict(d=0), "`d`"),
    ],
)
@pytest.mark.parametrize("cls", ["Contactomorphism", "ContactFlow"])
def test_bad_hyperparameters(cls, kwargs, match):
    kwargs = dict(kwargs)
    d = kwargs.pop("d", 2)
    if cls == "ContactFlow" and "num_flows" in kwargs:
        pytest.skip("ContactFlow has no num_flows")
    with pytest.raises(ValueError, match=match):
        getattr(gcf, cls)(d, key=jr.key(0), **kwargs)
