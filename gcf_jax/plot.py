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


def plot_model(
    model, dataset, ax=None, *, reproductions=None, grid: int = 60, margin: float = 0.25,
    rollouts: int = 10,
):
    """Demonstrations, the model's reproductions, its uncertainty `sigma_x` on the start
    manifold and its rollouts from a grid of starts (d = 2).

    The background is `log10 sigma_x` at the start states of `gcf.evaluate.grid_starts` (at
    rest, `s = s0`: where a user starts the skill) over the data's bounding box enlarged by
    `margin` (normalised units). Demonstrations are grey, reproductions (the model's rollouts
    from each demonstration's first state) blue, and the thin white lines are the model's
    rollouts from a `rollouts × rollouts` grid of starts (the convergence ratio's grid),
    each starting at a dot.

    **Arguments:**

    - `model`: a trained `gcf_jax.GCF`; `dataset`: the `Dataset` it was trained on.
    - `ax`: a matplotlib `Axes` (a new figure when `None`).
    - `reproductions`: precomputed rollouts (normalised), else computed here.
    - `grid`, `margin`: resolution and extent of the uncertainty map.
    - `rollouts`: starts per axis of the rollouts drawn (0 for none).

    ```python
    ax = plot_model(model, dataset); ax.figure.savefig("model.png")
    ```
    """
    import jax.numpy as jnp

    from .evaluate import (
        grid_starts, predict_many, reproductions as reproduce, rollout_duration, uncertainty_map,
    )  # fmt: skip

    if dataset.dim != 2:
        raise ValueError(f"`dataset` must be planar (d = 2) for plot_model, got d = {dataset.dim}.")
    ax = _axes(ax)
    unc = uncertainty_map(model, dataset, n=grid, margin=margin)
    q = unc["positions"]
    gx, gy = q[:, 0].reshape(grid, grid), q[:, 1].reshape(grid, grid)
    sigma = unc["sigma_x"].reshape(grid, grid)
    mesh = ax.pcolormesh(gx, gy, np.log10(sigma + 1e-12), cmap="magma_r", shading="auto")
    ax.figure.colorbar(mesh, ax=ax, label=r"$\log_{10}\,\sigma_x$ at rest, $s = s_0$")
    if rollouts:
        starts = grid_starts(dataset, n=rollouts)
        ts = jnp.linspace(0.0, rollout_duration(dataset), 300)
        paths = np.asarray(predict_many(model, jnp.asarray(starts), ts))[..., :2]
        for path in paths:
            ok = np.all(np.isfinite(path), axis=1)
            ax.plot(path[ok, 0], path[ok, 1], color="white", lw=0.6, alpha=0.8)
        ax.plot(starts[:, 0], starts[:, 1], "o", color="white", ms=2, alpha=0.8)
    plot_trajectories(ax, dataset.positions, start=False, color="0.5", lw=2.0, label="data")
    reps = reproduce(model, dataset) if reproductions is None else reproductions
    plot_trajectories(ax, [r[:, :2] for r in reps], color="C0", lw=1.2, label="GCF")
    ax.plot(0.0, 0.0, "k*", ms=8)
    lo, hi = q.min(0), q.max(0)
    ax.set(xlabel="x", ylabel="y", xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]))
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{dataset.name}: σ_x rank correlation with distance {unc['spearman']:.2f}")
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
