"""The vector-field baselines HNN, DHNN and NCDS: each one's defining property, and the
library interface they share (save/load, fit, evaluate, argument checks).

Models are built and probed inside `eqx.filter_jit`: one compilation per test instead of
one per eagerly dispatched operation keeps the file fast on a small machine."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from gcf_jax._loss import default_loss
from gcf_jax.baselines._fields import DerivativeLoss, interval_derivatives
from gcf_jax.baselines.dhnn import DHNN
from gcf_jax.baselines.hnn import HNN
from gcf_jax.baselines.ncds import NCDS, data_goal

from helpers import max_abs, tree_allclose

# NCDS with one of its default two flow steps, 8 hidden units of 30: seconds less compiling.
SMALL = {
    HNN: dict(width=32), DHNN: dict(width=32), NCDS: dict(width=8, flow_steps=1, flow_width=8)
}


def make(cls, d, **kwargs):
    """`cls(d, **kwargs)`, built in one compiled call."""
    return eqx.filter_jit(lambda key: cls(d, key=key, **kwargs))(jr.key(0))


@eqx.filter_jit
def along(model, x0, steps: int, dt: float):
    """The model's rollout from `x0`: `steps` steps of size `dt`."""
    return model.rollout(x0, jnp.full(steps, dt, x0.dtype))


@eqx.filter_jit
def energies(model, xs):
    """The model's `H` at each state of `xs`."""
    return jax.vmap(model.hamiltonian)(xs)


@pytest.fixture(scope="module")
def dataset():
    return gcf.data.damped_oscillator(num_trajectories=3, duration=4.0, dt=0.2)


@pytest.fixture(scope="module")
def overdamped():
    # A first-order model cannot follow an oscillation (its velocity is a function of the
    # position); past the start, an overdamped oscillator's is.
    return gcf.data.damped_oscillator(num_trajectories=3, duration=4.0, dt=0.2, damping=3.0)


# ---------------------------------------------------------------------------------- HNN


def test_hnn_conserves_its_hamiltonian():
    # RK4's energy error at this step is far below float32's rounding.
    model = make(HNN, 2, width=32)
    x0 = jnp.array([0.4, -0.3, 0.2, 0.5, 0.7])
    xs = along(model, x0, 200, 5e-3)
    H = energies(model, xs)
    assert float(jnp.linalg.norm(xs[-1, :4] - x0[:4])) > 0.05  # it moved
    assert max_abs(H, H[0]) < 1e-4 * abs(float(H[0]))
    assert jnp.all(xs[:, -1] == x0[-1])  # no dynamics for s: carried unchanged


def test_hnn_field_is_the_symplectic_gradient():
    model = make(HNN, 1, width=16)
    x = jnp.array([0.3, -0.2, 1.5])
    field, dH = eqx.filter_jit(lambda m: (m.vector_field(x), jax.grad(m.hamiltonian)(x)))(model)
    assert jnp.allclose(field, jnp.array([dH[1], -dH[0], 0.0]), atol=1e-6)
    assert dH[2] == 0.0  # H does not see s


# --------------------------------------------------------------------------------- DHNN


@eqx.filter_jit
def power_and_work(model, xs):
    """`dH/dt` along the field and `∇H · ∇D` at each state."""

    def one(x):
        dH = jax.grad(model.hamiltonian)(x)
        return jnp.dot(dH, model.vector_field(x)), jnp.dot(dH, jax.grad(model.dissipation)(x)), dH

    return jax.vmap(one)(xs)


def test_dhnn_energy_changes_by_the_dissipative_part_only():
    model = make(DHNN, 1, width=16)
    xs = jr.normal(jr.key(1), (20, 3)) * 0.5
    power, work, _ = power_and_work(model, xs)
    # The rotational part does no work: dH/dt = ∇H · ∇D.
    assert jnp.allclose(power, work, atol=1e-5)
    assert float(jnp.max(jnp.abs(work))) > 1e-3  # D is not trivially zero
    # Without D (a zero read-out) H is conserved.
    read_out = lambda m: (m.D.last.weight, m.D.last.bias)
    silent = eqx.tree_at(read_out, model, replace_fn=jnp.zeros_like)
    assert float(jnp.max(jnp.abs(power_and_work(silent, xs)[0]))) < 1e-6


