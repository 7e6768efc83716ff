"""Independent trainings as one compiled program.

`fit_trials(models, datasets, config)` trains `T` models, each on its own dataset, as `fit`
trains one: the same `train_chunk` (loss, gradient, optimiser step, skipped steps, best
parameters), vmapped over a leading trial axis of the stacked train states and batches,
inside one `eqx.filter_jit` call per chunk. With a `jax.sharding.Mesh` (`trial_mesh`) the
trial axis, and a GCF ensemble's member axis where it divides, are laid out over the
mesh's devices with `NamedSharding`, so that the trials run in parallel; the arrays are
built shard by shard (`jax.make_array_from_callback`) and read back with
`process_allgather`, so that the same call runs on several hosts after
`jax.distributed.initialize()`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._checks import Integer, as_int, as_seed
from ._model import GCF
from ._train import (
    TrainConfig, check_dataset, chunk_horizons, chunk_statics, init_state, prepare, train_chunk,
)  # fmt: skip

TRIALS, MEMBERS = "trials", "members"


def trial_mesh(trials: Integer, *, ensemble: Integer = 1, devices=None) -> Mesh:
    """A `("trials", "members")` mesh for `fit_trials` over `devices` (default: all of
    them, every host's): as many devices along the trial axis as divide `trials`, then as
    many along the member axis as divide `ensemble`; the devices left over are not used.

    ```python
    mesh = gcf.trial_mesh(20, ensemble=5)   # on 8 devices: 4 along trials, 1 along members
    ```
    """
    trials = as_int("trials", trials)
    ensemble = as_int("ensemble", ensemble)
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("`devices` must name at least one device, got none.")
    along_trials = math.gcd(trials, len(devices))
    along_members = math.gcd(ensemble, len(devices) // along_trials)
    grid = np.asarray(devices[: along_trials * along_members], dtype=object)
    return Mesh(grid.reshape(along_trials, along_members), (TRIALS, MEMBERS))


def _filter_map(f, tree):
    """`jax.lax.map` of `f` over the leading axis of `tree`'s array leaves, the other leaves
    passed as they are (what `eqx.filter_vmap` does, one element after another)."""
    arrays, rest = eqx.partition(tree, eqx.is_array)
    out_rest = []

    def body(a):
        out_arrays, out_static = eqx.partition(f(eqx.combine(a, rest)), eqx.is_array)
        out_rest.append(out_static)  # the same for every element: recorded while tracing
        return out_arrays

    out = jax.lax.map(body, arrays)
    return eqx.combine(out, out_rest[0])


def _trials_chunk(state, static, batch, horizons, epochs, loss, optimizer, limits, shooting, batched):
    # `fit`'s chunk, one per trial: array leaves carry the trial axis, the rest is shared.
    one = lambda st, sc, b: train_chunk(st, sc, b, horizons, epochs, loss, optimizer, limits, shooting)
    if batched:
        return eqx.filter_vmap(one)(state, static, batch)
    return _filter_map(lambda args: one(*args), (state, static, batch))


_run_trials = eqx.filter_jit(_trials_chunk)


def _stack(trees: list):
    """One pytree whose array leaves stack those of `trees` (NumPy, on the host) along a new
    leading axis; the other leaves are the first tree's."""
    arrays = [eqx.filter(t, eqx.is_array) for t in trees]
    stacked = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *arrays)
    return eqx.combine(stacked, eqx.filter(trees[0], eqx.is_array, inverse=True))


def _unstack(tree, t: int):
    return jax.tree.map(lambda x: jnp.asarray(x[t]) if eqx.is_array(x) else x, tree)


def _to_host(tree):
    """Every array leaf as a NumPy array, gathered from all hosts when it is not all here."""

    def get(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree.map(lambda x: get(x) if eqx.is_array(x) else x, tree)


def _place(tree, mesh: Mesh | None, ensemble: int | None):
    """The host arrays of `tree` on the device(s): the trial axis over the mesh's `"trials"`
    axis and, where `ensemble` is given, the member axis of a GCF's `maps` leaves (axis 1)
    over `"members"`; the other axes replicated."""
    if mesh is None:
        return jax.tree.map(lambda x: jnp.asarray(x) if eqx.is_array(x) else x, tree)

    def put(path, x):
        if not eqx.is_array(x):
            return x
        under_maps = any(getattr(k, "name", None) == "maps" for k in path)
        members = ensemble is not None and under_maps and x.ndim >= 2 and x.shape[1] == ensemble
        spec = PartitionSpec(TRIALS, MEMBERS) if members else PartitionSpec(TRIALS)
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, NamedSharding(mesh, spec), lambda index: host[index])

    return jax.tree_util.tree_map_with_path(put, tree)


