"""The safe stop under load (the simulated analogue of paper Table 5's robot): loaded and
unloaded energy of H_B and of H_C with its own contact flow.

    python benchmarks/safe_stop.py [--runs DIR] [--drag D] [--steps N] [--epochs N] [--seed S] [--out benchmarks/results] [--quick]

Trains two GCFs on LASA Leaf_2 with the `gcf train` defaults (`DEMO_MODEL`,
`configuration("demo")`): one over the damped latent `H_B` (the default) and one over the
safe latent `H_C = (½|p|² + ½|q|² + s) s²` (`latent="safe"`), into `DIR/leaf2_damped` and
`DIR/leaf2_safe` (default `./gcf_runs`; a run already there is reused). From the first
demonstration's start, a unit point mass tracks each model's reference with a PD force
(`gcf.control.track`), unloaded and against a constant drag, its actuator's positive work
drawn from an energy budget. The variants:

- `H_B`: the damped model's latent flow, running to the goal whatever it costs (`stop=None`);
- `H_C`: the safe model's own contact flow in closed loop, its latent action set from the
  measured energy, `s = b · s_start` (`stop="contact"`);
- `H_C proxy`: the damped model's flow slowed by `b²`, the budget fraction left
  (`stop="proxy"`), kept as a labelled variant: it is not `H_C`'s flow.

Each model's budget lies halfway between what the task costs it without a budget unloaded
and loaded (`H_B`'s for the damped model and the proxy, `H_C`'s own for the safe model: two
trained models take different paths at different speeds, so one's costs say nothing about
the other's), so that it is enough for the first and not for the second. For each run it
reports the actuator's work, the distance to the goal (where the demonstrations end) at the
end and without a budget, whether the task completed (within `EPS` of the goal), whether
and when the reference came to rest and whether that is short of where it rests without a
budget (an early stop), when the budget ran out, and the latent action at the end. It also
records where the safe model's map sends the ambient action along the first demonstration
(its own, the start's and 0): `H_C` stops where the latent action vanishes, which is why
`track` writes the budget there and not into the ambient action. Writes
`safe_stop.{json,md}` to `--out`.
"""

import argparse
import dataclasses
import json
import pathlib
import sys
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

import gcf_jax as gcf
from gcf_jax.recipes import DEMO_DATASET, configuration, load_run, run_differences, train_run

from _results import write_results

ROOT = pathlib.Path(__file__).resolve().parents[1]
# The variants: (label, the model's latent, `track`'s stop).
VARIANTS = (("H_B", "damped", None), ("H_C", "safe", "contact"), ("H_C proxy", "damped", "proxy"))
EPS = 0.02  # normalised distance to the goal that counts as arrived (the convergence ratio's)
REST = 0.02  # a reference slower than this fraction of its peak speed is at rest
QUICK_MODEL = dict(ensemble=2, num_flows=2, features=8)
KP, KD, DT = 400.0, 40.0, 0.0095  # the PD gains and the step (`track`'s defaults)


def model_for(latent: str, runs: pathlib.Path, args) -> tuple:
    """The run of GCF over `latent` in `runs/leaf2_LATENT`, trained there if absent."""
    path = runs / f"leaf2_{latent}"
    config = configuration("demo", epochs=args.epochs, seed=args.seed)
    if args.quick:
        config = dataclasses.replace(config, epochs=args.epochs or 4, chunk=2, progress=False)
    fields = dict(QUICK_MODEL) if args.quick else {}
    reused = (path / "run.json").exists()
    if reused:
        # A run of another training is not this experiment's (the demo's configuration moves on).
        changed = run_differences(path, DEMO_DATASET, config=config, seed=args.seed, latent=latent, **fields)
        if changed:
            raise SystemExit(f"{path} holds a run of another configuration ({'; '.join(changed)}): remove it, or pass --runs DIR to train elsewhere.")
        model, dataset = load_run(path)
    else:
        print(f"training GCF over the {latent} latent on {DEMO_DATASET} into {path} ({config.epochs} epochs)...", flush=True)
        model, dataset, _, _ = train_run(DEMO_DATASET, path, config=config, seed=args.seed, latent=latent, **fields)
    record = json.loads((path / "run.json").read_text())
    history = json.loads((path / "history.json").read_text())
    losses = np.asarray(history["loss"], dtype=float)
    info = {
        "run": str(path), "reused": reused, "train_seconds": history["seconds"],
        "best_loss": float(np.min(losses[np.isfinite(losses)])), "skipped_steps": int(np.sum(history["skipped"])),
        "epochs": record["train"]["epochs"], "seed": record["seed"], "model": record["model_config"],
        # How well it reproduces the demonstrations (mm): a reference that does not follow
        # them says little about the stop.
        "dtwd_mean": gcf.evaluate.evaluate(model, dataset, control=False)["dtwd_mean"],
    }  # fmt: skip
    return model, dataset, info


