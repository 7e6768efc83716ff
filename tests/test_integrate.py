import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax import hamiltonians as hams
from helpers import central_difference, max_abs


def _starts(key, n, d=2, s_range=(-1.0, 1.0)):
    kq, ks = jr.split(key)
    qp = jr.uniform(kq, (n, 2 * d), minval=-1.0, maxval=1.0, dtype=float)
    s = jr.uniform(ks, (n, 1), minval=s_range[0], maxval=s_range[1], dtype=float)
    return jnp.concatenate([qp, s], axis=1)


@eqx.filter_jit
def solve(H, x0s, ts, solver="tsit5", substeps=1, rtol=None, atol=None):
    """`integrate` over a batch of starts, compiled once per (H, solver, shapes)."""
    return jax.vmap(
        lambda x: gcf.integrate(H, x, ts, solver=solver, substeps=substeps, rtol=rtol, atol=atol)
    )(x0s)


def _simpson_cumulative(y, h):
    # Cumulative integral at the even grid points (composite Simpson).
    pieces = h / 3 * (y[:-2:2] + 4 * y[1:-1:2] + y[2::2])
    return jnp.concatenate([jnp.zeros(1), jnp.cumsum(pieces)])


def test_output_shape_and_initial_state():
    x0 = jnp.array([1.0, 0.0, 0.5])
    ts = jnp.linspace(0.0, 2.0, 7)
    for solver in ("tsit5", "splitting", "dopri5"):
        xs = gcf.integrate(hams.damped, x0, ts, solver=solver)
        assert xs.shape == (7, 3) and xs.dtype == jnp.float32
        np.testing.assert_allclose(xs[0], x0, atol=1e-6)


def test_harmonic_matches_closed_form(x64):
    # H_A: q, p rotate; s' = ½(|p|²-|q|²).
    x0 = jnp.array([1.0, 0.5, -0.3, 0.2, 0.7])
    ts = jnp.linspace(0.0, 3.0, 31)
    xs = gcf.integrate(hams.harmonic, x0, ts)
    q0, p0, s0 = gcf.split(x0)
    c, s = jnp.cos(ts)[:, None], jnp.sin(ts)[:, None]
    q = q0 * c + p0 * s
    p = p0 * c - q0 * s
    np.testing.assert_allclose(xs[:, :2], q, atol=1e-9)
    np.testing.assert_allclose(xs[:, 2:4], p, atol=1e-9)
    # s(t) = s0 + ∫ ½(|p|²-|q|²) dt, and ½(|p|²-|q|²) = ½ A cos 2t + B sin 2t.
    A = jnp.sum(p0**2) - jnp.sum(q0**2)
    B = -jnp.dot(q0, p0)
    s_ref = s0 + 0.25 * A * jnp.sin(2 * ts) + 0.5 * B * (1 - jnp.cos(2 * ts))
    np.testing.assert_allclose(xs[:, 4], s_ref, atol=1e-9)


@pytest.mark.parametrize("solver", ["tsit5", "splitting"])
def test_harmonic_conserves_energy(solver, x64, getkey):
    ts = jnp.linspace(0.0, 10.0, 101)
    xs = solve(hams.harmonic, _starts(getkey(), 3), ts, solver=solver, substeps=50)
    h = jax.vmap(jax.vmap(hams.harmonic))(xs)
    # The splitting is symplectic in (q, p): energy error bounded, O(dt²) = 4e-6 here.
    tol = 1e-9 if solver == "tsit5" else 1e-4
    assert max_abs(h, h[:, :1]) < tol
    assert float(jnp.min(h)) > 0.1


