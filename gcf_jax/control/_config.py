"""`ControlConfig`: the horizon, optimiser budget and cost weights of the control problem."""

from __future__ import annotations

import dataclasses

from .._checks import check_count, check_nonnegative, check_positive


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    """Horizon, optimiser budget and cost weights of the optimal control problem.

    Frozen and hashable: it configures the compiled solver, so runs that share a config
    share one compilation.

    **Fields:**

    - `horizon`: steps `H` of the plan (`u` has shape `(H, 2d+1)`).
    - `dt`: step size, normalised time (LASA Leaf_2: 0.0095 per sample after ×4 downsampling).
    - `iterations`: optax steps per solve (receding horizon: per applied control).
    - `lr`: step of the default optimiser (`default_optimizer`: preconditioned gradient
      descent, `lr = 1` a full fixed-point step; Adam's learning rate if `w_effort = 0`).
    - `w_sigma`, `w_obstacle`, `w_effort`: weights `λ_σ`, `λ_o`, `λ_u` of the cost, `>= 0`.
    - `cost_stride`: evaluate `σ_z` (the expensive term: it decodes and re-encodes with every
      member) only at every `cost_stride`-th state of the horizon, weighted by the stride so
      that the sum keeps its scale. The obstacle and effort terms are cheap and use every step.
    - `sigma_floor`: `σ_0 >= 0`; only `σ_z` above it is penalised (`uncertainty_floor`
      measures it on the training data).
    - `u_max`: after every iteration each `u_t` is clipped to norm `u_max`, and a non-finite
      gradient counts as zero: far from the data `σ_z`'s gradient can spike (the decoders
      extrapolate), and one huge step would throw the latent state where the maps overflow.

    ```python
    config = gcf.control.ControlConfig(horizon=30, dt=0.0095, iterations=5, cost_stride=5)
    ```
    """

    horizon: int = 20
    dt: float = 0.0095
    iterations: int = 10
    lr: float = 0.5
    w_sigma: float = 1.0
    w_obstacle: float = 1.0
    w_effort: float = 0.05
    cost_stride: int = 1
    sigma_floor: float = 0.0
    u_max: float = 10.0

    def __post_init__(self):
        check_count(horizon=self.horizon, iterations=self.iterations, cost_stride=self.cost_stride)
        check_positive(dt=self.dt, lr=self.lr, u_max=self.u_max)
        check_nonnegative(
            w_sigma=self.w_sigma,
            w_obstacle=self.w_obstacle,
            w_effort=self.w_effort,
            sigma_floor=self.sigma_floor,
        )
        if self.cost_stride > self.horizon:
            raise ValueError(
                f"`cost_stride` must be at most `horizon` ({self.horizon}), got {self.cost_stride}."
            )
