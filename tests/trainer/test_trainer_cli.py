"""Tiny-budget smoke tests of modn train / evaluate / plot / reproduce, and bad flags."""
from __future__ import annotations

import json

import pytest

from modn.cli import main

FAST = ["--no-progress", "--num-envs", "4", "--batch-size", "16", "--psi", "2", "--buffer-size", "2000",
        "--eval-missions", "8", "--final-eval-missions", "8", "--window", "5"]


@pytest.mark.slow
def test_train_evaluate_plot_smoke(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--scenario", "tiny", "--reward", "shared", "--episodes", "10", "--out", str(run), *FAST]) == 0
    out = capsys.readouterr().out
    assert "planner" in out and "random" in out
    config = json.loads((run / "config.json").read_text())
    assert config["scenario"]["reward_mode"] == "shared"  # --reward goes through the scenario
    ev = json.loads((run / "eval.json").read_text())
    assert ev["reward_mode"] == "shared" and ev["episodes"] >= 10

    assert main(["evaluate", str(run), "--missions", "5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["missions"] == 5 and set(doc["baselines"]) == {"random", "planner", "rollout", "optimal", "bound"}

    other = tmp_path / "other"
    assert main(["train", "--scenario", "tiny", "--time-budget", "1", "--out", str(other), *FAST]) == 0
    png = tmp_path / "curves.png"
    assert main(["plot", str(run), str(other), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # resume to a larger budget continues the same run
    assert main(["train", "--out", str(run), "--resume", "--episodes", "20", "--no-progress", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episodes"] >= 20


def test_reproduce_quick_smoke(tmp_path, capsys):
    out = tmp_path / "study"
    args = ["reproduce", "length-location", "--quick", "--budget", "1", "--missions", "5", "--no-progress",
            "--only", "paper-fixed", "--out", str(out)]
    assert main(args) == 0
    doc = json.loads((out / "results.json").read_text())
    row = doc["rows"][0]
    assert row["variant"] == "paper-fixed" and row["planner"]["mean_steps"] == 8.0
    assert "paper's claim" in (out / "results.md").read_text()
    assert (out / "length-location-all.png").is_file()
    assert main(args) == 0  # a second call reuses the finished run
    assert "reusing" in capsys.readouterr().out
    # the same directory with another scenario must not pass the old run off as the new one
    with pytest.raises(SystemExit) as exc:
        main(args + ["--set", "reach_features=true"])
    assert exc.value.code == 2 and "differs in reach_features" in capsys.readouterr().err
    assert json.loads((out / "results.json").read_text()) == doc


def test_reproduce_applies_scenario_changes_to_every_variant(tmp_path):
    out = tmp_path / "study"
    assert main(["reproduce", "length-location", "--quick", "--budget", "1", "--missions", "5", "--no-progress",
                 "--only", "paper-random", "--set", "reach_features=true", "--out", str(out)]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["scenario_changes"] == ["reach_features=true"]
    config = json.loads((out / "runs" / "paper-random" / "seed0" / "config.json").read_text())
    assert config["scenario"]["reach_features"] is True
    assert "reach_features=true" in (out / "results.md").read_text()


@pytest.mark.parametrize("argv, message", [
    (["train", "--scenario", "tiny", "--out", "X", "--gamma", "2"], "gamma"),
    (["train", "--scenario", "tiny", "--out", "X", "--hidden", "64,x"], "comma-separated"),
    (["train", "--scenario", "tiny", "--out", "X", "--episodes", "0"], "--episodes"),
    (["train", "--scenario", "nowhere", "--out", "X", "--episodes", "1"], "unknown scenario"),
    (["train", "--scenario", "tiny", "--out", "X", "--reward", "team"], "invalid choice"),
    (["train", "--scenario", "tiny", "--out", "X", "--stop-success", "1"], "stop-success"),
    (["evaluate", "NO_SUCH_RUN"], "does not exist"),
    (["reproduce", "grid", "--only", "N=9", "--out", "X"], "unknown variant"),
    (["plot", "NO_SUCH_RUN", "--out", "x.png"], "not a training run"),
])
def test_bad_flags_are_rejected_with_a_clear_message(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "X" / "checkpoints").exists()  # nothing half-written


def test_resume_with_changed_hyperparameter_is_refused(tmp_path, capsys):
    run = tmp_path / "r"
    assert main(["train", "--scenario", "tiny", "--episodes", "3", "--out", str(run), *FAST]) == 0
    with pytest.raises(SystemExit):
        main(["train", "--out", str(run), "--resume", "--episodes", "5", "--lr", "0.01", "--no-progress"])
    assert "keeps its training hyperparameters" in capsys.readouterr().err


def test_bf16_training_with_reach_features_runs_end_to_end_and_exports(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--scenario", "tiny", "--set", "reach_features=true", "--precision", "bf16",
                 "--episodes", "10", "--out", str(run), *FAST]) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["hyper"]["precision"] == "bf16" and config["scenario"]["reach_features"] is True
    assert main(["export", str(run), "--out", str(tmp_path / "bundle")]) == 0
    manifest = json.loads((tmp_path / "bundle" / "manifest.json").read_text())
    assert manifest["encoder"]["layout"][-1]["name"] == "reach" and manifest["parity"]["passed"]


def test_a_config_from_before_the_precision_field_reads_as_fp32():
    from trainer.hyper import PROFILES, Hyper
    old = PROFILES["fast"].to_dict()
    del old["precision"]
    assert Hyper.from_dict(old).precision == "fp32"


def test_the_default_widths_follow_the_scenario_and_a_given_width_wins():
    """paper-fixed (fixed task cells) trains 64-wide networks by default, the size the flight controller's int8
    target is judged on; random task cells keep 128; --hidden and another profile override the rule."""
    import argparse

    from mission import presets
    from trainer.hyper import FIXED_TASKS_HIDDEN, PROFILES, add_hyper_args, hyper_from_args

    p = argparse.ArgumentParser()
    add_hyper_args(p)
    fixed, random_cells = presets.get("paper-fixed"), presets.get("paper-random")
    assert hyper_from_args(p.parse_args([]), fixed).hidden == FIXED_TASKS_HIDDEN == (64, 64)
    assert hyper_from_args(p.parse_args([]), random_cells).hidden == PROFILES["imitate"].hidden == (128, 128)
    assert hyper_from_args(p.parse_args(["--hidden", "32,32"]), fixed).hidden == (32, 32)
    assert hyper_from_args(p.parse_args(["--profile", "wide"]), fixed).hidden == PROFILES["wide"].hidden


@pytest.mark.parametrize("given, reach", [([], True), (["--set", "reach_features=false"], False),
                                          (["--set", "reach_features=true"], True)])
def test_train_gives_random_task_cells_the_reach_segment_unless_told(tmp_path, capsys, given, reach):
    """On the paper's state alone the networks do not learn random cells beyond 5x5, so modn train turns the
    reach segment on for them and says so; a --set of reach_features is obeyed either way."""
    run = tmp_path / "run"
    assert main(["train", "--scenario", "paper-random", "--set", "grid_size=4", "--set", "n_drones=2",
                 "--set", "n_tasks=2", *given, "--steps", "32", "--out", str(run), *FAST]) == 0
    assert json.loads((run / "config.json").read_text())["scenario"]["reach_features"] is reach
    assert ("reach_features=false trains on the paper's state" in capsys.readouterr().err) is (not given)


@pytest.mark.parametrize("file_says, reach", [({}, True), ({"reach_features": False}, False)])
def test_a_scenario_file_that_names_reach_features_is_obeyed(tmp_path, file_says, reach):
    from types import SimpleNamespace

    from mission import presets
    from modn.scenario_args import with_training_state

    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"name": "mine", "grid_size": 6, "n_drones": 3, "n_tasks": 4, **file_says}))
    args = SimpleNamespace(scenario=str(path), overrides=[])
    s, note = with_training_state(args, presets.get(str(path)))
    assert s.reach_features is reach and (note is not None) is reach
    fixed = SimpleNamespace(scenario="paper-fixed", overrides=[])
    assert with_training_state(fixed, presets.get("paper-fixed")) == (presets.get("paper-fixed"), None)


def test_a_random_cell_run_resumes_with_the_command_that_started_it(tmp_path):
    """The reach segment the default gave the new run is given again on --resume with the same flags."""
    run = tmp_path / "run"
    cmd = ["train", "--scenario", "paper-random", "--set", "grid_size=4", "--set", "n_drones=2", "--set", "n_tasks=2",
           "--out", str(run), *FAST]
    assert main([*cmd, "--steps", "32"]) == 0
    assert main([*cmd, "--steps", "64", "--resume"]) == 0
    assert main([*cmd, "--steps", "96", "--resume", "--expert", "auto"]) == 0  # auto names the expert it chose
    assert json.loads((run / "config.json").read_text())["scenario"]["reach_features"] is True
    with pytest.raises(SystemExit) as stop:
        main([*cmd, "--steps", "128", "--resume", "--expert", "planner"])
    assert stop.value.code == 2


def test_an_authors_code_scenario_file_keeps_its_reach_choice(tmp_path):
    from types import SimpleNamespace

    from mission import presets
    from modn.scenario_args import with_training_state

    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"name": "mine", "grid_size": 5, "n_drones": 2, "n_tasks": 2, "reach_features": False}))
    name = f"{path}{presets.AUTHORS_SUFFIX}"
    s, note = with_training_state(SimpleNamespace(scenario=name, overrides=[]), presets.get(name))
    assert s.reach_features is False and note is None
