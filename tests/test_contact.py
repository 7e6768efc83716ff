import diffrax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax import hamiltonians as hams


def _state(key, d=2):
    return jr.uniform(key, (2 * d + 1,), minval=-1.5, maxval=1.5, dtype=float)


def test_vector_field_formula(getkey):
    # A Hamiltonian touching every term: H = q0 p1² + s q1 + s² p0.
    def H(x):
        q, p, s = gcf.split(x)
        return q[0] * p[1] ** 2 + s * q[1] + s**2 * p[0]

    f = gcf.contact_vector_field(H)
    x = _state(getkey())
    q, p, s = gcf.split(x)
    h_q = jnp.array([p[1] ** 2, s])
    h_p = jnp.array([s**2, 2 * q[0] * p[1]])
    h_s = q[1] + 2 * s * p[0]
    ref = gcf.merge(h_p, -h_q - p * h_s, jnp.dot(p, h_p) - H(x))
    np.testing.assert_allclose(f(0.0, x, None), ref, rtol=1e-6)


def test_vector_field_of_latent_hamiltonians():
    x = jnp.array([1.0, 2.0, 3.0])  # q, p, s
    np.testing.assert_allclose(gcf.contact_vector_field(hams.harmonic)(0.0, x, None), [2.0, -1.0, 1.5])
    # H_B: qdot = p, pdot = -q - p, sdot = p² - H = 4 - (2 + 0.5 + 3).
    np.testing.assert_allclose(gcf.contact_vector_field(hams.damped)(0.0, x, None), [2.0, -3.0, -1.5])


def test_vector_field_rejects_non_callable():
    with pytest.raises(ValueError, match="`H` must be a callable"):
        gcf.contact_vector_field(1.0)


def test_hamiltonian_values():
    x = jnp.array([1.0, 2.0, 0.5])
    assert hams.harmonic(x) == 2.5
    assert hams.damped(x) == 3.0
    assert hams.safe(x) == 3.0 * 0.25


def test_safe_latent_converges_as_a_power_of_time(x64):
    # Near its equilibrium H_C's flow is H_B's at the clock s², while sdot = -s³: s² =
    # s0² / (1 + 2 s0² t), the latent time τ = ½ ln(1 + 2 s0² t), and q follows
    # q'' + 3 q' + q = 0 in τ, so |q| falls like (1 + 2 s0² t)^(-0.19). This is why a safe
    # model's reference comes to rest short of the goal (benchmarks/safe_stop.py).
    s0, q0, dt, n = 0.5, 1e-3, 0.05, 4000
    zs = np.asarray(gcf.latent_rollout(hams.safe, jnp.array([q0, 0.0, 0.0, 0.0, s0]), jnp.full(n, dt)))
    x = 1 + 2 * s0**2 * dt * np.arange(n + 1)
    l1, l2 = (-3 + 5**0.5) / 2, (-3 - 5**0.5) / 2  # the roots of λ² + 3λ + 1
    q = q0 * (l2 * x ** (l1 / 2) - l1 * x ** (l2 / 2)) / (l2 - l1)
    np.testing.assert_allclose(zs[:, -1], s0 / np.sqrt(x), rtol=1e-5)
    np.testing.assert_allclose(zs[:, 0], q, rtol=1e-5)
    assert zs[-1, 0] > 0.45 * q0  # after 200 time units, still half way


def _euler_flow_map(H, dt):
    # One explicit Euler step of a contact vector field: not a contactomorphism.
    f = gcf.contact_vector_field(H)
    return lambda x: x + dt * f(0.0, x, None)


@pytest.mark.parametrize("H", [hams.harmonic, hams.damped, hams.safe])
def test_residual_flags_euler_steps(H, x64, getkey):
    x = _state(getkey()).at[-1].set(0.8)
    assert float(gcf.contact_residual(_euler_flow_map(H, 0.5), x)) > 1e-3


def test_residual_of_exact_flow(x64, getkey):
    # The time-0.5 flow of H_C by a tight diffrax solve is contact (the splitting flows of
    # H_A and H_B are checked in test_integrate.py).
    ts = jnp.array([0.0, 0.5])
    adjoint = diffrax.ForwardMode()  # contact_residual differentiates by jacfwd
    exact = lambda y: gcf.integrate(hams.safe, y, ts, rtol=1e-12, atol=1e-13, adjoint=adjoint)[-1]
    x = _state(getkey()).at[-1].set(0.8)
    assert float(gcf.contact_residual(exact, x)) < 1e-9
    assert float(gcf.contact_residual(_euler_flow_map(hams.safe, 0.5), x)) > 1e-3


def test_residual_of_simple_maps(x64, getkey):
    x = _state(getkey())
    assert float(gcf.contact_residual(lambda y: y, x)) == 0.0
    # Scaling s alone is conformally contact only together with p: (q, a p, a s).
    scale_both = lambda y: y.at[2:].multiply(3.0)
    assert float(gcf.contact_residual(scale_both, x)) < 1e-15
    a, r_q, r_p = gcf.contact_conditions(scale_both, x)
    np.testing.assert_allclose(a, 3.0)
    assert float(jnp.max(jnp.abs(r_q))) < 1e-15 and float(jnp.max(jnp.abs(r_p))) < 1e-15
    scale_s = lambda y: y.at[-1].multiply(3.0)
    assert float(gcf.contact_residual(scale_s, x)) > 0.1
    _, r_q, r_p = gcf.contact_conditions(scale_s, x)
    assert float(jnp.max(jnp.abs(r_q))) > 0.1


def test_flow_step_contact_variants(x64, getkey):
    # The exact and Euler F-steps are both contact (conformal factors e^{-F tau} and
    # 1 - F tau); dropping the factor on p, as a naive first-order step might, is not.
    flow = gcf.ContactFlow(2, features=16, init_scale=1.0, key=getkey())
    x = _state(getkey())
    assert float(gcf.contact_residual(flow.forward, x)) < 1e-12
    assert float(gcf.contact_residual(flow.inverse, x)) < 1e-12

    def naive_fstep(y):
        q, p, s = gcf.split(y)
        F, dF = flow.friction.value_and_grad(q)
        return gcf.merge(q, p - flow.tau * s * dF, s * (1 - F * flow.tau))

    assert float(gcf.contact_residual(naive_fstep, x)) > 1e-3


def test_contact_residual_checks_state():
    with pytest.raises(ValueError, match="`x`"):
        gcf.contact_residual(lambda y: y, jnp.zeros(4))
    with pytest.raises(ValueError, match="floating"):
        gcf.contact_conditions(lambda y: y, jnp.arange(3))


def test_conformal_factor_is_that_of_the_contact_conditions(x64, getkey):
    # One JVP gives the factor that the full pulled-back form gives; a learned
    # contactomorphism's factor is not 1, so the check can fail.
    phi = gcf.Contactomorphism(2, num_flows=3, features=16, init_scale=0.3, key=getkey())
    x = _state(getkey())
    a, _, _ = gcf.contact_conditions(phi.forward, x)
    np.testing.assert_allclose(gcf.conformal_factor(phi.forward, x), a, rtol=1e-12)
    assert abs(float(a) - 1.0) > 1e-3
