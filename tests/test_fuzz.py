"""Fuzzing the boundaries: command-line flags and public arguments either fail clearly (a
`ValueError`, or exit code 2 with one line, whose message names the argument) or give a
finite result. Few examples, tiny models, one trained run shared by all."""

import dataclasses

import jax.numpy as jnp
import jax.random as jr
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import gcf_jax as gcf
import helpers

from gcf_jax import cli, recipes

TINY = ["--dataset", "damped_oscillator", "--config", "paper", "--chunk", "10", "--ensemble", "2",
        "--flows", "2", "--features", "8"]  # fmt: skip
FUZZ = settings(
    max_examples=25, deadline=None, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)  # fmt: skip


# The limits of `TrainConfig` whose `inf` means "none".
UNBOUNDED = ("max_loss", "max_rise")


def gcf_cli(capsys, argv):
    return helpers.gcf_cli(capsys, *argv)


def assert_clear_failure(code, err, names):
    """Exit code 2, one line on stderr naming one of `names`."""
    lines = [line for line in err.splitlines() if line.strip() and "warning:" not in line]
    assert code == 2, (code, err)
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in err, err
    assert any(name in lines[0] for name in names), (names, lines[0])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fuzz_run")
    cli.main(["train", *TINY, "--out", str(out), "--epochs", "10"])
    return out


# Tokens for flags: valid ones kept small (tiny models, few compilations) and every kind of
# invalid one.
COUNT = st.sampled_from(["0", "-1", "1", "2", "3", "1.5", "nan", "abc", "", "1e3", str(2**70), "0x3"])
REAL = st.sampled_from(["0", "-1", "0.5", "1e-3", "2", "nan", "inf", "-inf", "1e9", "1e400", "abc", "-0"])
SEED = st.sampled_from(["0", "7", "-1", "4294967295", "4294967296", str(2**70), "1.0", "x"])
TRAIN_FLAGS = {
    "--epochs": COUNT, "--ensemble": COUNT, "--flows": COUNT, "--features": COUNT, "--chunk": COUNT,
    "--checkpoint-every": COUNT, "--horizon": COUNT, "--horizon-epochs": COUNT, "--lr": REAL,
    "--w-z": REAL, "--w-p": REAL, "--w-goal": REAL, "--latent-damping": REAL, "--latent-rate": REAL,
    "--seed": SEED,
    "--dataset": st.sampled_from(["damped_oscillator", "lasa:", "coupled_system:abc", "coupled_system:3",
                                  "nope", "quantum:1", "lasa:Nope", "digilets:"]),
}  # fmt: skip


class Reached(Exception):
    """Raised in place of training: every flag was accepted."""


@given(flags=st.dictionaries(st.sampled_from(sorted(TRAIN_FLAGS)), st.just(None), max_size=4).flatmap(
    lambda keys: st.fixed_dictionaries({k: TRAIN_FLAGS[k] for k in keys})))
@FUZZ
def test_train_flags(flags, tmp_path, capsys, monkeypatch):
    def fit(model, dataset, config, **kwargs):
        for f in dataclasses.fields(config):
            value = getattr(config, f.name)
            assert not isinstance(value, float) or np.isfinite(value) or f.name in UNBOUNDED
        assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in _leaves(model))
        raise Reached

    monkeypatch.setattr(recipes, "fit", fit)
    argv = ["train", "--out", tmp_path / "out", *[t for kv in flags.items() for t in kv]]
    if "--dataset" not in flags:
        argv += ["--dataset", "damped_oscillator"]
    try:
        code, _, err = gcf_cli(capsys, argv)
    except Reached:
        return
    names = [*flags, *(f"`{k[2:].replace('-', '_')}`" for k in flags), "dataset spec"]
    assert_clear_failure(code, err, names)


def _leaves(model):
    import equinox as eqx
    import jax

    return [x for x in jax.tree.leaves(eqx.filter(model, eqx.is_array))]


START = st.sampled_from(["0.1", "-0.5", "1.2", "120", "3544", "1e30", "nan", "inf", "1e400", "abc", "-0"])
PREDICT_FLAGS = {
    "--start": START, "--velocity": START,
    "--duration": st.sampled_from(["0.5", "2", "nan", "inf", "-1", "0", "1e9", "1e-30", "1e-45", "x"]),
    "--steps": st.sampled_from(["1", "2", "5", "0", "-3", "1e9", "abc", "100001"]),
    "--demo": st.sampled_from(["0", "7", "8", "-1", "x"]),
}  # fmt: skip


@given(flags=st.dictionaries(st.sampled_from(sorted(PREDICT_FLAGS)), st.just(None), max_size=4).flatmap(
    lambda keys: st.fixed_dictionaries({k: PREDICT_FLAGS[k] for k in keys})), as_json=st.booleans())
@settings(FUZZ, max_examples=20)
def test_predict_flags(flags, as_json, run_dir, capsys):
    import json

    flags = {"--steps": "2", **flags}
    if "--demo" not in flags and "--start" not in flags:
        flags["--start"] = "0.1"
    argv = ["predict", run_dir, *[t for kv in flags.items() for t in kv]] + (["--json"] if as_json else [])
    code, out, err = gcf_cli(capsys, argv)
    if code != 0:
        assert_clear_failure(code, err, list(flags))
        return
    if as_json:
        result = json.loads(out)
        finite = result["finite"]
        for row, ok in zip(result["states"], finite):
            assert ok == all(v is not None and np.isfinite(v) for v in row)
        assert (result["end"] is None) == (not finite[-1])
    elif "-> end" in out:
        assert "nan" not in out and "inf" not in out
        assert "non-finite" not in err
    else:
        assert "no finite end" in out and "non-finite" in err


