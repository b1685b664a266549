"""Replay: every decision of one companion rebuilt offline from its tlog (docs/onboard.md, "Replay").

The tlog holds every frame the companion received and sent, in the order it handled them
(onboard/link.py and onboard/fleetlink.py write it). Fed back through the same link parsing,
the same world model and the same decision function (onboard/decision.py), with the clock set
to each frame's stamp, it gives the state each decision was taken on, and the Q-values and the
shield give the action; the flown action is the NAMED_VALUE_FLOAT ``ACTION`` the companion sent
at that instant (wire/fleetnet.py). The world model then moves on with the flown action, as
the companion's did, so one disagreement does not hide the next.

What the tlog cannot hold: the bundle (given), and for a companion on ``--autopilot`` its task
list (the mission file; by default ``mission.json`` beside the tlog, where `modn fly` writes it).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mission import Action
from mission.loopguard import MissionStallCounter
from mission.errors import InputError
from mission.missions import read_mission_file
from onboard.decision import decide
from onboard.fleetlink import FleetLink
from onboard.link import Link
from onboard.loop import AgentConfig
from onboard.runtime import load_bundle
from onboard.shield import Shield
from onboard.world import WorldModel
from wire.fleetnet import ACTION_NAME, HOLD_ACTION, PARK_ACTION
from wire.ids import COMPANION_COMPONENT, VEHICLE_COMPONENT
from wire.taskboard import message_name
from wire.tlog import read_tlog


class ReplayClock:
    """The companion's simulated clock, set to each tlog stamp in turn."""

    synced = True
    rate = 1.0

    def __init__(self) -> None:
        self.t = 0.0
        self.source = self

    def monotonic(self) -> float:
        return self.t

    def observe(self, sim_s: float, wall=None, weak: bool = False) -> bool:
        return math.isfinite(sim_s) and 0 <= sim_s < 1e7  # the first check the live clock makes

    def now(self, wall=None) -> float:
        return self.t


def _decode(records):
    parser = mavlink2.MAVLink(None)
    out = []
    for r in records:
        try:
            msg = parser.decode(bytearray(r.frame))
        except Exception:  # a frame the companion accepted always decodes; anything else is not ours
            continue
        out.append((r.usec, msg))
    return out


def _own_sysid(msgs) -> int:
    for _, m in msgs:
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcComponent() == COMPANION_COMPONENT \
                and message_name(m) == ACTION_NAME:
            return m.get_srcSystem()
    raise InputError("the tlog holds no decision (no NAMED_VALUE_FLOAT ACTION from a companion, component 191)")


def replay(tlog, bundle, mission=None, margin: float | None = None) -> dict:
    """``{"decisions": N, "agree": M, "first_divergence": None or {...}, "drone": k, ...}``."""
    tlog = Path(tlog)
    records, note = read_tlog(tlog)
    msgs = _decode(records)
    sysid = _own_sysid(msgs)
    k = sysid - 1
    rt = load_bundle(bundle, drone=k) if k >= 0 else None
    s = rt.scenario
    if not k < s.n_drones:
        raise InputError(f"the tlog is drone {k}'s, the bundle's scenario has {s.n_drones} drones")
    # a companion on its own flight controller hears no task board from it: it flew from a mission file
    own_only = not any(m.get_type() == "NAMED_VALUE_INT" and m.get_srcComponent() == VEHICLE_COMPONENT
                       for _, m in msgs)
    clock = ReplayClock()
    link = Link(k, s.n_drones, "udpin:127.0.0.1:0", clock=clock, own_only=own_only, flag="replay")
    link.close()  # its socket is never used: frames come from the tlog
    cfg = AgentConfig(margin=margin)
    fleet = None
    if own_only:
        mission = Path(mission) if mission is not None else tlog.parent / "mission.json"
        if not mission.exists():
            raise InputError(f"{tlog} is a companion's on its own autopilot link: its task list is the mission "
                             f"file it flew, give --mission (no {mission})")
        ms, missions = read_mission_file(mission)
        if ms.to_dict() != s.to_dict():
            raise InputError(f"--mission {mission} is for scenario {ms.name!r}, not the bundle's {s.name!r}")
        fleet = FleetLink(k, s, "udpin:127.0.0.1:0", link, missions.task_xy[0], missions.lengths[0])
        fleet.close()
    world = WorldModel(s, k, cfg.stale_periods * cfg.position_period_s, cfg.stale_periods * cfg.battery_period_s,
                       peers_may_age=own_only)
    shield = Shield(s, cfg.margin)
    guard = None if rt.stall_limit is None else MissionStallCounter(rt.stall_limit)  # as the Agent keeps it
    # the tlog counts from a Unix instant; the decisions carry simulated ms: the offset between them
    offset = None
    for usec, m in msgs:
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.get_srcSystem() == sysid:
            offset = usec / 1e6 - m.time_boot_ms / 1000.0
            break
    decisions = agree = 0
    first = None
    for usec, m in msgs:
        clock.t = usec / 1e6 - offset
        src, comp, kind = m.get_srcSystem(), m.get_srcComponent(), m.get_type()
        if (src, comp) == (sysid, COMPANION_COMPONENT):  # what the companion sent
            if kind != "NAMED_VALUE_FLOAT" or message_name(m) != ACTION_NAME:
                continue
            now = clock.t
            if fleet is not None:
                own = link.own
                if own.image_count >= 0:
                    fleet.progress.update(own.image_count, own.image_ms / 1000.0, fleet.board, k)
            state = world.observe(link, now)
            d = decide(rt, shield, s, k, state, guard)
            flown = int(round(m.value))
            decisions += 1
            if d.executed == flown:
                agree += 1
            elif first is None:
                first = {"decision": decisions - 1, "t": round(now, 3), "state": state.to_log(),
                         "problem": state.problem, "q": None if d.q is None else np.round(d.q, 5).tolist(),
                         "replayed": d.executed, "flown": flown}
            executed = int(Action.HOVER) if flown in (HOLD_ACTION, PARK_ACTION) else flown
            world.commit(state, executed)
            if fleet is not None and flown >= 0:
                fleet.progress.decided(state.pos[k], flown, now)
        elif comp == VEHICLE_COMPONENT:
            link._accept(m, ("tlog", 0), clock.t)
        elif fleet is not None and comp == COMPANION_COMPONENT:
            fleet._accept(m, clock.t)
    return {"drone": k, "decisions": decisions, "agree": agree, "first_divergence": first,
            "frames": len(records), "link": "autopilot+fleet" if own_only else "radio", "tlog_note": note}
