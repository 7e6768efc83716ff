"""The experiment drivers of `benchmarks/` (`ablations.py`, `handwriting.py`, `quantum.py`,
`gpu.sh`, `control_generalisation.py`, `export_speed.py`, `interpretability.py`, `ef_official.py`, `safe_stop.py`, `scalability.py`, `trials_speed.py`; `spring_mesh.py` in test_trials.py): their quick runs write their files, and their
ordering sentences say whether the paper's ordering holds; `control_speed.py`'s contrast of
the control on and off the data."""

import dataclasses
import json
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcf_jax.evaluate import CONTROL_FLOOR_QUANTILE

BENCH = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(BENCH))
    try:
        yield
    finally:
        sys.path.remove(str(BENCH))


@pytest.fixture(scope="module")
def ablations(bench):
    import ablations

    return ablations


@pytest.fixture(scope="module")
def handwriting(bench):
    import handwriting

    return handwriting


def test_ordering_says_whether_the_papers_holds(ablations):
    experiment = ablations.EXPERIMENTS["ensemble"]
    rows = lambda a, b: {
        "N = 5": {"variant": "N = 5", "convergence_ratio_control": a},
        "N = 1": {"variant": "N = 1", "convergence_ratio_control": b},
    }
    assert ablations.ordering(experiment, rows(0.8, 0.7)).endswith("(paper): holds.")
    assert "does not: ours is N = 1 > N = 5" in ablations.ordering(experiment, rows(0.6, 0.7))
    # Without a paper ordering, DTWD (lower is better) is ordered and nothing is claimed.
    dtwd = {"a": {"variant": "a", "dtwd_mean": 2.0}, "b": {"variant": "b", "dtwd_mean": 1.0}}
    sentence = ablations.ordering(ablations.EXPERIMENTS["networks"], dtwd)
    assert sentence.startswith("b < a") and "not given here" in sentence


def test_quick_ensemble_run_writes_both_files(ablations, tmp_path, capsys):
    # A row measured before with the same settings is kept; one of other settings is not.
    earlier = {"variant": "N = 5", "epochs": 4, "seeds": 1, "units": "mm", "train_seconds": 1.0}
    for key in ("dtwd_mean", "convergence_ratio", "convergence_ratio_control"):
        earlier.update({key: 0.5, f"{key}_std": 0.0})
    settings = {"experiment": "ensemble", "seeds": 1, "epochs": None, "quick": True}
    record = {"settings": settings, "results": {"lasa:Leaf_2": {"N = 5": earlier}}}
    (tmp_path / "ablation_ensemble.json").write_text(json.dumps(record))
    results = ablations.main(["ensemble", "--quick", "--out", str(tmp_path)])
    assert results["lasa:Leaf_2"] == {"N = 5": earlier}
    rows = results["damped_oscillator"]
    assert set(rows) == {"N = 5", "N = 1"}
    for row in rows.values():
        assert 0.0 <= row["convergence_ratio_control"] <= 1.0 and row["dtwd_mean"] > 0
    record = json.loads((tmp_path / "ablation_ensemble.json").read_text())
    assert record["results"]["damped_oscillator"]["N = 1"]["seeds"] == 1
    text = (tmp_path / "ablation_ensemble.md").read_text()
    assert "| damped_oscillator | N = 5 |" in text and "(paper):" in text
    assert "| lasa:Leaf_2 | N = 5 |" in text
    assert "`python benchmarks/ablations.py ensemble --datasets lasa:Leaf_2 damped_oscillator --quick`" in text
    record["settings"]["seeds"] = 2
    (tmp_path / "ablation_ensemble.json").write_text(json.dumps(record))
    assert ablations.earlier_rows(tmp_path, "ablation_ensemble", settings) == {}


