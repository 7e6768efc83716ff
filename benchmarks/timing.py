"""Timing helper shared by the benchmark scripts."""

import statistics
import time

import jax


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
