"""Attacks on the fleet network (docs/security.md, "Attacks tried"), each with and without a key.

A stranger on the fleet radio forges drone 1's task totals (the issue's script: D0..D{n-1} =
the full lengths, as system 2 component 191), its positions and its battery, speaks for a drone
id that is not its own, replays a real flight's capture, or floods junk. Every flight runs on
the manual clock (tests/support/attacks.py), so the attacked flight is compared decision by
decision with the same flight unattacked: the attack must change no decision, and the mission
must complete with every task done and every drone home.
"""
from __future__ import annotations

import hashlib

import pytest

from mission import presets
from support.attacks import (Attacker, decisions, fly, forged_batteries, forged_positions, forged_totals, flood,
                             refused, relabelled, replay_of)

KEY = hashlib.sha256(b"the fleet's key").digest()
ATTACKS = {"forged totals": forged_totals, "forged positions": forged_positions,
           "forged batteries": forged_batteries, "another drone's id": relabelled}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """The unattacked flight of paper-fixed, unsigned and signed: the decisions to keep."""
    s = presets.get("paper-fixed")
    out = {}
    for name, key in (("unsigned", None), ("signed", KEY)):
        summaries, truth, records, _, _ = fly(s, key=key, log_dir=tmp_path_factory.mktemp(name))
        assert truth["all_tasks_done"] and truth["all_home"], truth
        out[name] = decisions(records)
    return out


def _check(truth, records, base) -> None:
    """Every task done, every drone home, and (``base`` given) not one decision changed."""
    assert truth["all_tasks_done"] and truth["all_home"], {k: truth[k] for k in ("tasks_done", "all_home")}
    if base is not None:
        assert decisions(records) == base


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
@pytest.mark.parametrize("attack", list(ATTACKS))
def test_a_forgery_changes_no_decision(tmp_path, clean, attack, signed):
    s = presets.get("paper-fixed")
    key = KEY if signed else None
    _, truth, records, flight, att = fly(s, key=key, log_dir=tmp_path, attack=lambda f: Attacker(f, ATTACKS[attack]()))
    _check(truth, records, clean["signed" if signed else "unsigned"])
    counts = refused(flight)
    assert att.sent_frames > 100
    if signed:  # not one forged frame got past the signature check
        assert counts["unsigned"] >= 3 * att.sent_frames and counts.get("quarantines", 0) == 0
    else:  # refused by the plausibility checks and the numbering: nothing forged was applied
        assert counts["seq_jump"] + counts.get("implausible_total", 0) + counts.get("implausible_move", 0) > 0
        assert counts.get("quarantines", 0) == 0