def test_dhnn_dissipates_where_d_opposes_h():
    # D = -c H: ∇D = -c ∇H, so dH/dt = -c |∇H|² <= 0 and H falls along every rollout.
    c = 0.5
    model = make(DHNN, 1, width=16)
    last = model.H.last
    read_out = lambda n: (n.last.weight, n.last.bias)
    D = eqx.tree_at(read_out, model.H, (-c * last.weight, -c * last.bias))
    model = eqx.tree_at(lambda m: m.D, model, D)
    power, _, dH = power_and_work(model, jr.normal(jr.key(2), (20, 3)))
    assert jnp.allclose(power, -c * jnp.sum(dH**2, axis=-1), rtol=1e-5, atol=1e-7)
    assert jnp.all(power <= 0)
    xs = along(model, jnp.array([0.6, -0.4, 0.1]), 200, 1e-2)
    H = energies(model, xs)
    assert jnp.all(jnp.diff(H) <= 0) and float(H[0] - H[-1]) > 1e-3


# --------------------------------------------------------------------------------- NCDS

# A small flow for the tests of properties that hold for any flow: one step of the default
# two (each step adds seconds of compilation), 8 hidden units of the default 30.
FLOW = dict(flow_steps=1, flow_width=8)


def test_ncds_jacobian_negative_definite_and_goal_fixed():
    d, eps = 3, 0.01
    goal = jnp.array([0.2, -0.1, 0.3])
    model = make(NCDS, d, goal=goal, eps=eps, **FLOW)
    zs = jr.normal(jr.key(3), (50, d))

    @eqx.filter_jit
    def probe(model):
        J = jax.vmap(model.jacobian)(zs)
        zg = model.latent_goal()
        at_goal = jax.jacfwd(model.latent_field)(zg), model.jacobian(zg)
        return J, jnp.linalg.eigvalsh(J), model.vector_field(goal), model.latent_field(zg), at_goal

    J, eigs, f_goal, f_latent_goal, (Jf_goal, J_goal) = probe(model)
    assert jnp.allclose(J, jnp.swapaxes(J, 1, 2))
    assert float(jnp.max(eigs)) <= -eps * (1 - 1e-4)
    # The field vanishes at the goal, in data space as in the latent space (at φ(g)).
    assert jnp.array_equal(f_goal, jnp.zeros(d)) and jnp.array_equal(f_latent_goal, jnp.zeros(d))
    # At φ(g) the latent field's own Jacobian is the parametrised one.
    assert jnp.allclose(Jf_goal, J_goal, atol=1e-6)


def test_ncds_latent_field_contracts_towards_the_goal():
    # What NCDS guarantees in the latent space, for any weights: (z - z_g) · f(z) <= -ε
    # |z - z_g|² (the field's own Jacobian is not negative definite everywhere in d >= 2,
    # see the module docstring), and in d = 1 f' = J <= -ε.
    d, eps = 2, 0.1
    model = make(NCDS, d, goal=jnp.array([0.2, -0.1]), eps=eps, **FLOW)
    zs = jr.uniform(jr.key(5), (100, d), minval=-1.5, maxval=1.5)

    @eqx.filter_jit
    def probe(model):
        u = zs - model.latent_goal()
        return jnp.sum(u * jax.vmap(model.latent_field)(zs), axis=-1), jnp.sum(u**2, axis=-1)

    power, dist2 = probe(model)
    assert jnp.all(power <= -eps * dist2 * (1 - 1e-4))
    line = make(NCDS, 1, goal=jnp.array([0.1]), **FLOW)
    z1 = zs[:, :1]
    Jf, J = eqx.filter_jit(
        lambda m: (jax.vmap(jax.jacfwd(m.latent_field))(z1), jax.vmap(m.jacobian)(z1))
    )(line)
    assert jnp.allclose(Jf, J, rtol=1e-3, atol=1e-6) and jnp.all(Jf < 0)