def test_ablation_tables_name_the_run_that_measured_them(ablations):
    experiment = ablations.EXPERIMENTS["ensemble"]
    settings = {"seeds": 3, "epochs": None, "quick": False}
    both = {"lasa:Leaf_2": {}, "lasa:Snake": {}}
    assert ablations.command("ensemble", experiment, both, settings) == "ensemble"
    one = {"lasa:Leaf_2": {}}
    settings = {**settings, "seeds": 1, "epochs": 50}
    expected = "ensemble --datasets lasa:Leaf_2 --seeds 1 --epochs 50"
    assert ablations.command("ensemble", experiment, one, settings) == expected
    assert ablations.command("ensemble", experiment, one, {**settings, "batched": True}) == expected + " --batched"


def test_handwriting_orders_methods_against_the_paper(handwriting):
    row = lambda m, dtwd, ratio: {"method": m, "dtwd_mean": dtwd, "ratio": ratio}
    rows = {"gcf": row("gcf", 2.0, 0.7), "ef": row("ef", 1.0, 0.5), "ncds": row("ncds", 3.0, 0.9)}
    assert handwriting.ordering(rows, "dtwd_mean", lower_better=True) == "EF < GCF (paper, LASA): holds."
    assert handwriting.ordering(rows, "ratio", lower_better=False) == "NCDS > GCF > EF (paper, LASA): holds."
    rows["ef"]["ratio"] = 0.95
    assert "does not: ours is EF > NCDS > GCF" in handwriting.ordering(rows, "ratio", lower_better=False)


def test_quick_handwriting_run_writes_both_tables_and_the_figure(handwriting, tmp_path, capsys):
    argv = ["--quick", "--methods", "gcf", "ef", "--out", str(tmp_path), "--runs", str(tmp_path / "runs")]
    results = handwriting.main(argv)
    rows = results["lasa:Leaf_2"]
    assert set(rows) == {"gcf", "ef"} and len(rows["gcf"]["ratios"]) == 9
    for name in ("handwriting", "generalisation"):
        assert (tmp_path / f"{name}.md").read_text().count("| lasa:Leaf_2 |") == 1
        assert json.loads((tmp_path / f"{name}.json").read_text())["results"]["lasa:Leaf_2"]["ef"]["method"] == "ef"
    assert (tmp_path / "generalisation.png").stat().st_size > 0
    # The same runs again: measured, not retrained, to the same figures.
    assert "measuring the run already in" not in capsys.readouterr().out
    again = handwriting.main(argv)["lasa:Leaf_2"]
    assert capsys.readouterr().out.count("measuring the run already in") == 2
    assert again["ef"]["dtwd_mean"] == rows["ef"]["dtwd_mean"] and again["gcf"]["ratio"] == rows["gcf"]["ratio"]
    # One method redone: the other's row on the same dataset is kept, in the paper's order.
    one = handwriting.main([*argv[:2], "ef", *argv[4:]])["lasa:Leaf_2"]
    assert list(one) == ["gcf", "ef"] and one["gcf"] == json.loads(json.dumps(rows["gcf"]))
    assert "| GCF | EF |" in (tmp_path / "handwriting.md").read_text()


@pytest.fixture(scope="module")
def quantum(bench):
    import quantum

    return quantum


def test_trial_ordering_checks_the_papers_where_given(quantum):
    import _dtwd_trials

    experiment = quantum.EXPERIMENT
    rows = {m: {"method": m, "dtwd_mean": v} for m, v in [("gcf", 1.0), ("ef", 3.0), ("ncds", 2.0)]}
    assert _dtwd_trials.ordering(experiment, rows).startswith("GCF < NCDS < EF on quantum DTWD here;")
    given = dataclasses.replace(experiment, paper_dtwd={"gcf": 0.1, "ef": 0.2, "ncds": 0.3, "mlp": None})
    assert _dtwd_trials.ordering(given, rows) == (
        "GCF < EF < NCDS on quantum DTWD (paper): does not: ours is GCF < NCDS < EF."
    )
    rows["ef"]["dtwd_mean"] = 1.5
    assert _dtwd_trials.ordering(given, rows).endswith("(paper): holds.")


