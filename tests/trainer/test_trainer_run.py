"""Training runs on disk: layout, resume equivalence, checkpoint refusal, signals."""
from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from mission import presets
from mission.errors import InputError
from trainer.checkpoint import CHECKPOINT_SCHEMA, load_checkpoint
from trainer.evaluate import EVAL_SEED, eval_missions, greedy_policy
from trainer.hyper import PROFILES
from trainer.metrics import read_metrics
from trainer.run import Budget, train

TINY = presets.get("tiny")
# small and deterministic: learning starts early, evaluation and checkpoints never by the clock
HYPER = dataclasses.replace(PROFILES["fast"], num_envs=4, batch_size=16, psi=2, buffer_size=2000, window=10,
                            eval_missions=8, final_eval_missions=8, eval_every_s=1e9, checkpoint_every_s=1e9,
                            target_sync=50)


def weights(path) -> dict[str, torch.Tensor]:
    """The training policy's weights (the handed-out policy may be an earlier best snapshot)."""
    return load_checkpoint(path, with_train_state=True).train_state["policy"]


def test_run_directory_layout_and_contract(tmp_path):
    # 800: random play needs ~90 steps a tiny mission, so 4 missions x 200 steps end some for metrics rows
    summary = train(tmp_path / "run", TINY, HYPER, Budget(env_steps=800), progress=False)
    run = tmp_path / "run"
    config = json.loads((run / "config.json").read_text())
    assert config["scenario"] == TINY.to_dict() and config["hyper"]["num_envs"] == 4
    assert {"modn", "torch", "numpy", "python"} <= set(config["versions"])
    rows = read_metrics(run / "metrics.csv")
    assert rows and {"success_rate", "mean_steps", "mean_energy_left", "loss", "exploration", "wall_time_s"} <= set(rows[0])
    ev = json.loads((run / "eval.json").read_text())
    for key in ("success_rate", "mean_steps", "median_steps", "mean_energy_used", "missions"):
        assert key in ev and key in ev["baselines"]["random"] and key in ev["baselines"]["planner"]
    assert ev["baselines"]["planner"]["mean_steps"] == 4.0  # the planner on tiny
    ckpt = load_checkpoint(run)
    assert ckpt.scenario == TINY and not ckpt.qnet.training
    prov = ckpt.provenance
    assert prov["env_steps"] == summary["env_steps"] >= 800 and prov["seed"] == 0
    assert prov["schema_version"] == CHECKPOINT_SCHEMA and prov["eval"]["success_rate"] == ev["success_rate"]
    # the greedy policy of the checkpoint is the one evaluated: same missions, same numbers
    from mission.baselines import run_missions
    from mission.loopguard import GuardedPolicy
    guarded = GuardedPolicy(greedy_policy(ckpt.qnet), TINY)
    res = run_missions(TINY, eval_missions(TINY, 8), guarded)
    assert float(res["success"].mean()) == ev["success_rate"] and guarded.handovers == ev["handovers"]
    alone = run_missions(TINY, eval_missions(TINY, 8), greedy_policy(ckpt.qnet))
    assert float(alone["success"].mean()) == ev["networks_alone"]["success_rate"]


@pytest.mark.parametrize("augment", ["off", "both"])
@pytest.mark.slow
def test_resume_is_exact(tmp_path, augment):
    h = dataclasses.replace(HYPER, window=2, augment=augment)
    straight = tmp_path / "straight"
    train(straight, TINY, h, Budget(env_steps=1200), progress=False)
    split = tmp_path / "split"
    train(split, TINY, h, Budget(env_steps=600), progress=False)
    train(split, None, None, Budget(env_steps=1200), resume=True, progress=False)
    a, b = weights(straight), weights(split)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    sa, sb = load_checkpoint(straight, with_train_state=True), load_checkpoint(split, with_train_state=True)
    assert sa.provenance["updates"] == sb.provenance["updates"] > 0
    for k, v in sa.train_state["optimizer"]["state"][0].items():
        torch.testing.assert_close(v, sb.train_state["optimizer"]["state"][0][k], rtol=0, atol=0)
    # metrics rows too (apart from the clock): the first half's partial window was reopened
    clockless = lambda rows: [{k: v for k, v in r.items() if k not in ("wall_time_s", "greedy_success_rate",  # noqa: E731
                                                                       "greedy_mean_steps")} for r in rows]
    ra, rb = read_metrics(straight / "metrics.csv"), read_metrics(split / "metrics.csv")
    assert len(ra) >= 3 and clockless(ra) == clockless(rb)


def test_resume_refuses_new_training_hyperparameters(tmp_path):
    train(tmp_path / "r", TINY, HYPER, Budget(env_steps=100), progress=False)
    with pytest.raises(InputError, match="--lr"):
        train(tmp_path / "r", None, None, Budget(env_steps=200), resume=True, given_hyper={"lr": 0.5}, progress=False)
    with pytest.raises(InputError, match="already holds a training run"):
        train(tmp_path / "r", TINY, HYPER, Budget(env_steps=100), progress=False)


def test_checkpoint_of_another_scenario_or_schema_or_corrupt_is_refused(tmp_path):
    train(tmp_path / "r", TINY, HYPER, Budget(env_steps=100), progress=False)
    with pytest.raises(InputError, match="differs from the given scenario .* in: battery"):
        load_checkpoint(tmp_path / "r", scenario=TINY.replace(battery=1200.0))
    with pytest.raises(InputError, match="differs"):
        train(tmp_path / "r", presets.get("paper-fixed"), None, Budget(env_steps=200), resume=True, progress=False)
    path = tmp_path / "r" / "checkpoints" / "latest.pt"
    doc = torch.load(path, weights_only=True)
    doc["schema_version"] = CHECKPOINT_SCHEMA + 1
    torch.save(doc, tmp_path / "future.pt")
    with pytest.raises(InputError, match="schema version"):
        load_checkpoint(tmp_path / "future.pt")
    (tmp_path / "broken.pt").write_bytes(path.read_bytes()[:1000])
    with pytest.raises(InputError, match="not a readable modn checkpoint"):
        load_checkpoint(tmp_path / "broken.pt")
    with pytest.raises(InputError, match="has no checkpoint"):
        load_checkpoint(tmp_path)


def test_eval_missions_are_held_out_and_fixed():
    s = presets.get("paper-random")
    a, b = eval_missions(s, 20), eval_missions(s, 20)
    np.testing.assert_array_equal(a.task_xy, b.task_xy)
    from mission import sample_missions
    for seed in range(5):  # no training seed draws the same missions
        assert not np.array_equal(sample_missions(s, 20, seed).task_xy, a.task_xy)
    assert len(EVAL_SEED) == 2


@pytest.mark.slow
def test_sigterm_saves_a_checkpoint_that_resumes(tmp_path):
    run = tmp_path / "r"
    # the budget only has to outlast the wait below (SIGTERM ends the run); the deadline is a hang
    # guard, not a speed bound: on a loaded machine the interpreter and torch alone take ~20 s to load
    cmd = [sys.executable, "-m", "modn", "train", "--scenario", "tiny", "--out", str(run), "--time-budget", "600",
           "--no-progress", "--checkpoint-every-s", "1000"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while not (run / "metrics.csv").exists() or len(read_metrics(run / "metrics.csv")) < 1:
            assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read() if proc.poll() else "slow"
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "--resume" in out
    ckpt = load_checkpoint(run, with_train_state=True)
    assert ckpt.provenance["env_steps"] > 0 and ckpt.train_state is not None
    assert not (run / "eval.json").exists()
