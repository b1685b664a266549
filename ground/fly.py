"""`modn fly`: the whole mission on one machine — the simulated fleet and K onboard
agents on loopback — and the mission report beside a pure simulation of the same policy.

Ground-side, not companion code: it starts ``sitl_bridge.Fleet`` in this process and one
real subprocess ``python -m modn onboard`` per drone, as on K companion computers (the
process handling is ground/harness.py's; the report is ground/report.py's).

Order of start: the agents first (each binds its port and says so on stdout), then the
fleet, so simulated time 0 finds every companion listening; every agent is given the same
mission-clock epoch (``start_at``), a step boundary after the take-off, so all K decide on
one shared step grid. Everything is bounded in wall time and cleaned up (children are
terminated by their own pid).
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mission import MissionEnv, Missions, Scenario, sample_missions
from mission.errors import InputError
from wire.address import free_udp_port
from onboard.runtime import load_bundle
from onboard.shield import default_margin, shield_actions

from sitl_bridge.endpoints import SitlEndpoints
from sitl_bridge.faults import parse_faults
from sitl_bridge.fleet import Fleet

from .harness import Children, mission_epoch, modn_command
from .report import format_report, mission_report

__all__ = ["fly_mission", "format_report", "simulate"]


def simulate(runtime, s: Scenario, missions: Missions, margin: float, max_steps: int) -> dict:
    """Fly the bundle greedily in MissionEnv on the same mission, shielded the same way."""
    env = MissionEnv(s, num_envs=1, autoreset=False)
    obs, _ = env.reset(missions=missions)
    vetoes, info, terminated = 0, None, np.zeros(1, bool)
    for _ in range(max_steps):
        greedy = runtime.q_fleet(obs)[:, 0, :].argmax(axis=-1)[None]  # (1, K)
        executed, vetoed = shield_actions(s, env.pos, env.battery, greedy, margin)
        vetoes += int(vetoed.sum())
        obs, _, terminated, _, info = env.step(executed)
        if info["ended"][0]:
            break
    ret = env.return_energy()[0]
    return {
        "completed": bool(terminated[0]), "success": bool(info["success"][0]), "steps": int(info["steps"][0]),
        "tasks_done": int((env.remaining[0] == 0).sum()), "energy_left": np.round(env.battery[0], 3).tolist(),
        "reserve_violations": int((env.battery[0] < ret - 1e-9).sum()), "vetoes": vetoes,
    }


#: the ways `modn fly` links the companions (docs/onboard.md, "Links"): each on its own vehicle's
#: endpoint (udp, tcp, serial) plus the fleet network, or all on the fleet's one radio network
LINKS = ("udp", "tcp", "serial", "radio")


def _agent_cmd(bundle: str, k: int, links: list[str], log: Path, speed: float, start_at: float,
               max_steps: int, margin: float | None, key_file: Path | None, timeout_s: float) -> list[str]:
    """``links``: ["--connect", URL] or ["--autopilot", URL, "--fleet", URL, "--mission", FILE, "--tlog", FILE]."""
    cmd = modn_command("onboard", "--bundle", bundle, "--drone", str(k), *links,
                       "--log", str(log), "--speed", repr(speed),
                       "--start-at", repr(start_at), "--max-steps", str(max_steps), "--timeout", f"{timeout_s:.1f}")
    if margin is not None:
        cmd += ["--margin", repr(margin)]
    if key_file is not None:
        cmd += ["--signing-key", str(key_file)]
    return cmd


def fly_mission(bundle, scenario: Scenario | None = None, missions: Missions | None = None, seed: int = 0,
                speed: float = 10.0, faults: str | None = None, signing_key: bytes | None = None,
                max_steps: int | None = None, margin: float | None = None, log_dir=None,
                timeout_s: float | None = None, simulated: bool = False, link: str = "udp",
                gcs: tuple[str, int] | None = None) -> dict:
    """Fly one mission with the fleet and K onboard agents; returns the mission report.

    ``scenario`` (if given) must be the bundle's; ``missions`` (one mission) defaults to the
    one drawn from ``seed``. ``faults`` is the fleet's fault spec (sitl_bridge.faults).
    ``simulated``: the agents run in this process on one manual clock with the fleet
    (ground/simflight.py) instead of as processes on loopback in real time — deterministic,
    as fast as the CPU allows, ``speed`` unused; the same report (``link`` udp or radio).
    ``link``: one of LINKS. ``gcs``: forward every vehicle's and companion's traffic to this UDP
    address, as mavlink-router would. The logs folder gets drone{k}.jsonl, drone{k}.tlog and
    fleet.tlog (not in radio mode's real-time flight, whose companions have no tlog).
    """
    if link not in LINKS:
        raise InputError(f"--link must be one of {', '.join(LINKS)}, got {link!r}")
    if simulated and link in ("tcp", "serial"):
        raise InputError(f"a simulated (manual clock) flight runs over memory datagrams: --link {link} needs real time")
    bundle = str(bundle)
    runtime = load_bundle(bundle, scenario=scenario)
    s = runtime.scenario
    if not (math.isfinite(speed) and 0 < speed <= 200):
        raise InputError(f"speed must be in (0, 200], got {speed!r}")
    parse_faults(faults, s.n_drones)  # a bad spec fails here, before anything starts
    if missions is None:
        missions = sample_missions(s, 1, seed)
    missions.check(s)
    if len(missions) != 1:
        raise InputError(f"fly flies one mission, got {len(missions)}")
    steps_cap = max_steps or s.max_steps
    if steps_cap < 1:
        raise InputError(f"max_steps must be >= 1, got {steps_cap}")
    used_margin = default_margin(s) if margin is None else float(margin)
    sim = simulate(runtime, s, missions, used_margin, steps_cap)

    logs = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="modn-fly-"))
    logs.mkdir(parents=True, exist_ok=True)
    dt = s.step_seconds
    start_at = mission_epoch(s)
    # simulated budget: take-off, every step, then return and landing; wall = that at speed, plus start-up
    sim_budget = start_at + steps_cap * dt + 300.0
    wall_budget = timeout_s if timeout_s is not None else sim_budget / speed + 60.0
    agent_timeout = wall_budget - 5.0
    if simulated:
        return _fly_simulated(bundle, s, missions, seed, faults, signing_key, steps_cap, margin, start_at, sim_budget,
                              logs, sim, used_margin, link)
    key_file = None
    if signing_key is not None:
        key_file = logs / "signing.key"
        fd = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(signing_key)

    ports = [free_udp_port() for _ in range(s.n_drones)]
    children = Children()
    fleet = None
    truth = None
    endpoints = None
    summaries: list[dict | None] = [None] * s.n_drones
    t0 = time.monotonic()
    deadline = t0 + wall_budget
    try:
        (logs / "mission.json").write_text(missions.to_json(s))  # what was flown (replay, plot-flight read it)
        if link == "radio":
            outs = [("127.0.0.1", p) for p in ports] + ([gcs] if gcs is not None else [])
            agent_links = [["--connect", f"udpin:127.0.0.1:{p}"] for p in ports]
        else:
            mission_file = logs / "mission.json"
            for name in [f"drone{k}.tlog" for k in range(s.n_drones)] + ["fleet.tlog"]:
                (logs / name).unlink(missing_ok=True)
            endpoints = SitlEndpoints(link, s.n_drones, ports, gcs=gcs, tlog_path=logs / "fleet.tlog").start()
            outs = [endpoints.address]
            agent_links = [["--autopilot", url, "--fleet", endpoints.fleet_url(), "--mission", str(mission_file),
                            "--tlog", str(logs / f"drone{k}.tlog")] for k, url in enumerate(endpoints.vehicle_urls())]
        for k in range(s.n_drones):
            log = logs / f"drone{k}.jsonl"
            log.unlink(missing_ok=True)
            children.spawn(_agent_cmd(bundle, k, agent_links[k], log, speed, start_at, steps_cap, margin, key_file,
                                      agent_timeout), stderr_path=logs / f"drone{k}.stderr")
        for k, p in enumerate(children.procs):  # each agent says when it listens
            line = children.read_json(p, min(deadline, time.monotonic() + 60))
            if not line or line.get("event") != "listening":
                raise RuntimeError(f"onboard agent {k} did not start: see {logs / f'drone{k}.stderr'}")
        fleet = Fleet(s, missions, seed=seed, speed=speed, outs=outs, faults=faults, signing_key=signing_key).start()
        if endpoints is not None:
            endpoints.attach(fleet.address)
        for k, p in enumerate(children.procs):
            summaries[k] = (children.read_json(p, deadline) or {}).get("summary")
        children.wait_all(deadline)
        time.sleep(min(0.5, 5.0 / speed))  # let the last telemetry settle into the ground truth
    finally:
        children.stop()
        truth = fleet.stop() if fleet is not None else None
        if endpoints is not None:
            endpoints.stop()
        if key_file is not None:
            key_file.unlink(missing_ok=True)  # the key lived only as long as the flight
    wall_s = time.monotonic() - t0
    if fleet is not None and fleet.error is not None:
        raise RuntimeError(f"the simulated fleet failed: {fleet.error!r}")
    report = mission_report(s, truth, summaries, sim, start_at, speed, faults, wall_s, logs, used_margin,
                            [p.returncode for p in children.procs])
    if endpoints is not None:  # what the vehicle endpoints could not deliver (a full stream buffer)
        report["link"] = link
        report["endpoint_drops"] = [int(getattr(e, "stats", {}).get("dropped_frames", 0))
                                    for e in endpoints.router.endpoints]
    return report


def _fly_simulated(bundle: str, s: Scenario, missions: Missions, seed: int, faults: str | None,
                   signing_key: bytes | None, steps_cap: int, margin: float | None, start_at: float,
                   sim_budget: float, logs: Path, sim: dict, used_margin: float, link: str = "udp") -> dict:
    """The agents as `modn onboard` configures them, in this process, on one manual clock."""
    from onboard.loop import AgentConfig

    from .simflight import SimFlight

    runtimes = [load_bundle(bundle, drone=k, scenario=s) for k in range(s.n_drones)]
    for name in [f"drone{k}.{ext}" for k in range(s.n_drones) for ext in ("jsonl", "tlog")] + ["fleet.tlog"]:
        (logs / name).unlink(missing_ok=True)
    (logs / "mission.json").write_text(missions.to_json(s))  # what was flown (replay and plot-flight read it)
    cfg = AgentConfig(start_at=start_at, max_steps=steps_cap, margin=margin)
    t0 = time.monotonic()
    flight = SimFlight(runtimes, log_dir=logs, config=cfg, missions=missions, seed=seed, faults=faults,
                       signing_key=signing_key, links="radio" if link == "radio" else "vehicle", tlogs=True)
    summaries, truth, _ = flight.run(sim_s=sim_budget, settle_s=5.0)
    codes = [0 if sm["ok"] else 1 for sm in summaries]
    report = mission_report(s, truth, summaries, sim, start_at, 1.0, faults, time.monotonic() - t0, logs,
                            used_margin, codes)
    report["clock"] = "manual"
    return report