def test_quick_quantum_run_writes_both_files(quantum, tmp_path):
    rows = quantum.main(["--quick", "--methods", "ncds", "mlp", "--out", str(tmp_path)])
    assert list(rows) == ["ncds", "mlp"]
    for row in rows.values():
        assert row["trials"] == 2 and all(v > 0 for v in row["dtwd_per_trial"]), row
    record = json.loads((tmp_path / "quantum.json").read_text())
    assert record["settings"]["quick"] and set(record["results"]) == {"ncds", "mlp"}
    text = (tmp_path / "quantum.md").read_text()
    assert "| NCDS | 4 |" in text and "on quantum DTWD here" in text
    # One method again on the same trials: the other keeps its row, the table its order.
    again = quantum.main(["--quick", "--methods", "mlp", "--epochs", "4", "--out", str(tmp_path)])
    assert list(again) == ["mlp"]  # other epochs: other settings, so no earlier rows
    rows = quantum.main(["--quick", "--methods", "ncds", "--out", str(tmp_path)])
    assert list(rows) == ["ncds"]
    quantum.main(["--quick", "--methods", "ncds", "mlp", "--out", str(tmp_path)])
    kept = quantum.main(["--quick", "--methods", "ncds", "--out", str(tmp_path)])
    assert list(kept) == ["ncds", "mlp"] and kept["mlp"]["dtwd_per_trial"] == record["results"]["mlp"]["dtwd_per_trial"]


def test_gpu_script_runs_every_experiment_driver():
    run = lambda *args: subprocess.run(["bash", str(BENCH / "gpu.sh"), *args], capture_output=True, text=True)
    full = run("--dry-run")
    assert full.returncode == 0, full.stderr
    commands = full.stdout.splitlines()
    scripts = {line.split()[1] for line in commands}
    assert all((BENCH.parent / s).is_file() for s in scripts), scripts
    drivers = {
        "spring_mesh", "quantum", "handwriting", "fit_and_reach", "baselines", "ablations", "interpretability", "safe_stop",
        "scalability",
    }  # fmt: skip
    assert {pathlib.Path(s).stem for s in scripts} == drivers
    assert all(line.endswith("--out benchmarks/results") for line in commands)
    # A quick run writes elsewhere: it never overwrites the full results.
    quick = run("--dry-run", "--quick").stdout.splitlines()
    assert all(line.endswith("--quick") and "--out benchmarks/results " not in line for line in quick)
    bad = run("--nope")
    assert bad.returncode == 2 and "--nope" in bad.stderr


def test_latent_dtwd_scores_a_model(ablations):
    # The latent_weight ablation's score: it once passed a bound method of the model to
    # `jax.jit`, which hashes it, and failed on every model.
    import jax.random as jr

    import gcf_jax as gcf

    dataset = gcf.data.damped_oscillator(num_trajectories=2, duration=1.0, dt=0.1)
    model = gcf.GCF(1, key=jr.key(0), ensemble=2, num_flows=2, features=8)
    assert ablations.latent_dtwd(model, dataset) > 0


def test_export_speed_times_the_field_in_a_process_without_the_library(bench, tmp_path):
    import export_speed
    import jax.random as jr
    import numpy as np

    import gcf_jax as gcf

    model = gcf.GCF(2, ensemble=2, num_flows=2, features=8, key=jr.key(0))
    path = gcf.export_field(model, tmp_path / "skill.jaxexport")
    # The loader asserts that gcf_jax stayed out of its process; pinned where Linux allows.
    times = export_speed.call_times(path, np.zeros(5, np.float32), 3, pin=export_speed.can_pin())
    assert times.shape == (3,) and np.all(times > 0)


def test_quick_control_generalisation_scores_the_evaluated_controller(bench, tmp_path):
    import control_generalisation

    summary = control_generalisation.main(["--quick", "--out", str(tmp_path)])
    record = json.loads((tmp_path / "control_generalisation.json").read_text())
    assert (tmp_path / "control_violin.png").stat().st_size > 0
    # The controller `gcf evaluate` scores: the position's uncertainty above a quantile of it
    # on the data (`gcf.evaluate.CONTROL_FLOOR_QUANTILE`).
    assert record["config"]["uncertainty"] == "position" and record["config"]["sigma_floor"] > 0
    assert record["floor_quantile"] == CONTROL_FLOOR_QUANTILE["position"]
    for name in ("ensemble + control", "ensemble, no control", "single member + control"):
        # The damped oscillator is one-dimensional: a grid of 2 is two starts.
        assert len(record[name]["ratios"]) == 2 and 0.0 <= record[name]["mean"] <= 1.0
    assert summary["ensemble"] == 2