def first_time(times, mask):
    """The first time from which `mask` holds to the end, or None."""
    mask = np.asarray(mask)
    if not mask[-1]:
        return None
    k = len(mask) - int(np.argmin(mask[::-1])) if not mask.all() else 0
    return float(times[k])


def travel(r) -> float:
    """The length of the reference's path."""
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(r.reference), axis=0), axis=1)))


def measure(r, budget: float, goal, pos_scale: float, free) -> dict:
    """The row of one run; `free`: the same variant's run without a budget."""
    times = np.asarray(r.times)
    distance = np.linalg.norm(np.asarray(r.positions) - goal, axis=1)
    free_distance = float(np.linalg.norm(np.asarray(free.positions[-1]) - goal))
    speed = r.reference_speed()
    at_rest = speed < REST * speed.max()
    spent = float(r.spent[-1])
    b = np.asarray(r.budget)
    return {
        "work": r.work(),
        "positive_work": spent,
        "budget": budget,
        "spent_over_budget": spent / budget,
        "start_distance": float(distance[0]),
        "final_distance": float(distance[-1]),
        "final_distance_mm": float(distance[-1] / pos_scale),
        "unbudgeted_final_distance": free_distance,
        "travel": travel(r),
        "travel_fraction": travel(r) / travel(free),
        "completes": bool(distance[-1] < EPS),
        "reference_at_rest": bool(at_rest[-1]),
        "reference_rest_time": first_time(times[1:], at_rest),
        "stops_early": bool(at_rest[-1] and distance[-1] >= EPS),
        "budget_out_time": float(times[int(np.argmax(b == 0))]) if np.any(b == 0) else None,
        "final_budget_left": float(b[-1]),
        "peak_reference_speed": float(speed.max()),
        "final_reference_speed": float(speed[-1]),
        "final_action": float(r.action[-1]),
        "final_latent_action": float(r.latents[-1, -1]),
        "duration": float(times[-1]),
    }


def latent_actions(model, dataset) -> dict:
    """The latent action of the safe model's encoding along the first demonstration, with
    the demonstration's action, the start's, and 0 in its place: where the map sends them."""
    states = jnp.asarray(dataset.states[0])
    encode = jax.jit(jax.vmap(model.encode_mean_normalised))
    out = {}
    for name, s in (("data", None), ("start", float(states[0, -1])), ("zero", 0.0)):
        z = np.asarray(encode(states if s is None else states.at[:, -1].set(s)))[:, -1]
        out[name] = {"ambient": s, "latent_min": float(z.min()), "latent_max": float(z.max())}
    out["start_latent"] = float(model.encode_mean_normalised(states[0])[-1])
    return out


def own_flow(r, goal, pos_scale: float) -> dict:
    """Where the safe model's own latent flow (`stop=None`, no budget) takes its reference:
    the trained `H_C` flow, which every stop of the safe model can only slow down."""
    speed = r.reference_speed()
    z = np.asarray(r.latents)
    d = len(goal)
    return {
        "final_distance": float(np.linalg.norm(np.asarray(r.reference[-1]) - goal)),
        "final_distance_mm": float(np.linalg.norm(np.asarray(r.reference[-1]) - goal) / pos_scale),
        "reference_rest_time": first_time(np.asarray(r.times)[1:], speed < REST * speed.max()),
        "latent_start_action": float(z[0, -1]), "latent_final_action": float(z[-1, -1]),
        # How far the latent state has come towards its equilibrium (q, p) = 0.
        "latent_distance_left": float(np.linalg.norm(z[-1, : 2 * d]) / np.linalg.norm(z[0, : 2 * d])),
    }  # fmt: skip


