"""Shared fixtures: PRNG keys, a float64 switch for one test, the synthetic demonstrations;
one persistent compilation cache for the whole session."""

import gc
import os
import shutil
import tempfile

import jax
import jax.random as jr
import pytest

from helpers import synthetic


_created_cache = None


def pytest_configure(config):
    """Give the session (its xdist workers and the `gcf` subprocesses of the tests included)
    one fresh persistent compilation cache.

    Many tests compile the same programs: the drivers' quick runs train the same tiny models,
    and every module ends by clearing JAX's in-memory caches (below). Read back from disk,
    such a program costs milliseconds instead of seconds of XLA compilation. The cache starts
    empty, so a run never sees programs of another run; a cache the user configured is kept.
    """
    global _created_cache
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return  # the user's, or the controller's inherited by this xdist worker: JAX read it at import
    _created_cache = tempfile.mkdtemp(prefix="gcf-jax-test-cache-")
    settings = {
        "jax_compilation_cache_dir": _created_cache,
        "jax_persistent_cache_min_compile_time_secs": 0.0,
        "jax_persistent_cache_min_entry_size_bytes": 0,
    }
    for name, value in settings.items():
        jax.config.update(name, value)
        # In the environment too, so xdist's workers and the tests' subprocesses inherit it.
        os.environ[name.upper()] = str(value)


def pytest_unconfigure(config):
    if _created_cache is not None:
        shutil.rmtree(_created_cache, ignore_errors=True)


@pytest.fixture(autouse=True, scope="module")
def fresh_compilation_caches():
    """Free the programs a test module compiled once it is done.

    XLA's CPU backend maps every compiled executable's code into the process's memory; a
    session of hundreds of tests keeps thousands of them alive (JAX caches them) and reaches
    the kernel's limit on memory maps (`vm.max_map_count`, 65530 by default), where the next
    compilation segfaults. A module's shared compiled functions live in its own fixtures,
    which end with it.
    """
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture
def getkey():
    """A function returning a fresh, deterministic key each call."""
    keys = iter(jr.split(jr.key(1234), 1000))
    return lambda: next(keys)


@pytest.fixture
def key():
    return jr.key(0)


@pytest.fixture
def x64():
    """Enable float64 for one test and restore the previous setting afterwards."""
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)


@pytest.fixture(scope="session")
def data():
    """Demonstrations that are the image of the damped latent flow under a known map."""
    return synthetic()[0]
