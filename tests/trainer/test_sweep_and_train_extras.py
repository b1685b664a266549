"""Sweep grids, validation by collected transitions, `modn train --tensorboard` and `--export`."""
from __future__ import annotations

import dataclasses
import json

import pytest

from mission import presets
from modn.cli import main
from trainer.hyper import PROFILES
from trainer.run import Budget, train
from trainer.studies import STUDIES
from trainer.sweep import expand, parse_grid, sweep_study

TINY = presets.get("tiny")
FAST = ["--no-progress", "--num-envs", "4", "--batch-size", "16", "--psi", "2", "--buffer-size", "2000",
        "--eval-missions", "8", "--final-eval-missions", "8", "--window", "5"]


def test_a_grid_makes_one_variant_per_point_with_its_changes():
    study = sweep_study(TINY, parse_grid(["lr=1e-3,3e-4", "reach_features=true,false", "hidden=32x32"]))
    assert len(study.variants) == 4
    v = next(v for v in study.variants if v.name == "lr=3e-4 reach_features=false hidden=32x32")
    assert v.hyper_changes == {"lr": 3e-4, "hidden": (32, 32)} and v.scenario.reach_features is False
    assert study.groups == (("all", tuple(x.name for x in study.variants)),)
    grown = expand(STUDIES["grid"], parse_grid(["psi=2,4"]))
    assert len(grown.variants) == 8 and ("all psi=2", ("N=5 psi=2", "N=6 psi=2", "N=7 psi=2", "N=8 psi=2")) in grown.groups


@pytest.mark.parametrize("texts, message", [
    (["lr"], "FIELD=v1,v2"),
    (["colour=1,2"], "not a hyperparameter or scenario field"),
    (["seed=1,2"], "--seeds"),
    (["lr=1e-3,1e-3"], "distinct"),
    (["lr=1e-3", "lr=3e-4"], "given twice"),
    (["psi=two"], "not a valid int"),
])
def test_bad_grids_are_refused(texts, message):
    with pytest.raises(ValueError, match=message):
        study = sweep_study(TINY, parse_grid(texts))
        assert study  # unreachable


def test_a_grid_point_with_bad_hyperparameters_is_refused_before_training(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "--scenario", "tiny", "--grid", "gamma=0.9,2", "--steps", "10", "--out", str(tmp_path / "s")])
    assert exc.value.code == 2 and "gamma" in capsys.readouterr().err and not (tmp_path / "s").exists()


@pytest.mark.slow
def test_validation_by_transitions_resumes_on_the_same_schedule(tmp_path):
    h = dataclasses.replace(PROFILES["fast"], num_envs=4, batch_size=16, psi=2, buffer_size=2000, window=10,
                            eval_missions=8, final_eval_missions=8, eval_every_steps=200, checkpoint_every_s=1e9,
                            target_sync=50, eps_decay=1e-3)
    straight = train(tmp_path / "straight", TINY, h, Budget(env_steps=1200), progress=False)
    train(tmp_path / "split", TINY, h, Budget(env_steps=600), progress=False)
    split = train(tmp_path / "split", None, None, Budget(env_steps=1200), resume=True, progress=False)
    steps = lambda s: [v["env_steps"] for v in s["validations"]]  # noqa: E731
    assert steps(straight)[:6] == [200, 400, 600, 800, 1000, 1200] and steps(split)[:3] == [800, 1000, 1200]
    clockless = lambda d: {k: v for k, v in d.items() if k not in ("wall_time_s", "selected")}  # noqa: E731
    assert clockless(straight["eval"]) == clockless(split["eval"])
    assert straight["eval"]["selected"]["env_steps"] == split["eval"]["selected"]["env_steps"]


def test_train_tensorboard_logs_beside_metrics(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    assert main(["train", "--scenario", "tiny", "--steps", "400", "--eval-every-steps", "200", "--tensorboard",
                 "--out", str(run), *FAST, "--window", "1"]) == 0
    acc = EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert {"train/success_rate", "train/loss", "validation/success_rate"} <= set(tags)
    assert [e.step for e in acc.Scalars("validation/success_rate")][:2] == [200, 400]
    assert (run / "metrics.csv").is_file()


def test_train_export_writes_a_bundle_after_training(tmp_path, capsys):
    run, bundle = tmp_path / "run", tmp_path / "bundle"
    assert main(["train", "--scenario", "tiny", "--steps", "200", "--out", str(run), "--export", str(bundle), *FAST]) == 0
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["scenario"]["name"] == "tiny" and "parity on" in capsys.readouterr().out


def test_train_export_to_a_used_directory_is_refused_before_training(tmp_path, capsys):
    (tmp_path / "bundle").mkdir()
    (tmp_path / "bundle" / "x").write_text("x")
    with pytest.raises(SystemExit) as exc:
        main(["train", "--scenario", "tiny", "--steps", "200", "--out", str(tmp_path / "run"),
              "--export", str(tmp_path / "bundle"), *FAST])
    assert exc.value.code == 2 and "--export" in capsys.readouterr().err and not (tmp_path / "run").exists()