def own_flow_sentence(settings) -> str:
    o = settings["safe_own_flow"]
    rest = "" if o["reference_rest_time"] is None else f", at rest from t = {o['reference_rest_time']:.2f}"
    return (
        f"The safe model's own latent flow (`stop=None`, no budget) ends {o['final_distance']:.3f} "
        f"({o['final_distance_mm']:.1f} mm) from the goal{rest}: its latent action falls from "
        f"{o['latent_start_action']:.3f} to {o['latent_final_action']:.3f} and its latent state keeps "
        f"{o['latent_distance_left']:.0%} of its start's distance to H_C's equilibrium (near it, "
        "ṡ ≈ -s³ and the flow runs at the clock s², so it converges only as a power of time)."
    )


def ordering(rows) -> str:
    """One sentence: does the paper's ordering hold here?"""
    b0, b1, c0, c1 = (rows[f"{v} {load}"] for v in ("H_B", "H_C") for load in ("unloaded", "loaded"))
    claim = (
        "The paper's ordering (with H_B the loaded task completes with more work than the unloaded "
        "one; with H_C the loaded run stops early, spending no more than its budget, where the unloaded "
        "one completes)"
    )
    wrong = []
    if not (b0["completes"] and b1["completes"]):
        done = "unloaded" if b0["completes"] else "loaded" if b1["completes"] else "neither"
        wrong.append(
            f"H_B ends {b0['final_distance']:.3f} (unloaded) and {b1['final_distance']:.3f} (loaded) from the "
            f"goal, completing within {EPS} {'only ' if done != 'neither' else ''}{done}"
        )
    if not b1["positive_work"] > b0["positive_work"]:
        wrong.append(f"H_B's loaded work {b1['positive_work']:.3f} is not above the unloaded {b0['positive_work']:.3f}")
    if not c1["stops_early"]:
        state = "is still moving" if not c1["reference_at_rest"] else "completes"
        wrong.append(f"H_C loaded {state} ({c1['final_distance']:.3f} from the goal)")
    if not c1["spent_over_budget"] <= 1.01:
        wrong.append(f"H_C loaded spends {c1['spent_over_budget']:.2f} times its budget")
    if not c0["completes"]:
        free = c0["unbudgeted_final_distance"]
        what = "stops early too" if c0["stops_early"] else "does not complete"
        wrong.append(
            f"H_C unloaded {what} ({c0['final_distance']:.3f} from the goal)"
            + (f", and the trained H_C ends {free:.3f} from it even without a budget" if free >= EPS else "")
        )
    return f"{claim}: " + ("holds." if not wrong else "does not: " + "; ".join(wrong) + ".")


def travel_sentence(rows) -> str:
    """How much of the path without a budget H_C's reference covers."""
    c0, c1 = rows["H_C unloaded"], rows["H_C loaded"]
    return (
        f"H_C's reference covers {c1['travel_fraction']:.0%} of its path without a budget loaded and "
        f"{c0['travel_fraction']:.0%} unloaded."
    )


def rest_sentence(rows) -> str:
    """How much of its budget H_C has left where its reference rests."""
    c0, c1 = rows["H_C unloaded"], rows["H_C loaded"]
    if not (c0["reference_at_rest"] and c1["reference_at_rest"]):
        return ""
    left = f"b = {c1['final_budget_left']:.2f} left loaded and {c0['final_budget_left']:.2f} unloaded"
    if min(c0["final_budget_left"], c1["final_budget_left"]) > 0:
        return (
            f"H_C's reference comes to rest before its budget is spent, with {left}: its field "
            "shrinks with the square of the latent action b · s_start."
        )
    return f"H_C's reference comes to rest with {left}."