def test_quick_interpretability_run_recovers_a_hamiltonian(bench, tmp_path):
    import interpretability

    rows = interpretability.main(["--quick", "--out", str(tmp_path)])
    record = json.loads((tmp_path / "interpretability.json").read_text())
    assert record["settings"]["quick"] and set(record["results"]) == set(interpretability.TRAININGS)
    row = rows["gcf train defaults"]
    assert np.isfinite(row["reproductions"]["recovered"]["relative_rms_error"])
    assert row["demonstrations"]["states"] > 0
    assert "| recovered, members' mean" in (tmp_path / "interpretability.md").read_text()
    # The fit reads the terms back exactly from a Hamiltonian made of them.
    states = np.random.default_rng(0).normal(size=(50, 3))
    q, p, s = states.T
    fit = interpretability.fit_terms(2.0 * (0.5 * p**2 + 0.5 * q**2) + 0.3 * s - 0.1, states)
    np.testing.assert_allclose(list(fit.values()), [2.0, 0.3, -0.1], atol=1e-10)


def test_ef_official_feeds_the_official_loaders_targets(bench, tmp_path):
    import ef_official

    import gcf_jax as gcf

    dataset = gcf.data.damped_oscillator(num_trajectories=2, duration=1.0, dt=0.1)
    x, xd = ef_official.official_inputs(dataset)
    q, t = np.asarray(dataset.positions[0]), np.asarray(dataset.times[0])
    n = len(q)
    np.testing.assert_allclose(x[:n], q, rtol=1e-6)
    np.testing.assert_allclose(xd[: n - 1], np.diff(q, axis=0) / np.diff(t)[:, None], rtol=1e-5)
    assert np.all(xd[n - 1] == 0) and np.all(xd[-1] == 0)  # each demonstration's last sample
    with pytest.raises(SystemExit) as exit:  # not a clone of the official repository
        ef_official.main(["--official", str(tmp_path)])
    assert exit.value.code == 2


@pytest.fixture(scope="module")
def safe_stop(bench):
    import safe_stop

    return safe_stop


def test_safe_stop_ordering_reads_the_measured_rows(safe_stop):
    # Without a budget each variant would end `free` from the goal.
    row = lambda work, distance, at_rest, spent, free=0.01: {
        "positive_work": work, "final_distance": distance, "completes": distance < safe_stop.EPS,
        "reference_at_rest": at_rest, "stops_early": at_rest and distance >= safe_stop.EPS,
        "spent_over_budget": spent, "unbudgeted_final_distance": free,
    }  # fmt: skip
    rows = {
        "H_B unloaded": row(0.1, 0.01, True, 0.2), "H_B loaded": row(0.9, 0.01, True, 1.8),
        "H_C unloaded": row(0.2, 0.01, True, 0.4), "H_C loaded": row(0.4, 0.2, True, 0.8),
    }  # fmt: skip
    assert safe_stop.ordering(rows).endswith("where the unloaded one completes): holds.")
    rows["H_C loaded"] = row(0.6, 0.01, True, 1.2)
    sentence = safe_stop.ordering(rows)
    assert "does not: H_C loaded completes" in sentence
    assert "1.20 times its budget" in sentence
    rows["H_C unloaded"] = row(0.2, 0.15, True, 0.4)
    assert "H_C unloaded stops early too (0.150" in safe_stop.ordering(rows)
    # A model that does not reach the goal without a budget cannot show the ordering.
    rows["H_C unloaded"] = row(0.2, 0.12, True, 0.4, free=0.11)
    assert "the trained H_C ends 0.110 from it even without a budget" in safe_stop.ordering(rows)
    rows["H_B loaded"] = row(0.05, 0.3, False, 0.1)
    assert "completing within 0.02 only unloaded" in safe_stop.ordering(rows)
    # The rest time is where the mask holds from to the end.
    times = np.arange(5.0)
    assert safe_stop.first_time(times, [True, False, True, True, True]) == 2.0
    assert safe_stop.first_time(times, [True] * 5) == 0.0 and safe_stop.first_time(times, [True] * 4 + [False]) is None


