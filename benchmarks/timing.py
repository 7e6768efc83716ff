"""Timing helper shared by the benchmark scripts."""

import dataclasses
import statistics
import time

import jax
import numpy as np


def timeit(f, *args, repeats: int) -> float:
    """Median wall-clock seconds of `f(*args)` over `repeats` runs, after one warm-up run
    (which compiles), each waited for with `jax.block_until_ready`."""
    jax.block_until_ready(f(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def epoch_seconds(model, dataset, config, *, chunk: int, repeats: int, trials=None, batched=None) -> tuple[float, float]:
    """Seconds per epoch of `gcf.fit` with `config`, as it trains: the median wall time of a
    compiled chunk of `chunk` epochs over `repeats` chunks after the first, and the first
    chunk's time less one epoch (about the compilation). With `trials`, of
    `gcf.fit_trials` on that many copies of the model (`batched` as it takes it), per trial.
    Returns `(epoch, compile)`."""
    import gcf_jax as gcf

    config = dataclasses.replace(config, epochs=chunk * (repeats + 1), chunk=chunk, progress=False)
    if trials is None:
        _, history = gcf.fit(model, dataset, config)
    else:
        _, history = gcf.fit_trials([model] * trials, [dataset] * trials, config, batched=batched)
    times = np.diff(np.concatenate([[0.0], history["time"]])) / (trials or 1)
    epoch = float(np.median(times[1:])) / chunk
    return epoch, float(times[0] - chunk * epoch)