@pytest.mark.parametrize("H", [hams.damped, hams.safe], ids=["damped", "safe"])
def test_energy_law(H, x64, getkey):
    """H(t) = H(0) exp(-∫ dH/ds dt), with the minus sign that the vector field gives."""
    n = 2000
    ts = jnp.linspace(0.0, 5.0, n + 1)
    s_range = (0.3, 1.0) if H is hams.safe else (-1.0, 1.0)
    for xs in solve(H, _starts(getkey(), 3, s_range=s_range), ts):
        h = jax.vmap(H)(xs)
        dh_ds = jax.vmap(jax.grad(H))(xs)[:, -1]
        integral = _simpson_cumulative(dh_ds, ts[1] - ts[0])
        predicted = h[0] * jnp.exp(-integral)
        assert abs(float(h[-1] - h[0])) > 0.05 * abs(float(h[0]))  # nontrivial dynamics
        np.testing.assert_allclose(h[::2], predicted, rtol=1e-6, atol=1e-9)
        # The paper's plus sign is wrong: it would predict growth.
        wrong = h[0] * jnp.exp(integral)
        assert max_abs(h[::2], wrong) > 1e-2 * abs(float(h[0]))


def test_damped_energy_decays_exactly(x64, getkey):
    ts = jnp.linspace(0.0, 4.0, 9)
    h = jax.vmap(jax.vmap(hams.damped))(solve(hams.damped, _starts(getkey(), 3), ts))
    np.testing.assert_allclose(h, h[:, :1] * jnp.exp(-ts), rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("solver", ["tsit5", "splitting"])
def test_damped_reaches_attractor(solver, getkey):
    ts = jnp.linspace(0.0, 20.0, 41)
    x0s = 2 * _starts(getkey(), 4)
    xs = solve(hams.damped, x0s, ts, solver=solver, substeps=20)
    assert xs.dtype == jnp.float32
    assert float(jnp.min(jnp.max(jnp.abs(xs[:, 0]), axis=1))) > 0.5
    assert float(jnp.max(jnp.abs(xs[:, -1]))) < 1e-3  # q, p and s all -> 0


def test_safe_stops_where_s_vanishes(x64, getkey):
    ts = jnp.linspace(0.0, 40.0, 81)
    x0s = _starts(getkey(), 3, s_range=(0.3, 1.0))
    f = gcf.contact_vector_field(hams.safe)
    for xs in solve(hams.safe, x0s, ts):
        s, h = xs[:, -1], jax.vmap(hams.safe)(xs)
        # The budget s runs down towards 0 (like 1/t), never crossing it; H follows.
        assert jnp.all(s > 0) and float(s[-1]) < 0.5 * float(s[0])
        assert float(h[-1]) < 0.05 * float(h[0])
        speed = jnp.linalg.norm(jax.vmap(lambda x: f(0.0, x, None))(xs), axis=1)
        assert float(speed[-1]) < 0.05 * float(speed[0])
    # On s = 0 the vector field vanishes: the system rests.
    rest = x0s.at[:, -1].set(0.0)
    np.testing.assert_array_equal(solve(hams.safe, rest, ts)[:, -1], rest)


def _splitting_errors(H, x0s, ts, ref):
    errs = [
        jnp.max(jnp.abs(solve(H, x0s, ts, solver="splitting", substeps=n) - ref), axis=(1, 2))
        for n in (10, 20, 40)
    ]
    return np.asarray(errs)


@pytest.mark.parametrize(
    "H", [hams.harmonic, hams.damped, hams.Damped(2.0)], ids=["harmonic", "damped", "damped2"]
)
def test_splitting_is_second_order(H, x64, getkey):
    ts = jnp.linspace(0.0, 4.0, 5)
    x0s = _starts(getkey(), 3)
    ref = solve(H, x0s, ts, solver="dopri8", rtol=1e-13, atol=1e-14)
    assert max_abs(solve(H, x0s, ts), ref) < 1e-8  # Tsit5 at its float64 defaults
    e10, e20, e40 = _splitting_errors(H, x0s, ts, ref)
    assert np.all(e10 > 1e-5)  # well above the reference's error
    ratios = np.concatenate([e10 / e20, e20 / e40])
    assert np.all((3.5 <= ratios) & (ratios <= 4.5)), ratios


def test_damped_family(x64, getkey):
    # H = ½|p|² + ½|q|² + γ s decays as e^{-γ t}; γ = 1 is `damped` itself.
    ts = jnp.linspace(0.0, 3.0, 7)
    x0s = _starts(getkey(), 3)
    for gamma in (0.5, 2.0):
        H = hams.Damped(gamma)
        h = jax.vmap(jax.vmap(H))(solve(H, x0s, ts))
        np.testing.assert_allclose(h, h[:, :1] * jnp.exp(-gamma * ts), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(
        solve(hams.Damped(1.0), x0s, ts, solver="splitting", substeps=4),
        solve(hams.damped, x0s, ts, solver="splitting", substeps=4),
        rtol=0, atol=1e-14,
    )
    with pytest.raises(ValueError, match="gamma"):
        hams.Damped(-1.0)


def test_splitting_step_is_contact(x64, getkey):
    for H in (hams.harmonic, hams.damped, hams.Damped(2.0)):
        for x in _starts(getkey(), 3):
            r = gcf.contact_residual(lambda y: gcf.splitting_step(H, y, 0.3), x)
            assert float(r) < 1e-12


def test_latent_step():
    x = jnp.array([1.0, 0.5, 0.2])
    np.testing.assert_array_equal(
        gcf.latent_step(hams.damped, x, 0.1), gcf.splitting_step(hams.damped, x, 0.1)
    )
    np.testing.assert_array_equal(gcf.latent_step(hams.safe, x, 0.1), gcf.rk4_step(hams.safe, x, 0.1))
    ref = gcf.integrate(hams.safe, x, jnp.array([0.0, 0.1]))[-1]
    assert max_abs(gcf.rk4_step(hams.safe, x, 0.1), ref) < 1e-5


@pytest.mark.parametrize("solver", ["tsit5", "splitting"])
def test_jit_vmap_grad(solver, x64, getkey):
    ts = jnp.linspace(0.0, 1.0, 5)
    x0s = _starts(getkey(), 3)

    def loss(x0):
        return jnp.sum(gcf.integrate(hams.damped, x0, ts, solver=solver, substeps=4) ** 2)

    batched = eqx.filter_jit(jax.vmap(lambda x: gcf.integrate(hams.damped, x, ts, solver=solver)))
    xs = batched(x0s)
    assert xs.shape == (3, 5, 5)
    np.testing.assert_allclose(xs[1], gcf.integrate(hams.damped, x0s[1], ts, solver=solver), rtol=1e-9)
    if solver == "tsit5":
        return  # gradients through Tsit5 are checked in test_flow.py (weights and start)
    grads = eqx.filter_jit(jax.vmap(jax.grad(loss)))(x0s)
    for x0, g in zip(x0s, grads):
        fd = central_difference(jax.jit(loss), x0, 1e-6)
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(solver="foo"), "solver"),
        (dict(solver="splitting", H=hams.safe), "splitting"),
        (dict(solver="splitting", substeps=0), "substeps"),
        (dict(H=3.0), "`H` must be a callable"),
        (dict(ts=jnp.zeros((2, 2))), "`ts`"),
        (dict(x0=jnp.zeros(4)), "`x0`"),
        (dict(x0=jnp.zeros(6)), "`x0`"),
        (dict(x0=jnp.arange(3)), "`x0`.*floating"),
    ],
)
def test_bad_arguments(kwargs, match):
    args = dict(H=hams.damped, x0=jnp.array([1.0, 0.0, 0.0]), ts=jnp.linspace(0, 1, 3))
    args.update(kwargs)
    H, x0, ts = args.pop("H"), args.pop("x0"), args.pop("ts")
    with pytest.raises(ValueError, match=match):
        gcf.integrate(H, x0, ts, **args)


def test_non_finite_start_raises():
    with pytest.raises(RuntimeError, match="`x0` contains NaN or inf"):
        jax.block_until_ready(gcf.integrate(hams.damped, jnp.array([jnp.nan, 0.0, 0.0]), jnp.arange(3.0)))
    f = eqx.filter_jit(lambda x: gcf.integrate(hams.damped, x, jnp.arange(3.0), solver="splitting"))
    with pytest.raises(RuntimeError, match="`x0` contains NaN or inf"):
        jax.block_until_ready(f(jnp.array([0.0, jnp.inf, 0.0])))
