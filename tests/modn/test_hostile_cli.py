"""The CLI under hostile input (docs/reliability.md): every refusal is exit 2 and one line
naming what is wrong (never the whole usage, never a traceback, each file named once)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def modn(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "modn", *args], capture_output=True, text=True, timeout=120,
                          cwd=cwd, env=env)


def _one_line_refusal(p, *words):
    assert p.returncode == 2, (p.returncode, p.stderr[-800:])
    assert "Traceback" not in p.stderr and "usage:" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("modn") and ": error: " in lines[0], p.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("override, field", [
    ("task_cells=5", "task_cells"), ("airframe.mass_kg=\"x\"", "airframe.mass_kg"),
    ("airframe.mass_kg=null", "airframe.mass_kg"), ("airframe.mass_kg=1e308", "airframe.mass_kg"),
    ("airframe.mass_kg=Infinity", "airframe.mass_kg"), ("speed_mps=1e300", "speed_mps"),
    ("n_drones=300", "n_drones"), ("grid_size=100000", "grid_size"), ("cell_size_m=1e-300", "cell_size_m"),
])
def test_the_issues_scenario_examples_are_one_line_refusals(override, field):
    _one_line_refusal(modn("scenario", "--set", override), f"'{field}'")


def test_sitl_refuses_more_vehicles_than_mavlink_has_ids():
    _one_line_refusal(modn("sitl", "--scenario", "tiny", "--set", "n_drones=300"), "'n_drones'", "250")


def test_argparse_errors_are_one_line_too():
    _one_line_refusal(modn("bench", "--repeats", "many"), "invalid int value")
    _one_line_refusal(modn("scenario", "--bogus"), "--bogus")


@pytest.mark.slow
def test_train_out_naming_a_file_is_refused_before_any_work(tmp_path):
    f = tmp_path / "afile"
    f.write_text("keep me")
    line = _one_line_refusal(modn("train", "--out", str(f), "--episodes", "1", "--no-progress"), "is a file")
    assert line.count(str(f)) == 1 and f.read_text() == "keep me"
    line = _one_line_refusal(modn("train", "--out", str(f / "run"), "--episodes", "1", "--no-progress"), "is a file")
    assert f.read_text() == "keep me"


def test_a_deeply_nested_scenario_file_is_refused(tmp_path):
    (tmp_path / "s.json").write_text("[" * 100_000 + "]" * 100_000)
    _one_line_refusal(modn("scenario", "--scenario", str(tmp_path / "s.json")), "nested too deeply")


def test_a_damaged_checkpoint_message_is_short(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "latest.pt").write_bytes(b"garbage")
    line = _one_line_refusal(modn("evaluate", str(run)), "not a readable modn checkpoint")
    assert len(line) < 300 and line.count("latest.pt") == 1


def test_scenario_fields_shows_every_range():
    p = modn("scenario", "--fields")
    assert p.returncode == 0
    assert "n_drones" in p.stdout and "Valid: integer in [1, 250]" in p.stdout
    assert "airframe.mass_kg" in p.stdout and "Valid: finite number in [0.01, 1000]" in p.stdout


def test_errors_in_a_scenario_file_name_the_file_once(tmp_path):
    f = tmp_path / "s.json"
    f.write_text('{"n_drones": 300}')
    line = _one_line_refusal(modn("scenario", "--scenario", str(f)), "'n_drones'")
    assert line.count(str(f)) == 1
