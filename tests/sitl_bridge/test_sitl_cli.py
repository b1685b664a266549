"""`modn sitl` as a process: the start line, SIGTERM, the report (real-time smoke tests:
processes and sockets, waiting on conditions with generous deadlines, no timing asserted);
and a full mission flown step by step over MAVLink that matches the grid world (on
simulated time, deterministic)."""
from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission import presets, sample_missions
from ground.planner_flight import fly_and_judge, make_plan
from ground.testing import RawListener, simulated_fleet_and_pilot

ROOT = Path(__file__).resolve().parents[2]
#: wall seconds a process may take on a loaded shared host (a hang guard, not a speed bound)
PATIENCE = 60.0


def modn(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "modn", "sitl", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_sitl_command_prints_its_start_line_and_writes_the_report_on_sigterm(tmp_path):
    s = presets.get("tiny")
    mission_file = tmp_path / "mission.json"
    mission_file.write_text(sample_missions(s.replace(task_cells=None), 1, 7).to_json(s.replace(task_cells=None)))
    raw = RawListener()
    report = tmp_path / "out" / "truth.json"
    p = modn("--mission", str(mission_file), "--speed", "10", "--out", f"udp:127.0.0.1:{raw.port}",
             "--report", str(report))
    try:
        start = json.loads(p.stdout.readline())
        assert start["event"] == "started" and [v["sysid"] for v in start["vehicles"]] == [1, 2]
        assert start["outs"] == [f"127.0.0.1:{raw.port}"] and start["fleet"].startswith("127.0.0.1:")
        assert [t["cell"] for t in start["tasks"]] == [list(c) for c in sample_missions(s.replace(task_cells=None), 1, 7).task_xy[0].tolist()]
        end = time.monotonic() + PATIENCE
        # both vehicles heard and more than 5 simulated seconds stamped (the report checks it below)
        while time.monotonic() < end and not ({m.get_srcSystem() for _, m in raw.packets} == {1, 2} and any(
                getattr(m, "time_boot_ms", 0) > 6000 for _, m in raw.packets)):
            raw.listen(0.1)
        assert {m.get_srcSystem() for _, m in raw.packets} == {1, 2}
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=PATIENCE)
    finally:
        if p.poll() is None:
            p.kill()
        raw.close()
    assert p.returncode == 0, err
    stopped = json.loads(out.strip().splitlines()[-1])
    assert stopped["event"] == "stopped"
    truth = json.loads(report.read_text())
    assert truth["sim_time_s"] > 5 and len(truth["drones"]) == 2 and truth["tasks_done"] == 0
    assert all(d["landed"] and d["energy_used_j"] == 0 for d in truth["drones"])
    assert truth["energy_model"]["stolaroff_w"]["hover"] == pytest.approx(s.hover_watts)
    assert not list(report.parent.glob("*.tmp"))


@pytest.mark.parametrize("args, word", [
    (["--faults", "drop=lots"], "drop"), (["--signing-key", "/nonexistent/key"], "signing key"),
    (["--out", "udp:127.0.0.1:notaport"], "--out"), (["--speed", "0"], "--speed"),
    (["--mission", "/nonexistent.json"], "mission file"), (["--scenario", "nope"], "unknown scenario"),
    (["--rate", "COMMAND_ACK=5"], "--rate"), (["--rate", "ATTITUDE=fast"], "--rate"),
    (["--report", "/proc/no/report.json"], "--report"),
])
def test_sitl_command_rejects_bad_input_clearly(args, word, capsys):
    from modn.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["sitl", *args, "--duration", "1"])
    out, err = capsys.readouterr()
    assert exc.value.code == 2 and word in err and out == ""


def test_sitl_command_stops_by_itself_with_duration_and_a_short_key_is_refused(tmp_path):
    key = tmp_path / "key"
    key.write_bytes(b"short")
    key.chmod(0o600)  # a key file only its owner reads (wire/signing.py refuses others)
    from modn.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["sitl", "--signing-key", str(key)])
    assert exc.value.code == 2
    key.write_text("ab" * 32)  # 64 hex digits are accepted too
    report = tmp_path / "r.json"
    raw = RawListener()
    p = modn("--scenario", "tiny", "--speed", "20", "--duration", "10", "--signing-key", str(key),
             "--out", str(raw.port), "--report", str(report), "--rate", "ATTITUDE=20", "--rate", "ATTITUDE=0",
             "--rate", "global_position_int=10")
    end = time.monotonic() + PATIENCE
    while p.poll() is None and time.monotonic() < end:  # it stops by itself after 10 simulated seconds
        raw.listen(0.1)
    raw.listen(0.1)
    raw.close()
    out, err = p.communicate(timeout=PATIENCE)
    assert p.returncode == 0, err

    def stamps(kind):
        return [m.time_boot_ms for _, m in raw.packets if m.get_type() == kind and m.get_srcSystem() == 1]

    assert stamps("ATTITUDE") == []  # --rate ATTITUDE=0 (the last --rate for a message wins)
    # the median gap between stamps (simulated ms) shows each rate, however the host stalled the fleet
    gap = {kind: statistics.median(b - a for a, b in zip(stamps(kind), stamps(kind)[1:]))
           for kind in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED")}
    assert gap["GLOBAL_POSITION_INT"] == pytest.approx(100, abs=20) and gap["LOCAL_POSITION_NED"] == pytest.approx(250, abs=30)
    assert json.loads(out.splitlines()[0])["signing"] is True and json.loads(report.read_text())["signing"] is not None


def test_a_planned_mission_flown_over_mavlink_matches_the_grid_world():
    # the scripted pilot flies the planner step by step over MAVLink; the fleet's report must
    # match the grid world. On simulated time (ground/testing.py) the pilot is never late, so
    # the flight is the same every run. (`modn sitl` as a process: the tests above, and
    # benchmarks/bench_sitl.py, which flies this mission against it at rising speed-ups.)
    s = presets.get("paper-fixed")
    m = sample_missions(s, 1, 0)
    plan = make_plan(s, m)
    with simulated_fleet_and_pilot(s, speed=10.0, missions=m) as (fleet, pilot):
        result = fly_and_judge(fleet, pilot, plan)
    assert result.max_late_s <= 0.05 + 1e-9  # a step is due between two manual-clock steps at most
    assert result.tasks_done and result.violations == 0
    assert abs(result.task_steps_fleet - plan.task_steps) <= 0.5
    assert result.energy_error <= 0.01, (result.energy_j, result.expected_j, result.max_late_s)
    assert result.correct