def test_quick_safe_stop_run_writes_both_files(safe_stop, tmp_path):
    rows = safe_stop.main(["--quick", "--out", str(tmp_path)])
    variants = {label for label, _, _ in safe_stop.VARIANTS}
    assert set(rows) == {f"{v} {load}" for v in variants for load in ("unloaded", "loaded")}
    record = json.loads((tmp_path / "safe_stop.json").read_text())
    settings = record["settings"]
    assert settings["quick"] and set(settings["models"]) == {"damped", "safe"}
    assert settings["models"]["safe"]["model"]["latent"] == "safe"
    budgets = settings["budgets"]
    for b in budgets.values():
        assert b["cost_unloaded"] < b["budget"] < b["cost_loaded"]
    for name, row in rows.items():
        budget = budgets["H_C" if name.startswith("H_C ") and "proxy" not in name else "H_B"]["budget"]
        assert row["budget"] == budget and np.isfinite(row["work"]) and row["positive_work"] > 0, name
    # H_B runs on whatever it costs: the loaded run overdraws, the unloaded one does not.
    assert rows["H_B loaded"]["spent_over_budget"] > 1 > rows["H_B unloaded"]["spent_over_budget"]
    text = (tmp_path / "safe_stop.md").read_text()
    assert "| H_C | loaded |" in text and "| H_C proxy | unloaded |" in text
    assert "The paper's ordering" in text and ("holds." in text or "does not: " in text)
    # The safe model's own flow: where every stop of it can at most get to.
    own = settings["safe_own_flow"]
    assert own["latent_final_action"] < own["latent_start_action"] and 0 < own["latent_distance_left"] < 1
    assert "The safe model's own latent flow (`stop=None`, no budget) ends" in text


def test_quick_scalability_run_times_both_sweeps(bench, tmp_path):
    import scalability

    rows = scalability.main(["--quick", "--out", str(tmp_path)])
    assert set(rows) == {"maps K=1 n_f=8", "maps K=1 n_f=16", "dim d=2"}
    for row in rows.values():
        assert row["epoch_s"] > 0 and row["predict_s"] > 0 and row["field_s"] > 0
    assert rows["maps K=1 n_f=16"]["features"] == 16 and rows["dim d=2"]["dataset"] == "coupled_system:2"
    record = json.loads((tmp_path / "scalability.json").read_text())
    assert record["settings"]["quick"] and set(record["results"]) == set(rows)
    text = (tmp_path / "scalability.md").read_text()
    assert "| 1 | 16 |" in text and "not the paper's system" in text
    with pytest.raises(SystemExit):
        scalability.main(["--quick", "--dims", "3", "--out", str(tmp_path)])


def test_quick_trials_speed_run_times_every_way_of_running_trials(bench, tmp_path):
    import trials_speed

    rows = trials_speed.main(["--quick", "--out", str(tmp_path)])
    assert set(rows) == {"fit", "batched 1", "mapped 1", "batched 2", "mapped 2"}
    assert all(row["epoch_s"] > 0 for row in rows.values())
    text = (tmp_path / "trials_speed.md").read_text()
    assert "| `fit_trials`, mapped | 2 |" in text and "| `fit` | 1 |" in text