@given(grid=st.sampled_from(["0", "-1", "1", "2", "1.5", "nan", "abc"]))
@FUZZ
def test_evaluate_grid(grid, run_dir, capsys):
    import json

    code, out, err = gcf_cli(capsys, ["evaluate", run_dir, "--grid", grid, "--json", "--no-control"])
    if code != 0:
        assert_clear_failure(code, err, ["--grid"])
        return
    result = json.loads(out)  # strict JSON (no NaN)
    assert result["grid"] == int(grid) and len(result["convergence_ratios"]) == int(grid)  # d = 1: a line


# ----------------------------------------------------------------------------- the library

INTEGRAL = st.one_of(
    st.integers(-2, 4), st.integers(-2, 4).map(np.int64), st.integers(0, 4).map(np.uint8),
    st.booleans(), st.integers(-2, 4).map(lambda i: jnp.asarray(i)),
)
REALS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32), st.floats(1e-4, 1e4).map(np.float32),
    st.floats(-1e3, 1e3).map(np.float64), st.integers(-3, 3), st.booleans(),
    st.floats(1e-4, 1e4).map(lambda x: jnp.asarray(x)),
)
TRAIN_FIELDS = {
    "epochs": INTEGRAL, "chunk": INTEGRAL, "plateau_patience": INTEGRAL, "horizon": INTEGRAL,
    "horizon_final": INTEGRAL, "horizon_epochs": INTEGRAL, "seed": INTEGRAL, "lr": REALS,
    "lr_final": REALS, "plateau_factor": REALS, "clip": REALS, "l2": REALS, "max_loss": REALS,
    "max_rise": REALS,
    # The loss weights are annotated `float` (gcf_jax._loss): Python floats.
    "w_x": st.floats(allow_nan=True, allow_infinity=True), "w_goal": st.floats(-1, 1),
}  # fmt: skip


@given(fields=st.dictionaries(st.sampled_from(sorted(TRAIN_FIELDS)), st.just(None), max_size=3).flatmap(
    lambda keys: st.fixed_dictionaries({k: TRAIN_FIELDS[k] for k in keys})))
@FUZZ
def test_train_config(fields):
    try:
        config = gcf.TrainConfig(**fields)
    except ValueError as err:
        assert any(f"`{name}`" in str(err) for name in fields), (fields, err)
        return
    hash(config)
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        assert value is None or type(value) in (int, float, bool, str), (f.name, value)
        if type(value) is float and f.name not in UNBOUNDED:
            assert np.isfinite(value)


MODEL_FIELDS = {
    "ensemble": INTEGRAL, "num_flows": INTEGRAL, "features": INTEGRAL,
    # FlowConfig and GCFConfig annotate these `float` (gcf_jax._flow, _model): floats.
    "tau": st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(1e-3, 10.0).map(np.float32)),
    "bandwidth": st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(1e-2, 1e2).map(np.float64)),
    "latent_rate": st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(1e-2, 1e2).map(np.float32)),
}  # fmt: skip


@given(fields=st.dictionaries(st.sampled_from(sorted(MODEL_FIELDS)), st.just(None), max_size=3).flatmap(
    lambda keys: st.fixed_dictionaries({k: MODEL_FIELDS[k] for k in keys})))
@settings(FUZZ, max_examples=15)
def test_model_kwargs(fields):
    kwargs = {"ensemble": 2, "num_flows": 2, "features": 8, **fields}
    for magnitude in ("tau", "bandwidth", "latent_rate"):  # finite but absurd sizes are the user's
        value = kwargs.get(magnitude)
        if value is not None and np.isfinite(value) and not 1e-3 <= abs(float(value)) <= 1e3:
            kwargs[magnitude] = float(np.sign(value) or 1.0)
    try:
        model = gcf.GCF(1, key=jr.key(0), **kwargs)
    except ValueError as err:
        assert any(f"`{name}`" in str(err) for name in fields), (fields, err)
        return
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in _leaves(model))
    assert type(model.config.ensemble) is int and type(model.config.num_flows) is int


@pytest.fixture(scope="module")
def model():
    return gcf.GCF(1, key=jr.key(0), ensemble=2, num_flows=2, features=8)


SPECIAL = st.sampled_from([np.nan, np.inf, -np.inf])
ENTRY = st.one_of(st.floats(-2, 2), SPECIAL)


@given(
    # Valid arguments half of the time, anything else the other half.
    x0=st.one_of(st.lists(st.floats(-2, 2, width=32), min_size=3, max_size=3), st.lists(ENTRY, max_size=4)),
    x0_dtype=st.sampled_from([np.float32, np.float32, np.float64, np.complex64, np.int32]),
    ts=st.one_of(
        st.lists(st.floats(-5, 5, width=32), min_size=1, max_size=3, unique=True).map(sorted),
        st.lists(st.one_of(st.floats(-5, 5), SPECIAL), max_size=3),
    ),
    ts_dtype=st.sampled_from([np.float32, np.float64, np.complex64]),
)
@FUZZ
def test_predict_arguments(model, x0, x0_dtype, ts, ts_dtype):
    with np.errstate(invalid="ignore"):  # NaN cast to an int: garbage, refused for its dtype
        x0 = np.asarray(x0).astype(x0_dtype)
    ts = np.asarray(ts).astype(ts_dtype)
    try:
        xs = model.predict(x0, ts)
    except ValueError as err:
        assert "`x0`" in str(err) or "`ts`" in str(err), err
        return
    assert xs.shape == (len(ts), 3) and np.all(np.isfinite(np.asarray(xs)))
