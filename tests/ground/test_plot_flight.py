"""`modn plot-flight DIR --out flight.png`: the picture of a flown mission from its logs."""
from __future__ import annotations

import subprocess
import sys

from ground.fly import fly_mission


def _modn(*args):
    return subprocess.run([sys.executable, "-m", "modn", *args], capture_output=True, text=True, timeout=120)


def test_plot_flight_draws_a_flown_mission(tmp_path, low_battery_bundle):
    fly_mission(low_battery_bundle, max_steps=12, log_dir=tmp_path / "logs", simulated=True)
    p = _modn("plot-flight", str(tmp_path / "logs"), "--out", str(tmp_path / "flight.png"))
    assert p.returncode == 0, p.stderr
    data = (tmp_path / "flight.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_plot_flight_bad_folders_are_one_line(tmp_path):
    p = _modn("plot-flight", str(tmp_path / "nowhere"))
    assert p.returncode == 2 and "not a folder" in p.stderr and "Traceback" not in p.stderr
    (tmp_path / "empty").mkdir()
    p = _modn("plot-flight", str(tmp_path / "empty"))
    assert p.returncode == 2 and "mission.json" in p.stderr
    assert not (tmp_path / "empty" / "flight.png").exists()