def test_ncds_field_is_the_pulled_back_latent_field():
    d = 2
    goal = jnp.array([0.25, -0.15])
    model = make(NCDS, d, goal=goal, **FLOW)
    qs = jr.uniform(jr.key(6), (30, d), minval=-0.6, maxval=0.6)

    @eqx.filter_jit
    def probe(model):
        Jphi = jax.vmap(jax.jacfwd(model.encode))(qs)
        f = jax.vmap(model.vector_field)(qs)
        latent = jax.vmap(lambda q: model.latent_field(model.encode(q)))(qs)
        Jg = jax.jacfwd(model.encode)(goal)
        similar = jnp.linalg.solve(Jg, model.jacobian(model.latent_goal()) @ Jg)
        at_goal = jax.jacfwd(model.vector_field)(goal), similar
        return jnp.einsum("nij,nj->ni", Jphi, f), latent, at_goal

    pushed, latent, (Jf_goal, similar) = probe(model)
    # d/dt φ(x(t)) = J_φ ẋ is the latent field at φ(x): the model follows ż = f(z).
    assert float(jnp.max(jnp.abs(latent))) > 1e-3
    assert jnp.allclose(pushed, latent, rtol=1e-4, atol=1e-6)
    # At the goal (f(φ(g)) = 0, so J_φ⁻¹'s derivative drops out) the data-space Jacobian
    # is J_φ⁻¹ J(φ(g)) J_φ: similar to the parametrised one, eigenvalues <= -ε.
    assert jnp.allclose(Jf_goal, similar, rtol=1e-4, atol=1e-6)
    assert float(jnp.max(jnp.linalg.eigvals(Jf_goal).real)) < 0


def test_ncds_flow_round_trips(x64):
    # φ⁻¹ ∘ φ = id, inside the splines' interval and in their linear tails.
    d = 3
    model = make(NCDS, d, interval=1.0, flow_width=8)  # the default two steps
    # Perturb every trainable leaf so that no layer is near the identity.
    params, static = eqx.partition(model, gcf.nn.trainable(model))
    leaves, tree = jax.tree.flatten(params)
    keys = jr.split(jr.key(7), len(leaves))
    leaves = [x + 0.3 * jr.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)]
    model = eqx.combine(jax.tree.unflatten(tree, leaves), static)
    qs = jr.uniform(jr.key(8), (200, d), minval=-3.0, maxval=3.0, dtype=jnp.float64)
    zs, back = eqx.filter_jit(
        lambda m: (jax.vmap(m.encode)(qs), jax.vmap(lambda q: m.decode(m.encode(q)))(qs))
    )(model)
    assert zs.dtype == jnp.float64
    assert float(jnp.max(jnp.abs(zs - qs))) > 0.1  # φ is not the identity
    assert float(jnp.max(jnp.abs(back - qs))) < 1e-6


def test_ncds_flow_rollouts_reach_goal():
    # |φ(x(t)) - φ(g)| <= exp(-ε t) |φ(x(0)) - φ(g)| (up to RK4's error): every rollout
    # tends to the goal in data space, though not monotonically there.
    goal, eps, T = jnp.array([0.25, -0.15]), 0.5, 10.0
    model = make(NCDS, 2, goal=goal, eps=eps, **FLOW)
    g = jnp.linspace(-1.0, 1.0, 4)
    starts = jnp.stack(jnp.meshgrid(g, g), axis=-1).reshape(-1, 2)

    @eqx.filter_jit
    def roll(m):
        qs = jax.vmap(lambda q: m.rollout(q, jnp.full(200, T / 200)))(starts)
        return qs, jax.vmap(jax.vmap(m.encode))(qs) - m.latent_goal()

    qs, us = roll(model)
    dist = jnp.linalg.norm(us, axis=-1)
    assert jnp.all(jnp.diff(dist, axis=1) <= 1e-6)
    assert jnp.all(dist[:, -1] <= dist[:, 0] * np.exp(-eps * T) * (1 + 1e-3) + 1e-6)
    assert float(jnp.max(jnp.linalg.norm(qs[:, -1] - goal, axis=-1))) < 0.05


def test_ncds_without_flow_contracts_in_one_dimension():
    # In d = 1 the field is the antiderivative of J from the goal: f' = J <= -ε everywhere
    # (up to quadrature), so any two rollouts approach each other at least that fast.
    model = make(NCDS, 1, goal=jnp.array([0.1]), flow_steps=0)
    qs = jr.uniform(jr.key(4), (50, 1), minval=-1.5, maxval=1.5)
    Jf, J = eqx.filter_jit(
        lambda m: (jax.vmap(jax.jacfwd(m.vector_field))(qs), jax.vmap(m.jacobian)(qs))
    )(model)
    assert jnp.allclose(Jf, J, rtol=1e-3, atol=1e-6)
    assert jnp.all(Jf < 0)
    a = along(model, jnp.array([-1.0]), 300, 0.05)
    b = along(model, jnp.array([0.8]), 300, 0.05)
    gap = jnp.abs(a - b)[:, 0]
    assert jnp.all(jnp.diff(gap) < 0)
    assert float(gap[-1]) <= float(gap[0]) * np.exp(-model.config.eps * 15.0) * (1 + 1e-4)


