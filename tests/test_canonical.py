"""to_canonical (Maupertuis–Noether, known Hamiltonian, robot form) and the Normaliser."""

import jax.numpy as jnp
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax.canonical import Normaliser, to_canonical


def _circle(T=100, t1=2.0):
    ts = np.linspace(0.0, t1, T)
    q = np.stack([np.cos(ts), np.sin(ts)], axis=-1)
    v = np.stack([-np.sin(ts), np.cos(ts)], axis=-1)
    return q, v, ts


def test_maupertuis_is_legendrian():
    # From sdot_0 = |q̇_0|² the estimate keeps sdot = |q̇|²: s = s0 + ∫ |q̇|² dt (= t here).
    q, v, ts = _circle()
    x = to_canonical(q, v, ts, s0=0.5)
    assert x.shape == (100, 5)
    np.testing.assert_array_equal(x[:, :2], q)
    np.testing.assert_array_equal(x[:, 2:4], v)
    np.testing.assert_allclose(x[:, 4], 0.5 + ts, atol=1e-12)


def test_maupertuis_inertia_momentum():
    q, v, ts = _circle()
    lam = np.array([[2.0, 0.5], [0.5, 1.0]])
    x = to_canonical(q, v, ts, inertia=lam)
    np.testing.assert_allclose(x[:, 2:4], v @ lam.T)
    K = np.einsum("ti,ij,tj->t", v, lam, v)
    expected = 1.0 + np.concatenate([[0.0], np.cumsum(0.5 * (K[1:] + K[:-1]) * np.diff(ts))])
    np.testing.assert_allclose(x[:, 4], expected, atol=1e-12)


def test_maupertuis_s_reaches_zero_raises():
    q, v, ts = _circle()
    # s = s0 + t crosses 0 at t = 0.7, i.e. between samples 34 and 35.
    with pytest.raises(ValueError, match=r"reached 0 between time index 34.*larger"):
        to_canonical(q, v, ts, s0=-0.7)
    with pytest.raises(ValueError, match="s0"):
        to_canonical(q, v, ts, s0=0.0)


def test_maupertuis_sdot0_mismatch_finite_or_clear():
    q, v, ts = _circle()
    x = to_canonical(q, v, ts, s0=5.0, sdot0=0.9)
    assert np.all(np.isfinite(x))
    try:
        x = to_canonical(q, v, ts, s0=0.1, sdot0=50.0)
    except ValueError as e:
        assert "s0" in str(e)
    else:
        assert np.all(np.isfinite(x))


def test_hamiltonian_recovers_s(x64):
    H = gcf.hamiltonians.damped
    ts = jnp.linspace(0.0, 6.0, 301)
    x0 = jnp.array([1.0, -0.5, 0.3, 0.2, 0.7])
    xs = np.asarray(gcf.integrate(H, x0, ts))
    d = 2
    # For H_B, q̇ = ∂H/∂p = p, so the data's velocities are the momenta.
    x = to_canonical(
        xs[:, :d], xs[:, d : 2 * d], np.asarray(ts), method="hamiltonian", hamiltonian=H,
        s0=xs[0, -1],
    )
    assert np.max(np.abs(x[:, -1] - xs[:, -1])) < 1e-6
    np.testing.assert_allclose(x[:, : 2 * d], xs[:, : 2 * d], atol=1e-12)


def test_robot_form():
    q, v, ts = _circle()
    lam = 2.0 * np.eye(2)
    # ṡ = ½ q̇ᵀΛq̇ - s + W: here ½ q̇ᵀΛq̇ = 1 and a force c·q̇ adds W = ∫ c q̇·dq = c t.
    c = 0.3
    x = to_canonical(q, v, ts, method="robot", inertia=lam, external_force=c * v, s0=2.0)
    exact = 1.0 + c * (ts - 1.0) + (2.0 - 1.0 + c) * np.exp(-ts)  # solves ṡ = 1 + c t - s
    assert np.max(np.abs(x[:, -1] - exact)) < 1e-4
    np.testing.assert_allclose(x[:, 2:4], 2.0 * v)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(positions=np.zeros((10, 2)), velocities=np.zeros((9, 2))), "velocities"),
        (dict(positions=np.zeros((10,)), velocities=np.zeros((10,))), "positions"),
        (dict(times=np.zeros(10)), "increasing"),
        (dict(times=np.linspace(0, 1, 11)), "times"),
        (dict(method="nope"), "method"),
        (dict(method="hamiltonian"), "hamiltonian"),
        (dict(inertia=np.eye(3)), "inertia"),
        (dict(method="robot", external_force=np.zeros((3, 2))), "external_force"),
        (dict(external_force=np.zeros((10, 2))), "robot"),
        (dict(positions=np.full((10, 2), np.nan)), "NaN"),
    ],
)
def test_validation(kwargs, match):
    args = dict(
        positions=np.zeros((10, 2)), velocities=np.ones((10, 2)), times=np.linspace(0, 1, 10)
    )
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        to_canonical(args.pop("positions"), args.pop("velocities"), args.pop("times"), **args)


