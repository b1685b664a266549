"""One study training as a task: run on a machine that is not the driver's, it sends its run
directory back, and the driver's copy is the run (docs/reproduction.md, "Running on several machines")."""
from __future__ import annotations

import dataclasses
import json
import socket

from mission import presets
from trainer.checkpoint import load_checkpoint
from trainer.hyper import PROFILES
from trainer.run import Budget
from trainer.study_task import RUN_FILES, RunSpec, store_run_files, train_one

TINY = dataclasses.replace(PROFILES["fast"], num_envs=4, batch_size=16, psi=2, buffer_size=2000, eps_decay=0.001,
                           window=10, eval_missions=5, final_eval_missions=5, eval_every_steps=100)


def spec(run_dir, driver_host: str) -> RunSpec:
    return RunSpec("study", "tiny", 0, str(run_dir), presets.get("tiny"), TINY, Budget(env_steps=300), driver_host)


def test_a_run_on_another_host_sends_its_files_back(tmp_path):
    worker_dir, driver_dir = tmp_path / "worker" / "seed0", tmp_path / "driver" / "seed0"
    result = train_one(spec(worker_dir, driver_host="driver-of-" + socket.gethostname()))
    assert sorted(result["files"]) == sorted(RUN_FILES)
    store_run_files(driver_dir, result["files"])
    for name in RUN_FILES:
        assert (driver_dir / name).read_bytes() == (worker_dir / name).read_bytes()
    assert json.loads((driver_dir / "eval.json").read_text()) == result["eval"]
    assert load_checkpoint(driver_dir).scenario == presets.get("tiny")
    # the driver's copy is a finished run: asking for it again trains nothing and ships nothing
    again = train_one(spec(driver_dir, driver_host=socket.gethostname()))
    assert again["attempts"] == 0 and "files" not in again and again["eval"] == result["eval"]


def test_a_run_on_the_drivers_host_ships_nothing(tmp_path):
    result = train_one(spec(tmp_path / "seed0", driver_host=socket.gethostname()))
    assert "files" not in result and result["attempts"] == 1
