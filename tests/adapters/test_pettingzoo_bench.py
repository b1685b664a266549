"""benchmarks/bench_peers.py: SB3's greedy evaluation sees what training saw; a tiny-budget smoke run."""
import importlib.util
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("supersuit")
pytest.importorskip("stable_baselines3")

from mission import MissionEnv, presets  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("bench_peers", ROOT / "benchmarks" / "bench_peers.py")
bench_peers = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench_peers)


class Recorder:
    """Stands in for an SB3 model: remembers what predict() was given."""

    def predict(self, x, deterministic):
        assert deterministic
        self.x = x
        return np.zeros(len(x), np.int64), None


def test_greedy_evaluation_feeds_sb3_the_recipes_own_observations():
    s = presets.get("paper-random")
    vec = bench_peers.recipe_vec_env(s, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trained_on = vec.venv.reset(seed=3)[0]  # (2 copies x K, obs + K): what the SB3 network learns from
    env = MissionEnv(s, num_envs=2, autoreset=False)
    env.reset(missions=_missions_of(vec))
    model = Recorder()
    actions = bench_peers.sb3_policy(model, s)(env)
    assert actions.shape == (2, s.n_drones)
    np.testing.assert_array_equal(model.x, trained_on)


def _missions_of(vec):
    from mission import Missions

    envs = [e.par_env.unwrapped.mission_env for e in vec.venv.vec_envs]
    return Missions(np.concatenate([e.task_xy for e in envs]), np.concatenate([e.task_len for e in envs]))


@pytest.mark.slow
def test_train_and_table_run_on_a_tiny_budget(tmp_path, monkeypatch, capsys):
    out = tmp_path / "peers.jsonl"
    args = ["train", "--scenario", "paper-fixed", "--budget", "1", "--seeds", "1", "--trainers", "ppo",
            "--eval-every", "0.5", "--missions", "5", "--out", str(out)]
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_peers.py"), *args],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    row = json.loads(out.read_text())
    assert row["trainer"] == "ppo" and row["eval"]["missions"] == 500 and row["planner"]["mean_steps"] == 8.0
    assert row["env_steps"] > 0 and row["validations"]
    monkeypatch.setattr(sys, "argv", ["bench_peers.py", *args])
    bench_peers.main()  # resumes: the cell is there, nothing to do
    assert "skip ppo seed 0" in capsys.readouterr().out and len(out.read_text().splitlines()) == 1
    monkeypatch.setattr(sys, "argv", ["bench_peers.py", "table", str(out)])
    bench_peers.main()
    table = capsys.readouterr().out
    assert "| paper-fixed, 1 s | SB3 PPO (shared) | 1 |" in table
    assert "| paper-fixed, 1 s | modn DQN | 0 | not run |" in table