def test_a_leaked_key_still_forges_no_task_total(tmp_path, clean):
    """The attacker has the key: its frames verify, and the plausibility checks refuse them."""
    s = presets.get("paper-fixed")
    _, truth, records, flight, att = fly(s, key=KEY, log_dir=tmp_path,
                                         attack=lambda f: Attacker(f, forged_totals(key=KEY)))
    _check(truth, records, clean["signed"])
    counts = refused(flight)
    assert counts.get("unsigned", 0) == 0 and counts["seq_jump"] + counts.get("implausible_total", 0) >= att.sent_frames


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_a_replayed_capture_of_a_real_flight_is_refused_and_the_mission_completes(tmp_path, clean, signed):
    s = presets.get("paper-fixed")
    key = KEY if signed else None
    listen = lambda f: Attacker(f, lambda att, flight, now: [], start_s=0.0)  # noqa: E731 -- record only
    _, _, _, _, recorder = fly(s, key=key, log_dir=tmp_path / "first", attack=listen)
    capture = recorder.heard
    assert len(capture) > 1000
    _, truth, records, flight, att = fly(s, key=key, log_dir=tmp_path / "second",
                                         attack=lambda f: Attacker(f, replay_of(capture, 0.0), every_s=0.05, start_s=0.0))
    counts = refused(flight)
    assert att.sent_frames > 1000
    if signed:  # older signing timestamps than the streams' last: replays, and no decision changed
        _check(truth, records, clean["signed"])
        assert counts["replayed"] + counts.get("stale", 0) > 1000
    else:
        # the same deterministic mission again: the capture's numbers line up with the live streams,
        # so it is a sender on the peers' own numbering that contradicts them; they are quarantined
        # and planned without, and the mission still completes (docs/security.md, "Attacks tried")
        _check(truth, records, None)
        assert counts["seq_jump"] + counts.get("two_sources", 0) > 1000 and counts["quarantines"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_a_flood_of_junk_is_dropped(tmp_path, clean, signed):
    """10 000 frames per simulated second for 20 s of the mission: half random bytes, half well
    formed frames as drone 1's with random numbers and values."""
    s = presets.get("paper-fixed")
    key = KEY if signed else None
    _, truth, records, flight, att = fly(s, key=key, log_dir=tmp_path,
                                         attack=lambda f: Attacker(f, _bounded(flood(), f.fleet_start + 20.0)))
    # signed, the junk changes nothing; unsigned, its well formed frames with random numbers hit a
    # peer's stream often enough to quarantine it for a while: the mission still completes
    _check(truth, records, clean["signed"] if signed else None)
    counts = refused(flight)
    assert att.sent_frames > 5000  # datagrams of 30 frames
    assert counts["garbage_bytes"] > 0


def _bounded(plan, until_s: float):
    def bounded(att, flight, now):
        return plan(att, flight, now) if now < until_s else []
    return bounded


@pytest.fixture(scope="module")
def grid8_clean(tmp_path_factory):
    """The unattacked grid-8 flight's decisions, flown once (unsigned): signing changes no
    decision either, so the signed attacked flight is held to the same ones."""
    _, truth, records, _, _ = fly(presets.get("grid-8"), key=None, log_dir=tmp_path_factory.mktemp("grid8-clean"),
                                  max_steps=60)
    assert truth["all_tasks_done"] and truth["all_home"], truth
    return decisions(records)


@pytest.mark.slow
@pytest.mark.xdist_group("grid8-attacks")  # one worker: the clean flight is flown once for both
@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_grid8_forged_totals_change_no_decision(tmp_path, grid8_clean, signed):
    s = presets.get("grid-8")
    key = KEY if signed else None
    _, truth, records, flight, _ = fly(s, key=key, log_dir=tmp_path / "attacked", max_steps=60,
                                       attack=lambda f: Attacker(f, forged_totals()))
    _check(truth, records, grid8_clean)


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_the_issues_script_over_a_real_socket_is_refused(signed, monkeypatch):
    """The 20-line script of issue 27, as written with pymavlink's mavutil, against a companion's
    fleet link on a real UDP socket: D0..D3 = the full lengths as drone 1's companion."""
    import numpy as np
    from pymavlink import mavutil

    from onboard.clock import SimClock
    from onboard.fleetlink import FleetLink
    from onboard.link import Link
    from wire.address import free_udp_port

    s = presets.get("paper-fixed")
    port = free_udp_port()
    own = Link(0, s.n_drones, "udpin:127.0.0.1:0", own_only=True, flag="--autopilot", signing_key=KEY if signed else None,
               clock=SimClock(1.0))
    fl = FleetLink(0, s, f"udpin:127.0.0.1:{port}", own, np.array([[1, 1], [1, 3], [3, 1], [3, 3]]), np.array([5] * 4))
    dialect = mavutil.current_dialect
    monkeypatch.setenv("MAVLINK20", "1")  # the script speaks MAVLink 2, as the companions do
    mavutil.set_dialect("common")
    script = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=2, source_component=191)
    try:
        for _ in range(3):
            for j in range(4):
                script.mav.named_value_int_send(1000, f"D{j}".encode(), 5)
        got = 0
        for _ in range(50):
            fl.poll(0.05)
            got = sum(fl.stats[k] for k in ("unsigned", "implausible_total"))
            if got >= 12:
                break
        assert fl.board.remaining == {0: 5, 1: 5, 2: 5, 3: 5}  # not one unit believed
        assert fl.stats["unsigned" if signed else "implausible_total"] == 12
    finally:
        script.close()
        fl.close()
        own.close()
        monkeypatch.delenv("MAVLINK20")
        mavutil.set_dialect(dialect)
