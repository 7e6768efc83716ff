"""The `gcf` command: train, evaluate (--json), predict, help, bad input (one line, exit 2)."""

import json
import shlex
import os
import pathlib
import shutil

import numpy as np
import pytest

from helpers import assert_one_line_error, gcf_cli

from gcf_jax import cli, recipes

# One tiny configuration for every run of the command in the tests: one compilation.
TINY = ["--dataset", "damped_oscillator", "--config", "paper", "--chunk", "10", "--ensemble", "2",
        "--flows", "2", "--features", "8", "--bandwidth", "0.7"]  # fmt: skip




@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cli.main(["train", *TINY, "--out", str(out), "--epochs", "10"])
    return out


@pytest.fixture
def no_training(monkeypatch):
    """Fail the test if anything starts training."""

    def fit(*args, **kwargs):
        raise AssertionError("training started")

    monkeypatch.setattr(recipes, "fit", fit)


def test_train_writes_a_loadable_run(run_dir):
    for name in ("model.eqx", "model.json", "dataset.json", "history.json", "run.json", "train_state.eqx"):
        assert (run_dir / name).exists()
    history = json.loads((run_dir / "history.json").read_text())
    assert len(history["loss"]) == 10 and history["epoch"] == [10]
    run = json.loads((run_dir / "run.json").read_text())
    assert run["dataset"] == "damped_oscillator" and run["train"]["epochs"] == 10
    assert json.loads((run_dir / "model.json").read_text())["flow"]["bandwidth"] == 0.7
    assert not [p for p in run_dir.iterdir() if p.name.startswith(".")]  # no temporary files


def test_train_reports_the_loss_of_the_saved_parameters(run_dir, tmp_path, capsys):
    # The demo's training keeps the lowest loss's parameters: that loss is the one reported.
    out = tmp_path / "kept"
    code, text, _ = gcf_cli(capsys, "train", *TINY, "--config", "demo", "--out", out, "--epochs", "10")
    history = json.loads((out / "history.json").read_text())
    best = history["best_epoch"]
    assert code == 0 and f"lowest loss {history['loss'][best]:.4g} at epoch {best + 1} of 10, its parameters kept" in text
    # The paper's keeps the last epoch's.
    history = json.loads((run_dir / "history.json").read_text())
    code, text, _ = gcf_cli(capsys, "train", *TINY, "--out", tmp_path / "last", "--epochs", "10")
    assert code == 0 and f"final loss {history['loss'][-1]:.4g} (lowest" in text


def test_evaluate_json(run_dir, capsys):
    code, out, _ = gcf_cli(capsys, "evaluate", run_dir, "--json", "--grid", "3")
    assert code == 0
    result = json.loads(out.strip().splitlines()[-1])
    for key in ("dtwd", "dtwd_mean", "convergence_ratio", "convergence_ratio_control",
                "grid_rollouts_finite", "grid_rollouts_diverged"):  # fmt: skip
        assert key in result
    assert 0.0 <= result["convergence_ratio_control"] <= 1.0
    assert len(result["dtwd"]) == 8  # the damped oscillator's demonstrations
    assert np.isfinite(result["dtwd_mean"]) and 0.0 <= result["convergence_ratio"] <= 1.0
    assert 0.0 <= result["convergence_ratio_data_starts"] <= 1.0
    assert 0.0 <= result["convergence_arrival"] <= 1.0 - result["convergence_ratio"] + 1e-12
    # Read by a person: the steps off the data, split at the rollouts' arrival.
    code, out, _ = gcf_cli(capsys, "evaluate", run_dir, "--grid", "3", "--no-control")
    off = 1.0 - result["convergence_ratio"] - result["convergence_arrival"]
    assert code == 0 and f"{result['convergence_arrival']:.3f} on the way to them, {off:.3f} after reaching them" in out
    where = result["off_data_after_arrival"]
    assert set(where) == {"distance_median", "distance_p90", "near_end_fraction"}
    if where["distance_median"] is not None:  # null when no rollout leaves the data after arriving
        assert where["distance_median"] > 0.02 and 0.0 <= where["near_end_fraction"] <= 1.0
        assert f"median distance to the data {where['distance_median']:.3f}" in out
    # The paper's latent uncertainty instead of the position's: the same rollouts without control.
    code, out, _ = gcf_cli(capsys, "evaluate", run_dir, "--json", "--grid", "3", "--uncertainty", "latent")
    latent = json.loads(out.strip().splitlines()[-1])
    assert code == 0 and latent["convergence_ratio"] == result["convergence_ratio"]
    assert 0.0 <= latent["convergence_ratio_control"] <= 1.0
    # Another floor for the controller: the same rollouts without control.
    code, out, _ = gcf_cli(capsys, "evaluate", run_dir, "--json", "--grid", "3", "--floor-quantile", "0.9")
    higher = json.loads(out.strip().splitlines()[-1])
    assert code == 0 and higher["convergence_ratio"] == result["convergence_ratio"]
    assert 0.0 <= higher["convergence_ratio_control"] <= 1.0


