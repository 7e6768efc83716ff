"""What the training benchmarks share about their runs: each model family's training at
full or `--quick` size, and where the DigiLeTs files are."""

import dataclasses
import json
import os
import pathlib

import jax

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_MODEL, load_run, run_differences, train_run, training

ROOT = pathlib.Path(__file__).resolve().parents[1]
# The DigiLeTs files are not bundled: `--digilets DIR`, `GCF_DIGILETS_DIR`, or this path.
DIGILETS = os.environ.get("GCF_DIGILETS_DIR", str(ROOT.parent / "shared" / "data" / "digilets" / "preprocessed"))
# Tiny models for `--quick`: seconds to compile; otherwise each method's defaults.
QUICK_FIELDS = {
    "gcf": dict(ensemble=2, num_flows=2, features=8), "dhnn": dict(width=8), "hnn": dict(width=8),
    "ef": dict(num_layers=2, features=8, speed_width=8), "ncds": dict(width=8, flow_width=8), "mlp": dict(width=8),
}  # fmt: skip


def model_fields(method: str, quick: bool) -> dict:
    """The model's fields: tiny for `--quick`, the demo's for GCF, a baseline's defaults."""
    return QUICK_FIELDS[method] if quick else (DEMO_MODEL if method == "gcf" else {})


def config_of(method: str, epochs, quick: bool) -> gcf.TrainConfig:
    """`gcf.recipes.training(method)` with `epochs`; `--quick`: 4 epochs in chunks of 2, no bar."""
    config = training(method, epochs=epochs)
    if quick:
        config = dataclasses.replace(config, epochs=epochs or 4, chunk=2)
    return dataclasses.replace(config, progress=not quick)


def digilets_root(spec: str, directory: str) -> tuple[str | None, str | None]:
    """`(root, None)` for the dataset `spec` (`root` None unless it is a DigiLeTs symbol), or
    `(None, why)` when it is one and `directory` does not hold the DigiLeTs files."""
    if not spec.startswith("digilets"):
        return None, None
    if not pathlib.Path(directory).is_dir():
        return None, f"DigiLeTs not found at {directory}"
    return directory, None


def trained_run(spec: str, run_dir, **kwargs) -> tuple:
    """`gcf.recipes.train_run(spec, run_dir, **kwargs)`, unless `run_dir` already holds this
    very run (`run_differences`: the same data, model, training and seed), which is then
    loaded and measured, not retrained: `(model, dataset, history, seconds)`."""
    run_dir = pathlib.Path(run_dir)
    if (run_dir / "run.json").exists() and (run_dir / "history.json").exists() and not run_differences(run_dir, spec, **kwargs):
        model, dataset = load_run(run_dir)
        history = json.loads((run_dir / "history.json").read_text())
        print(f"{spec}: measuring the run already in {run_dir} (trained in {history['seconds']:.0f} s)", flush=True)
        return model, dataset, history, history["seconds"]
    return train_run(spec, run_dir, **kwargs)


def release_compiled() -> None:
    """Drop the compiled programs of the datasets measured so far.

    Every dataset compiles its own programs (its shapes differ), and on the CPU each one keeps
    memory mappings of its machine code: one process measuring many datasets ran out of them
    (Linux's default of 65530) on its eighth, and XLA aborted. The drivers that loop over
    datasets call this before each one.
    """
    jax.clear_caches()
