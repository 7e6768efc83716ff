"""Failures that must not lose work or pass silently: killed, interrupted and disk-full runs
(subprocesses of `gcf train`), corrupt or mismatched run directories, non-finite
predictions and scores, and arguments that must be refused."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import types

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest

import gcf_jax as gcf
from helpers import assert_one_line_error, gcf_cli

from gcf_jax import cli, recipes
from gcf_jax.data import Dataset


# As in test_cli: one configuration of the command for every run here (one compilation).
TINY = ["--dataset", "damped_oscillator", "--config", "paper", "--chunk", "10", "--ensemble", "2",
        "--flows", "2", "--features", "8"]  # fmt: skip
EPOCHS = 400  # long enough that the signals below arrive while a run trains




@pytest.fixture(scope="module")
def oscillator():
    return gcf.data.damped_oscillator(num_trajectories=3, duration=4.0, dt=0.2)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of `EPOCHS` epochs (in this process)."""
    out = tmp_path_factory.mktemp("reference")
    cli.main(["train", *TINY, "--out", str(out), "--epochs", str(EPOCHS)])
    return out


@pytest.fixture(scope="module")
def env():
    """The environment of the `gcf` subprocesses; they inherit the session's compilation
    cache (conftest.py)."""
    return {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONUNBUFFERED": "1"}


def gcf_process(env, *argv, **kwargs):
    return subprocess.Popen(
        [sys.executable, "-m", "gcf_jax.cli", *map(str, argv)], env=env, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs,
    )  # fmt: skip


def checkpoint_epoch(run) -> int:
    """The epoch of the checkpoint in `run` (0 when there is none), read from its header."""
    try:
        blob = (run / "train_state.eqx").read_bytes()
    except FileNotFoundError:
        return 0
    start = blob.index(b"\n") + 1
    size = int.from_bytes(blob[start : start + 8], "little")
    return json.loads(blob[start + 8 : start + 8 + size])["history"]["epoch"][-1]


def wait_for_checkpoint(process, run, after: int, timeout: float = 600.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        epoch = checkpoint_epoch(run)
        if epoch > after:
            return epoch
        if process.poll() is not None:
            pytest.fail(f"gcf exited ({process.returncode}) before a checkpoint: {process.communicate()}")
        time.sleep(0.02)
    process.kill()
    pytest.fail("no checkpoint in time")


def assert_same_run(a, b):
    assert (a / "model.eqx").read_bytes() == (b / "model.eqx").read_bytes()
    ha, hb = (json.loads((p / "history.json").read_text()) for p in (a, b))
    assert ha["loss"] == hb["loss"] and ha["epoch"] == hb["epoch"]


# ----------------------------------------------------------------------------- processes


def test_killed_then_interrupted_run_resumes_exactly(reference, env, tmp_path, capsys):
    run = tmp_path / "run"
    # SIGKILL (no chance to save) once the first checkpoint is written...
    first = gcf_process(env, "train", *TINY, "--out", run, "--epochs", EPOCHS)
    killed_after = wait_for_checkpoint(first, run, 0)
    first.kill()
    first.communicate()
    assert first.returncode == -signal.SIGKILL and checkpoint_epoch(run) >= killed_after
    # ... resume, and Ctrl-C once it has saved again: it saves and says how to resume ...
    second = gcf_process(env, "train", "--resume", run)
    resumed_from = checkpoint_epoch(run)
    wait_for_checkpoint(second, run, resumed_from)
    second.send_signal(signal.SIGINT)
    out, err = second.communicate(timeout=600)
    assert second.returncode == 130, err
    assert f"gcf train --resume {run}" in err and "Traceback" not in err
    stopped = checkpoint_epoch(run)
    assert resumed_from < stopped < EPOCHS
    # ... and resume to the end: the run uninterrupted.
    code, _, err = gcf_cli(capsys, "train", "--resume", run)
    assert code == 0, err
    assert_same_run(run, reference)
    for name in ("run.json", "dataset.json"):
        assert (run / name).read_text() == (reference / name).read_text()


def test_a_full_disk_keeps_the_previous_run(reference, env, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    limit = len(before["model.eqx"])  # no checkpoint fits: as a full disk
    # The limit is set in the child before it runs `gcf` (no `preexec_fn` in a threaded parent).
    launcher = (
        "import os, resource, sys; hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]; "
        f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, hard)); "
        "os.execv(sys.executable, [sys.executable, '-m', 'gcf_jax.cli', *sys.argv[1:]])"
    )
    # Without the compilation cache, which would warn that it cannot write.
    plain = {k: v for k, v in env.items() if not k.startswith(("JAX_COMPILATION", "JAX_PERSISTENT"))}
    process = subprocess.Popen(
        [sys.executable, "-c", launcher, "train", *TINY, "--out", str(run), "--epochs", "20", "--overwrite"],
        env=plain, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    out, err = process.communicate(timeout=600)
    assert_one_line_error(process.returncode, err, "cannot be written", "File too large")
    assert "trained" not in out
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
    code, out, err = gcf_cli(capsys, "evaluate", run, "--json", "--grid", "2", "--no-control")
    assert code == 0, err
    assert len(json.loads(out)["dtwd"]) == 8


# ----------------------------------------------------------------------------- run directories


def test_corrupt_or_mismatched_run_directories_fail_in_one_line(reference, tmp_path, capsys):
    def broken(change):
        run = tmp_path / f"run{len(list(tmp_path.iterdir()))}"
        shutil.copytree(reference, run)
        change(run)
        return run

    def truncate(run):
        (run / "model.eqx").write_bytes((run / "model.eqx").read_bytes()[:100])

    def flip(run):
        data = bytearray((run / "model.eqx").read_bytes())
        data[len(data) // 2] ^= 0x01
        (run / "model.eqx").write_bytes(bytes(data))

    def other_config(run):
        recipes.save_run(tmp_path / "other", gcf.GCF(1, key=jr.key(0), ensemble=3, num_flows=2, features=8),
                         "damped_oscillator")  # fmt: skip
        shutil.copy(tmp_path / "other" / "model.json", run / "model.json")

    def write(name, text):
        return lambda run: (run / name).write_text(text)

    cases = [
        (truncate, "model.eqx"), (flip, "model.eqx"), (other_config, "model.eqx"),
        (write("model.json", "{oops"), "model.json"), (write("dataset.json", "{oops"), "dataset.json"),
        (write("dataset.json", "[]"), "dataset.json"), (write("dataset.json", '{"root": null}'), "spec"),
        (write("dataset.json", '{"spec": "lasa:Leaf_2", "root": null}'), "d = 1"),
        (write("dataset.json", '{"spec": "lasa:", "root": null}'), "lasa:NAME"),
        (lambda run: (run / "model.eqx").unlink(), "model.eqx"),
    ]  # fmt: skip
    for change, fragment in cases:
        run = broken(change)
        for argv in (["evaluate", run, "--json"], ["predict", run, "--demo", "0"]):
            code, out, err = gcf_cli(capsys, *argv)
            assert_one_line_error(code, err, fragment)
            assert out == ""
    # A run directory whose run.json is damaged cannot be resumed, and says why.
    run = broken(write("run.json", "{oops"))
    assert_one_line_error(*gcf_cli(capsys, "train", "--resume", run)[::2], "run.json")
    run = broken(lambda run: (run / "train_state.eqx").write_bytes(b"garbage"))
    assert_one_line_error(*gcf_cli(capsys, "train", "--resume", run)[::2], "train_state.eqx")


def test_load_run_checks_the_dataset_against_the_model(tmp_path):
    model = gcf.GCF(1, key=jr.key(0), ensemble=2, num_flows=2, features=8)
    recipes.save_run(tmp_path, model, "lasa:Leaf_2")
    with pytest.raises(ValueError, match="d = 1.*d = 2"):
        recipes.load_run(tmp_path)


# ----------------------------------------------------------------------------- non-finite output


def _nan_rows(array, every=2):
    array = np.array(array)
    array[::every] = np.nan
    return jnp.asarray(array)


def test_evaluate_counts_non_finite_rollouts(reference, monkeypatch, capsys):
    from gcf_jax import evaluate

    model, dataset = recipes.load_run(reference)
    real_many, real_one, real_rollouts = evaluate.predict_many, evaluate._predict_one, evaluate.rollout_many
    monkeypatch.setattr(evaluate, "predict_many", lambda *a: _nan_rows(real_many(*a)))
    calls = {"n": 0}

    def one(*args):  # the first reproduction leaves the maps' domain
        calls["n"] += 1
        xs = real_one(*args)
        return xs * jnp.nan if calls["n"] == 1 else xs

    def rollouts(*args, **kwargs):
        result = real_rollouts(*args, **kwargs)
        return type(result)(result.times, _nan_rows(result.states), result.latents, result.controls,
                            result.sigma, result.normaliser)  # fmt: skip

    monkeypatch.setattr(evaluate, "_predict_one", one)
    monkeypatch.setattr(evaluate, "rollout_many", rollouts)
    control = evaluate.control_config(model, dataset, iterations=1, horizon=4, cost_stride=4)
    result = evaluate.evaluate(model, dataset, grid=4, control=control)  # d = 1: 4 starts
    assert result["grid_rollouts_diverged"] == 2 and result["grid_rollouts_finite"] is False
    assert result["convergence_ratios"][0] == 0.0 and result["convergence_ratios"][2] == 0.0
    assert result["grid_rollouts_control_diverged"] == 2
    assert result["convergence_ratios_control"][0] == 0.0
    assert result["reproductions_diverged"] == 1 and np.isnan(result["dtwd"][0])
    assert np.isnan(result["dtwd_mean"]) and np.isfinite(result["dtwd"][1])
    # The command writes strict JSON: null, never NaN.
    calls["n"] = 0
    code, out, err = gcf_cli(capsys, "evaluate", reference, "--json", "--grid", "4", "--no-control")
    assert code == 0, err
    assert "NaN" not in out and "Infinity" not in out
    parsed = json.loads(out)
    assert parsed["dtwd"][0] is None and parsed["dtwd_mean"] is None
    assert parsed["grid_rollouts_diverged"] == 2
    calls["n"] = 0
    code, out, _ = gcf_cli(capsys, "evaluate", reference, "--grid", "4", "--no-control")
    assert "1 of 8 reproductions are non-finite" in out and "2 of 4 grid rollouts are non-finite" in out


def test_predict_refuses_bad_times_and_starts(oscillator):
    model = gcf.GCF(1, key=jr.key(0), ensemble=2, num_flows=2, features=8)
    x0, ts = jnp.asarray(oscillator.states[0][0]), jnp.linspace(0.0, 1.0, 5)
    assert np.all(np.isfinite(model.predict(x0, ts)))
    for bad, match in [
        (ts[::-1], "`ts` must be strictly increasing"), (ts.at[2].set(jnp.nan), "`ts` must be finite"),
        (ts.at[2].set(ts[1]), "`ts` must be strictly increasing"), (jnp.zeros((0,)), "`ts` must be a 1-D"),
        (jnp.zeros((2, 2)), "`ts` must be a 1-D"), (ts.astype(jnp.complex64), "`ts` must be real"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            model.predict(x0, bad)
    for bad, match in [
        (x0.at[0].set(jnp.nan), "`x0` must be finite"), (x0.at[1].set(jnp.inf), "`x0` must be finite"),
        (x0.astype(jnp.complex64), "`x0` must be real"), (x0[:2], "`x0`"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            model.predict(bad, ts)
    # Traced: `eqx.error_if`.
    predict = eqx.filter_jit(lambda x, t: model.predict(x, t))
    assert np.all(np.isfinite(predict(x0, ts)))
    with pytest.raises(Exception, match="`ts` must be finite and strictly increasing"):
        jax.block_until_ready(predict(x0, ts[::-1]))
    with pytest.raises(Exception, match="`x0` contains NaN or inf"):
        jax.block_until_ready(predict(x0.at[0].set(jnp.nan), ts))


# ----------------------------------------------------------------------------- arguments


def test_dataset_specs_say_what_is_expected():
    for spec, match in [("lasa:", "lasa:NAME"), ("coupled_system:abc", "coupled_system:D with D an even"),
                        ("coupled_system:", "coupled_system:D"), ("digilets:", "digilets:SYMBOL"),
                        ("damped_oscillator:3", "takes no parameter"), ("lasa:Nope", "unknown LASA shape")]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            recipes.load_dataset(spec)


def test_numpy_scalars_are_numbers_and_booleans_are_not(oscillator):
    config = gcf.TrainConfig(epochs=np.int64(3), lr=np.float64(1e-2), chunk=jnp.asarray(10),
                             plateau_factor=np.float32(0.5), seed=np.uint32(7), progress=False)  # fmt: skip
    assert (config.epochs, config.chunk, config.seed, config.plateau_factor) == (3, 10, 7, 0.5)
    assert type(config.epochs) is int and type(config.lr) is float and hash(config)
    model = gcf.GCF(1, key=jr.key(0), ensemble=np.int64(2), num_flows=np.int32(2), features=np.int64(8),
                    tau=np.float32(0.2))  # fmt: skip
    assert model.ensemble == 2 and type(model.config.ensemble) is int
    # The configuration objects, built directly, store Python numbers too (hashable, JSON).
    flow = gcf.FlowConfig(features=np.int64(8), tau=np.float32(0.25), init_scale=np.float64(0.1))
    made = gcf.GCFConfig(d=np.int64(1), ensemble=np.int32(2), latent_rate=np.float64(2.0), flow=flow)
    loss = gcf.GCFLoss(w_x=np.float64(1.0), w_agree=np.float32(0.5), reach_starts=np.int64(3))
    assert (type(flow.features), type(flow.tau), type(made.d), type(made.ensemble)) == (int, float, int, int)
    assert (type(made.latent_rate), type(loss.w_agree), type(loss.reach_starts)) == (float, float, int)
    assert hash(flow) and hash(loss)
    model, history = gcf.fit(model, oscillator, config)
    assert len(history["loss"]) == 3
    control = gcf.control.ControlConfig(horizon=np.int64(4), dt=np.float32(0.01), cost_stride=np.int8(2))
    assert control.horizon == 4 and hash(control)
    for kwargs, match in [
        ({"epochs": True}, "epochs"), ({"chunk": np.asarray(2.5)}, "chunk"),
        ({"plateau_factor": 1.5}, "plateau_factor"), ({"plateau_factor": 0.0}, "plateau_factor"),
        ({"plateau_patience": -1}, "plateau_patience"), ({"horizon_final": 0}, "horizon_final"),
        ({"horizon_epochs": -1}, "horizon_epochs"), ({"seed": 2**70}, "seed"), ({"seed": -1}, "seed"),
        ({"lr": np.asarray(1e-3 + 1j)}, "lr"), ({"max_loss": float("nan")}, "max_loss"),
        ({"max_rise": 1.0}, "max_rise"), ({"max_rise": True}, "max_rise"),
        ({"lr": np.float32("nan")}, "lr"), ({"epochs": np.asarray(True)}, "epochs"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=f"`{match}`"):
            gcf.TrainConfig(**kwargs)
    for kwargs in ({"ensemble": True}, {"ensemble": np.int64(0)}, {"features": -3}):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            gcf.GCF(1, key=jr.key(0), **{"ensemble": 2, "num_flows": 2, "features": 8, **kwargs})
    with pytest.raises(ValueError, match="seed"):
        recipes.train_run("damped_oscillator", "unused", seed=2**70)


def test_fit_refuses_demonstrations_too_short(oscillator):
    model = gcf.GCF(1, key=jr.key(0), ensemble=2, num_flows=2, features=8)
    config = gcf.TrainConfig(epochs=2, chunk=2, progress=False)

    def dataset(lengths):
        cut = lambda a: [x[:n] for x, n in zip(a, lengths)]
        return Dataset("cut", cut(oscillator.times), cut(oscillator.positions), cut(oscillator.velocities),
                       cut(oscillator.states), oscillator.normaliser)  # fmt: skip

    with pytest.raises(ValueError, match="demonstration 0 has 1 state"):
        gcf.fit(model, dataset([1, 1, 1]), config)
    with pytest.raises(ValueError, match="demonstration 1 is empty"):
        dataset([5, 0, 5])
    duck = types.SimpleNamespace(states=[oscillator.states[0], oscillator.states[1][:0]],
                                 times=[oscillator.times[0], oscillator.times[1][:0]],
                                 normaliser=oscillator.normaliser, dim=1)  # fmt: skip
    with pytest.raises(ValueError, match="demonstration 1 has 0 state"):
        gcf.fit(model, duck, config)


def test_complex_and_non_finite_inputs_are_refused(oscillator):
    model = gcf.GCF(1, key=jr.key(0), ensemble=2, num_flows=2, features=8)
    x0 = np.asarray(oscillator.states[0][0])
    with pytest.raises(ValueError, match="`x0` must be real"):
        model.predict(x0.astype(np.complex64), jnp.linspace(0.0, 1.0, 3))
    with pytest.raises(ValueError, match="`x0`"):
        gcf.control.rollout(model, x0.astype(np.complex64), 2)
    with pytest.raises(ValueError, match="`x0` must be finite"):
        gcf.control.rollout(model, np.full(3, np.nan), 2)
    for centre, radius, match in [([np.nan], 0.1, "centre"), ([0.1], float("nan"), "radius"),
                                  ([0.1], -1.0, "radius"), ([1j], 0.1, "centre")]:  # fmt: skip
        with pytest.raises(ValueError, match=f"`{match}`"):
            gcf.control.Obstacle.disc(model, centre, radius, dataset=oscillator, key=jr.key(0))
    with pytest.raises(ValueError, match="`positions` must be finite"):
        gcf.control.Obstacle.from_positions(model, [[np.inf]], dataset=oscillator, key=jr.key(0))
    with pytest.raises(ValueError, match="`positions` must be real"):
        gcf.canonical.start_state(np.asarray([0.1 + 1j]), dataset=oscillator)
    with pytest.raises(ValueError, match="`velocities` must be real"):
        gcf.canonical.to_canonical(np.zeros((3, 1)), np.full((3, 1), 1j), np.arange(3.0))