def test_predict_from_a_position(run_dir, capsys):
    # A start given as a position is at rest with the dataset's s0, in user units.
    code, out, _ = gcf_cli(capsys, "predict", run_dir, "--start", "0.1", "--steps", "5")
    assert code == 0 and "start [0.1" in out and "-> end [" in out


def test_predict_to_csv_and_json(run_dir, tmp_path, capsys):
    path = tmp_path / "traj.csv"
    code, _, _ = gcf_cli(capsys, "predict", run_dir, "--demo", "0", "--steps", "17", "--out", path)
    assert code == 0
    assert path.read_text().splitlines()[0] == "# t,q0,p0,s,finite,roundtrip_error,trusted"
    table = np.loadtxt(path, delimiter=",")
    assert table.shape == (17, 1 + 3 + 3) and np.all(np.isfinite(table))
    assert np.all(table[:, 4] == 1.0)  # every state finite
    code, out, _ = gcf_cli(capsys, "predict", run_dir, "--demo", "0", "--steps", "17", "--json")
    result = json.loads(out)
    assert code == 0 and result["columns"] == ["t", "q0", "p0", "s"] and len(result["states"]) == 17
    assert result["all_finite"] and result["end"] == result["states"][-1]


@pytest.mark.parametrize("start", ["120", "3544", "1e30"])
def test_predict_far_outside_never_prints_a_finite_end_of_nan(run_dir, capsys, start):
    # 120 is 100x the data's range; far starts may overflow the maps.
    code, out, err = gcf_cli(capsys, "predict", run_dir, "--start", start, "--steps", "5", "--json")
    assert code == 0 and "far outside" in err
    result = json.loads(out)  # strict JSON: non-finite numbers are null
    finite = np.asarray(result["finite"])
    states = np.asarray([[np.nan if v is None else v for v in row] for row in result["states"]])
    assert np.array_equal(finite, np.all(np.isfinite(states), axis=1))
    assert (result["end"] is None) == (not finite[-1])
    code, out, err = gcf_cli(capsys, "predict", run_dir, "--start", start, "--steps", "5")
    if not finite.all():
        assert "no finite end" in out and "-> end" not in out and "non-finite" in err
    else:
        assert "-> end [" in out and "nan" not in out
    if start == "1e30":
        assert not finite.all()
    if not np.asarray(result["trusted"]).all():
        assert "round trip" in err or "non-finite" in err


def test_help_and_bad_input(run_dir, capsys, tmp_path):
    code, out, _ = gcf_cli(capsys, "--help")
    assert code == 0 and "demo" in out
    code, _, err = gcf_cli(capsys, "train", "--dataset", "nope", "--out", tmp_path / "a")
    assert_one_line_error(code, err, "unknown dataset spec 'nope'")
    code, _, err = gcf_cli(capsys, "evaluate", tmp_path)
    assert_one_line_error(code, err, "dataset.json")
    code, _, err = gcf_cli(capsys, "predict", run_dir, "--demo", "99")
    assert_one_line_error(code, err, "--demo must be in")
    code, _, err = gcf_cli(capsys, "train", "--epochs", "3")
    assert_one_line_error(code, err, "--out")


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["train", "--out", "{tmp}", "--epochs", "0"], "--epochs"),
        (["demo", "--out", "{tmp}", "--epochs", "0"], "--epochs"),
        (["train", "--out", "{tmp}", "--seed", str(2**70)], "--seed"),
        (["train", "--out", "{tmp}", "--seed", "-1"], "--seed"),
        (["train", "--out", "{tmp}", "--lr", "nan"], "--lr"),
        (["train", "--out", "{tmp}", "--ensemble", "0"], "--ensemble"),
        (["train", "--out", "{tmp}", "--checkpoint-every", "0"], "--checkpoint-every"),
        (["train", "--out", "{tmp}", "--dataset", "lasa:"], "lasa:NAME"),
        (["train", "--out", "{tmp}", "--dataset", "coupled_system:abc"], "coupled_system:D"),
        (["train", "--out", "{tmp}", "--dataset", "quantum:3"], "takes no parameter"),
        (["evaluate", "{run}", "--grid", "0", "--json"], "--grid"),
        (["evaluate", "{run}", "--floor-quantile", "1.5"], "--floor-quantile"),
        (["predict", "{run}", "--start", "0.1", "--duration", "nan"], "--duration"),
        (["predict", "{run}", "--start", "0.1", "--duration", "inf"], "--duration"),
        (["predict", "{run}", "--start", "0.1", "--duration", "-1"], "--duration"),
        (["predict", "{run}", "--start", "0.1", "--duration", "1e9"], "--duration"),
        (["predict", "{run}", "--start", "nan"], "--start"),
        (["predict", "{run}", "--start", "0.1", "--steps", "0"], "--steps"),
        (["predict", "{run}", "--start", "0.1", "--steps", "1000000000"], "--steps"),
        (["predict", "{run}", "--start", "0.1", "0.2"], "--start with 1 positions"),
        (["rollout", "{run}", "--demo", "0", "--horizon", "0"], "--horizon"),
    ],
)
def test_bad_flags_fail_in_one_line_before_any_work(argv, fragment, run_dir, tmp_path, capsys, no_training):
    argv = [a.format(tmp=tmp_path / "out", run=run_dir) for a in argv]
    assert_one_line_error(*gcf_cli(capsys, *argv)[::2], fragment)