def _check_mesh(mesh, trials: int) -> None:
    if not isinstance(mesh, Mesh):
        raise ValueError(f"`mesh` must be a jax.sharding.Mesh (gcf.trial_mesh) or None, got {type(mesh).__name__}.")
    names = tuple(mesh.axis_names)
    if TRIALS not in names or not set(names) <= {TRIALS, MEMBERS}:
        raise ValueError(
            f"`mesh` must have the axis {TRIALS!r} and at most {MEMBERS!r} besides, got axes {names}."
        )
    if trials % mesh.shape[TRIALS]:
        raise ValueError(
            f"`mesh` has {mesh.shape[TRIALS]} devices along {TRIALS!r}, which do not divide the "
            f"{trials} trials; expected a divisor of {trials} (gcf.trial_mesh picks one)."
        )


def _check_models(models: list) -> None:
    first_arrays, first_rest = eqx.partition(models[0], eqx.is_array)
    shapes = lambda arrays: [(x.shape, x.dtype) for x in jax.tree.leaves(arrays)]
    for i, model in enumerate(models):
        if not isinstance(model, eqx.Module) or not hasattr(model, "d"):
            raise ValueError(f"`models[{i}]` must be a model of the library (gcf.GCF or a baseline), got {type(model).__name__}.")
        arrays, rest = eqx.partition(model, eqx.is_array)
        same = (
            jax.tree.structure(arrays) == jax.tree.structure(first_arrays)
            and shapes(arrays) == shapes(first_arrays)
            and eqx.tree_equal(rest, first_rest) is True
        )
        if not same:
            raise ValueError(
                f"`models[{i}]` ({type(model).__name__}) differs from `models[0]` "
                f"({type(models[0]).__name__}) in its structure, configuration or array shapes; "
                "expected models of one family and configuration, built from different keys."
            )


