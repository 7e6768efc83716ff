"""Recipes: the demo configuration, dataset specs and run directories.

The command line, the benchmarks and the examples take their configurations and run
directories from here, so that each is written once:

- `load_dataset(spec)`: a dataset from a spec such as `lasa:Leaf_2`.
- `DEMO_MODEL`, `configuration(name)`: the model and training of `gcf demo` and `gcf train`
  (`"demo"`), the paper's Algorithm 2 with eq. 10's latent term on the demo's schedule
  (`"algorithm2"`), and the paper's training as printed (`"paper"`).
- `train_run`, `resume_run`, `save_run`, `load_run`, `load_or_train`, `run_differences`: a trained model with
  the spec of its dataset, in a run directory that `gcf evaluate/predict/rollout` read.

A run directory holds the model (`model.eqx`, `model.json`), the spec of its dataset
(`dataset.json`), what trained it (`run.json`: the dataset, the model's family and
configuration, the training configuration and the seed), the history (`history.json`) and
the last training checkpoint (`train_state.eqx`). `train_run` checkpoints into it as it
trains, each save staged so that a failed one leaves the previous run whole, and
`resume_run` continues it exactly.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.random as jr
import numpy as np

from ._checkpoint import (
    HISTORY, HYPER, STATE, checkpoint_history, finite_json, json_bytes, load, model_files,
    read_json, write_atomic, write_files,
)  # fmt: skip
from ._checks import as_int, as_seed, check_type
from ._family import family, families
from ._train import TrainConfig, TrainingInterrupted as TrainingInterrupted, fit

DEMO_DATASET = "lasa:Leaf_2"

# What `gcf train --model` trains: the model families (`gcf.families()`) in the paper's
# order, and GCF's ablation with general invertible maps, a GCF switch rather than a family.
MODELS = ("gcf", "ef", "ncds", "hnn", "dhnn", "mlp", "diffeo")
_VARIANTS = {"diffeo": ("gcf", {"maps": "diffeo"})}

# The demo's model: the paper's H_B on a doubled latent clock, so that a demonstration lasts
# long enough for the latent state to near its attractor and rollouts that run past the data
# settle at the goal; the paper's independent V and F networks, with random features of half
# the paper's length scale, which the normalised data's turns need (docs/guide.md).
DEMO_MODEL = dict(
    ensemble=5, num_flows=12, features=200, bandwidth=0.5, shared_features=False, latent_rate=2.0
)

# Named training configurations (`configuration(name)`); docs/guide.md has the measurements
# behind each setting.
_CONFIGURATIONS = {
    # Every member decodes the latent path from the mean encoding, as `predict` does, and
    # their mean, the prediction itself, is scored (not each member: the members' variance
    # about it cost fit, and the agreement term ties them where it matters); the
    # position errors weigh most (demonstrations pass the same place at different speeds);
    # the reach term trains the predictions from random starts at rest to join the data;
    # the agreement term ties the members where a start lies on the data; every second
    # state is compared (LASA's 250 per demonstration are dense: 223 mm against 221 on
    # Leaf_2, in 206 s instead of 325). A step whose loss is 10 times the lowest so far is
    # skipped, and the run goes back to the best parameters with the optimiser state they
    # had, at half the rate: at this rate the full-batch loss climbs away from its best now
    # and then, and the moments built on the climb would take it there again.
    "demo": dict(
        epochs=650, lr=1e-2, chunk=25, decoders="mean", keep_best=True,
        w_z=0.0, w_p=0.01, w_s=0.1, w_goal=0.1, w_reach=0.5, reach_starts=8, reach_steps=30,
        w_agree=1.0, stride=2, max_rise=10.0, skip_factor=0.5, rollback="state",
    ),
    # The paper's Algorithm 2 (decoders drawn with replacement) with eq. 10's latent term,
    # on the demo's schedule.
    "algorithm2": dict(
        epochs=600, lr=1e-2, chunk=25, decoders="drawn", keep_best=True,
        w_z=0.01, w_p=0.01, w_s=0.1, w_goal=0.1,
    ),
    # The paper's training as printed: Algorithm 2, eq. 10 with equal weights, App. C.2's
    # optimiser and 5000 epochs (`TrainConfig`'s defaults).
    "paper": dict(),
}
CONFIGURATIONS = tuple(_CONFIGURATIONS)
DEMO_EPOCHS = _CONFIGURATIONS["demo"]["epochs"]


def configuration(name: str = "demo", *, epochs: int | None = None, seed: int = 0) -> TrainConfig:
    """The named training configuration (`"demo"`, `"algorithm2"` or `"paper"`), with
    `epochs` and `seed` if given.

    ```python
    config = gcf.recipes.configuration("demo", epochs=300)
    ```
    """
    if name not in _CONFIGURATIONS:
        raise ValueError(f"`name` must be one of {CONFIGURATIONS}, got {name!r}.")
    fields = dict(_CONFIGURATIONS[name], seed=seed)
    if epochs is not None:
        fields["epochs"] = epochs
    return TrainConfig(**fields)


def training(model: str = "gcf", *, epochs: int | None = None, seed: int = 0) -> TrainConfig:
    """The training of the model family `model` that `gcf train --model` uses: the demo's
    (`configuration("demo")`) for GCF, a baseline's own (its authors' settings, the class's
    `training`) otherwise; with `epochs` and `seed` if given.

    ```python
    config = gcf.recipes.training("ef", epochs=300)
    ```
    """
    if model in ("gcf", "diffeo"):  # the ablation trains as GCF does
        return configuration("demo", epochs=epochs, seed=seed)
    fields = dict(family(model).training, seed=seed)
    if epochs is not None:
        fields["epochs"] = epochs
    return TrainConfig(**fields)


def load_dataset(spec: str, *, root: str | None = None):
    """A dataset from a spec: `lasa:NAME`, `digilets:SYMBOL[:PARTICIPANT]`, `spring_mesh`,
    `quantum`, `damped_oscillator`, `coupled_system[:D]`.

    ```python
    dataset = gcf.recipes.load_dataset("lasa:Snake")
    ```
    """
    try:
        return _load_dataset(spec, root=root)
    except ValueError as err:
        message = str(err)
        if "dataset spec" in message:
            raise
        raise ValueError(f"dataset spec {spec!r}: {message}") from None


def _load_dataset(spec, *, root):
    from . import data

    expected = (
        "expected lasa:NAME, digilets:SYMBOL[:PARTICIPANT], spring_mesh, quantum, "
        "damped_oscillator, coupled_system[:D] or file:PATH"
    )
    if not isinstance(spec, str):
        raise ValueError(f"the dataset spec must be a string ({expected}), got {spec!r}.")
    kind, colon, rest = spec.partition(":")
    if kind == "lasa":
        if not rest:
            raise ValueError(
                f"dataset spec {spec!r}: expected lasa:NAME with NAME a LASA shape, e.g. lasa:Leaf_2 "
                f"({', '.join(data.LASA_NAMES)})."
            )
        return data.lasa(rest)
    if kind == "digilets":
        symbol, _, participant = rest.partition(":")
        if not symbol:
            raise ValueError(f"dataset spec {spec!r}: expected digilets:SYMBOL[:PARTICIPANT].")
        kwargs = {}
        if participant:
            # Participants are numbered; a longer string is a file-name stem.
            short = participant.isdigit() and len(participant) < 3
            kwargs["participant"] = int(participant) if short else participant
        return data.digilets(symbol, root=root, **kwargs)
    if kind in ("spring_mesh", "quantum", "damped_oscillator"):
        if colon:
            raise ValueError(f"dataset spec {spec!r}: {kind} takes no parameter; expected {kind!r}.")
        return getattr(data, kind)()
    if kind == "coupled_system":
        if colon and not (rest.isascii() and rest.isdigit()):
            raise ValueError(
                f"dataset spec {spec!r}: expected coupled_system or coupled_system:D with D an even "
                "int >= 2, e.g. coupled_system:4."
            )
        return data.coupled_system(int(rest) if colon else 2)
    if kind == "file":  # your own demonstrations: `gcf.data.load_file`
        if not rest:
            raise ValueError(f"dataset spec {spec!r}: expected file:PATH with PATH a .csv or .npz file.")
        return data.load_file(rest)
    raise ValueError(f"unknown dataset spec {spec!r}; {expected}.")


def default_run_dir(name: str) -> pathlib.Path:
    """`./gcf_runs/NAME` under the current working directory: where recipes train runs that
    the user did not place."""
    return pathlib.Path.cwd() / "gcf_runs" / name


RUN, DATASET = "run.json", "dataset.json"


def prepare_run_dir(out, *, reserve: int = 0) -> pathlib.Path:
    """Make the run directory `out` (and its parents) and check that it can be written,
    with room for a file of `reserve` bytes, before any training: a run must not train to
    the end and then fail to save."""
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"`out` {str(out)!r} is a file; expected a directory for the run.")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"`out` {str(out)!r} lies under the file {str(parent)!r}; expected a directory.")
    try:
        out.mkdir(parents=True, exist_ok=True)
        # Write (and remove) as many bytes as a checkpoint needs: a full disk or a file-size
        # limit shows here, not after training.
        block = b"\0" * min(max(int(reserve), 1), 1 << 20)
        remaining = max(int(reserve), 1)

        def fill(f):
            nonlocal remaining
            while remaining > 0:
                f.write(block[:remaining])
                remaining -= len(block)

        write_atomic(out / ".write-check", fill)
        (out / ".write-check").unlink()
    except OSError as err:
        raise ValueError(f"`out` {str(out)!r} cannot be written: {err.strerror or err}.") from None
    return out


def _remove_stale_temporaries(out: pathlib.Path) -> None:
    # A run killed during a save leaves its temporary files (`.NAME.<random>.tmp`) behind.
    for name in (HYPER, "model.eqx", STATE, HISTORY, RUN, DATASET):
        for tmp in out.glob(f".{name}.*.tmp"):
            tmp.unlink(missing_ok=True)


def _dataset_file(spec: str, root) -> bytes:
    return json_bytes({"spec": spec, "root": None if root is None else str(root)})


def save_run(out, model, spec: str, *, root: str | None = None) -> pathlib.Path:
    """Save `model` and the spec of its dataset to `out`, as `gcf train` does (one staged
    save), so that `gcf evaluate/predict/rollout out` find both."""
    files = {**model_files(model), DATASET: _dataset_file(spec, root)}
    out = prepare_run_dir(out)
    write_files(out, files)
    return out


def load_run(directory) -> tuple:
    """The model and dataset of a run directory written by `save_run` (or `gcf train`).

    Raises a `ValueError` (or `FileNotFoundError`) that names the file when the directory
    is not a run, a file is corrupt, or the model and dataset do not belong together."""
    directory = pathlib.Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{str(directory)!r} is not a directory: not a `gcf train` output.")
    info_path = directory / DATASET
    if not info_path.exists():
        raise FileNotFoundError(f"{str(directory)!r} has no dataset.json: not a `gcf train` output.")
    info = read_json(info_path, "the run's dataset description")
    spec, root = info.get("spec"), info.get("root")
    if not isinstance(spec, str) or not (root is None or isinstance(root, str)):
        raise ValueError(
            f"the run's dataset description {str(info_path)!r} must hold a 'spec' string (and a "
            f"'root' string or null), got {info!r}."
        )
    model = load(directory)
    dataset = load_dataset(spec, root=root)
    if dataset.dim != model.d:
        raise ValueError(
            f"{str(directory)!r}: the model (model.json) has d = {model.d} but its dataset {spec!r} "
            f"(dataset.json) has d = {dataset.dim}; the files come from different runs."
        )
    return model, dataset


def _train_record(config: TrainConfig) -> dict:
    # A training configuration as `run.json` holds it: every field but `progress`.
    train = dataclasses.asdict(config)
    train.pop("progress")
    return json.loads(json_bytes(train))


def _run_record(spec, root, model, config: TrainConfig, seed: int, checkpoint_every: int) -> dict:
    train = _train_record(config)
    record = {
        "format": 1, "dataset": spec, "root": None if root is None else str(root),
        "model": model.family, "model_config": model.config.to_json(), "train": train,
        "seed": seed, "checkpoint_every": checkpoint_every,
    }  # fmt: skip
    return json.loads(json_bytes(record))  # as it reads back


# What makes two runs the same: not how often they save.
_IDENTITY = ("dataset", "root", "model", "model_config", "train", "seed")


def _differences(old, new, prefix="") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new), key=str):
            out += _differences(old.get(key), new.get(key), f"{prefix}{key}.")
        return out
    return [] if old == new else [f"{prefix[:-1]}: {old!r} there, {new!r} here"]


def _record_differences(out: pathlib.Path, record: dict) -> list[str]:
    old = read_json(out / RUN, "the run description")
    if isinstance(old.get("train"), dict):
        # A run recorded before a training field existed trained as its default does (a
        # new field's default keeps the earlier behaviour), and `resume_run` reads it so.
        old = {**old, "train": {**_train_record(TrainConfig()), **old["train"]}}
    return _differences({k: old.get(k) for k in _IDENTITY}, {k: record[k] for k in _IDENTITY})


def _check_existing(out: pathlib.Path, record: dict, overwrite: bool) -> None:
    if overwrite:
        return
    hint = "pass --overwrite (overwrite=True) to replace it"
    if (out / RUN).exists():
        diffs = _record_differences(out, record)
        if diffs:
            shown = "; ".join(diffs[:3]) + ("; ..." if len(diffs) > 3 else "")
            raise ValueError(
                f"`out` {str(out)!r} holds a run of another configuration ({shown}); {hint}, "
                f"or resume it (gcf train --resume {out})."
            )
    elif (out / HYPER).exists():
        raise ValueError(f"`out` {str(out)!r} holds a saved model that no run.json describes; {hint}.")


def _checkpoint_size(model) -> int:
    # A checkpoint holds the model and a train state of about four copies of its parameters
    # (the parameters, Adam's two moments, the best parameters).
    return 6 * len(model_files(model)["model.eqx"]) + (64 << 10)


def _write_history(out: pathlib.Path, history: dict, seconds: float) -> None:
    record = json_bytes(finite_json({**history, "seconds": seconds}), strict=True)
    write_atomic(out / HISTORY, lambda f: f.write(record))


def _checked_run_args(model, config, seed, model_kwargs):
    # `train_run`'s model family (a named variant resolved to its family and settings) and seed.
    if model not in MODELS and model not in families():
        raise ValueError(f"`model` must be one of {MODELS}, got {model!r}.")
    if config is not None:
        check_type("config", config, TrainConfig, "gcf.TrainConfig")
    model, variant = _VARIANTS.get(model, (model, {}))
    return model, as_seed("seed", seed), {**variant, **model_kwargs}


def _planned_run(spec, model, config, seed, root, checkpoint_every, model_kwargs):
    # The untrained model, its dataset and configuration, and the record `train_run` writes.
    dataset = load_dataset(spec, root=root)
    defaults = DEMO_MODEL if model == "gcf" else {}
    config = training(model, seed=seed) if config is None else config
    checkpoint_every = config.chunk if checkpoint_every is None else as_int("checkpoint_every", checkpoint_every)
    model = family(model)(dataset.dim, key=jr.key(seed), **{**defaults, **model_kwargs})
    return model, dataset, config, _run_record(spec, root, model, config, seed, checkpoint_every)


def run_differences(
    directory, spec: str, *, config: TrainConfig | None = None, seed=0, root: str | None = None,
    model: str = "gcf", **model_kwargs,
) -> list[str]:
    """How the run in `directory` differs from the one `train_run` would train with these
    arguments (its dataset, model, model configuration, training and seed; not how often
    it checkpoints): one line per difference, empty when it is the same run. What
    `train_run(..., overwrite=False)` refuses on, for a caller that reuses a matching run.

    ```python
    if not gcf.recipes.run_differences("runs/leaf2", "lasa:Leaf_2"):
        model, dataset = gcf.recipes.load_run("runs/leaf2")
    ```
    """
    out = pathlib.Path(directory)
    if not (out / RUN).exists():
        raise ValueError(f"`directory` {str(out)!r} holds no run ({RUN} is missing).")
    model, seed, model_kwargs = _checked_run_args(model, config, seed, model_kwargs)
    record = _planned_run(spec, model, config, seed, root, None, model_kwargs)[3]
    return _record_differences(out, record)


def train_run(
    spec: str,
    out,
    *,
    config: TrainConfig | None = None,
    seed=0,
    root: str | None = None,
    model: str = "gcf",
    overwrite: bool = True,
    checkpoint_every=None,
    **model_kwargs,
):
    """Train a model of the family `model` (`gcf.families()`; GCF with the demo's model
    `DEMO_MODEL`, a baseline with its own defaults, either changed by `model_kwargs`) with
    `config` (default: `training(model, seed=seed)`) on the dataset `spec`, as a run in the
    directory `out`.

    `out` is checked before training (it must be a writable directory with room for a
    checkpoint). The run checkpoints into `out` every `checkpoint_every` epochs (default:
    every `config.chunk`) and when interrupted (Ctrl-C, SIGTERM: `TrainingInterrupted` is
    raised after the save); `resume_run(out)` continues it exactly. With `overwrite=False`
    a run of another configuration already in `out` is refused, not replaced.

    **Returns:** `(model, dataset, history, seconds)`.

    ```python
    model, dataset, history, seconds = gcf.recipes.train_run("lasa:Snake", "snake/")
    ```
    """
    model, seed, model_kwargs = _checked_run_args(model, config, seed, model_kwargs)
    out = prepare_run_dir(out)
    model, dataset, config, record = _planned_run(spec, model, config, seed, root, checkpoint_every, model_kwargs)
    _check_existing(out, record, overwrite)
    prepare_run_dir(out, reserve=_checkpoint_size(model))
    return _train(model, dataset, config, out, record, resume=False)


def _train(model, dataset, config, out, record, *, resume: bool):
    _remove_stale_temporaries(out)
    files = {DATASET: _dataset_file(record["dataset"], record["root"]), RUN: json_bytes(record)}
    t0 = time.perf_counter()
    model, history = fit(
        model, dataset, config, resume=out if resume else None, checkpoint=out,
        checkpoint_every=record["checkpoint_every"], checkpoint_files=files,
    )  # fmt: skip
    seconds = history["time"][-1] if resume and history["time"] else time.perf_counter() - t0
    _write_history(out, history, seconds)
    return model, dataset, history, seconds


def resume_run(directory, *, epochs=None, checkpoint_every=None, progress: bool = True):
    """Continue the run in `directory` (written by `train_run` or `gcf train`) from its last
    checkpoint, to `epochs` (default: the run's own). The result is that of the run
    uninterrupted: the same model, history and checkpoints.

    **Returns:** `(model, dataset, history, seconds)`, `seconds` the training time of the
    whole run.

    ```python
    model, dataset, history, seconds = gcf.recipes.resume_run("snake/")
    ```
    """
    directory = pathlib.Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"`resume` {str(directory)!r} is not a directory.")
    if not (directory / RUN).exists():
        raise FileNotFoundError(
            f"`resume` {str(directory)!r} has no {RUN}: not a `gcf train` run (or it stopped before "
            "its first checkpoint; train it again)."
        )
    if not (directory / STATE).exists():
        raise FileNotFoundError(f"`resume` {str(directory)!r} has no {STATE}: no checkpoint to resume from.")
    record = read_json(directory / RUN, "the run description")
    try:
        spec, root, kind, train = record["dataset"], record["root"], record["model"], dict(record["train"])
        saved_every = record.get("checkpoint_every")
    except (KeyError, TypeError):
        raise ValueError(f"the run description {str(directory / RUN)!r} is incomplete: {record!r}.") from None
    if epochs is not None:
        train["epochs"] = as_int("epochs", epochs)
        done = len(checkpoint_history(directory).get("loss", ()))
        if train["epochs"] < done:
            raise ValueError(
                f"`epochs` = {train['epochs']} is below the {done} epochs that the run in "
                f"{str(directory)!r} has trained (past `config.epochs`)."
            )
    try:
        config = TrainConfig(**train, progress=progress)
    except TypeError as err:
        raise ValueError(f"the run description {str(directory / RUN)!r} holds an invalid training configuration: {err}.") from None
    model = load(directory)
    if model.family != kind or model.config.to_json() != family(kind).config_type.from_json(record["model_config"]).to_json():
        raise ValueError(
            f"{str(directory)!r}: the model in {HYPER} is not the one {RUN} describes; the files "
            "come from different runs."
        )
    dataset = load_dataset(spec, root=root)
    if checkpoint_every is None:
        checkpoint_every = config.chunk if saved_every is None else saved_every
    checkpoint_every = as_int("checkpoint_every", checkpoint_every)
    record = _run_record(spec, root, model, config, record["seed"], checkpoint_every)
    return _train(model, dataset, config, directory, record, resume=True)


ROUNDTRIP_TOLERANCE = 1e-3


@eqx.filter_jit
def _roundtrip_error(member, xs):
    back = jax.vmap(lambda x: member.inverse_unchecked(member.forward_unchecked(x)))(xs)
    return jnp.max(jnp.abs(back - xs), axis=-1)


def trusted_prediction(model, dataset, x0, ts, *, tolerance: float = ROUNDTRIP_TOLERANCE) -> dict:
    """`model.predict(x0, ts)` (user units) with where it can be trusted: what `gcf predict`
    prints.

    A predicted state is trusted when it is finite and, for a GCF, when every member's
    contactomorphism maps it back to itself: `|φ_n⁻¹(φ_n(x)) - x|∞ <= tolerance ·
    max(1, |x|∞)` in normalised units. The maps are exact inverses in exact arithmetic;
    far from the data they overflow or lose precision, and their round trip shows it.

    **Returns:** a dict with `states` `(T, D)` (NumPy, user units), `finite` `(T,)`,
    `roundtrip_error` `(T,)` (relative, NaN where non-finite; `None` for models without
    invertible maps), `trusted` `(T,)` and `tolerance`.
    """
    xs = np.asarray(model.predict(x0, ts))
    finite = np.all(np.isfinite(xs), axis=1)
    trusted = finite.copy()
    error = None
    if model.family == "gcf" and model.order == 2:
        xn = np.asarray(model.normaliser.normalise_state(jnp.asarray(xs)))
        safe = jnp.asarray(np.where(finite[:, None], xn, 0.0), xs.dtype)
        errors = [np.asarray(_roundtrip_error(model.member(n), safe)) for n in range(model.ensemble)]
        scale = np.maximum(1.0, np.max(np.abs(np.where(finite[:, None], xn, 0.0)), axis=1))
        error = np.where(finite, np.max(errors, axis=0) / scale, np.nan)
        trusted &= np.nan_to_num(error, nan=np.inf) <= tolerance
    return {"states": xs, "finite": finite, "roundtrip_error": error, "trusted": trusted, "tolerance": tolerance}


def load_or_train(directory=None, spec: str = DEMO_DATASET, *, config: TrainConfig | None = None):
    """The run in `directory` (default `default_run_dir("leaf2")`), trained there first with
    `config` (default: the demo's) when the directory holds no model.

    ```python
    model, dataset = gcf.recipes.load_or_train()
    ```
    """
    path = default_run_dir("leaf2") if directory is None else pathlib.Path(directory)
    if (path / HYPER).exists():
        return load_run(path)
    config = configuration("demo") if config is None else config
    print(f"training {spec} into {path} ({config.epochs} epochs)...")
    model, dataset, _, _ = train_run(spec, path, config=config)
    return model, dataset


def replace(config: TrainConfig, **changes) -> TrainConfig:
    """`dataclasses.replace` for configurations, ignoring changes that are `None`."""
    return dataclasses.replace(config, **{k: v for k, v in changes.items() if v is not None})