def test_fit_and_reach_gives_means_and_spreads_over_seeds(bench):
    import fit_and_reach
    from gcf_jax.recipes import configuration

    def row(dtwd, ratio, rho):
        return {
            "ensemble": 5, "units": "mm", "dtwd_mean": dtwd, "dtwd_std": 30.0, "convergence_ratio": ratio,
            "convergence_ratio_control": ratio, "grid_rollouts_finite": True, "train_seconds": 100.0,
            "rollout_uncertainty": {"on_data_median": 0.1, "off_data_median": 0.2, "sigma_floor": 9.0,
                                    "distance_spearman": rho},
        }  # fmt: skip

    one = row(200.0, 0.9, 0.1)
    assert fit_and_reach.over_seeds([one]) is one
    both = fit_and_reach.over_seeds([one, row(210.0, 0.8, 0.3)])
    assert both["dtwd_mean"] == 205.0 and both["dtwd_mean_std"] == 5.0
    assert np.isclose(both["convergence_ratio"], 0.85) and np.isclose(both["convergence_ratio_std"], 0.05)
    # Shared values stay as they are; nested measurements are averaged too.
    assert both["units"] == "mm" and both["ensemble"] == 5 and "train_seconds_std" not in both
    assert np.isclose(both["rollout_uncertainty"]["distance_spearman"], 0.2)
    assert [r["dtwd_mean"] for r in both["per_seed"]] == [200.0, 210.0]
    config = configuration("demo")
    text = fit_and_reach.markdown({"lasa:Leaf_2": {"ensemble": both, "single": both}}, config, seeds=2)
    assert "`python benchmarks/fit_and_reach.py --seeds 2 --datasets lasa:Leaf_2`" in text
    assert "mean over seeds 0–1" in text
    assert "| lasa:Leaf_2 | 205.0 ± 5.0 mm | 0.850 ± 0.050 |" in text
    text = fit_and_reach.markdown({"lasa:Leaf_2": {"ensemble": one, "single": one}}, config)
    assert "| lasa:Leaf_2 | 200.0 ± 30.0 mm | 0.900 | 0.900 |" in text and "--seeds" not in text
    # A run of every dataset is the bare command.
    text = fit_and_reach.markdown({spec: {"ensemble": one, "single": one} for spec in fit_and_reach.DATASETS}, config)
    assert "`python benchmarks/fit_and_reach.py`:" in text
    assert "seeds" not in fit_and_reach.run_settings(config) and fit_and_reach.run_settings(config, 3)["seeds"] == 3
    # The rows say which controller scored them: one with another bound is another run.
    from gcf_jax.evaluate import CONTROL_U_MAX, CONTROL_U_RELATIVE

    controller = fit_and_reach.run_settings(config)["controller"]
    assert controller["u_relative"] == CONTROL_U_RELATIVE and controller["u_max"] == CONTROL_U_MAX
    assert f"{CONTROL_U_RELATIVE:g}× the latent flow's speed" in text
    with pytest.raises(SystemExit):
        fit_and_reach.main(["--seeds", "0"])
    # Another floor is another controller: its rows, its settings and its command say so.
    assert controller["floor_quantile"] == fit_and_reach.DEFAULT_FLOOR_QUANTILE and "--floor-quantile" not in text
    assert fit_and_reach.run_settings(config, floor_quantile=0.9)["controller"]["floor_quantile"] == 0.9
    text_q = fit_and_reach.markdown({"lasa:Leaf_2": {"ensemble": one, "single": one}}, config, floor_quantile=0.9)
    assert "`python benchmarks/fit_and_reach.py --floor-quantile 0.9 --datasets lasa:Leaf_2`" in text_q
    assert "the floor at the 0.9 quantile of the data's σ_x" in text_q
    with pytest.raises(SystemExit):
        fit_and_reach.main(["--floor-quantile", "1.5", "--quick"])
    # Rows that record the ratio from the data's own starts show it beside the N = 1 model's.
    extra = {"convergence_ratio_data_starts": 0.75, "data_end_speed": 0.5}
    text = fit_and_reach.markdown({"lasa:Leaf_2": {"ensemble": {**one, **extra}, "single": {**one, **extra}}}, config)
    assert "| 0.750, 0.750 | 0.50 | — | 100 |" in text
    # And the split of the steps off the data at the rollouts' arrival: 0.9 on it, 0.04 before.
    extra["convergence_arrival"] = 0.04
    text = fit_and_reach.markdown({"lasa:Leaf_2": {"ensemble": {**one, **extra}, "single": {**one, **extra}}}, config)
    assert "| 0.750, 0.750 | 0.50 | 0.040 / 0.060 | 100 |" in text
    assert "Rows that give no distance were measured before it was recorded." in text
    # With where those after arriving are: their median distance and the share near the data's end.
    extra["off_data_after_arrival"] = {"distance_median": 0.027, "distance_p90": 0.05, "near_end_fraction": 0.1}
    text = fit_and_reach.markdown({"lasa:Leaf_2": {"ensemble": {**one, **extra}, "single": {**one, **extra}}}, config)
    assert "| 0.040 / 0.060 (at 0.027, 0.10 near the end) | 100 |" in text
    assert "measured before it was recorded" not in text