def test_ncds_without_flow_grid_reaches_goal_monotonically():
    # (q - g) · f(q) <= -ε |q - g|² in any dimension: the distance to the goal falls, at
    # least as fast as exp(-ε t).
    goal, eps, T = jnp.array([0.25, -0.15]), 0.5, 10.0
    model = make(NCDS, 2, goal=goal, eps=eps, flow_steps=0)
    assert model.flow is None
    g = jnp.linspace(-1.0, 1.0, 4)
    starts = jnp.stack(jnp.meshgrid(g, g), axis=-1).reshape(-1, 2)
    roll = lambda m, q0s: jax.vmap(lambda q: m.rollout(q, jnp.full(200, T / 200)))(q0s)
    qs = eqx.filter_jit(roll)(model, starts)
    dist = jnp.linalg.norm(qs - goal, axis=-1)
    assert jnp.all(jnp.diff(dist, axis=1) <= 1e-7)
    assert jnp.all(dist[:, -1] <= dist[:, 0] * np.exp(-eps * T) * (1 + 1e-3) + 1e-6)


@pytest.fixture(scope="module")
def excursion():
    """One 2-D demonstration that first moves away from its goal (the origin), then
    returns: |q| rises from 0.1 to about 0.3 and falls to 0."""
    s = np.linspace(0.0, 1.0, 60)
    q = (1 - s)[:, None] ** 2 * np.stack([0.1 + 1.2 * s, 1.2 * s], axis=1)
    return gcf.data.from_arrays([q], [s], trim_speed=0.0, smooth_window=5)


def test_ncds_flow_fits_an_excursion_the_field_cannot(excursion):
    # On the data, (q - g) · f(q) < 0 forbids the outward start; pulled back through φ it
    # is allowed. Both fits have the same training; the flow's error must be far lower.
    q = np.asarray(excursion.positions[0])
    assert np.max(np.linalg.norm(q, axis=1)) > 1.5 * np.linalg.norm(q[0])
    changes = {"epochs": 300, "lr": 1e-2, "chunk": 100, "progress": False}
    config = gcf.TrainConfig(**{**NCDS.training, **changes})
    losses = {}
    for steps in (0, 1):
        model = make(NCDS, 2, flow_steps=steps, flow_width=16, flow_depth=1)
        _, history = gcf.fit(model, excursion, config)
        losses[steps] = min(history["loss"])
    assert losses[1] < 0.2 * losses[0], losses


def test_ncds_predicts_positions_from_states():
    model = make(NCDS, 2, **FLOW)
    qs = eqx.filter_jit(lambda m, x, t: m.predict_normalised(x, t))(
        model, jnp.array([0.3, -0.2, 0.5, 0.5, 1.0]), jnp.linspace(0.0, 1.0, 6)
    )
    assert qs.shape == (6, 2) and jnp.array_equal(qs[0], jnp.array([0.3, -0.2]))


def test_ncds_saves_from_before_the_flow_load_without_it(tmp_path):
    # A save without `flow_steps` (or any flow field) was the field on the data.
    model = make(NCDS, 2, goal=jnp.array([0.1, -0.2]), flow_steps=0)
    gcf.save(tmp_path, model)
    hyper = json.loads((tmp_path / "model.json").read_text())
    for name in ("flow_steps", "bins", "interval", "flow_width", "flow_depth"):
        del hyper[name]
    (tmp_path / "model.json").write_text(json.dumps(hyper))
    loaded = gcf.load(tmp_path)
    assert loaded.config.flow_steps == 0 and loaded.flow is None
    assert tree_allclose(loaded, model, rtol=0.0, atol=0.0)


def test_data_goal(dataset):
    goal = data_goal(dataset)
    assert goal.shape == (1,)
    assert np.allclose(goal, np.mean([q[-1] for q in dataset.positions], axis=0))


# ------------------------------------------------------------------------------- shared


def test_interval_derivatives_mask_padding():
    ts = [np.arange(4) * 0.5, np.arange(3) * 0.5]
    xs = [np.stack([t, 2 * t, t**2], axis=1) for t in ts]
    points, rates, valid = interval_derivatives(gcf.make_batch(xs, ts))
    assert points.shape == rates.shape == (6, 3)
    assert valid.tolist() == [True, True, True, True, True, False]
    assert jnp.allclose(rates[valid][:, :2], jnp.array([1.0, 2.0]))
    # The midpoint difference of t² is exact: 2 t at the midpoint.
    assert jnp.allclose(rates[valid][:, 2], 2 * points[valid][:, 0])
    assert jnp.array_equal(rates[~valid], jnp.zeros((1, 3)))


