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

import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mission import MissionEnv, Missions, Scenario, sample_missions
from mission.baselines import planner_policy
from mission.errors import InputError
from mission.loopguard import StallCounter
from wire.address import free_udp_port
from onboard.runtime import load_bundle
from onboard.reserve import late_share_exact, ratio_bound_exact
from onboard.shield import default_margin, shield_actions

from sitl_bridge.endpoints import SitlEndpoints
from sitl_bridge.faults import parse_faults
from sitl_bridge.fleet import Fleet

from .fly_settings import LINKS, FlySettings
from .harness import Children, mission_epoch, modn_command
from .report import format_report, mission_report

__all__ = ["FlySettings", "LINKS", "fly_mission", "format_report", "simulate"]


def simulate(runtime, s: Scenario, missions: Missions, margin: float, max_steps: int) -> dict:
    """Fly the bundle greedily in MissionEnv on the same mission, shielded the same way."""
    env = MissionEnv(s, num_envs=1, autoreset=False)
    obs, _ = env.reset(missions=missions)
    vetoes, info, terminated = 0, None, np.zeros(1, bool)
    guard = None if runtime.stall_limit is None else StallCounter(runtime.stall_limit)  # as each Agent keeps it
    handed_at = None
    for step in range(max_steps):
        if guard is not None and guard.update(env.remaining.sum(axis=1))[0]:
            handed_at = step if handed_at is None else handed_at
            greedy = planner_policy(env)
        else:
            greedy = runtime.q_fleet(obs)[:, 0, :].argmax(axis=-1)[None]  # (1, K)
        # the adaptive reserve as the agents keep it, where the measured energy is the model's (onboard/reserve.py)
        ratio, late = ratio_bound_exact(s, s.battery - env.battery), late_share_exact(s, step)
        executed, vetoed = shield_actions(s, env.pos, env.battery, greedy, margin, ratio, late)
        vetoes += int(vetoed.sum())
        obs, _, terminated, _, info = env.step(executed)
        if info["ended"][0]:
            break
    ret = env.return_energy()[0]
    return {
        "completed": bool(terminated[0]), "success": bool(info["success"][0]), "steps": int(info["steps"][0]),
        "tasks_done": int((env.remaining[0] == 0).sum()), "energy_left": np.round(env.battery[0], 3).tolist(),
        "reserve_violations": int((env.battery[0] < ret - 1e-9).sum()), "vetoes": vetoes,
        "loop_guard_step": handed_at,
    }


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


@dataclasses.dataclass
class _Plan:
    """What a flight is, worked out and checked before anything starts."""

    bundle: str
    cfg: FlySettings
    s: Scenario
    missions: Missions
    steps_cap: int
    used_margin: float
    sim: dict           # the pure simulation of the same policy on the same mission
    logs: Path
    start_at: float     # the mission clock's epoch, simulated s
    sim_budget: float   # simulated s: take-off, every step, then return and landing
    wall_budget: float  # wall s for the whole flight


def fly_mission(bundle, settings: FlySettings | None = None, *, scenario: Scenario | None = None,
                missions: Missions | None = None, signing_key: bytes | None = None, log_dir=None,
                gcs: tuple[str, int] | None = None, **changes) -> dict:
    """Fly one mission with the fleet and K onboard agents; returns the mission report.

    ``settings`` (ground/fly_settings.py; keywords in ``changes`` override its fields: ``seed``,
    ``speed``, ``faults``, ``max_steps``, ``margin``, ``timeout_s``, ``link``, ``simulated``).
    ``scenario`` (if given) must be the bundle's; ``missions`` (one mission) defaults to the
    one drawn from ``seed``. ``faults`` is the fleet's fault spec (sitl_bridge.faults).
    ``simulated``: the agents run in this process on one manual clock with the fleet
    (ground/simflight.py) instead of as processes on loopback in real time — deterministic,
    as fast as the CPU allows, ``speed`` unused; the same report (``link`` udp or radio).
    ``gcs``: forward every vehicle's and companion's traffic to this UDP address, as
    mavlink-router would. The logs folder gets drone{k}.jsonl, drone{k}.tlog and fleet.tlog
    (not in radio mode's real-time flight, whose companions have no tlog).
    """
    cfg = dataclasses.replace(settings or FlySettings(), **changes)
    plan = _plan(str(bundle), cfg, scenario, missions, log_dir)
    if cfg.simulated:
        return _fly_simulated(plan, signing_key)
    return _fly_processes(plan, signing_key, gcs)