def test_fit_and_reach_measures_a_change_of_the_demo_configuration(bench, capsys):
    import fit_and_reach
    from gcf_jax.recipes import configuration

    assert fit_and_reach.setting("max_rise=10") == ("max_rise", 10)
    assert fit_and_reach.setting("decoders=all") == ("decoders", "all")
    assert fit_and_reach.setting("lr_final=null") == ("lr_final", None)
    demo = configuration("demo")
    # What the driver sets itself is not a change; a field that `--set` changed is.
    assert fit_and_reach.config_changes(dataclasses.replace(demo, epochs=4, chunk=2, progress=False)) == {}
    config = dataclasses.replace(demo, max_rise=20.0, decoders="all")
    assert fit_and_reach.config_changes(config) == {"decoders": "all", "max_rise": 20.0}
    row = {
        "ensemble": 5, "units": "mm", "dtwd_mean": 200.0, "dtwd_std": 30.0, "convergence_ratio": 0.9,
        "convergence_ratio_control": 0.9, "grid_rollouts_finite": True, "train_seconds": 100.0,
    }  # fmt: skip
    text = fit_and_reach.markdown({"lasa:Leaf_2": {"ensemble": row, "single": row}}, config)
    assert "`python benchmarks/fit_and_reach.py --set decoders=all --set max_rise=20.0 --datasets lasa:Leaf_2`" in text
    assert "defaults with `decoders=all`, `max_rise=20.0` on each dataset" in text
    assert fit_and_reach.run_settings(config)["config"]["max_rise"] == 20.0
    # Another number of epochs is part of the command that measured the rows.
    longer = dataclasses.replace(demo, epochs=demo.epochs + 350)
    text = fit_and_reach.markdown({"lasa:Leaf_2": {"ensemble": row, "single": row}}, longer, seeds=3)
    assert f"`python benchmarks/fit_and_reach.py --seeds 3 --epochs {demo.epochs + 350} --datasets lasa:Leaf_2`" in text
    for bad, match in [("max_rise", "FIELD=VALUE"), ("width=3", "FIELD=VALUE"), ("seed=1", "FIELD=VALUE"),
                       ("max_rise=0.5", "`max_rise`")]:  # fmt: skip
        with pytest.raises(SystemExit):
            fit_and_reach.main(["--set", bad, "--quick"])
        assert match in capsys.readouterr().err


def test_drivers_drop_the_compiled_programs_of_earlier_datasets(bench):
    import _runs

    f = jax.jit(lambda x: 2.0 * x)
    f(jnp.ones(3))
    assert f._cache_size() == 1
    _runs.release_compiled()
    assert f._cache_size() == 0