@pytest.mark.parametrize("cls", [HNN, DHNN, NCDS])
def test_zero_steps_are_identity(cls):
    model = make(cls, 1, **SMALL[cls])
    x0 = jnp.array([0.3, -0.1, 0.2])[: 3 if model.order == 2 else 1]
    xs = along(model, x0, 3, 0.0)
    assert jnp.array_equal(xs, jnp.broadcast_to(x0, (4, x0.shape[0])))


@pytest.mark.parametrize("cls", [HNN, DHNN, NCDS])
def test_save_load_round_trip(cls, tmp_path):
    fields = dict(goal=jnp.array([0.1, -0.2])) if cls is NCDS else {}
    model = make(cls, 2, normaliser=gcf.Normaliser(2.0, 3.0), **fields, **SMALL[cls])
    gcf.save(tmp_path, model)
    loaded = gcf.load(tmp_path)
    assert type(loaded) is cls and loaded.config == model.config
    assert tree_allclose(loaded, model, rtol=0.0, atol=0.0)
    x0 = jnp.array([0.3, -0.2, 0.1, 0.4, 0.0])
    ts = jnp.linspace(0.0, 2.0, 5)
    predict = eqx.filter_jit(lambda m: m.predict(x0, ts))
    assert jnp.array_equal(predict(loaded), predict(model))


@pytest.mark.parametrize("cls", [HNN, DHNN, NCDS])
def test_fit_lowers_loss_and_evaluates(cls, dataset, overdamped):
    dataset = overdamped if cls.order == 1 else dataset
    changes = {"epochs": 40, "chunk": 20, "lr": 3e-2, "progress": False}
    config = gcf.TrainConfig(**{**cls.training, **changes})
    fitted, history = gcf.fit(make(cls, 1, **SMALL[cls]), dataset, config)
    loss = np.asarray(history["loss"])
    assert loss.shape == (40,) and np.all(np.isfinite(loss))
    assert loss[-5:].mean() < 0.8 * loss[:5].mean()
    assert isinstance(default_loss(fitted, config), DerivativeLoss)
    assert tree_allclose(fitted.normaliser, dataset.normaliser)
    result = gcf.evaluate.evaluate(fitted, dataset, control=False, grid=3)
    assert result["model"] == cls.family and np.isfinite(result["dtwd_mean"])
    assert 0.0 <= result["convergence_ratio"] <= 1.0


@pytest.mark.parametrize(
    "cls, kwargs, match",
    [
        (HNN, dict(d=0), "`d`"),
        (HNN, dict(d=1, width=0), "`width`"),
        (DHNN, dict(d=1, depth=0), "`depth`"),
        (NCDS, dict(d=1, eps=0.0), "`eps`"),
        (NCDS, dict(d=1, nodes=0), "`nodes`"),
        (NCDS, dict(d=1, flow_steps=-1), "`flow_steps`"),
        (NCDS, dict(d=1, bins=0), "`bins`"),
        (NCDS, dict(d=1, bins=1000), "`bins`"),
        (NCDS, dict(d=1, interval=0.0), "`interval`"),
        (NCDS, dict(d=1, flow_width=0), "`flow_width`"),
        (NCDS, dict(d=1, flow_depth=0), "`flow_depth`"),
        (NCDS, dict(d=2, goal=[0.0, 1.0, 2.0]), "`goal`"),
        (NCDS, dict(d=1, goal=[float("nan")]), "`goal`"),
        (DHNN, dict(d=2, config=gcf.baselines.MLPConfig(2)), "`config`"),
        (HNN, dict(d=2, config=HNN.config_type(1)), "`config`"),
        (NCDS, dict(d=1, config=NCDS.config_type(1), width=3), "`config`"),
    ],
)
def test_bad_construction(cls, kwargs, match, key):
    with pytest.raises(ValueError, match=match):
        cls(key=key, **kwargs)


@pytest.mark.parametrize("cls", [HNN, DHNN, NCDS])
def test_bad_prediction_arguments(cls):
    model = make(cls, 1, **SMALL[cls])
    with pytest.raises(ValueError, match="`x0`"):
        model.predict_normalised(jnp.zeros(2), jnp.linspace(0.0, 1.0, 3))
    with pytest.raises(ValueError, match="`ts`"):
        model.predict_normalised(jnp.zeros(3), jnp.zeros((2, 2)))
