"""The `gcf` command: train, evaluate (--json), predict, help, bad input."""

import json

import numpy as np
import pytest

from gcf_jax import cli


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cli.main(
        ["train", "--dataset", "damped_oscillator", "--out", str(out), "--epochs", "10",
         "--ensemble", "2", "--flows", "1", "--features", "8"]
    )  # fmt: skip
    return out


def test_train_writes_a_loadable_run(run_dir):
    for name in ("model.eqx", "model.json", "dataset.json", "history.json"):
        assert (run_dir / name).exists()
    history = json.loads((run_dir / "history.json").read_text())
    assert len(history["loss"]) == 10


def test_evaluate_json(run_dir, capsys):
    cli.main(["evaluate", str(run_dir), "--json", "--grid", "3"])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("dtwd", "dtwd_mean", "convergence_ratio", "convergence_ratio_control"):
        assert key in result
    assert 0.0 <= result["convergence_ratio_control"] <= 1.0
    assert len(result["dtwd"]) == 8  # the damped oscillator's demonstrations
    assert np.isfinite(result["dtwd_mean"]) and 0.0 <= result["convergence_ratio"] <= 1.0


def test_predict_from_a_position(run_dir, capsys):
    # A start given as a position is at rest with the dataset's s0, in user units.
    cli.main(["predict", str(run_dir), "--start", "0.1", "--steps", "5"])
    assert "start [0.1" in capsys.readouterr().out


def test_predict_to_csv(run_dir, tmp_path):
    path = tmp_path / "traj.csv"
    cli.main(["predict", str(run_dir), "--demo", "0", "--steps", "17", "--out", str(path)])
    table = np.loadtxt(path, delimiter=",")
    assert table.shape == (17, 1 + 3) and np.all(np.isfinite(table))


def test_help_and_bad_input(run_dir, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    assert "demo" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="unknown dataset spec 'nope'"):
        cli.main(["train", "--dataset", "nope", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="dataset.json"):
        cli.main(["evaluate", str(tmp_path)])
    with pytest.raises(SystemExit, match="--demo must be in"):
        cli.main(["predict", str(run_dir), "--demo", "99"])
