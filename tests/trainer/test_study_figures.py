"""`modn figures`: the reproduction's figures from results.json alone."""
from __future__ import annotations

import json

import pytest

from modn.cli import main


def row(variant: str, reward: str, success: float, steps: float) -> dict:
    ms = lambda m: {"mean": m, "std": 0.1 * m, "values": [m]}  # noqa: E731
    return {"variant": variant, "reward_mode": reward, "success": ms(success), "steps": ms(steps),
            "random": {"success_rate": 0.8, "mean_steps": 300.0}, "planner": {"success_rate": 1.0, "mean_steps": 8.0}}


def results(tmp_path, study: str, rows: list[dict]):
    path = tmp_path / study / "results.json"
    path.parent.mkdir()
    path.write_text(json.dumps({"study": study, "title": study, "seeds": 3, "budget_s_per_run": None,
                                "env_steps_per_run": 60000, "eval_missions": 500, "rows": rows}))
    return path


def test_every_figure_the_results_support(tmp_path, capsys):
    density = results(tmp_path, "density", [row("K=2", "individual", 1.0, 9.0), row("K=4", "individual", 0.9, 20.0)])
    reward = results(tmp_path, "reward", [row(f"{x}={n} {m}", m, 1.0 if m == "individual" else 0.5, 10.0 * n)
                                          for x in "KN" for n in (5, 6) for m in ("individual", "shared")])
    assert main(["figures", str(density), str(reward.parent), "--out", str(tmp_path / "fig")]) == 0
    names = sorted(p.name for p in (tmp_path / "fig").iterdir())
    assert names == ["density-steps-vs-K.png", "density-variants.png", "reward-variants.png", "reward-vs-K.png",
                     "reward-vs-N.png"]
    assert all((tmp_path / "fig" / n).stat().st_size > 10_000 for n in names)
    assert capsys.readouterr().out.count("wrote ") == 5


def test_a_file_that_is_not_results_is_refused_before_drawing(tmp_path, capsys):
    good = results(tmp_path, "density", [row("K=2", "individual", 1.0, 9.0)])
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(SystemExit) as exc:
        main(["figures", str(good), str(tmp_path / "bad.json"), "--out", str(tmp_path / "fig")])
    assert exc.value.code == 2 and "not a study's results.json" in capsys.readouterr().err
    assert not (tmp_path / "fig").exists()


def test_claim_tables_give_the_paper_number_beside_modn_and_a_verdict(tmp_path, capsys):
    reward = results(tmp_path, "reward", [row("N=5 individual", "individual", 1.0, 10.0), row("N=5 shared", "shared", 0.4, 300.0),
                                          row("N=6 individual", "individual", 0.5, 90.0)])
    for r in json.loads(reward.read_text())["rows"]:
        assert "train_window_success" not in r
    doc = json.loads(reward.read_text())
    for r in doc["rows"]:
        r["train_window_success"] = {"mean": 0.9, "std": 0.0, "values": [0.9]}
    reward.write_text(json.dumps(doc))
    assert main(["figures", str(reward), "--out", str(tmp_path / "fig"), "--tables"]) == 0
    lines = {line.split(" | ")[0]: line for line in capsys.readouterr().out.splitlines() if line.startswith("| N=")}
    assert lines["| N=5 individual"].endswith("| met |") and "close to 100 %" in lines["| N=5 individual"]
    assert lines["| N=5 shared"].endswith("| shared below individual by 60 points |")
    assert lines["| N=6 individual"].endswith("| not met at this budget |") and "80 %, 300 steps" in lines["| N=6 individual"]


def test_solved_after_is_the_first_greedy_validation_at_95_percent(tmp_path, capsys):
    from trainer.metrics import COLUMNS
    from trainer.studies import _first_solved

    run = tmp_path / "run"
    run.mkdir()
    rows = [{"env_steps": 5000, "greedy_success_rate": 0.5}, {"env_steps": 7000},  # a window row: no validation
            {"env_steps": 10000, "greedy_success_rate": 0.96}, {"env_steps": 15000, "greedy_success_rate": 1.0}]
    lines = [",".join(COLUMNS)] + [",".join(str(r.get(c, "")) for c in COLUMNS) for r in rows]
    (run / "metrics.csv").write_text("\n".join(lines) + "\n")
    assert _first_solved(run) == 10000
    reward = results(tmp_path, "density", [{**row("K=2", "individual", 1.0, 9.0), "solved_at": [20000, None, 30000],
                                            "train_window_success": {"mean": 0.9, "std": 0.0, "values": [0.9]}}])
    assert main(["figures", str(reward), "--out", str(tmp_path / "fig"), "--tables"]) == 0
    assert "| 25000 ± 7071 (2 of 3 seeds; 1 never) |" in capsys.readouterr().out


def test_error_bars_stop_where_success_and_steps_end():
    from trainer.study_figures import spread_bars

    # seeds at 99, 40 and 100 %: mean 80 %, std 35 points; the bar must not pass 100 %
    means, (below, above) = spread_bars([{"mean": 0.797, "std": 0.346}, {"mean": 0.5, "std": 0.1}], "success", 100)
    assert means[0] + above[0] == pytest.approx(100.0) and means[0] - below[0] == pytest.approx(45.1)
    assert (below[1], above[1]) == (pytest.approx(10.0), pytest.approx(10.0))
    # steps 13, 400 and 8: mean 140, std 225; on a log axis the bar must stop at one step, not below 0
    means, (below, above) = spread_bars([{"mean": 140.7, "std": 225.1}], "steps", 1)
    assert means[0] - below[0] == pytest.approx(1.0) and above[0] == pytest.approx(225.1)
