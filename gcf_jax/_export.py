"""A learned skill to deploy: the jitted vector field, serialised with `jax.export`.

A robot's controller calls the field at its current state in its own loop; it needs `jax`,
not this library, to load and call it:

```python
import os
os.sched_setaffinity(0, {2})  # optional, before jax starts: the loop's core (Linux)
import jax
from jax import export
field = jax.jit(export.deserialize(open("skill.jaxexport", "rb").read()).call)
xdot = field(x)               # x: (2d+1,) float32, the user's units
```

`jax.jit` around `call` and a process pinned to one core make a call fast: the how-to page
"Deploy a skill" (docs/howto/deploy.md) says why, `benchmarks/export_speed.py` measures it.
"""

from __future__ import annotations

import pathlib

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import export

from ._checkpoint import write_atomic
from ._checks import check_type
from ._model import GCF
from .nn import with_contraction


def export_field(
    model, path, *, control=None, obstacle=None, dtype=jnp.float32, contraction: str | None = None
) -> pathlib.Path:
    """Serialise `model.vector_field` (user units) for one state of `dtype` to `path`.

    The exported program has no input checks (it returns NaN for a non-finite state).

    **Arguments:**

    - `model`: a trained `gcf.GCF`.
    - `path`: the file to write (atomically: a failure leaves an older file whole).
    - `control`, `obstacle`: None for the learned field, or a `gcf.control.ControlConfig`
      (and optionally a `gcf.control.Obstacle`) for the field of the uncertainty-aware
      control, the plan's solve compiled into the program (see `GCF.vector_field`).
    - `dtype`: the state's dtype in the exported program (default float32).
    - `contraction`: how the random-feature networks sum (`gcf.nn.RFF`): `"elementwise"`
      (fused products and sums: the learned field's one state a call is faster so) or
      `"matmul"` (the matrix products that training uses: faster for the controlled field,
      whose plan differentiates batches of rollouts). The same function to rounding.
      Default None: the faster of the two for the field asked for
      (`benchmarks/export_speed.py`).

    **Returns:** `path`. Load it with `jax.jit(jax.export.deserialize(bytes).call)` (see
    this module's notes for a fast loop).

    ```python
    gcf.export_field(model, "skill.jaxexport")
    ```
    """
    check_type("model", model, GCF, "gcf.GCF")
    path = pathlib.Path(path)
    if path.is_dir():
        raise ValueError(f"`path` {str(path)!r} is a directory; expected a file to write.")
    if control is not None:
        from .control import check_field_control

        check_field_control(model, control, obstacle)
    elif obstacle is not None:
        raise ValueError("`obstacle` needs `control`: a gcf.control.ControlConfig.")
    if contraction is None:
        # One state a call: fused elementwise sums beat many tiny matrix products; the
        # plan's solve is batched work (`benchmarks/export_speed.py` times both).
        contraction = "matmul" if control is not None else "elementwise"
    model = with_contraction(model, contraction)
    params, static = eqx.partition((model, obstacle), eqx.is_array)

    def field(x):
        # The weights are constants of the exported program: the loader needs nothing else.
        model, obstacle = eqx.combine(params, static)
        return model.vector_field_unchecked(x, control=control, obstacle=obstacle)

    field = jax.jit(field)
    spec = jax.ShapeDtypeStruct((2 * model.d + 1,), dtype)
    blob = export.export(field)(spec).serialize()
    write_atomic(path, lambda f: f.write(bytes(blob)))
    return path
