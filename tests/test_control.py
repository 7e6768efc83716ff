"""gcf.control: shooting, receding horizon, obstacles, safe stop, bad input (toy size)."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import optax
import pytest
from scipy.spatial import cKDTree

import gcf_jax as gcf
from gcf_jax._model import single_member
from gcf_jax.control import ControlConfig, Obstacle
from gcf_jax.evaluate import generalisation, grid_starts



@pytest.fixture(scope="module")
def model(data):
    # A small bandwidth makes the members' extrapolations differ off the data, so that
    # sigma_z rises there (the paper-size model shows the same contrast, see the benchmark).
    m = gcf.GCF(2, key=jr.key(0), ensemble=3, num_flows=2, features=16, bandwidth=0.3, init_scale=0.1)
    m, _ = gcf.fit(m, data, gcf.TrainConfig(epochs=120, chunk=60, lr=1e-2, progress=False))
    return m


@pytest.fixture(scope="module")
def config(data):
    dt = float(np.mean(np.diff(data.times[0])))
    return ControlConfig(horizon=10, dt=dt, iterations=5, w_sigma=1.0, w_effort=0.05, lr=0.5)


def _mean_control(model, config, starts):
    def one(x):
        z0 = model.encode_mean_normalised(x)
        plan, _ = gcf.control.solve(model, z0, config=config)
        return jnp.mean(jnp.linalg.norm(plan, axis=-1))

    return float(jnp.mean(eqx.filter_jit(jax.vmap(one))(jnp.asarray(starts))))


def test_control_vanishes_where_uncertainty_is_low(model, data, config):
    on = np.concatenate(data.states)[::10]
    starts = grid_starts(data, n=6, margin=0.5)
    dist, _ = cKDTree(np.concatenate(data.positions)).query(starts[:, :2])
    off = starts[dist > 0.2]
    u_on, u_off = _mean_control(model, config, on), _mean_control(model, config, off)
    assert u_off > 0
    assert u_on <= 0.05 * u_off, (u_on, u_off)


def test_uncertainty_floor_zeroes_control_on_the_data(model, data, config):
    floor = gcf.control.uncertainty_floor(model, data, quantile=1.0)
    assert floor > 0
    floored = dataclasses.replace(config, sigma_floor=floor)
    x = jnp.asarray(data.states[0][0])
    z0 = model.encode_mean_normalised(x)
    # A plan from a data state whose horizon stays below the floor costs only its effort.
    short = dataclasses.replace(floored, horizon=2)
    plan, cost = gcf.control.solve(model, z0, config=short)
    assert float(jnp.max(jnp.abs(plan))) == 0.0 and float(cost) == 0.0
    # Off the data the floor only lowers the cost: the control still acts.
    far = model.encode_mean_normalised(jnp.asarray(grid_starts(data, n=2, margin=0.5)[0]))
    plan, _ = gcf.control.solve(model, far, config=floored)
    assert float(jnp.max(jnp.abs(plan))) > 0.0
    with pytest.raises(ValueError, match="quantile"):
        gcf.control.uncertainty_floor(model, data, quantile=2.0)


def test_solve_lowers_the_cost_and_accepts_optax(model, data, config):
    z0 = model.encode_mean_normalised(jnp.asarray(grid_starts(data, n=2, margin=0.5)[0]))
    zero = jnp.zeros((config.horizon, 5))
    before = gcf.control.plan_cost(model, z0, zero, config)
    plan, after = gcf.control.solve(model, z0, config=config)
    assert plan.shape == (config.horizon, 5) and float(after) < float(before)
    _, again = gcf.control.solve(model, z0, plan, config=config)  # warm start
    assert float(again) < float(before)
    _, adam = gcf.control.solve(model, z0, config=config, optimizer=optax.adam(0.05))
    assert float(adam) < float(before)


def test_uncontrolled_rollout_is_the_latent_flow(model, data, config):
    x0 = jnp.asarray(data.states[0][0])
    r = gcf.control.rollout(model, x0, 15, config=config, control=False)
    z0 = model.encode_mean_normalised(x0)
    zs = model.latent_trajectory(z0, r.times)
    assert r.states.shape == (16, 5) and r.controls.shape == (15, 5) and r.sigma.shape == (16,)
    assert np.allclose(r.latents, zs, atol=1e-5)
    assert np.allclose(r.states, jax.vmap(lambda z: model.decode_normalised(z).mean(0))(zs), atol=1e-5)
    assert np.all(np.asarray(r.controls) == 0)
    assert np.allclose(r.user_states(), model.normaliser.denormalise_state(r.states))


def test_controlled_rollout_lowers_uncertainty(model, data, config):
    x0 = jnp.asarray(grid_starts(data, n=2, margin=0.5)[0])
    free = gcf.control.rollout(model, x0, 15, config=config, control=False)
    ctrl = gcf.control.rollout(model, x0, 15, config=config)
    assert np.all(np.isfinite(ctrl.states))
    assert float(ctrl.sigma[1:].mean()) < float(free.sigma[1:].mean())
    assert float(jnp.abs(ctrl.controls).max()) > 0


def test_receding_step_is_the_rollouts_step(model, data, config):
    x0 = jnp.asarray(grid_starts(data, n=2, margin=0.5)[0])
    r = gcf.control.rollout(model, x0, 2, config=config)
    z, plan = model.encode_mean_normalised(x0), None
    for t in range(2):
        z, u, plan = gcf.control.receding_step(model, z, plan, config=config)
        assert plan.shape == (config.horizon, 5) and np.all(np.asarray(plan[-1]) == 0)
        assert np.allclose(u, r.controls[t], atol=1e-5)
        assert np.allclose(z, r.latents[t + 1], atol=1e-5)


def test_relative_bound_keeps_the_control_below_the_flows_speed(model, data, config):
    x0 = jnp.asarray(grid_starts(data, n=2, margin=0.5)[0])
    speed = jax.vmap(lambda z: jnp.linalg.norm(model.latent_velocity(z)))
    unbounded = gcf.control.rollout(model, x0, 15, config=config)
    kappa = 0.5 * float(jnp.max(jnp.linalg.norm(unbounded.controls, axis=-1) / speed(unbounded.latents[:-1])))
    bounded = dataclasses.replace(config, u_relative=kappa)
    r = gcf.control.rollout(model, x0, 15, config=bounded)
    ratio = jnp.linalg.norm(r.controls, axis=-1) / speed(r.latents[:-1])
    # Every applied control is within κ|f(z)| at the state it is applied at, and the bound
    # acts: unbounded, the same start's controls reach twice that.
    assert float(jnp.max(ratio)) <= kappa * (1 + 1e-5) and float(jnp.max(ratio)) > 0.9 * kappa
    # Each applied control is the solved plan's first, scaled along itself.
    z, plan = r.latents[0], None
    z_next, u, plan = gcf.control.receding_step(model, z, plan, config=bounded)
    solved, _ = gcf.control.solve(model, z, config=bounded)
    np.testing.assert_allclose(u, solved[0] * float(jnp.linalg.norm(u) / jnp.linalg.norm(solved[0])), atol=1e-6)
    np.testing.assert_allclose(z_next, r.latents[1], atol=1e-5)
    # The controlled field applies the same bound: a vanishing one gives the free field.
    tiny = dataclasses.replace(config, u_relative=1e-9)
    free = model.vector_field_normalised(x0)
    np.testing.assert_allclose(gcf.control.controlled_field_normalised(model, x0, tiny), free, atol=1e-5)
    assert not np.allclose(gcf.control.controlled_field_normalised(model, x0, config), free, atol=1e-5)


def test_single_member_has_no_uncertainty_and_no_control(model, data, config):
    single = single_member(model, 1)
    x = jnp.asarray(data.states[0][0])
    assert single.ensemble == 1
    assert np.allclose(single.encode_normalised(x)[0], model.encode_normalised(x)[1], atol=1e-6)
    z0 = single.encode_normalised(x)[0]
    assert float(single.sigma_z(z0)) == 0.0
    plan, _ = gcf.control.solve(single, z0, config=config)
    assert float(jnp.abs(plan).max()) == 0.0


def test_position_uncertainty_is_sigma_x_at_the_decoded_start(model, data, config):
    from gcf_jax.canonical import start_state

    s0 = gcf.control.data_start_action(data)
    assert s0 == pytest.approx(float(grid_starts(data, n=2)[0, -1]))
    position = dataclasses.replace(config, uncertainty="position", start_action=s0)
    x = jnp.asarray(grid_starts(data, n=3, margin=0.3)[0])
    z = model.encode_mean_normalised(x) + 0.05  # a latent state that is not at rest
    q = np.asarray(jnp.mean(model.decode_normalised(z), axis=0))[:2]
    start = jnp.asarray(start_state(q, dataset=data, units="normalised"))
    expected = model.sigma_x_normalised(start)
    assert float(gcf.control.uncertainty(model, z, position)) == pytest.approx(float(expected), rel=1e-5)
    assert float(gcf.control.uncertainty(model, z, config)) == pytest.approx(float(model.sigma_z(z)), rel=1e-6)
    # Its floor is the quantile of sigma_x at start states on the demonstration positions.
    starts = start_state(np.concatenate(data.positions), dataset=data, units="normalised")
    sigma = np.asarray(gcf.evaluate.sigma_x_many(model, jnp.asarray(starts)))
    floor = gcf.control.uncertainty_floor(model, data, uncertainty="position", quantile=0.5)
    assert floor == pytest.approx(float(np.median(sigma)), rel=1e-5)
    with pytest.raises(ValueError, match="uncertainty"):
        gcf.control.uncertainty_floor(model, data, uncertainty="sigma")
    # The rollout reports the measure its controller penalises, and the cost uses it.
    result = gcf.control.rollout(model, x, 6, config=position, control=False)
    along = jax.vmap(lambda z: gcf.control.uncertainty(model, z, position))(result.latents)
    assert np.allclose(result.sigma, along, rtol=1e-5)
    plan = 0.1 * jnp.ones((position.horizon, 5))
    with_floor = dataclasses.replace(position, sigma_floor=1e9)
    effort = position.w_effort * float(jnp.sum(plan**2)) * position.dt
    assert float(gcf.control.plan_cost(model, z, plan, with_floor)) == pytest.approx(effort, rel=1e-5)
    assert float(gcf.control.plan_cost(model, z, plan, position)) > effort


def test_evaluations_controller_penalises_the_position_uncertainty(model, data):
    config = gcf.evaluate.control_config(model, data)
    assert config.uncertainty == "position" and config.start_action == gcf.control.data_start_action(data)
    # The position's floor is its 0.75 quantile on the data, `σ_z`'s its 95th percentile.
    floor = gcf.control.uncertainty_floor(model, data, uncertainty="position", quantile=0.75)
    assert config.sigma_floor == pytest.approx(floor)
    median = gcf.control.uncertainty_floor(model, data, uncertainty="position", quantile=0.5)
    assert median < floor < gcf.control.uncertainty_floor(model, data, uncertainty="position")
    latent = gcf.evaluate.control_config(model, data, uncertainty="latent")
    assert latent.sigma_floor == pytest.approx(gcf.control.uncertainty_floor(model, data))


def test_evaluations_controller_bounds_the_control(model, data):
    config = gcf.evaluate.control_config(model, data)
    assert config.u_max == gcf.evaluate.CONTROL_U_MAX < gcf.control.ControlConfig().u_max
    assert config.u_relative == gcf.evaluate.CONTROL_U_RELATIVE and ControlConfig().u_relative is None
    # A cost steep enough to saturate: every planned control stays within the bound, and
    # the bound is what limits them (with a looser one they go beyond it).
    steep = dataclasses.replace(config, w_sigma=1e6, sigma_floor=0.0)
    z = model.encode_mean_normalised(jnp.asarray(data.states[0][10]))
    plan, _ = gcf.control.solve(model, z, config=steep)
    norms = np.linalg.norm(np.asarray(plan), axis=-1)
    assert np.all(norms <= steep.u_max * (1 + 1e-5)) and norms.max() > 0.5 * steep.u_max
    loose, _ = gcf.control.solve(model, z, config=dataclasses.replace(steep, u_max=100.0))
    assert np.linalg.norm(np.asarray(loose), axis=-1).max() > steep.u_max


def test_obstacle_energy_peaks_at_the_obstacle(model, data):
    centre = data.positions[0][20]
    obs = Obstacle.disc(model, centre, 0.05, num=16, samples=4, dataset=data, key=jr.key(1))
    assert obs.points.shape == (16 * 4 * model.ensemble, 5)
    inside = model.encode_mean_normalised(jnp.asarray(data.states[0][20]))
    far = model.encode_mean_normalised(jnp.array([0.9, -0.9, 0.0, 0.0, 0.0]))
    assert float(obs.energy(inside)) > 10 * float(obs.energy(far))
    assert np.all(np.isfinite(jax.grad(obs.energy)(inside)))
    assert float(obs.distance(centre)) <= 0.05


def test_generalisation_reports_ratios(model, data, config):
    result = generalisation(model, data, grid=2, steps=10, config=config, batch=4)
    assert len(result["ratios"]) == 4 and 0.0 <= result["mean"] <= 1.0
    assert np.asarray(result["positions"]).shape == (4, 11, 2)


def test_proxy_stop_under_load():
    # Near-identity maps: the reference is the latent flow itself.
    model = gcf.GCF(2, key=jr.key(0), ensemble=2, num_flows=2, features=16, init_scale=1e-3)
    x0 = jnp.array([-0.45, 0.35, 0.0, 0.0, 0.0])
    runs = {
        (name, drag): gcf.control.track(model, x0, 1500, stop=stop, drag=drag, budget=0.15)
        for name, stop in [("B", None), ("C", "proxy")]
        for drag in (0.0, 0.5)
    }
    end = {k: float(jnp.linalg.norm(r.positions[-1])) for k, r in runs.items()}
    work = {k: r.work() for k, r in runs.items()}
    start = float(jnp.linalg.norm(x0[:2]))
    assert end[("B", 0.0)] < 0.02 and end[("C", 0.0)] < 0.02  # unloaded: both finish
    assert abs(work[("B", 0.0)] - work[("C", 0.0)]) < 0.02
    assert end[("B", 0.5)] < 0.02  # loaded H_B finishes, with more work
    assert work[("B", 0.5)] > work[("B", 0.0)] + 0.2
    assert end[("C", 0.5)] > 0.3 * start  # loaded H_C stops early
    assert work[("C", 0.5)] < work[("B", 0.5)]
    # H_B overdraws its budget; the proxy's reference slows as b² and comes to rest as it runs out.
    loaded = runs[("C", 0.5)]
    assert float(runs[("B", 0.5)].budget[-1]) == 0.0 and float(loaded.budget[-1]) < 0.2
    moved = lambda a, b: float(jnp.linalg.norm(loaded.reference[b] - loaded.reference[a]))
    assert moved(-100, -1) < 0.02 * moved(0, 99)


def test_proxy_stop_keeps_the_trained_orbit(model):
    # The budget lives outside the latent state: with the budget unspent, the proxy's reference
    # visits H_B's latent orbit, only later; the decoded reference never jumps.
    x0 = jnp.array([0.3, -0.2, 0.0, 0.0, 0.0])
    b = gcf.control.track(model, x0, 60, budget=None)
    c = gcf.control.track(model, x0, 60, stop="proxy", budget=1e3)
    assert np.allclose(b.reference[0], c.reference[0])
    assert float(jnp.max(jnp.abs(c.reference - b.reference))) < 0.05 * float(
        jnp.max(jnp.abs(b.reference - b.reference[0]))
    ) + 1e-6


def _safe_model(**kwargs):
    # Near-identity maps over the safe latent: the reference is H_C's own flow.
    return gcf.GCF(2, latent="safe", ensemble=2, num_flows=2, features=16, init_scale=1e-3, key=jr.key(0), **kwargs)


SAFE_X0 = [-0.45, 0.35, 0.0, 0.0, 1.0]  # normalised; at rest, the full budget s = 1


def test_contact_stop_needs_the_safe_latent(model):
    x0 = jnp.asarray(SAFE_X0)
    with pytest.raises(ValueError, match="`stop='contact'`.*`model`.*'damped'"):
        gcf.control.track(model, x0, 5, stop="contact")
    safe = _safe_model()
    with pytest.raises(ValueError, match="`x0`.*latent action s > 0"):
        gcf.control.track(safe, x0.at[-1].set(-0.5), 5, stop="contact")
    with pytest.raises(ValueError, match="`budget`"):
        gcf.control.track(safe, x0, 5, stop="contact", budget=0.0)
    with pytest.raises(ValueError, match="`stop`"):
        gcf.control.track(safe, x0, 5, stop="safe")


def test_contact_stop_under_load():
    model = _safe_model()
    x0 = jnp.asarray(SAFE_X0)
    start = float(jnp.linalg.norm(x0[:2]))
    run = lambda drag, budget, steps=1500: gcf.control.track(model, x0, steps, stop="contact", drag=drag, budget=budget)
    # What the task costs without a budget, unloaded and loaded: as with one far above it.
    free = {drag: run(drag, None) for drag in (0.0, 1.0)}
    np.testing.assert_allclose(run(1.0, 1e9).positions, free[1.0].positions, atol=1e-6)
    for r in free.values():  # both reach the goal, as H_B does
        assert float(jnp.linalg.norm(r.positions[-1])) < 0.02
    cost = {drag: float(r.spent[-1]) for drag, r in free.items()}
    assert cost[1.0] > 10 * cost[0.0]
    budget = 0.5 * (cost[0.0] + cost[1.0])
    unloaded, loaded = run(0.0, budget, 3000), run(1.0, budget, 3000)
    assert float(jnp.linalg.norm(unloaded.positions[-1])) < 0.02
    assert float(loaded.spent[-1]) <= budget * (1 + 1e-4)
    assert float(jnp.linalg.norm(loaded.positions[-1])) > 0.3 * start  # stops early
    # The latent action is the budget left: H_C's field shrinks with it, and the reference
    # slows to rest as the budget runs out (b falls like 1/t, never quite to 0).
    np.testing.assert_allclose(loaded.latents[:, -1], loaded.budget * loaded.latents[0, -1], rtol=1e-6)
    np.testing.assert_allclose(loaded.action, loaded.latents[:, -1], atol=1e-2)  # near-identity maps
    speed = loaded.reference_speed()
    assert float(loaded.budget[-1]) < 0.15 and speed[-1] < 0.02 * speed.max()


def test_contact_stop_rests_once_the_budget_is_spent(x64):
    # A budget that the first steps spend: from then on the latent action is 0, where every
    # component of H_C's field vanishes, and the reference stands still.
    model = _safe_model()
    x0 = jnp.asarray(SAFE_X0)
    r = gcf.control.track(model, x0, 200, stop="contact", drag=1.0, budget=1e-5)
    spent = int(np.argmax(np.asarray(r.budget) == 0.0))
    assert 0 < spent < 10
    speed = r.reference_speed()
    assert speed[0] > 0 and np.all(speed[spent:] == 0.0)
    assert np.all(np.asarray(r.latents[spent:, -1]) == 0.0)
    # The drag holds the mass at the resting reference: no work after the step that spent
    # the budget.
    assert np.all(np.asarray(r.velocities[spent + 1 :]) == 0.0)
    assert np.all(np.asarray(r.spent[spent:]) == float(r.spent[spent]))


def test_safe_latent_steps_keep_the_contact_law(x64):
    # What the contact variant integrates: fixed RK4 steps of H_C (no exact splitting) at
    # the tracking step. Along them dH/dt = -H ∂H/∂s, i.e. H(t) = H(0) exp(-∫ ∂H/∂s dt).
    H = gcf.hamiltonians.safe
    n, dt = 400, 2 * 0.0095
    zs = gcf.latent_rollout(H, jnp.array([0.4, -0.3, 0.2, 0.1, 0.8]), jnp.full(n, dt))
    h = jax.vmap(H)(zs)
    rate = jax.vmap(jax.grad(H))(zs)[:, -1]
    integral = jnp.concatenate([jnp.zeros(1), jnp.cumsum(dt / 3 * (rate[:-2:2] + 4 * rate[1:-1:2] + rate[2::2]))])
    assert float(h[-1]) < 0.8 * float(h[0])  # it dissipates
    np.testing.assert_allclose(h[::2], h[0] * jnp.exp(-integral), rtol=1e-7)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(horizon=0), "horizon"),
        (dict(iterations=0), "iterations"),
        (dict(w_sigma=-1.0), "w_sigma"),
        (dict(w_obstacle=-0.1), "w_obstacle"),
        (dict(w_effort=-1.0), "w_effort"),
        (dict(dt=0.0), "dt"),
        (dict(cost_stride=0), "cost_stride"),
        (dict(sigma_floor=-1.0), "sigma_floor"),
        (dict(u_relative=0.0), "u_relative"),
        (dict(u_relative=float("inf")), "u_relative"),
        (dict(uncertainty="sigma"), "uncertainty"),
        (dict(uncertainty="position"), "start_action"),
        (dict(uncertainty="position", start_action=float("nan")), "start_action"),
    ],
)
def test_bad_config(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ControlConfig(**kwargs)


def test_bad_input(model, data, config):
    with pytest.raises(ValueError, match="positions"):
        Obstacle.from_positions(model, jnp.zeros((4, 3)), dataset=data, key=jr.key(0))
    with pytest.raises(ValueError, match="centre"):
        Obstacle.disc(model, [0.0, 0.0, 0.0], 0.1, dataset=data, key=jr.key(0))
    with pytest.raises(ValueError, match="x0"):
        gcf.control.rollout(model, jnp.zeros(3), 5, config=config)
    with pytest.raises(ValueError, match="steps"):
        gcf.control.rollout(model, jnp.zeros(5), 0, config=config)
    with pytest.raises(ValueError, match="plan"):
        gcf.control.solve(model, jnp.zeros(5), jnp.zeros((3, 5)), config=config)
    with pytest.raises(ValueError, match="plan"):
        gcf.control.receding_step(model, jnp.zeros(5), jnp.zeros((3, 5)), config=config)
    bad = Obstacle(jnp.zeros((4, 3)), jnp.asarray(0.1), jnp.zeros((1, 1)))
    with pytest.raises(ValueError, match="obstacle"):
        gcf.control.rollout(model, jnp.zeros(5), 5, config=config, obstacle=bad)
    with pytest.raises(ValueError, match="budget"):
        gcf.control.track(model, jnp.zeros(5), 5, budget=-1.0)