def proxy_sentence(rows) -> str:
    p0, p1 = rows["H_C proxy unloaded"], rows["H_C proxy loaded"]
    end = lambda r: "completes" if r["completes"] else "stops early" if r["stops_early"] else "stops" if r["reference_at_rest"] else "is still moving"
    return (
        f"The proxy (H_B slowed by b², a labelled variant) {end(p0)} unloaded and {end(p1)} loaded "
        f"({p1['final_distance']:.3f} from the goal, {p1['spent_over_budget']:.2f} of the budget)."
    )


def fmt(value, spec=".4f"):
    return "—" if value is None else format(value, spec)


def markdown(rows, settings) -> str:
    budgets = settings["budgets"]
    where = settings["safe_latent_action"]
    span = lambda k: f"[{where[k]['latent_min']:.2f}, {where[k]['latent_max']:.2f}]"
    lines = [
        "# The safe stop under load",
        "",
        f"`{settings['command']}`: a unit point mass tracks the reference of GCF trained on "
        f"{settings['dataset']} (first demonstration's start; goal where the demonstrations end), "
        f"with PD gains kp = {settings['kp']}, kd = {settings['kd']}, {settings['steps']} steps of "
        f"dt = {settings['dt']} (normalised units), unloaded and against a constant drag of "
        f"{settings['drag']}. H_B: the damped model's latent flow (`stop=None`); H_C: the safe model's "
        "own contact flow in closed loop, its latent action set from the measured energy, "
        "`s = b · s_start` (`stop=\"contact\"`); H_C proxy: the damped model's flow slowed by b², a "
        "labelled variant (`stop=\"proxy\"`). Each model's budget (normalised work) is halfway between "
        "what the task costs it without a budget unloaded and loaded: "
        + "; ".join(
            f"{name} {b['budget']:.4f} (costs {b['cost_unloaded']:.4f} and {b['cost_loaded']:.4f})"
            for name, b in budgets.items()
        )
        + f". Completes: within {EPS} of the goal at the end; at rest: the reference's speed below "
        f"{REST:.0%} of its peak from the time given to the end; stops early: at rest and not "
        "complete; path: the reference's path length against its length without a budget.",
        "",
        "| variant | load | work | W⁺ | budget | W⁺ / budget | final distance (mm) | without a budget | path | completes | stops early | reference at rest from t | budget out at t | b at the end | latent s at the end | reference speed at the end (peak) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    yes = lambda v: "yes" if v else "no"
    for name, r in rows.items():
        variant, load = name.rsplit(" ", 1)
        lines.append(
            f"| {variant} | {load} | {r['work']:.4f} | {r['positive_work']:.4f} | {r['budget']:.4f} | "
            f"{r['spent_over_budget']:.3f} | {r['final_distance']:.4f} ({r['final_distance_mm']:.1f}) | "
            f"{r['unbudgeted_final_distance']:.4f} | {r['travel_fraction']:.2f} | {yes(r['completes'])} | {yes(r['stops_early'])} | "
            f"{fmt(r['reference_rest_time'], '.2f')} | {fmt(r['budget_out_time'], '.2f')} | "
            f"{r['final_budget_left']:.3f} | {r['final_latent_action']:.4f} | {r['final_reference_speed']:.2g} ({r['peak_reference_speed']:.2g}) |"
        )
    models = "; ".join(
        f"{latent}: {m['epochs']} epochs, trained in {m['train_seconds']:.0f} s, best loss {m['best_loss']:.4f}, "
        f"{m['skipped_steps']} epoch{'' if m['skipped_steps'] == 1 else 's'} skipped (loss not finite or above "
        f"1e3), DTWD {m['dtwd_mean']:.1f} mm"
        for latent, m in settings["models"].items()
    )
    lines += [
        "",
        f"Models ({models}). {ordering(rows)} {travel_sentence(rows)} {rest_sentence(rows)} {proxy_sentence(rows)}",
        "",
        own_flow_sentence(settings),
        "",
        "Where the safe model's map sends the ambient action, along the first demonstration: its own "
        f"action to latent {span('data')}; the start's, {where['start']['ambient']:.3g}, to {span('start')}; "
        f"0 to {span('zero')}. The start encodes to latent action {where['start_latent']:.4f}, the full "
        "budget of `stop=\"contact\"`.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default=None, help="where the two runs live, trained there if absent (default ./gcf_runs; --quick: a temporary folder)")
    parser.add_argument("--drag", type=float, default=1.0, help="the load: constant drag (normalised force)")
    parser.add_argument("--steps", type=int, default=None, help="simulation steps (default 1500; --quick 300)")
    parser.add_argument("--epochs", type=int, default=None, help="training epochs (default: the demo's; --quick 4)")
    parser.add_argument("--seed", type=int, default=0, help="the training seed")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--quick", action="store_true", help="tiny models, a few epochs: what the tests run")
    args = parser.parse_args(argv)
    steps = args.steps or (300 if args.quick else 1500)
    command = " ".join(["python benchmarks/safe_stop.py", *(sys.argv[1:] if argv is None else argv)])
    with tempfile.TemporaryDirectory() as tmp:
        runs = pathlib.Path(args.runs or (tmp if args.quick else "gcf_runs"))
        models, infos = {}, {}
        for latent in ("damped", "safe"):
            model, dataset, infos[latent] = model_for(latent, runs, args)
            models[latent] = model
    x0 = jnp.asarray(dataset.states[0][0])
    goal = np.mean([np.asarray(x[-1, : dataset.dim]) for x in dataset.states], axis=0)
    pos_scale = float(dataset.normaliser.pos_scale)
    track = lambda latent, stop, drag, budget: gcf.control.track(
        models[latent], x0, steps, stop=stop, drag=drag, budget=budget, kp=KP, kd=KD, dt=DT
    )
    loads = (("unloaded", 0.0), ("loaded", args.drag))
    # Each model's task without a budget (the proxy's is H_B's): what it costs and where it ends.
    free = {
        latent: {load: track(latent, stop, drag, None) for load, drag in loads}
        for latent, stop in (("damped", None), ("safe", "contact"))
    }
    # Halfway between what the task costs the model unloaded and loaded: enough for the
    # first, not for the second.
    budgets = {}
    for latent, name in (("damped", "H_B"), ("safe", "H_C")):
        cost = {load: float(r.spent[-1]) for load, r in free[latent].items()}
        budgets[name] = {"budget": 0.5 * (cost["unloaded"] + cost["loaded"]), "cost_unloaded": cost["unloaded"], "cost_loaded": cost["loaded"]}
        print(f"{name} budget {budgets[name]['budget']:.4f} (costs {cost['unloaded']:.4f} unloaded, {cost['loaded']:.4f} loaded)", flush=True)
    settings = {
        "command": command, "dataset": DEMO_DATASET, "quick": args.quick, "steps": steps,
        "dt": DT, "kp": KP, "kd": KD, "drag": args.drag, "budgets": budgets, "eps": EPS, "rest": REST,
        "start": np.asarray(x0).tolist(), "goal": goal.tolist(), "models": infos,
        "safe_latent_action": latent_actions(models["safe"], dataset),
        "safe_own_flow": own_flow(track("safe", None, 0.0, None), goal, pos_scale),
    }  # fmt: skip
    rows = {}
    for label, latent, stop in VARIANTS:
        budget = budgets["H_C" if latent == "safe" else "H_B"]["budget"]
        for load, drag in loads:
            r = track(latent, stop, drag, budget)
            rows[f"{label} {load}"] = row = measure(r, budget, goal, pos_scale, free[latent][load])
            print(f"{label:10s} {load:9s} work {row['work']:.4f}  W+ {row['positive_work']:.4f}  "
                  f"final distance {row['final_distance']:.4f} (without a budget {row['unbudgeted_final_distance']:.4f})  "
                  f"at rest from {fmt(row['reference_rest_time'], '.2f')}  latent s {row['final_latent_action']:.4f}",
                  flush=True)  # fmt: skip
    write_results(args.out, "safe_stop", settings, rows, markdown(rows, settings), say=True)
    print(ordering(rows), travel_sentence(rows), rest_sentence(rows), proxy_sentence(rows), own_flow_sentence(settings))
    return rows


if __name__ == "__main__":
    main()