def _plan(bundle: str, cfg: FlySettings, scenario: Scenario | None, missions: Missions | None, log_dir) -> _Plan:
    """Every check of the flight, before anything is written or started."""
    if cfg.simulated and cfg.link in ("tcp", "serial"):
        raise InputError(f"a simulated (manual clock) flight runs over memory datagrams: --link {cfg.link} needs real time")
    logs = Path(log_dir) if log_dir is not None else None
    if logs is not None and logs.exists() and not logs.is_dir():
        raise InputError(f"--logs {logs}: is a file, not a folder")
    runtime = load_bundle(bundle, scenario=scenario)
    s = runtime.scenario
    try:
        parse_faults(cfg.faults, s.n_drones)  # a bad spec fails here, before anything starts
    except InputError as exc:
        raise InputError(f"--faults: {str(exc).removeprefix('faults: ')}") from None
    if missions is None:
        missions = sample_missions(s, 1, cfg.seed)
    missions.check(s)
    if len(missions) != 1:
        raise InputError(f"fly flies one mission, got {len(missions)}")
    steps_cap = cfg.max_steps or s.max_steps
    used_margin = default_margin(s) if cfg.margin is None else float(cfg.margin)
    sim = simulate(runtime, s, missions, used_margin, steps_cap)
    logs = logs if logs is not None else Path(tempfile.mkdtemp(prefix="modn-fly-"))
    logs.mkdir(parents=True, exist_ok=True)
    start_at = mission_epoch(s)
    sim_budget = start_at + steps_cap * s.step_seconds + 300.0
    wall_budget = cfg.timeout_s if cfg.timeout_s is not None else sim_budget / cfg.speed + 60.0
    return _Plan(bundle, cfg, s, missions, steps_cap, used_margin, sim, logs, start_at, sim_budget, wall_budget)


@dataclasses.dataclass
class _Processes:
    """The running pieces of a real-time flight, stopped in :func:`_stop` whatever happened."""

    children: Children
    fleet: Fleet | None = None
    endpoints: SitlEndpoints | None = None
    key_file: Path | None = None


def _fly_processes(plan: _Plan, signing_key: bytes | None, gcs) -> dict:
    """The fleet in this process, one `modn onboard` process per drone, on loopback in real time."""
    s, logs = plan.s, plan.logs
    run = _Processes(Children())
    summaries: list[dict | None] = [None] * s.n_drones
    t0 = time.monotonic()
    deadline = t0 + plan.wall_budget
    try:
        run.key_file = _write_key(logs, signing_key)
        (logs / "mission.json").write_text(plan.missions.to_json(s))  # what was flown (replay, plot-flight read it)
        outs, agent_links = _open_links(plan, run, gcs, signing_key)
        _spawn_agents(plan, run, agent_links)
        run.fleet = Fleet(s, plan.missions, seed=plan.cfg.seed, speed=plan.cfg.speed, outs=outs,
                          faults=plan.cfg.faults, signing_key=signing_key).start()
        if run.endpoints is not None:
            run.endpoints.attach(run.fleet.address)
        for k, p in enumerate(run.children.procs):
            summaries[k] = (run.children.read_json(p, deadline) or {}).get("summary")
        run.children.wait_all(deadline)
        time.sleep(min(0.5, 5.0 / plan.cfg.speed))  # let the last telemetry settle into the ground truth
    finally:
        truth = _stop(run)
    if run.fleet is not None and run.fleet.error is not None:
        raise RuntimeError(f"the simulated fleet failed: {run.fleet.error!r}")
    report = mission_report(s, truth, summaries, plan.sim, plan.start_at, plan.cfg.speed, plan.cfg.faults,
                            time.monotonic() - t0, logs, plan.used_margin, [p.returncode for p in run.children.procs])
    if run.endpoints is not None:  # what the vehicle endpoints could not deliver (a full stream buffer)
        report["link"] = plan.cfg.link
        report["endpoint_drops"] = [int(getattr(e, "stats", {}).get("dropped_frames", 0))
                                    for e in run.endpoints.router.endpoints]
    return report


def _write_key(logs: Path, signing_key: bytes | None) -> Path | None:
    """The signing key as a file only its owner reads, for the companions' --signing-key."""
    if signing_key is None:
        return None
    key_file = logs / "signing.key"
    fd = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(signing_key)
    return key_file


