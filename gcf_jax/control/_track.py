"""The safe stop: a simulated point mass tracks the GCF reference on an energy budget."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._checks import (
    Integer,
    Real,
    as_int,
    check_choice,
    check_nonnegative,
    check_positive,
    check_type,
    check_vector,
)
from .._integrate import latent_step
from .._model import GCF

# The reference's variants (`track(stop=...)`): None runs the model's latent flow to the goal,
# "contact" is H_C's own closed-loop stop, "proxy" the b²-slowed flow kept as a labelled variant.
STOPS = (None, "contact", "proxy")


class TrackResult(eqx.Module):
    """A simulated tracking run (normalised units), `steps + 1` samples.

    **Fields:** `times`; `positions` and `velocities` of the mass `(T, d)`; `forces` `(T, d)`,
    the actuator's (PD) force; `reference` `(T, d)`, the GCF reference positions; `latents`
    `(T, 2d+1)`, the reference's latent states (with `stop="contact"`, the reference's
    encoding with its latent action set from the budget left, `b · s_start`: the state each
    latent step starts from); `action` `(T,)`, the reference's ambient action `s`; `budget`
    `(T,)`, the fraction of the energy budget left, `b = max(1 - W⁺/budget, 0)`; `spent`
    `(T,)`, the actuator's cumulative positive work `W⁺`. `forces[k]` is the force over the
    step that ends at sample `k` (`forces[0]` repeats the first). `work()` is the actuator's
    signed work `Σ f · Δq`; `reference_speed()` the reference's speed over each step.
    """

    times: Float[Array, " T"]
    positions: Float[Array, "T d"]
    velocities: Float[Array, "T d"]
    forces: Float[Array, "T d"]
    reference: Float[Array, "T d"]
    latents: Float[Array, "T D"]
    action: Float[Array, " T"]
    budget: Float[Array, " T"]
    spent: Float[Array, " T"]

    def work(self) -> float:
        """The actuator's signed work along the run: each step's force times its displacement.

        Exact for the simulation, whose force is constant over a step; the trapezoid of
        `gcf.metrics.work` would mix neighbouring steps' forces, and with stiff gains they
        differ."""
        f, q = np.asarray(self.forces), np.asarray(self.positions)
        return float(np.sum(f[1:] * np.diff(q, axis=0)))

    def reference_speed(self) -> np.ndarray:
        """`|q_ref(t_{k+1}) - q_ref(t_k)| / dt` for each of the `steps` steps, `(T-1,)`."""
        ref, times = np.asarray(self.reference), np.asarray(self.times)
        return np.linalg.norm(np.diff(ref, axis=0), axis=1) / np.diff(times)


@eqx.filter_jit
def _encode_mean(model, x):
    return model.encode_mean_normalised(x)


@eqx.filter_jit
def _track_jit(model, x0, steps, dt, load, drag, budget, stop, kp, kd):
    d = model.d
    decode = lambda z: jnp.mean(model.decode_normalised(z), axis=0)
    rate = model.config.latent_rate * dt
    z0 = model.encode_mean_normalised(x0)

    def left(spent):
        # The fraction of the budget left after spending `spent`.
        return jnp.ones_like(spent) if budget is None else jnp.maximum(1.0 - spent / budget, 0.0)

    # Each variant carries its reference `r` and `advance(r, spent)` returns the next one
    # with the reference's ambient state at the next sample and the latent state at this one.
    if stop == "contact":
        # The reference is the latent flow of H_C from x0's encoding with its action set from
        # the budget left at every step: b · s_start, s_start that of x0's encoding. The
        # latent action, because H_C stops where its own action vanishes and a trained map
        # need not send any ambient action there. The reference position takes each step's
        # decoded displacement: decoding the latent state itself would move the reference
        # sideways whenever the budget rewrites the action, since the map reads the action
        # into positions. Only the flow's step moves it.
        s_start = z0[2 * d]

        def with_budget(z, spent):
            return z.at[2 * d].set(left(spent) * s_start)

        def advance(r, spent):
            z, x = r
            z = with_budget(z, spent)
            # The budget, not the flow, says what the action is: the step's ṡ is dropped, or
            # its decoded effect on positions would pile up though the action never moves.
            z_next = latent_step(model.latent, z, rate).at[2 * d].set(z[2 * d])
            here, there = decode(z), decode(z_next)
            x_next = (x + (there - here)).at[2 * d].set(there[2 * d])
            return (z_next, x_next), x_next, z

        x_ref0 = x0
        r0 = (z0, x0)
    else:
        # The reference is the latent flow from x0's encoding. The proxy slows it by b²: with
        # b outside the contact manifold, the flow of b² H is H's flow with time slowed by b².
        def advance(r, spent):
            z, _ = r
            slow = left(spent) ** 2 if stop == "proxy" else 1.0
            z_next = latent_step(model.latent, z, slow * rate)
            x_next = decode(z_next)
            return (z_next, x_next), x_next, z

        x_ref0 = decode(z0)
        r0 = (z0, x_ref0)

    def body(carry, _):
        q, v, r, q_ref, spent = carry
        r_next, x_ref_next, z = advance(r, spent)
        q_ref_next = x_ref_next[:d]
        v_ref = (q_ref_next - q_ref) / dt
        f = kp * (q_ref_next - q) + kd * (v_ref - v)
        # Semi-implicit Euler of a unit mass (stable for stiff PD gains at small dt), the
        # load taken implicitly: the viscous term divides, and Coulomb drag shrinks the
        # velocity towards 0 and holds a mass at rest while |f| <= drag (static friction).
        # An explicit drag chatters around rest, and the chatter spends energy.
        v_free = v + dt * f
        speed = jnp.linalg.norm(v_free)
        v_new = v_free * jnp.maximum(1.0 - dt * drag / jnp.maximum(speed, 1e-30), 0.0) / (1.0 + dt * load)
        q_new = q + dt * v_new
        spent = spent + jnp.maximum(jnp.dot(f, q_new - q), 0.0)
        # The latent state is this sample's; the rest are the next sample's.
        out = (q_new, v_new, f, q_ref_next, x_ref_next[2 * d], spent, z)
        return (q_new, v_new, r_next, q_ref_next, spent), out

    zero = jnp.zeros((), x0.dtype)
    q0, v0 = x_ref0[:d], jnp.zeros((d,), x0.dtype)
    (_, _, r, _, spent_last), (qs, vs, fs, refs, actions, spent, zs) = jax.lax.scan(
        body, (q0, v0, r0, q0, zero), None, length=steps
    )
    first = lambda a, b: jnp.concatenate([a[None], b], axis=0)
    spent = first(zero, spent)
    # The last sample's latent state (with stop="contact", its action the budget left then).
    z_last = with_budget(r[0], spent_last) if stop == "contact" else r[0]
    return (
        first(q0, qs), first(v0, vs), first(fs[0], fs), first(q0, refs),
        jnp.concatenate([zs, z_last[None]], axis=0), first(x_ref0[2 * d], actions),
        left(spent), spent,
    )  # fmt: skip


def track(
    model: GCF,
    x0: ArrayLike,
    steps: Integer,
    *,
    stop: str | None = None,
    dt: Real = 0.0095,
    load: Real = 0.0,
    drag: Real = 0.0,
    budget: Real | None = 1.0,
    kp: Real = 400.0,
    kd: Real = 40.0,
) -> TrackResult:
    """Simulate a unit point mass tracking the GCF reference while the actuator's work
    spends an energy budget: the safe stop of paper Table 5, in normalised units.

    1. **Plant.** A unit mass `q̈ = f + f_load`, at rest at the reference's start, follows
       the reference `q_ref(t)` with the PD force `f = kp (q_ref - q) + kd (q̇_ref - q̇)`
       (`q̇_ref` by finite differences). The load resists motion:
       `f_load = -load · q̇ - drag · q̇/|q̇|` (viscous and constant drag; at rest the drag
       holds the mass while `|f| <= drag`). Semi-implicit Euler with step `dt`, the load
       taken implicitly; one `latent_step` of the reference per step, at latent time
       `model.config.latent_rate · dt`.
    2. **Energy budget.** The actuator's positive work `W⁺ = Σ max(f · Δq, 0)` (energy it
       spends; braking is not recovered) leaves the fraction `b = max(1 - W⁺/budget, 0)`.
    3. **Reference**, by `stop`:

        - `None`: the model's latent flow from `mean_n phi_n(x0)`, decoded with the ensemble
          mean, whatever it costs. With the damped latent `H_B` it runs to the goal.
        - `"contact"`: the safe stop with `H_C = (½|p|² + ½|q|² + s) s²`'s own contact
          flow, for a model trained with the safe latent (`latent="safe"`), with the action
          fed back from the measured energy. The reference runs the model's `H_C` flow from
          `mean_n phi_n(x0)`, and before every step its latent action is set from the budget
          left: `s = b · s_start`, `s_start` the latent action of `x0`'s encoding. The full
          budget is the action the model's flow starts from; a spent budget is `s = 0`,
          where every component of `H_C`'s field vanishes, so the reference stops there
          exactly. The reference position takes each step's decoded (ensemble-mean)
          displacement `mean_n phi_n^{-1}(z') - mean_n phi_n^{-1}(z)`.

          Why so: the budget goes into the latent action, not the ambient one, because
          `H_C` stops where its own action vanishes and a trained map need not send any
          ambient action there (`benchmarks/safe_stop.py` measures where the Leaf_2 model
          sends it); the displacement, not the decoding, because the map reads the latent
          action into positions, and rewriting it would move the reference sideways. The
          loop closes through the energy the plant spends, not through its state: a
          reference re-encoded from the mass's measured `(q, q̇)` only says "keep going"
          (the momentum is the measured velocity), its PD loop feeds the velocity back with
          gain `kp · dt` (unstable unloaded) and stalls under drag; and re-encoding the
          reference's own state with a rewritten ambient action sends an ensemble whose
          members disagree on the action off the data into steps that blow up.
        - `"proxy"`: a proxy of the safe stop, kept as a labelled variant: the model's
          latent flow slowed by `b²` (the budget in its own coordinate `b`, outside the
          contact manifold; the flow of `b² H` is `H`'s flow with time slowed by `b²`). It
          runs along the trained latent orbit, slows as the budget runs low and stops
          where it is spent. It is not `H_C`'s flow: that has an extra `-2 s H p` term
          in `ṗ`.

    Under load the actuator does more work per unit of path, so `H_B` completes the task
    with more work, and `H_C` (either variant) stops early once `budget` is spent.
    `benchmarks/safe_stop.py` measures it on LASA Leaf_2.

    **Arguments:**

    - `model`: a `GCF`; its latent flow is the reference.
    - `x0`: start `(2d+1,)`, normalised units (`dataset.states[i][0]`, or
      `gcf.canonical.start_state(..., units="normalised")`); with `stop="contact"` its
      encoding's latent action must be `> 0` (the full budget).
    - `steps`, `dt`: number and size (normalised time) of simulation steps.
    - `stop`: `None`, `"contact"` or `"proxy"` (above).
    - `load`, `drag`: viscous and constant resisting loads (`>= 0`).
    - `budget`: the actuator's positive work (normalised units) that the budget allows;
      `None` for no budget (`b = 1` throughout: what the task costs the variant without
      one; the proxy is then `stop=None`).
    - `kp`, `kd`: PD gains.

    **Returns:** a `TrackResult`; `.work()` is the actuator's signed work.

    ```python
    model = gcf.GCF(2, latent="safe", ensemble=2, num_flows=2, features=16, init_scale=1e-3,
                    key=jr.key(0))
    x0 = jnp.array([-0.45, 0.35, 0.0, 0.0, 1.0])
    loaded = gcf.control.track(model, x0, 1500, stop="contact", drag=1.0, budget=0.3)
    loaded.work(), loaded.positions[-1], loaded.reference_speed()[-1]
    ```
    """
    check_type("model", model, GCF, "gcf.GCF")
    steps = as_int("steps", steps)
    check_positive(dt=dt, kp=kp, kd=kd)
    check_nonnegative(load=load, drag=drag)
    check_choice("stop", stop, STOPS)
    if budget is not None:
        check_positive(budget=budget)
    x0 = check_vector(x0, "x0", 2 * model.d + 1)
    if stop == "contact":
        if model.latent.name != "safe":
            raise ValueError(
                "`stop='contact'` runs H_C's own flow: `model` must be trained with the safe "
                f"latent (latent='safe', gcf.hamiltonians.safe), got latent {model.latent.name!r}; "
                "use stop='proxy' to slow another latent by the budget."
            )
        s_start = float(_encode_mean(model, x0)[-1])
        if not s_start > 0:
            raise ValueError(
                f"`x0` must encode to a latent action s > 0 with `stop='contact'` (the full "
                f"budget is the start's latent action), got s = {s_start:.3g}; start from a "
                "state of the data (its action as the dataset's conversion gives it)."
            )
    # Loads, gains and budget are traced: a sweep over them shares one compilation.
    arr = lambda v: jnp.asarray(v, x0.dtype)
    qs, vs, fs, refs, zs, actions, bs, spent = _track_jit(
        model, x0, steps, float(dt), arr(load), arr(drag),
        None if budget is None else arr(budget), stop, arr(kp), arr(kd),
    )
    times = dt * jnp.arange(steps + 1, dtype=qs.dtype)
    return TrackResult(times, qs, vs, fs, refs, zs, actions, bs, spent)
