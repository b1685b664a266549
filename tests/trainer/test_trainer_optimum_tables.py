"""The results tables show the optimum (or the bound) beside the learned policy and the planner."""
from mission import presets
from modn.commands.train import format_eval
from trainer.evaluate import baseline_reports
from trainer.studies import results_markdown


def _rep(steps):
    return {"policy": "x", "missions": 20, "success_rate": 1.0, "mean_steps": steps, "median_steps": steps,
            "mean_energy_used": 30.0}


def test_baseline_reports_carry_optimum_where_solvable_and_bound_always():
    small = baseline_reports(presets.get("paper-random"), 20)
    assert {"random", "planner", "rollout", "optimal", "bound"} == set(small)
    assert small["bound"]["mean_steps"] <= small["optimal"]["mean_steps"] <= small["rollout"]["mean_steps"] \
        <= small["planner"]["mean_steps"]
    large = baseline_reports(presets.get("grid-6"), 5)
    assert "optimal" not in large and large["bound"]["mean_steps"] <= large["planner"]["mean_steps"]


def test_format_eval_shows_ratios_to_planner_and_optimum():
    ev = {**_rep(8.0), "scenario": "paper-random", "baselines": {"random": _rep(300.0), "planner": _rep(7.7),
                                                                 "optimal": _rep(7.0), "bound": _rep(6.2)}}
    text = format_eval(ev)
    assert "optimum (proven)" in text and "lower bound" in text
    assert "1.039x the planner" in text and "1.143x the optimum" in text


def test_results_markdown_has_an_optimum_column():
    row = {"variant": "v", "reward_mode": "individual", "claim": "-",
           **{k: {"mean": 1.0, "std": 0.0} for k in ("success", "train_window_success")},
           "steps": {"mean": 9.0, "std": 0.5},
           "random": {"success_rate": 0.8, "mean_steps": 300.0}, "planner": {"success_rate": 1.0, "mean_steps": 7.7}}
    doc = {"title": "t", "eval_missions": 10, "seeds": 1, "budget_s_per_run": 60, "rows": [
        {**row, "optimum": {"kind": "optimal", "mean_steps": 7.02}},
        {**row, "optimum": {"kind": "bound", "mean_steps": 8.15}},
        row]}  # a row written before the optimum existed
    md = results_markdown(doc)
    assert "optimum steps" in md and "| 7.02 |" in md and "| >= 8.15 |" in md and "| - |" in md


def test_format_eval_shows_the_loop_guard_and_the_networks_alone():
    ev = {**_rep(8.0), "handovers": 3, "networks_alone": {**_rep(11.4), "success_rate": 0.99},
          "scenario": "paper-random", "baselines": {"random": _rep(300.0), "planner": _rep(7.7)}}
    text = format_eval(ev)
    assert "loop guard: as flown" in text and "loop guard: 3 of 20 missions" in text
    alone = next(line for line in text.splitlines() if "networks alone" in line)
    assert "99.0 %" in alone and "11.40" in alone


def test_a_study_row_measures_the_networks_alone_not_the_loop_guards_rescue():
    """Claim 3 asks whether a reward makes the learner collapse: a study row reads the networks'
    own result, even where the loop guard's planner finished every mission as flown."""
    from trainer.studies import Variant, _row

    base = {"baselines": {"random": _rep(300.0), "planner": _rep(7.7), "bound": _rep(6.2)}, "wall_time_s": 60.0}
    collapsed = {**_rep(9.5), **base, "handovers": 20, "networks_alone": {**_rep(600.0), "success_rate": 0.0}}
    before_the_guard = {**_rep(8.0), **base}
    v = Variant("v", presets.get("paper-random"))
    row = _row(v, [collapsed, before_the_guard], [0.5, 0.5], [None, None])
    assert row["success"]["mean"] == 0.5 and row["steps"]["mean"] == 304.0