def _open_links(plan: _Plan, run: _Processes, gcs, signing_key: bytes | None = None) -> tuple[list, list[list[str]]]:
    """Where the fleet sends (``outs``) and each companion's link flags: the fleet's one radio
    network, or each vehicle's own endpoint plus the fleet network (``run.endpoints``)."""
    s, logs = plan.s, plan.logs
    ports = [free_udp_port() for _ in range(s.n_drones)]
    if plan.cfg.link == "radio":
        outs = [("127.0.0.1", p) for p in ports] + ([gcs] if gcs is not None else [])
        return outs, [["--connect", f"udpin:127.0.0.1:{p}"] for p in ports]
    for name in [f"drone{k}.tlog" for k in range(s.n_drones)] + ["fleet.tlog"]:
        (logs / name).unlink(missing_ok=True)
    run.endpoints = SitlEndpoints(plan.cfg.link, s.n_drones, ports, gcs=gcs, tlog_path=logs / "fleet.tlog",
                                  key=signing_key).start()  # the fleet network's hub checks and counts too
    links = [["--autopilot", url, "--fleet", run.endpoints.fleet_url(), "--mission", str(logs / "mission.json"),
              "--tlog", str(logs / f"drone{k}.tlog")] for k, url in enumerate(run.endpoints.vehicle_urls())]
    return [run.endpoints.address], links


def _spawn_agents(plan: _Plan, run: _Processes, agent_links: list[list[str]]) -> None:
    """One `modn onboard` per drone; each says on stdout when it listens (before the fleet starts,
    so simulated time 0 finds every companion listening)."""
    logs, cfg = plan.logs, plan.cfg
    agent_timeout = plan.wall_budget - 5.0
    for k in range(plan.s.n_drones):
        log = logs / f"drone{k}.jsonl"
        log.unlink(missing_ok=True)
        run.children.spawn(_agent_cmd(plan.bundle, k, agent_links[k], log, cfg.speed, plan.start_at, plan.steps_cap,
                                      cfg.margin, run.key_file, agent_timeout), stderr_path=logs / f"drone{k}.stderr")
    deadline = time.monotonic() + plan.wall_budget
    for k, p in enumerate(run.children.procs):
        line = run.children.read_json(p, min(deadline, time.monotonic() + 60))
        if not line or line.get("event") != "listening":
            raise RuntimeError(f"onboard agent {k} did not start: see {logs / f'drone{k}.stderr'}")


def _stop(run: _Processes) -> dict | None:
    """Stop the children, the fleet (its ground truth is returned) and the endpoints; delete the key."""
    run.children.stop()
    truth = run.fleet.stop() if run.fleet is not None else None
    if run.endpoints is not None:
        run.endpoints.stop()
    if run.key_file is not None:
        run.key_file.unlink(missing_ok=True)  # the key lived only as long as the flight
    return truth


def _fly_simulated(plan: _Plan, signing_key: bytes | None) -> dict:
    """The agents as `modn onboard` configures them, in this process, on one manual clock."""
    from onboard.loop import AgentConfig

    from .simflight import SimFlight

    s, logs, cfg = plan.s, plan.logs, plan.cfg
    runtimes = [load_bundle(plan.bundle, drone=k, scenario=s) for k in range(s.n_drones)]
    for name in [f"drone{k}.{ext}" for k in range(s.n_drones) for ext in ("jsonl", "tlog")] + ["fleet.tlog"]:
        (logs / name).unlink(missing_ok=True)
    (logs / "mission.json").write_text(plan.missions.to_json(s))  # what was flown (replay and plot-flight read it)
    agent = AgentConfig(start_at=plan.start_at, max_steps=plan.steps_cap, margin=cfg.margin)
    t0 = time.monotonic()
    flight = SimFlight(runtimes, log_dir=logs, config=agent, missions=plan.missions, seed=cfg.seed, faults=cfg.faults,
                       signing_key=signing_key, links="radio" if cfg.link == "radio" else "vehicle", tlogs=True)
    summaries, truth, _ = flight.run(sim_s=plan.sim_budget, settle_s=5.0)
    codes = [0 if sm["ok"] else 1 for sm in summaries]
    report = mission_report(s, truth, summaries, plan.sim, plan.start_at, 1.0, cfg.faults, time.monotonic() - t0,
                            logs, plan.used_margin, codes)
    report["clock"] = "manual"
    return report