def test_out_must_be_a_writable_directory(tmp_path, capsys, no_training):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    for out, fragment in ((blocker, "is a file"), (blocker / "run", "under the file")):
        code, _, err = gcf_cli(capsys, "train", *TINY, "--out", out)
        assert_one_line_error(code, err, fragment)
    assert blocker.read_text() == "not a directory"
    code, _, err = gcf_cli(capsys, "train", *TINY, "--out", unwritable(tmp_path))
    assert_one_line_error(code, err, "cannot be written")


def unwritable(tmp_path):
    """A directory path that cannot be made: under a read-only directory, or (root writes
    anywhere) under /sys."""
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        return locked / "run"
    probe = pathlib.Path("/sys/gcf-write-probe")
    try:
        probe.mkdir()
    except OSError:
        return probe / "run"
    probe.rmdir()
    pytest.skip("no directory here refuses writes")


def test_a_run_of_another_configuration_needs_overwrite(run_dir, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    code, _, err = gcf_cli(capsys, "train", *TINY, "--out", copy, "--epochs", "20", "--lr", "0.01")
    assert_one_line_error(code, err, "another configuration", "train.epochs: 10 there, 20 here", "--overwrite")
    assert (copy / "model.eqx").read_bytes() == (run_dir / "model.eqx").read_bytes()
    # The same configuration trains again (the same result); --overwrite replaces another.
    assert gcf_cli(capsys, "train", *TINY, "--out", copy, "--epochs", "10")[0] == 0
    assert (copy / "model.eqx").read_bytes() == (run_dir / "model.eqx").read_bytes()
    assert gcf_cli(capsys, "train", *TINY, "--out", copy, "--epochs", "20", "--overwrite")[0] == 0
    assert json.loads((copy / "run.json").read_text())["train"]["epochs"] == 20
    # A directory with a model that no run.json describes is not replaced silently either.
    (copy / "run.json").unlink()
    code, _, err = gcf_cli(capsys, "train", *TINY, "--out", copy, "--epochs", "20")
    assert_one_line_error(code, err, "no run.json")


def test_resume_takes_the_run_configuration(run_dir, tmp_path, capsys, no_training):
    code, _, err = gcf_cli(capsys, "train", "--resume", run_dir, "--lr", "0.1", "--ensemble", "3")
    assert_one_line_error(code, err, "--ensemble, --lr", "run.json")
    code, _, err = gcf_cli(capsys, "train", "--resume", tmp_path)
    assert_one_line_error(code, err, "run.json")
    code, _, err = gcf_cli(capsys, "train", "--resume", run_dir, "--epochs", "5")
    assert_one_line_error(code, err, "past `config.epochs`")


def test_resume_extends_a_finished_run_exactly(run_dir, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    assert gcf_cli(capsys, "train", "--resume", copy, "--epochs", "20")[0] == 0
    fresh = tmp_path / "fresh"
    assert gcf_cli(capsys, "train", *TINY, "--out", fresh, "--epochs", "20")[0] == 0
    assert (copy / "model.eqx").read_bytes() == (fresh / "model.eqx").read_bytes()
    a, b = (json.loads((p / "history.json").read_text()) for p in (copy, fresh))
    assert a["loss"] == b["loss"] and a["epoch"] == [10, 20] == b["epoch"]


def test_every_flag_has_help():
    import argparse

    from gcf_jax.cli import _parser

    commands = _parser()._subparsers._group_actions[0].choices
    missing = [
        (name, action.dest)
        for name, sub in commands.items()
        for action in sub._actions
        if not isinstance(action, argparse._HelpAction) and not action.help
    ]
    assert not missing
    # Every subcommand's help ends with examples, each a `gcf` command of that subcommand.
    for name, sub in commands.items():
        lines = (sub.epilog or "").splitlines()
        assert lines[:1] == ["examples:"] and len(lines) > 1, name
        for line in lines[1:]:
            words = shlex.split(line)
            assert words[:2] == ["gcf", name], line
            assert _parser().parse_args(words[1:]).command == name  # the flags exist


def test_export_writes_the_learned_and_the_controlled_field(run_dir, tmp_path, capsys):
    from jax import export

    import gcf_jax as gcf

    model, dataset = recipes.load_run(run_dir)
    x0 = np.asarray(dataset.normaliser.denormalise_state(dataset.states[0][0]), np.float32)
    for flags, expected in [
        ([], model.vector_field(x0)),
        (["--control"], model.vector_field(x0, control=gcf.evaluate.control_config(model, dataset))),
    ]:
        path = tmp_path / f"field{len(flags)}.jaxexport"
        code, out, _ = gcf_cli(capsys, "export", run_dir, "--out", path, *flags)
        assert code == 0 and "wrote" in out
        got = export.deserialize(path.read_bytes()).call(x0)
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6)
