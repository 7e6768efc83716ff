"""`ControlConfig`: the horizon, optimiser budget and cost weights of the control problem."""

from __future__ import annotations

import dataclasses

from .._checks import Integer, Real, as_float, as_int

# How the controller measures the ensemble's uncertainty (`gcf.control.uncertainty`).
UNCERTAINTIES = ("latent", "position")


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
    - `cost_stride`: evaluate the uncertainty (the expensive term: it decodes and re-encodes
      with every member) only at every `cost_stride`-th state of the horizon, weighted by the stride so
      that the sum keeps its scale. The obstacle and effort terms are cheap and use every step.
    - `sigma_floor`: `σ_0 >= 0`; only the uncertainty above it is penalised
      (`uncertainty_floor` measures it on the training data).
    - `uncertainty`: what the cost's uncertainty is (`gcf.control.uncertainty`): `"latent"`,
      `σ_z` of the latent state (paper eq. 14), or `"position"`, `σ_x` at the start state of
      the position it decodes to (the uncertainty map's measure).
    - `start_action`: the action of the data's start states (`dataset.meta["s0"]`,
      normalised; `gcf.control.data_start_action(dataset)`), which `"position"` needs.
    - `u_max`: after every iteration each `u_t` is clipped to norm `u_max`, and a non-finite
      gradient counts as zero: far from the data `σ_z`'s gradient can spike (the decoders
      extrapolate), and one huge step would throw the latent state where the maps overflow.
    - `u_relative`: `κ > 0` or None. When set, the control that a receding-horizon step
      applies is scaled down to at most `κ |f(z)|`, the latent flow's own speed at the
      current state `z` (`GCF.latent_velocity`): the control bends the flow but can neither
      stop nor reverse it, so a start where the uncertainty's gradients oppose the flow is
      not held in place. The plan (`solve`) is not bounded by it.

    ```python
    config = gcf.control.ControlConfig(horizon=30, dt=0.0095, iterations=5, cost_stride=5)
    ```
    """

    horizon: Integer = 20
    dt: Real = 0.0095
    iterations: Integer = 10
    lr: Real = 0.5
    w_sigma: Real = 1.0
    w_obstacle: Real = 1.0
    w_effort: Real = 0.05
    cost_stride: Integer = 1
    sigma_floor: Real = 0.0
    u_max: Real = 10.0
    u_relative: Real | None = None
    uncertainty: str = "latent"
    start_action: Real | None = None

    def __post_init__(self):
        # Stored as Python numbers: the config is hashable and configures the compiled solver.
        checked = {name: as_int(name, getattr(self, name)) for name in ("horizon", "iterations", "cost_stride")}
        for name in ("dt", "lr", "u_max"):
            checked[name] = as_float(name, getattr(self, name), low=0.0)
        for name in ("w_sigma", "w_obstacle", "w_effort", "sigma_floor"):
            checked[name] = as_float(name, getattr(self, name), low=0.0, open_low=False)
        if self.uncertainty not in UNCERTAINTIES:
            raise ValueError(f"`uncertainty` must be one of {UNCERTAINTIES}, got {self.uncertainty!r}.")
        if self.u_relative is not None:
            checked["u_relative"] = as_float("u_relative", self.u_relative, low=0.0)
        if self.start_action is not None:
            checked["start_action"] = as_float("start_action", self.start_action)
        elif self.uncertainty == "position":
            raise ValueError(
                "`start_action` must be the action of the data's start states "
                "(gcf.control.data_start_action(dataset)) when `uncertainty` is 'position', got None."
            )
        for name, value in checked.items():
            object.__setattr__(self, name, value)
        if self.cost_stride > self.horizon:
            raise ValueError(
                f"`cost_stride` must be at most `horizon` ({self.horizon}), got {self.cost_stride}."
            )