def test_fit_and_reach_judges_each_dataset_against_ef_official_or_port(bench):
    import fit_and_reach
    from gcf_jax.recipes import configuration

    def row(dtwd, ratio):
        return {"ensemble": 5, "units": "mm", "dtwd_mean": dtwd, "dtwd_std": 1.0, "convergence_ratio": ratio,
                "convergence_ratio_control": ratio, "train_seconds": 1.0}  # fmt: skip

    # Leaf_2 has the official figures (205.0 mm, 0.611): 225 mm is within 1.1 ×, 226 is not.
    assert fit_and_reach.ef_figures("lasa:Leaf_2", {}) == (205.0, 0.611, "official")
    inside = {"ensemble": row(225.0, 0.62), "single": row(225.0, 0.5)}
    assert fit_and_reach.against_ef({"lasa:Leaf_2": inside}).endswith("met on 1 of 1.")
    too_far = {"ensemble": row(226.0, 0.60), "single": row(226.0, 0.5)}
    verdict = fit_and_reach.against_ef({"lasa:Leaf_2": too_far})
    assert "met on 0 of 1; missed on lasa:Leaf_2 (DTWD 226.0 > 225.5, ratio 0.600 < 0.611)." in verdict
    # A shape without official figures is judged against the port's, marked as such; one
    # without either is not judged.
    port = {**inside, "ef_port": {"dtwd": 100.0, "convergence_ratio": 0.9, "train_seconds": 1.0}}
    assert fit_and_reach.ef_figures("lasa:Angle", port) == (100.0, 0.9, "port")
    results = {"lasa:Leaf_2": inside, "lasa:Angle": port, "lasa:Worm": inside, "lasa:Sine": {"skipped": "why"}}
    verdict = fit_and_reach.against_ef(results)
    assert "met on 1 of 2; missed on lasa:Angle (DTWD 225.0 > 110.0, ratio 0.620 < 0.900)." in verdict
    text = fit_and_reach.markdown(results, configuration("demo"))
    assert "| 100.0 mm, 0.900 (port) |" in text and "| 205.0 mm, 0.611 |" in text and verdict in text
    assert "--ef-port" in text and fit_and_reach.against_ef({"lasa:Worm": inside}) == ""
    # The command names a results folder other than the default, relative to the repository.
    elsewhere = fit_and_reach.ROOT / "benchmarks" / "results" / "other"
    text = fit_and_reach.markdown(results, configuration("demo"), out=elsewhere)
    assert "--ef-port --out benchmarks/results/other`" in text
    text = fit_and_reach.markdown(results, configuration("demo"), out=fit_and_reach.ROOT / "benchmarks" / "results")
    assert "--ef-port`" in text


def test_fit_and_reach_measures_a_run_it_finds_without_training_it(bench, tmp_path, monkeypatch, capsys):
    import fit_and_reach

    import gcf_jax as gcf

    monkeypatch.setattr(fit_and_reach, "DEMO_MODEL", dict(ensemble=2, num_flows=1, features=8))
    config = dataclasses.replace(gcf.recipes.configuration("demo", epochs=2), chunk=1, progress=False)
    args = dict(config=config, ensemble=2, root=None, seed=0)
    first = fit_and_reach.trained("damped_oscillator", tmp_path, **args)
    again = fit_and_reach.trained("damped_oscillator", tmp_path, **args)
    assert "measuring the run already in" in capsys.readouterr().out
    assert again[2]["loss"] == first[2]["loss"] and again[3] == pytest.approx(first[3])
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(first[0]), jax.tree.leaves(again[0])))
    # Another training is not this run: it is trained anew.
    other = fit_and_reach.trained("damped_oscillator", tmp_path, **{**args, "seed": 1})
    assert "measuring" not in capsys.readouterr().out and other[2]["loss"] != first[2]["loss"]
    # The data's end speed: each demonstration's last |p| over its largest (d = 1: |p|).
    speeds = [np.abs(np.asarray(x)[:, 1]) for x in first[1].states]
    assert fit_and_reach.end_speed(first[1]) == pytest.approx(np.median([v[-1] / v.max() for v in speeds]))


def test_control_contrast_reports_the_spread_of_the_control_on_the_data(bench, data):
    import jax.random as jr
    from control_speed import control_contrast

    import gcf_jax as gcf

    model = gcf.GCF(data.dim, key=jr.key(0), ensemble=2, num_flows=2, features=16)
    config = gcf.evaluate.control_config(model, data, horizon=4, iterations=1)
    contrast = control_contrast(model, data, config)
    assert contrast["off_data_starts"] > 0
    values = [contrast[k] for k in ("u_on_data", "u_on_data_median", "u_on_data_p90", "u_off_data")]
    assert np.all(np.isfinite(values)) and min(values) >= 0.0
    # Every planned control is within the bound, so its mean over a plan is too.
    assert contrast["u_on_data_median"] <= contrast["u_on_data_p90"] <= config.u_max + 1e-6
    assert contrast["u_ratio"] == pytest.approx(contrast["u_on_data"] / contrast["u_off_data"])
