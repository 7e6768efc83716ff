"""Matplotlib figures of datasets and trajectories.

Nothing here picks a backend: matplotlib falls back to Agg without a display, and scripts
that must never open a window call `matplotlib.use("Agg")` first.
"""

from __future__ import annotations

import pathlib
from collections.abc import Sequence

import numpy as np
from jaxtyping import ArrayLike


def _axes(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(4, 4))
    return ax


def plot_trajectories(ax, trajs: Sequence[ArrayLike], *, start: bool = True, **kw):
    """Draw each `(T, >=2)` array of `trajs` as a curve of its first two columns.

    **Arguments:**

    - `ax`: a matplotlib `Axes`.
    - `trajs`: list of `(T, k)` arrays, `k >= 2`.
    - `start`: mark each curve's first point with a dot.
    - `**kw`: passed to `ax.plot` (e.g. `color`, `lw`, `alpha`, `label`; the label goes on the
      first curve only).

    **Returns:** the list of line artists.

    ```python
    plot_trajectories(ax, [r[:, :2] for r in rollouts], color="C1")
    ```
    """
    kw = dict(kw)
    label = kw.pop("label", None)
    lines = []
    for i, x in enumerate(trajs):
        x = np.asarray(x)
        if x.ndim != 2 or x.shape[1] < 2:
            raise ValueError(f"`trajs[{i}]` must have shape (T, k) with k >= 2, got {x.shape}.")
        (line,) = ax.plot(x[:, 0], x[:, 1], label=label if i == 0 else None, **kw)
        lines.append(line)
        if start:
            ax.plot(x[0, 0], x[0, 1], "o", ms=3, color=line.get_color())
    return lines


def plot_dataset(dataset, ax=None, *, title: str | None = None, **kw):
    """Draw the demonstrations of a `Dataset` in normalised units.

    - `d = 1`: the phase portrait `(q, p)` of the states.
    - even `d` (handwriting, spring mesh, coupled system): the positions as `d/2` planar
      points, each point's path a curve (a mesh particle, a pair of coordinates), shifted by
      `dataset.meta["plot_offset"]` `(d,)` when present (the spring mesh's rest shape).
    - odd `d > 1`: each coordinate against time.

    **Arguments:**

    - `dataset`: a `gcf_jax.data.Dataset`.
    - `ax`: a matplotlib `Axes` (a new figure when `None`).
    - `title`: defaults to the dataset's name.
    - `**kw`: passed to `ax.plot`.

    **Returns:** the `Axes`.

    ```python
    ax = plot_dataset(gcf.data.damped_oscillator())
    ax.figure.savefig("oscillator.png")
    ```
    """
    ax = _axes(ax)
    kw = {"lw": 1.0, **kw}
    d = dataset.dim
    if d == 1:
        plot_trajectories(ax, [x[:, [0, 1]] for x in dataset.states], **kw)
        ax.set(xlabel="q", ylabel="p")
    elif d % 2 == 0:
        offset = np.asarray(dataset.meta.get("plot_offset", np.zeros(d)))
        for k in range(d // 2):
            color = kw.get("color", f"C{k % 10}")
            rest = {key: v for key, v in kw.items() if key != "color"}
            pairs = [(q + offset)[:, 2 * k : 2 * k + 2] for q in dataset.positions]
            plot_trajectories(ax, pairs, color=color, **rest)
        ax.set(xlabel="x", ylabel="y")
        ax.set_aspect("equal", adjustable="datalim")
    else:
        for t, q in zip(dataset.times, dataset.positions):
            for k in range(d):
                ax.plot(t, q[:, k], color=kw.get("color", f"C{k % 10}"), lw=kw["lw"])
        ax.set(xlabel="t", ylabel="q")
    if d <= 2:  # the goal: normalisation keeps the attractor at the origin
        ax.plot(0.0, 0.0, "k*", ms=8)
    ax.set_title(dataset.name if title is None else title)
    return ax


def plot_model(model, dataset, ax=None, *, reproductions=None, grid: int = 60, margin: float = 0.25):
    """Demonstrations, the model's reproductions and its uncertainty `sigma_x` (d = 2).

    The background is `log10 sigma_x` at `p = 0`, `s = 0` over the data's bounding box
    enlarged by `margin` (normalised units); demonstrations are grey, reproductions (the
    model's rollouts from each demonstration's first state) coloured.

    **Arguments:**

    - `model`: a trained `gcf_jax.GCF`; `dataset`: the `Dataset` it was trained on.
    - `ax`: a matplotlib `Axes` (a new figure when `None`).
    - `reproductions`: precomputed rollouts (normalised), else computed here.
    - `grid`, `margin`: resolution and extent of the uncertainty map.

    ```python
    ax = plot_model(model, dataset); ax.figure.savefig("model.png")
    ```
    """
    import jax.numpy as jnp

    from .evaluate import reproductions as reproduce, sigma_x_many

    if dataset.dim != 2:
        raise ValueError(f"`dataset` must be planar (d = 2) for plot_model, got d = {dataset.dim}.")
    ax = _axes(ax)
    pos = np.concatenate(dataset.positions)
    lo, hi = pos.min(0) - margin, pos.max(0) + margin
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
    q = np.stack([gx.ravel(), gy.ravel()], 1)
    states = np.concatenate([q, np.zeros_like(q), np.zeros((len(q), 1))], 1).astype(np.float32)
    sigma = np.asarray(sigma_x_many(model, jnp.asarray(states))).reshape(grid, grid)
    mesh = ax.pcolormesh(gx, gy, np.log10(sigma + 1e-12), cmap="magma_r", shading="auto")
    ax.figure.colorbar(mesh, ax=ax, label=r"$\log_{10}\,\sigma_x$")
    plot_trajectories(ax, dataset.positions, start=False, color="0.5", lw=2.0, label="data")
    reps = reproduce(model, dataset) if reproductions is None else reproductions
    plot_trajectories(ax, [r[:, :2] for r in reps], color="C0", lw=1.2, label="GCF")
    ax.plot(0.0, 0.0, "k*", ms=8)
    ax.set(xlabel="x", ylabel="y", xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]))
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(dataset.name)
    return ax


def save(fig, path) -> pathlib.Path:
    """Write `fig` to `path` (parent directories created, 150 dpi, tight box), close it and
    say where it went.

    ```python
    gcf.plot.save(fig, "out/figure.png")
    ```
    """
    import matplotlib.pyplot as plt

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {path}")
    return path


__all__ = ["plot_dataset", "plot_model", "plot_trajectories", "save"]
