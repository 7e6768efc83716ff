import subprocess
import sys

import equinox as eqx
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf


@pytest.fixture(scope="module")
def skill():
    # A small ensemble on the data's normaliser: the field and its export need no training.
    dataset = gcf.data.damped_oscillator(num_trajectories=2, duration=2.0, dt=0.1)
    model = gcf.GCF(dataset.dim, ensemble=2, num_flows=2, features=8, key=jr.key(0))
    model = eqx.tree_at(lambda m: m.normaliser, model, dataset.normaliser)
    x0 = dataset.normaliser.denormalise_state(dataset.states[0][0])
    return model, dataset, np.asarray(x0)


def test_vector_field_is_the_derivative_of_predict(skill):
    model, _, x0 = skill
    h = 1e-3
    xs = model.predict(x0, jnp.array([0.0, h]))
    np.testing.assert_allclose(model.vector_field(x0), (xs[1] - xs[0]) / h, rtol=2e-2, atol=2e-3)


def test_euler_steps_of_the_field_follow_predict(skill):
    model, _, x0 = skill
    ts = jnp.linspace(0.0, 1.0, 401)
    path = model.predict(x0, ts)
    x, xs = jnp.asarray(x0), [x0]
    for dt in np.diff(np.asarray(ts)):
        x = x + dt * model.vector_field(x)
        xs.append(np.asarray(x))
    d = model.d
    err = gcf.metrics.dtwd(np.asarray(xs)[:, :d], np.asarray(path)[:, :d])
    scale = gcf.metrics.dtwd(np.asarray(path)[:, :d], np.repeat(np.asarray(path)[:1, :d], len(ts), 0))
    assert err <= 0.1 * scale


def test_exported_field_loads_without_the_library(skill, tmp_path):
    model, _, x0 = skill
    path = gcf.export_field(model, tmp_path / "skill.jaxexport")
    np.save(tmp_path / "x0.npy", x0)
    code = (
        "import sys, numpy as np\n"
        "from jax import export\n"
        f"f = export.deserialize(open({str(path)!r}, 'rb').read())\n"
        f"np.save({str(tmp_path / 'xdot.npy')!r}, np.asarray(f.call(np.load({str(tmp_path / 'x0.npy')!r}))))\n"
        "assert 'gcf_jax' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    got = np.load(tmp_path / "xdot.npy")
    np.testing.assert_allclose(got, model.vector_field(x0), rtol=1e-5, atol=1e-6)
    # Training's matrix products give the same exported field.
    matmul = gcf.export_field(model, tmp_path / "matmul.jaxexport", contraction="matmul")
    from jax import export

    np.testing.assert_allclose(export.deserialize(matmul.read_bytes()).call(x0), got, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="path"):
        gcf.export_field(model, tmp_path)
    with pytest.raises(ValueError, match="model"):
        gcf.export_field("not a model", tmp_path / "x")


def test_controlled_field_is_the_first_step_of_the_controlled_rollout(skill, tmp_path):
    model, dataset, x0 = skill
    x = jnp.asarray(dataset.states[0][0])
    config = gcf.control.ControlConfig(horizon=6, dt=1e-3, iterations=3, w_effort=1e-3, sigma_floor=0.0)
    field = gcf.control.controlled_field_normalised(model, x, config)
    step = gcf.control.rollout(model, x, 1, config=config)
    # One step of the rollout applies the same first control (same solve from zeros).
    np.testing.assert_allclose((step.states[1] - step.states[0]) / config.dt, field, rtol=2e-2, atol=2e-3)
    assert not np.allclose(field, model.vector_field_normalised(x), atol=1e-6)  # the control acts
    # In user units, checked and compiled; and exported with the plan's solve inside.
    user = model.vector_field(x0, control=config)
    np.testing.assert_allclose(user, model.vector_field_unchecked(jnp.asarray(x0), control=config), rtol=1e-5)
    path = gcf.export_field(model, tmp_path / "control.jaxexport", control=config)
    from jax import export

    exported = export.deserialize(path.read_bytes())
    np.testing.assert_allclose(exported.call(jnp.asarray(x0, jnp.float32)), user, rtol=1e-4, atol=1e-6)
    with pytest.raises(ValueError, match="control"):
        model.vector_field(x0, control="yes")
    with pytest.raises(ValueError, match="obstacle"):
        obstacle = gcf.control.Obstacle(jnp.zeros((1, 3)), jnp.asarray(0.1), jnp.zeros((1, 1)))
        model.vector_field(x0, obstacle=obstacle)
