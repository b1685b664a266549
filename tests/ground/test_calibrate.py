"""`modn calibrate` (docs/energy.md, "Calibration"): a fleet whose airframe differs from the
scenario (heavier: more hover power; other forward and payload rates; a bigger pack) flies one
paper-fixed mission on the manual clock; its companions' tlogs, and DataFlash logs of the same
flight written with pymavlink's record packer, give back each power term within 3 %. Bad logs
and bad calibration files are one-line errors, exit 2, nothing written."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from ground.calibrate import calibrate
from ground.harness import mission_epoch
from ground.planner_runtime import PlannerRuntime
from mission import calibration, presets
from mission.errors import InputError
from onboard.loop import AgentConfig
from support.dataflash import tlog_to_dataflash
from support.simflight import SimFlight
from wire.tlog import TlogWriter

TERMS = ("hover_w", "forward_w", "payload_w")


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("calflight")
    s = presets.get("paper-fixed")
    fs = s.replace(airframe=dataclasses.replace(s.airframe, mass_kg=2.4), p_forward=2.8, p_execute=3.6)
    SimFlight([PlannerRuntime(s, (k,)) for k in range(s.n_drones)], config=AgentConfig(start_at=mission_epoch(s)),
              fleet_scenario=fs, links="vehicle", tlogs=True, log_dir=d).run(sim_s=mission_epoch(s) + 300)
    for k in range(s.n_drones):
        tlog_to_dataflash(d / f"drone{k}.tlog", d / f"drone{k}.bin", k + 1)
    truth = {"hover_w": fs.p_hover * fs.unit_watts, "forward_w": fs.p_forward * fs.unit_watts,
             "payload_w": fs.p_execute * fs.unit_watts, "usable_wh": fs.battery_wh}
    return d, s, truth


@pytest.mark.parametrize("ext", ["tlog", "bin"])
def test_each_power_term_within_three_percent_of_the_airframe_flown(flight, ext):
    d, s, truth = flight
    cal = calibrate(sorted(d.glob(f"drone*.{ext}")))
    for term in TERMS:
        assert abs(getattr(cal, term) / truth[term] - 1) < 0.03, (term, getattr(cal, term), truth[term])
        assert 0 < getattr(cal, term + "_sd") < 0.05 * truth[term]
    assert abs(cal.usable_wh / truth["usable_wh"] - 1) < 0.03
    assert abs(s.p_hover * s.unit_watts / truth["hover_w"] - 1) > 0.1  # the scenario's model was wrong


def test_cli_writes_the_calibration_a_scenario_and_its_bundle_then_carry(flight, tmp_path):
    d, s, truth = flight
    out = tmp_path / "cal.json"
    r = subprocess.run([sys.executable, "-m", "modn", "calibrate", *map(str, sorted(d.glob("drone*.tlog"))),
                        "--scenario", "paper-fixed", "--out", str(out), "--json"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert set(doc) >= {"hover_w", "forward_w", "payload_w", "usable_wh", "residual_p99_w", "samples",
                        "hover_w_sd", "forward_w_sd", "payload_w_sd", "usable_wh_sd"}
    assert json.loads(out.read_text()) == doc
    c = calibration.apply(s, calibration.read(out))
    assert c.name.startswith("paper-fixed+cal-")
    assert abs(c.p_forward * c.unit_watts / truth["forward_w"] - 1) < 0.03
    assert abs(c.p_hover * c.unit_watts / truth["hover_w"] - 1) < 0.03
    from export.bundle_writer import export_untrained

    manifest = export_untrained(c, tmp_path / "bundle")
    assert manifest["scenario"]["name"] == c.name and manifest["scenario"]["battery"] == c.battery
    helptext = subprocess.run([sys.executable, "-m", "modn", "calibrate", "--help"], capture_output=True, text=True).stdout
    for key in doc:
        assert key in helptext


def _tlog(path, heartbeat_type=mavlink2.MAV_TYPE_QUADROTOR, battery=True, n=40):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    w = TlogWriter(path, offset_s=1_767_225_600.0)
    for i in range(n):
        t = i * 0.5
        w.write(mav.heartbeat_encode(heartbeat_type, 3, 0, 0, 4).pack(mav), t)
        w.write(mav.local_position_ned_encode(int(t * 1000), 0, 0, -10, 0, 0, 0).pack(mav), t)
        if battery:
            w.write(mav.battery_status_encode(0, 0, 1, 32767, [3700] * 4 + [65535] * 6, 1200, 0, i * 10, 90,
                                              ).pack(mav), t)
    w.close()


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "modn", "calibrate", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def test_bad_logs_are_one_line_errors_and_nothing_is_written(flight, tmp_path):
    d, _, _ = flight
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    text = tmp_path / "notes.tlog"
    text.write_text("not a log at all\n" * 20)
    plane = tmp_path / "plane.tlog"
    _tlog(plane, heartbeat_type=mavlink2.MAV_TYPE_FIXED_WING)
    nobat = tmp_path / "nobattery.tlog"
    _tlog(nobat, battery=False)
    short = tmp_path / "short.tlog"
    data = (d / "drone0.tlog").read_bytes()
    short.write_bytes(data[: len(data) // 20 + 7])  # truncated mid-frame, early in the flight
    out = tmp_path / "cal.json"
    for bad, why in [(empty, "empty"), (text, "no battery or position"), (plane, "another vehicle type"),
                     (nobat, "no battery"), (short, "too short to fit"), (tmp_path / "missing.tlog", "no such file")]:
        r = _cli(bad, "--out", out)
        assert r.returncode == 2, (bad, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(bad) in lines[0] and why in lines[0], (why, r.stderr)
        assert not out.exists()


@pytest.mark.parametrize("doc, why", [
    ("{", "not JSON"),
    (json.dumps({"hover_w": -5, "forward_w": 100, "payload_w": 10, "usable_wh": 50, "residual_p99_w": 1, "samples": 9}),
     "hover_w must be a positive number"),
    (json.dumps({"hover_w": 200, "forward_w": 100, "payload_w": 10, "usable_wh": 50, "residual_p99_w": 80,
                 "samples": 9}), "does not fit"),
    (json.dumps({"hover_w": 200, "forward_w": 100}), "missing"),
])
def test_a_bad_calibration_file_is_refused_like_a_bad_scenario(tmp_path, doc, why):
    f = tmp_path / "cal.json"
    f.write_text(doc)
    with pytest.raises(InputError, match=why):
        calibration.read(f)
    r = subprocess.run([sys.executable, "-m", "modn", "scenario", "--calibration", str(f)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and str(f) in r.stderr
