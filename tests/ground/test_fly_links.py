"""`modn fly --link udp|tcp|serial`: each companion on its own vehicle's endpoint with stock
messages only, plus the fleet network; tlogs, replay and the ground station's view
(docs/onboard.md, "Links", "Replay", "What the operator sees").

Fast: a random-weight tiny bundle, in simulated time and in short real-time CLI flights.
Slow: the bundle trained on paper-fixed completes the mission over serial (pseudo-terminals)
and TCP like over UDP, and replay agrees with every decision, clean and at 20 % loss.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from ground.fly import fly_mission
from ground.replay import replay


def _modn(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "modn", *args], capture_output=True, text=True, timeout=timeout)


def test_a_companion_with_a_stock_autopilot_link_flies_its_share(tmp_path, low_battery_bundle):
    r = fly_mission(low_battery_bundle, max_steps=20, log_dir=tmp_path, simulated=True, link="udp")
    assert r["drones_home"] == r["n_drones"] == 2 and r["reserve_violations"] == 0
    for o in r["onboard"]:
        assert o["steps_decided"] > 0
    for k in range(2):
        summary = json.loads(open(tmp_path / f"drone{k}.jsonl").readlines()[-1])["summary"]
        link = summary["link"]
        assert "rx_named_value_int" not in link  # no task board on a stock autopilot link
        assert link["rx_camera_capture_status"] > 0  # the rate it asked for with SET_MESSAGE_INTERVAL
        assert link["rx_local_position_ned"] > 0


def test_replay_agrees_with_every_decision_at_twenty_percent_loss(tmp_path, low_battery_bundle):
    fly_mission(low_battery_bundle, max_steps=20, faults="drop=20", seed=3, log_dir=tmp_path, simulated=True)
    for k in range(2):
        r = replay(tmp_path / f"drone{k}.tlog", low_battery_bundle)
        assert r["decisions"] > 5 and r["agree"] == r["decisions"], r["first_divergence"]


class _Gcs:
    """A ground station: a UDP socket collecting every frame sent to it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.msgs: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            self.msgs.extend(m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


@pytest.mark.slow
def test_tcp_flight_tlogs_replay_and_the_ground_station(tmp_path, low_battery_bundle):
    gcs = _Gcs()
    try:
        p = _modn("fly", "--bundle", str(low_battery_bundle), "--link", "tcp", "--max-steps", "4", "--speed", "20",
                  "--logs", str(tmp_path), "--gcs", f"udpout:127.0.0.1:{gcs.port}", "--json")
        time.sleep(0.3)
    finally:
        gcs.close()
    r = json.loads(p.stdout)
    assert r["drones_home"] == 2 and r["reserve_violations"] == 0, p.stderr[-2000:]
    # the ground station saw each companion's STATUSTEXT and NAMED_VALUE_FLOAT (component 191)
    for sysid in (1, 2):
        mine = [m for m in gcs.msgs if m.get_srcSystem() == sysid and m.get_srcComponent() == 191]
        kinds = {m.get_type() for m in mine}
        assert {"STATUSTEXT", "NAMED_VALUE_FLOAT"} <= kinds, kinds
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 for m in gcs.msgs
                   if m.get_srcSystem() == sysid)
    # pymavlink's own mavlogdump.py reads every tlog
    dump = os.path.join(os.path.dirname(sys.executable), "mavlogdump.py")
    for name in ("drone0.tlog", "drone1.tlog", "fleet.tlog"):
        d = subprocess.run([sys.executable, dump, "--types", "HEARTBEAT,NAMED_VALUE_FLOAT", str(tmp_path / name)],
                           capture_output=True, text=True, timeout=60, env={**os.environ, "MAVLINK20": "1"})
        assert d.returncode == 0 and d.stdout.count("HEARTBEAT") > 3, (name, d.stderr[-500:])
    rp = _modn("replay", str(tmp_path / "drone0.tlog"), "--bundle", str(low_battery_bundle), "--json", timeout=60)
    got = json.loads(rp.stdout)
    assert rp.returncode == 0 and got["decisions"] == 4 and got["agree"] == 4 and got["first_divergence"] is None


def test_onboard_bad_links_are_one_line_errors(tmp_path, low_battery_bundle):
    from mission import presets, sample_missions
    from onboard.runtime import load_bundle

    own, other = tmp_path / "own.json", tmp_path / "other.json"
    s = load_bundle(low_battery_bundle).scenario
    own.write_text(sample_missions(s, 1, 0).to_json(s))
    pf = presets.get("paper-fixed")
    other.write_text(sample_missions(pf, 1, 0).to_json(pf))
    cases = [
        (["--autopilot", "/dev/does-not-exist-modn:57600", "--fleet", "udpout:127.0.0.1:9", "--mission", str(own)],
         "does not exist"),
        (["--autopilot", "udpin:127.0.0.1:0", "--fleet", "udpout:127.0.0.1:9", "--mission", str(other)],
         "is for scenario"),
        (["--autopilot", "udpin:127.0.0.1:0"], "--fleet"),
        (["--autopilot", "udpin:127.0.0.1:0", "--connect", "udpin:127.0.0.1:0"], "give one"),
    ]
    for extra, words in cases:
        p = _modn("onboard", "--bundle", str(low_battery_bundle), "--drone", "0", *extra, timeout=60)
        assert p.returncode == 2 and words in p.stderr and "Traceback" not in p.stderr, p.stderr