def test_normaliser_round_trip_and_ranges(x64):
    rng = np.random.default_rng(0)
    positions = [rng.normal(size=(n, 2)) * 40.0 for n in (30, 45)]
    velocities = [rng.normal(size=(n, 2)) * 7.0 for n in (30, 45)]
    norm = Normaliser.fit(positions, velocities)
    for q, v in zip(positions, velocities):
        assert np.max(np.abs(np.asarray(norm.normalise_positions(q)))) <= 0.5
        assert np.max(np.abs(np.asarray(norm.normalise_velocities(v)))) <= 1.0
    assert max(np.max(np.abs(np.asarray(norm.normalise_positions(q)))) for q in positions) == (
        pytest.approx(0.5)
    )
    x = np.concatenate([positions[0], velocities[0], rng.normal(size=(30, 1))], axis=-1)
    back = np.asarray(norm.denormalise_state(norm.normalise_state(jnp.asarray(x))))
    assert np.max(np.abs(back - x)) < 1e-12
    t = np.linspace(0.0, 3.0, 7)
    np.testing.assert_allclose(norm.denormalise_time(norm.normalise_time(t)), t, atol=1e-12)


def test_normaliser_ranges_float32():
    # The stored scales are rounded to float32; the ranges must still hold exactly.
    rng = np.random.default_rng(1)
    for _ in range(20):
        positions = [rng.normal(size=(20, 2)) * rng.uniform(1, 100)]
        velocities = [rng.normal(size=(20, 2)) * rng.uniform(1, 100)]
        norm = Normaliser.fit(positions, velocities)
        assert float(jnp.max(jnp.abs(norm.normalise_positions(positions[0])))) <= 0.5
        assert float(jnp.max(jnp.abs(norm.normalise_velocities(velocities[0])))) <= 1.0


def test_normalisation_commutes_with_maupertuis(x64):
    # The estimate is covariant under the normaliser's scaling (with s0 scaled alike).
    q, v, ts = _circle()
    q, v = 30.0 * q, 30.0 * v
    norm = Normaliser.fit([q], [v])
    raw = to_canonical(q, v, ts, s0=2.0)
    scaled = to_canonical(
        np.asarray(norm.normalise_positions(q)),
        np.asarray(norm.normalise_velocities(v)),
        np.asarray(norm.normalise_time(ts)),
        s0=2.0 * float(norm.action_scale),
    )
    np.testing.assert_allclose(np.asarray(norm.denormalise_state(scaled)), raw, rtol=1e-10)


def test_start_state_is_built_like_the_data():
    dataset = gcf.data.lasa("Leaf_2")
    x0 = dataset.states[0][0]
    d = dataset.dim
    # A start from the first demonstration's position and velocity is its first state.
    user = gcf.canonical.start_state(
        dataset.normaliser.denormalise_positions(x0[:d]),
        dataset.normaliser.denormalise_velocities(x0[d : 2 * d]),
        dataset=dataset,
    )
    assert np.allclose(dataset.normaliser.normalise_state(user), x0, rtol=1e-5, atol=1e-6)
    # At rest, in normalised units: p = 0 and s = s0, for a batch of positions.
    starts = gcf.canonical.start_state(np.zeros((3, d)), dataset=dataset, units="normalised")
    assert starts.shape == (3, 2 * d + 1)
    assert np.all(starts[:, d : 2 * d] == 0) and np.all(starts[:, -1] == dataset.meta["s0"])
    with pytest.raises(ValueError, match="positions"):
        gcf.canonical.start_state(np.zeros(3), dataset=dataset)
    with pytest.raises(ValueError, match="units"):
        gcf.canonical.start_state(np.zeros(2), dataset=dataset, units="mm")
