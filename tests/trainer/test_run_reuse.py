"""The same training is trained once: within a study (two presets that are one scenario) and
across study directories (`--reuse DIR`), with the copy's result equal to the original's."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from mission import presets
from modn.cli import main
from trainer.studies import Study, Variant, run_study

TINY = ["--grid", "num_envs=4", "--grid", "batch_size=16", "--grid", "psi=2", "--grid", "buffer_size=2000",
        "--grid", "eps_decay=0.001", "--grid", "window=10"]


def sweep(out: Path, lrs: str, steps: str = "600", *extra: str) -> int:
    return main(["sweep", "--scenario", "tiny", "--grid", f"lr={lrs}", *TINY, "--seeds", "1", "--missions", "6",
                 "--steps", steps, "--no-progress", "--out", str(out), *extra])


def eval_of(out: Path, lr: str) -> dict:
    (run,) = [p.parent for p in out.glob(f"runs/lr_{lr}_*/seed0/eval.json")]
    doc = json.loads((run / "eval.json").read_text())
    doc.pop("wall_time_s", None)
    return doc


def attempts_of(out: Path, lr: str) -> list[dict]:
    (run,) = [p.parent for p in out.glob(f"runs/lr_{lr}_*/seed0/attempts.jsonl")]
    return [json.loads(line) for line in (run / "attempts.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_two_names_of_one_scenario_train_once(tmp_path):
    tiny = presets.get("tiny")
    study = Study("twins", "two names, one scenario",
                  (Variant("a", tiny.replace(name="tiny-a")), Variant("b", tiny.replace(name="tiny-b"))))
    lines = []
    doc = run_study(study, tmp_path, seeds=1, budget_s=None, eval_missions=5, progress=False, log=lines.append,
                    steps=300)
    trained = [line for line in lines if " 1/" in line]
    assert len(trained) == 1 and not any(" 2/" in line for line in lines)
    assert any("the same training as a seed 0, copied" in line for line in lines)
    a, b = (json.loads((tmp_path / "runs" / v / "seed0" / "eval.json").read_text()) for v in "ab")
    assert a == b and len(doc["rows"]) == 2
    copied = (tmp_path / "runs" / "b" / "seed0" / "attempts.jsonl").read_text().splitlines()
    assert json.loads(copied[-1])["event"] == "copied"

    # the copy holds the scenario under the other preset's name; running the study again keeps it
    # (a name does not decide a training) and trains nothing
    lines.clear()
    again = run_study(study, tmp_path, seeds=1, budget_s=None, eval_missions=5, progress=False, log=lines.append,
                      steps=300)
    assert not any(" 1/" in line for line in lines)
    assert [(r["success"], r["steps"]) for r in again["rows"]] == [(r["success"], r["steps"]) for r in doc["rows"]]


@pytest.mark.slow
def test_a_run_of_another_scenario_is_refused_before_training(tmp_path):
    tiny = presets.get("tiny")
    run_study(Study("one", "one", (Variant("a", tiny),)), tmp_path, seeds=1, budget_s=None, eval_missions=5,
              progress=False, log=lambda *_: None, steps=300)
    other = Study("one", "one", (Variant("a", tiny.replace(battery=tiny.battery * 2)),))
    with pytest.raises(Exception, match="holds a run of another scenario .differs in battery"):
        run_study(other, tmp_path, seeds=1, budget_s=None, eval_missions=5, progress=False, steps=300)


def second_study(tmp_path, capsys, lrs: str, steps: str) -> tuple[Path, Path, str]:
    """A study of lr 0.001 at 600 transitions, then another with --reuse of it; its output."""
    first, second = tmp_path / "first", tmp_path / "second"
    assert sweep(first, "0.001") == 0
    capsys.readouterr()
    assert sweep(second, lrs, steps, "--reuse", str(first)) == 0
    return first, second, capsys.readouterr().out


@pytest.mark.slow
def test_reuse_copies_equal_runs_of_another_study_and_trains_the_rest(tmp_path, capsys):
    first, second, out = second_study(tmp_path, capsys, "0.001,0.003", "600")
    assert out.count("copied") == 1 and " 1/1 " in out  # one copied, one trained
    assert eval_of(second, "0.001") == eval_of(first, "0.001")
    assert attempts_of(second, "0.001")[-1]["event"] == "copied"
    assert not any(a["event"] == "copied" for a in attempts_of(second, "0.003"))


@pytest.mark.slow
def test_reuse_needs_the_same_budget(tmp_path, capsys):
    _, _, out = second_study(tmp_path, capsys, "0.001", "700")
    assert "copied" not in out and " 1/1 " in out


def test_reuse_of_a_folder_that_is_no_study_is_a_one_line_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        sweep(tmp_path / "out", "0.001", "600", "--reuse", str(tmp_path / "nothing"))
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("modn sweep: error: --reuse") and "not a study directory" in err and "\n" not in err
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_the_reward_study_trains_k10_and_n5_once():
    from trainer.run import Budget
    from trainer.run_reuse import spec_key
    from trainer.studies import STUDIES, plan_runs

    specs = plan_runs(STUDIES["reward"], Path("/nonexistent"), 3, Budget(env_steps=60000), 500)
    by_key: dict[str, list[str]] = {}
    for s in specs:
        by_key.setdefault(spec_key(s), []).append(f"{s.variant} seed {s.seed}")
    twins = sorted(v for v in by_key.values() if len(v) > 1)
    assert len(specs) == 54 and len(by_key) == 48
    assert twins[0] == ["K=10 individual seed 0", "N=5 individual seed 0"]
    assert all(s.hyper.hidden == (64, 64) for s in specs)  # one profile (fast) across K and N


@pytest.mark.slow
def test_finished_only_gathers_what_finished_and_trains_nothing(tmp_path, capsys):
    out = tmp_path / "study"
    assert sweep(out, "0.001") == 0
    capsys.readouterr()
    assert sweep(out, "0.001,0.003", "800", "--seeds", "2", "--finished-only") == 0
    text = capsys.readouterr().out
    assert "not this study's budget" in text  # the kept run was trained for 600 transitions, not 800
    assert "] 1/" not in text  # no training line
    assert text.count("not finished, left out") == 3  # lr 0.001 seed 1, lr 0.003 seeds 0 and 1
    doc = json.loads((out / "results.json").read_text())
    assert [r["seeds"] for r in doc["rows"]] == [1] and doc["seeds"] == 2
    assert "(1 of 2 seeds; 600 collected transitions)" in (out / "results.md").read_text()
    assert not list(out.glob("runs/lr_0.003_*"))
    with pytest.raises(SystemExit) as exit_:
        sweep(tmp_path / "empty", "0.001", "600", "--finished-only")
    assert exit_.value.code == 2 and "no finished run" in capsys.readouterr().err
