"""Every example runs end to end at toy size (`--quick`) and writes its figure."""

import json
import math
import pathlib
import runpy

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
PNG = b"\x89PNG\r\n\x1a\n"


def run_example(name, *args):
    namespace = runpy.run_path(str(EXAMPLES / f"{name}.py"), run_name="example")
    return namespace["main"](["--quick", *args])


@pytest.mark.parametrize(
    "name, output, printed",
    [
        ("latent_flows", "latent_flows.png", ("contact residual", "damped H_B")),
        ("obstacle", "obstacle.png", ("min distance to centre",)),
        ("safe_stop", "safe_stop.png", ("stops early",)),
    ],
)
def test_example_runs_quick(name, output, printed, tmp_path, capsys):
    run_example(name, "--out", str(tmp_path))
    png = tmp_path / output
    assert png.exists() and png.stat().st_size > 10_000 and png.read_bytes()[:8] == PNG
    text = capsys.readouterr().out
    assert all(p in text for p in printed)


def test_damped_oscillator_quick(tmp_path, capsys):
    results = run_example("damped_oscillator", "--out", str(tmp_path), "--json", str(tmp_path / "r.json"))
    png = tmp_path / "damped_oscillator.png"
    assert png.exists() and png.read_bytes()[:8] == PNG
    assert set(results) == {"GCF/inside", "GCF/outside", "MLP/inside", "MLP/outside"}
    assert all(math.isfinite(v) and v >= 0 for r in results.values() for v in r.values())
    assert "outside the data: GCF / MLP DTWD" in capsys.readouterr().out
    record = json.loads((tmp_path / "r.json").read_text())
    assert math.isfinite(record["gcf_over_mlp_outside_dtwd_q"])
