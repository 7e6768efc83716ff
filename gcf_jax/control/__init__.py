"""Uncertainty- and obstacle-aware control of a GCF's latent flow (paper §5, eqs. 15–19).

Everything here works in the model's **normalised units**: latent states `z` live in the
latent space of the ensemble (the image of normalised ambient states), times and step sizes
`dt` are normalised times (`dataset.times`, `Normaliser.normalise_time`), controls `u` are
latent accelerations (`z_{t+1} = step(z_t) + dt · u_t`, so `u` has latent units per unit of
normalised time). Results carry the normaliser to give positions back in the user's units.

`solve` optimises the controls over one horizon by differentiable shooting; `rollout` runs
the receding horizon (`receding_step` is one of its steps); `Obstacle` adds an obstacle to
the cost; `track` is the safe-stop experiment.

**The cost.** Per step `t` of the horizon,

    c_t = w_sigma · (σ(z_t) - σ_0)_+ + w_obstacle · E_obs(z_t) + w_effort · |u_t|²,

summed over the horizon and multiplied by `dt`. `σ` is `uncertainty(model, z, config)`: by
default `σ_z = GCF.sigma_z`, the ensemble's latent variance summed over components (paper
eq. 14); eq. 18 writes `σ_z²`, but `GCF.sigma_z` is already a variance, so it is used as it
is: the cost is quadratic in the members' disagreement, as the effort term is in `u`. With
`ControlConfig(uncertainty="position")` it is `σ_x` at the start state of the decoded
position instead (what `gcf.evaluate.control_config` scores). `σ_0 =
ControlConfig.sigma_floor` (default 0, the paper's cost) is the disagreement the ensemble has on its own demonstrations
(`uncertainty_floor`): below it there is nothing to reduce, so on the data the optimal
control is exactly zero instead of chasing the members' residual disagreement.

**The applied control.** Every planned `u_t` is clipped to norm `ControlConfig.u_max`; with
`ControlConfig.u_relative = κ` the control that a step applies is at most `κ |f(z)|`, the
latent flow's own speed there, so it turns the flow without stopping it
(`gcf.evaluate.control_config` uses `κ = 0.5`).

```python
config = gcf.control.ControlConfig(horizon=30, sigma_floor=gcf.control.uncertainty_floor(model, data))
result = gcf.control.rollout(model, data.states[0][0], 250, config=config)
```
"""

from ._config import ControlConfig as ControlConfig
from ._field import check_field_control as check_field_control
from ._field import controlled_field_normalised as controlled_field_normalised
from ._obstacle import Obstacle as Obstacle
from ._receding import RolloutResult as RolloutResult
from ._receding import receding_step as receding_step
from ._receding import rollout as rollout
from ._receding import rollout_many as rollout_many
from ._shooting import default_optimizer as default_optimizer
from ._shooting import plan_cost as plan_cost
from ._shooting import solve as solve
from ._uncertainty import data_start_action as data_start_action
from ._uncertainty import uncertainty as uncertainty
from ._uncertainty import uncertainty_floor as uncertainty_floor
from ._track import TrackResult as TrackResult
from ._track import track as track