def fit_trials(
    models,
    datasets,
    config: TrainConfig = TrainConfig(),
    *,
    seeds=None,
    loss=None,
    optimizer=None,
    mesh=None,
    batched=None,
):  # unannotated: bad lists and meshes get our ValueError
    """Train `models[t]` on `datasets[t]` for every trial `t`, as `fit` does one by one,
    in one compiled program: `fit`'s training step vmapped over the trials (or mapped over
    them one after another, `batched=False`).

    Trial `t` gets what `gcf.fit(models[t], datasets[t], replace(config, seed=seeds[t]))`
    gets (its dataset's normaliser, the family's loss, the optimiser, the skipped steps,
    the best parameters with `config.keep_best`), up to the floating-point order of a
    vmapped program. The datasets' batches are padded (`gcf.make_batch`) to one length;
    they must hold equally many demonstrations of one dimension. No checkpoints and no
    callback: a trial run is one call.

    **Arguments:**

    - `models`: `T >= 1` models of one family and configuration (built from `T` keys).
    - `datasets`: `T` datasets (`gcf.data.Dataset`, normalised units), one per model.
    - `config`: a `gcf.TrainConfig`, shared by the trials.
    - `seeds`: `T` seeds of the trials' randomness (default `config.seed + t`).
    - `loss`, `optimizer`: as for `fit` (defaults: the family's loss, `gcf.make_optimizer`).
    - `mesh`: a `jax.sharding.Mesh` with axes `"trials"` (dividing `T`) and optionally
      `"members"` (`gcf.trial_mesh`): the trials are laid out over its devices, and a
      `gcf.GCF`'s ensemble over `"members"` where that divides it. `None`: one device.
    - `batched`: `True` runs the trials as one vmapped batch (what a mesh lays out over its
      devices); `False` runs them one after another inside the same compiled program
      (`jax.lax.map`), each at `fit`'s speed. Default (`None`): batched on accelerators and
      with a mesh, one after another on the CPU without one, where a vmapped trial of the
      demo's Leaf_2 training took 3.2× as long per epoch as `fit`, and three trials 8% longer
      each than mapped (`benchmarks/trials_speed.py`; the maps' nested vmaps get a slow
      layout there).

    **Returns:** `(models, history)`: the `T` trained models, and `history` with `loss`,
    `skipped` and `lr` of shape `(T, epochs)`, `best_epoch` `(T,)`, and the wall-clock
    `time` and `epoch` at the end of each chunk.

    ```python
    keys = jr.split(jr.key(0), 4)
    datasets = [gcf.data.spring_mesh(seed=t) for t in range(4)]
    models = [gcf.GCF(datasets[0].dim, ensemble=2, key=k) for k in keys]
    trained, history = gcf.fit_trials(models, datasets, gcf.TrainConfig(epochs=300),
                                      mesh=gcf.trial_mesh(4, ensemble=2))
    ```
    """
    from tqdm.auto import tqdm

    if isinstance(models, eqx.Module) or not isinstance(models, Sequence) or len(models) == 0:
        raise ValueError(f"`models` must be a non-empty list of models (one per trial), got {type(models).__name__}.")
    if not isinstance(datasets, Sequence) or len(datasets) != len(models):
        got = len(datasets) if isinstance(datasets, Sequence) else type(datasets).__name__
        raise ValueError(f"`datasets` must be a list of {len(models)} datasets (one per model), got {got}.")
    if not isinstance(config, TrainConfig):
        raise ValueError(f"`config` must be a gcf.TrainConfig, got {type(config).__name__}.")
    models, datasets = list(models), list(datasets)
    trials = len(models)
    _check_models(models)
    for t, (model, dataset) in enumerate(zip(models, datasets)):
        check_dataset(dataset, model, name=f"datasets[{t}]")
    if seeds is None:
        seeds = [config.seed + t for t in range(trials)]
    if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Sequence) or len(seeds) != trials:
        raise ValueError(f"`seeds` must be a list of {trials} seeds (one per trial), got {seeds!r}.")
    seeds = [as_seed(f"seeds[{t}]", s) for t, s in enumerate(seeds)]
    if mesh is not None:
        _check_mesh(mesh, trials)
    if batched is None:
        batched = mesh is not None or jax.default_backend() != "cpu"
    elif not isinstance(batched, bool):
        raise ValueError(f"`batched` must be True, False or None, got {batched!r}.")
    if mesh is not None and not batched:
        raise ValueError("`batched=False` runs the trials one after another on one device; a `mesh` needs `batched=True` (or None).")

    length = max(len(x) for dataset in datasets for x in dataset.states)
    prepared = [prepare(m, ds, config, loss, optimizer, length=length) for m, ds in zip(models, datasets)]
    _, batch0, loss, optimizer = prepared[0]
    for t, (_, batch, _, _) in enumerate(prepared):
        if batch.states.shape != batch0.states.shape:
            raise ValueError(
                f"`datasets[{t}]` gives a batch of shape {batch.states.shape} (demonstrations, "
                f"steps, state), `datasets[0]` one of {batch0.states.shape}; expected equally many "
                "demonstrations of one dimension."
            )
    states, statics = zip(*(init_state(m, optimizer, s, config.rollback) for (m, *_), s in zip(prepared, seeds)))
    # The member axis is sharded where the mesh has one that divides the ensemble.
    ensemble = models[0].ensemble if isinstance(models[0], GCF) else None
    split = mesh is not None and mesh.shape.get(MEMBERS, 1) > 1
    if not split or ensemble is None or ensemble % mesh.shape[MEMBERS]:
        ensemble = None
    state = _place(_stack(list(states)), mesh, ensemble)
    static = _place(_stack(list(statics)), mesh, ensemble)
    batch = _place(_stack([b for _, b, _, _ in prepared]), mesh, None)

    extra = chunk_statics(config, loss, optimizer)
    epochs = jnp.asarray(config.epochs, jnp.int32)
    pieces = {"loss": [], "skipped": [], "lr": []}
    history = {"time": [], "epoch": []}
    t0, epoch = time.perf_counter(), 0
    bar = tqdm(total=config.epochs, disable=not config.progress, desc=f"fit_trials ({trials})")
    try:
        while epoch < config.epochs:
            run = min(config.chunk, config.epochs - epoch)
            horizons = chunk_horizons(config, epoch, length)
            state, out = _run_trials(state, static, batch, horizons, epochs, *extra, batched)
            values, ok, scale = _to_host(out)
            pieces["loss"].append(values[:, :run].astype(float))
            pieces["skipped"].append(~ok[:, :run])
            rates = config.rate_at(np.arange(epoch, epoch + run)) * scale[:, :run].astype(float)
            pieces["lr"].append(rates)
            epoch += run
            history["time"].append(time.perf_counter() - t0)
            history["epoch"].append(epoch)
            bar.update(run)
            bar.set_postfix(loss=f"{np.mean(values[:, run - 1]):.3g}", lr=f"{np.mean(rates[:, -1]):.2g}")
    finally:
        bar.close()
    history.update({name: np.concatenate(parts, axis=1) for name, parts in pieces.items()})
    final = _to_host(state)
    history["best_epoch"] = final.best_epoch.astype(int)
    params = final.best if config.keep_best else final.params
    static = _to_host(static)
    trained = [eqx.combine(_unstack(params, t), _unstack(static, t)) for t in range(trials)]
    return trained, history