@pytest.mark.slow
@pytest.mark.parametrize("link", ["serial", "tcp"])
def test_trained_policy_completes_over_serial_and_tcp(tmp_path, trained_bundle, link):
    # at --speed 5 the last unit of a task (credited 0.1 step before the boundary, docs/mavlink.md)
    # has 57 ms of wall time to cross vehicle -> endpoint -> companion -> fleet network -> peers
    # before the next decision; at 10 a busy 2-core host sometimes needs longer and a peer decides
    # one step on the older progress (the flight still completes, a step or three later)
    p = _modn("fly", "--bundle", str(trained_bundle), "--link", link, "--speed", "5", "--logs", str(tmp_path),
              "--json", timeout=300)
    r = json.loads(p.stdout)
    assert p.returncode == 0, r
    assert r["completed"] and r["drones_home"] == 4 and r["reserve_violations"] == 0
    assert abs(r["steps"] - r["simulation"]["steps"]) <= 2, (r["steps"], r["simulation"]["steps"])
    for k in range(4):
        got = replay(tmp_path / f"drone{k}.tlog", trained_bundle)
        assert got["agree"] == got["decisions"] > 0, got["first_divergence"]


@pytest.mark.slow
@pytest.mark.parametrize("faults", [None, "drop=20"])
def test_trained_replay_agrees_clean_and_lossy(tmp_path, trained_bundle, faults):
    r = fly_mission(trained_bundle, faults=faults, log_dir=tmp_path, simulated=True)
    assert r["completed"] and r["drones_home"] == 4 and r["reserve_violations"] == 0
    for k in range(4):
        got = replay(tmp_path / f"drone{k}.tlog", trained_bundle)
        assert got["agree"] == got["decisions"] > 0, got["first_divergence"]


def test_a_silent_fleet_network_keeps_the_last_peer_state_and_the_shield_decides(tmp_path, low_battery_bundle):
    from ground.harness import mission_epoch
    from ground.simflight import SimFlight
    from onboard.loop import AgentConfig
    from onboard.runtime import load_bundle

    s = load_bundle(low_battery_bundle).scenario
    runtimes = [load_bundle(low_battery_bundle, drone=k, scenario=s) for k in range(s.n_drones)]
    flight = SimFlight(runtimes, log_dir=tmp_path, links="vehicle", tlogs=True,
                       config=AgentConfig(start_at=mission_epoch(s), max_steps=25))
    silent_from = mission_epoch(s) + 3 * s.step_seconds

    forward = flight.hub.pump

    def radio_silence(ready=None):  # from then on the fleet network forwards nothing (a mesh radio down)
        if flight.now() < silent_from:
            return forward(ready)
        while True:
            try:
                flight.hub.sock.recvfrom(65535)
            except BlockingIOError:
                return

    flight.hub.pump = radio_silence
    summaries, truth, records = flight.run(sim_s=mission_epoch(s) + 25 * s.step_seconds + 200)
    assert truth["all_home"], truth["drones"]
    assert "reserve" not in " ".join(truth["violation_counts"]), truth["violation_counts"]
    for k, recs in enumerate(records):
        notes = [r["note"] for r in recs if "note" in r]
        assert "fleet link silent: last peer state kept" in notes
        decided_after = [r for r in recs if "step" in r and r["t"] > silent_from + 4]
        assert decided_after and not any(r["reason"].startswith("hold") for r in decided_after)  # it kept deciding


@pytest.mark.slow
def test_the_one_radio_network_still_flies(tmp_path, low_battery_bundle):
    """--link radio: every companion on the fleet's one network with the task board (--connect)."""
    p = _modn("fly", "--bundle", str(low_battery_bundle), "--link", "radio", "--max-steps", "3", "--speed", "20",
              "--logs", str(tmp_path), "--json")
    r = json.loads(p.stdout)
    assert r["drones_home"] == 2 and r["reserve_violations"] == 0 and r["simulation"]["steps"] == 3
    assert all(o["steps_decided"] == 3 for o in r["onboard"])
    link = json.loads(open(tmp_path / "drone0.jsonl").readlines()[-1])["summary"]["link"]
    assert link["rx_named_value_int"] > 0  # the task board, heard on the radio network
