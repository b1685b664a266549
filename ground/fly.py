"""`modn fly`: the whole mission on one machine — the simulated fleet and K onboard
agents on loopback — and the mission report beside a pure simulation of the same policy.

This module is the ground-side harness, not companion code: it starts
``sitl_bridge.Fleet`` (imported lazily, so ``import onboard`` stays numpy + pymavlink) and
one real subprocess ``python -m modn onboard`` per drone, as on K companion computers.

Order of start: the agents first (each binds its port and says so on stdout), then the
fleet, so simulated time 0 finds every companion listening; every agent is given the same
mission-clock epoch (``start_at``), a step boundary after the take-off, so all K decide on
one shared step grid. Everything is bounded in wall time and cleaned up (children are
terminated by their own pid).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mission import MissionEnv, Missions, Scenario, sample_missions

from onboard.runtime import load_bundle
from onboard.shield import default_margin, shield_actions

#: simulated seconds from fleet start by which every drone should be up (climb 10 m takes 4 s)
TAKEOFF_BUDGET_S = 12.0
#: |fleet steps - simulation steps| that still counts as "the same mission" (link and timing noise)
STEP_TOLERANCE = 3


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


def _agent_cmd(bundle: str, k: int, port: int, log: Path, speed: float, start_at: float,
               max_steps: int, margin: float | None, key_file: Path | None, timeout_s: float) -> list[str]:
    cmd = [sys.executable, "-m", "modn", "onboard", "--bundle", bundle, "--drone", str(k),
           "--connect", f"udpin:127.0.0.1:{port}", "--log", str(log), "--speed", repr(speed),
           "--start-at", repr(start_at), "--max-steps", str(max_steps), "--timeout", f"{timeout_s:.1f}"]
    if margin is not None:
        cmd += ["--margin", repr(margin)]
    if key_file is not None:
        cmd += ["--signing-key", str(key_file)]
    return cmd


def _read_json_line(stream, deadline: float) -> dict | None:
    """The next JSON line a child prints (its stdout is a pipe), or None at EOF / deadline."""
    import select

    buf = b""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([stream], [], [], max(0.0, min(0.2, deadline - time.monotonic())))
        if not ready:
            continue
        chunk = os.read(stream.fileno(), 1)
        if not chunk:
            return None
        if chunk == b"\n":
            try:
                return json.loads(buf)
            except json.JSONDecodeError:
                buf = b""
                continue
        buf += chunk
    return None


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    end = time.monotonic() + 5
    for p in procs:
        try:
            p.wait(max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def fly_mission(bundle, scenario: Scenario | None = None, missions: Missions | None = None, seed: int = 0,
                speed: float = 10.0, faults: str | None = None, signing_key: bytes | None = None,
                max_steps: int | None = None, margin: float | None = None, log_dir=None,
                timeout_s: float | None = None) -> dict:
    """Fly one mission with the fleet and K onboard agents; returns the mission report.

    ``scenario`` (if given) must be the bundle's; ``missions`` (one mission) defaults to the
    one drawn from ``seed``. ``faults`` is the fleet's fault spec (sitl_bridge.faults).
    """
    from sitl_bridge.fleet import Fleet
    from sitl_bridge.faults import parse_faults

    bundle = str(bundle)
    runtime = load_bundle(bundle, scenario=scenario)
    s = runtime.scenario
    if not (math.isfinite(speed) and 0 < speed <= 200):
        raise ValueError(f"speed must be in (0, 200], got {speed!r}")
    parse_faults(faults, s.n_drones)  # a bad spec fails here, before anything starts
    if missions is None:
        missions = sample_missions(s, 1, seed)
    missions.check(s)
    if len(missions) != 1:
        raise ValueError(f"fly flies one mission, got {len(missions)}")
    steps_cap = max_steps or s.max_steps
    if steps_cap < 1:
        raise ValueError(f"max_steps must be >= 1, got {steps_cap}")
    used_margin = default_margin(s) if margin is None else float(margin)
    sim = simulate(runtime, s, missions, used_margin, steps_cap)

    logs = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="modn-fly-"))
    logs.mkdir(parents=True, exist_ok=True)
    key_file = None
    if signing_key is not None:
        key_file = logs / "signing.key"
        fd = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(signing_key)
    dt = s.step_seconds
    start_at = math.ceil(TAKEOFF_BUDGET_S / dt) * dt
    # simulated budget: take-off, every step, then return and landing; wall = that at speed, plus start-up
    sim_budget = start_at + steps_cap * dt + 300.0
    wall_budget = timeout_s if timeout_s is not None else sim_budget / speed + 60.0
    agent_timeout = wall_budget - 5.0

    from onboard.link import free_udp_port

    ports = [free_udp_port() for _ in range(s.n_drones)]
    procs: list[subprocess.Popen] = []
    stderr_files = []
    fleet = None
    t0 = time.monotonic()
    deadline = t0 + wall_budget
    try:
        for k, port in enumerate(ports):
            log = logs / f"drone{k}.jsonl"
            log.unlink(missing_ok=True)
            err = open(logs / f"drone{k}.stderr", "wb")
            stderr_files.append(err)
            procs.append(subprocess.Popen(
                _agent_cmd(bundle, k, port, log, speed, start_at, steps_cap, margin, key_file, agent_timeout),
                stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL))
        for k, p in enumerate(procs):  # each agent says when it listens
            line = _read_json_line(p.stdout, min(deadline, time.monotonic() + 60))
            if not line or line.get("event") != "listening":
                raise RuntimeError(f"onboard agent {k} did not start: see {logs / f'drone{k}.stderr'}")
        fleet = Fleet(s, missions, seed=seed, speed=speed, outs=[("127.0.0.1", p) for p in ports],
                      faults=faults, signing_key=signing_key).start()
        summaries: list[dict | None] = [None] * len(procs)
        for k, p in enumerate(procs):
            line = _read_json_line(p.stdout, deadline)
            summaries[k] = (line or {}).get("summary")
        for p in procs:
            p.wait(max(0.1, deadline - time.monotonic()))
        time.sleep(min(0.5, 5.0 / speed))  # let the last telemetry settle into the ground truth
    finally:
        _stop(procs)
        for p in procs:
            if p.stdout:
                p.stdout.close()
        for f in stderr_files:
            f.close()
        truth = fleet.stop() if fleet is not None else None
        if key_file is not None:
            key_file.unlink(missing_ok=True)  # the key lived only as long as the flight
    wall_s = time.monotonic() - t0
    if fleet is not None and fleet.error is not None:
        raise RuntimeError(f"the simulated fleet failed: {fleet.error!r}")
    return build_report(s, truth, summaries, sim, start_at, speed, faults, wall_s, logs, used_margin,
                        [p.returncode for p in procs])


def build_report(s: Scenario, truth: dict, summaries: list, sim: dict, start_at: float, speed: float,
                 faults: str | None, wall_s: float, logs: Path, margin: float, exit_codes: list) -> dict:
    dt = s.step_seconds
    done = [t["done_at_s"] for t in truth["tasks"]]
    steps = (math.ceil((max(done) - start_at) / dt - 0.05)
             if truth["all_tasks_done"] and all(d is not None for d in done) else None)
    drones = truth["drones"]
    reserve = truth["violation_counts"].get("below_return_reserve", 0) + truth["violation_counts"].get("battery_empty", 0)
    onboard = []
    for k, sm in enumerate(summaries):
        sm = sm or {}
        c = sm.get("counts", {})
        onboard.append({
            "drone": k, "exit_code": exit_codes[k], "phase": sm.get("phase"), "reason": sm.get("reason"),
            "steps_decided": sm.get("steps_decided"), "done_step": sm.get("done_step"),
            "battery_units": sm.get("battery_units"), "vetoes": c.get("vetoes", 0), "holds": c.get("holds", 0),
            "failsafes": c.get("failsafes", 0), "exceptions": c.get("exceptions", 0),
            "bad_frames": sum(sm.get("link", {}).get(x, 0) for x in ("bad_crc", "garbage_bytes", "truncated", "mavlink1",
                                                                      "unsigned", "bad_signature", "replayed")),
        })
    completed = bool(truth["all_tasks_done"])
    home = sum(bool(d["at_home"]) for d in drones)
    report = {
        "scenario": s.name, "speed": speed, "faults": faults or "", "wall_s": round(wall_s, 2),
        "completed": completed,
        "steps": steps,
        "tasks_done": int(truth["tasks_done"]), "n_tasks": s.n_tasks,
        "energy_left": [d["battery_units"] for d in drones],
        "drones_home": home, "n_drones": s.n_drones,
        "reserve_violations": int(reserve),
        "ok": completed and home == s.n_drones and reserve == 0,
        "shield_margin": margin,
        "simulation": sim,
        "steps_match": (steps is not None and sim["completed"] and abs(steps - sim["steps"]) <= STEP_TOLERANCE),
        "step_tolerance": STEP_TOLERANCE,
        "onboard": onboard,
        "fleet": {"sim_time_s": truth["sim_time_s"], "violations": truth["violation_counts"],
                  "links": truth["links"], "signing": truth.get("signing")},
        "logs": str(logs),
    }
    return report


def format_report(r: dict) -> str:
    sim = r["simulation"]
    lines = [
        f"mission on {r['scenario']} at {r['speed']:g}x{' with faults ' + r['faults'] if r['faults'] else ''}: "
        f"{'COMPLETED' if r['completed'] else 'NOT completed'}, {r['drones_home']}/{r['n_drones']} drones home, "
        f"{r['reserve_violations']} reserve violations ({r['wall_s']:.1f} s wall)",
        "",
        "|  | fleet (ground truth) | pure simulation |",
        "|---|---:|---:|",
        f"| completed | {r['completed']} | {sim['completed']} |",
        f"| steps | {r['steps'] if r['steps'] is not None else '-'} | {sim['steps']} |",
        f"| tasks done | {r['tasks_done']}/{r['n_tasks']} | {sim['tasks_done']}/{r['n_tasks']} |",
        f"| energy left (units) | {', '.join(f'{e:.0f}' for e in r['energy_left'])} | "
        f"{', '.join(f'{e:.0f}' for e in sim['energy_left'])} |",
        f"| reserve violations | {r['reserve_violations']} | {sim['reserve_violations']} |",
        "",
        "| drone | onboard phase | reason | steps | vetoes | holds | failsafes | bad frames | battery (onboard view) |",
        "|---:|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for o in r["onboard"]:
        lines.append(f"| {o['drone']} | {o['phase']} | {o['reason']} | {o['steps_decided']} | {o['vetoes']} | "
                     f"{o['holds']} | {o['failsafes']} | {o['bad_frames']} | {o['battery_units']} |")
    lines.append("")
    lines.append(f"steps within ±{r['step_tolerance']} of the simulation: {r['steps_match']}; "
                 f"energy left: fleet after landing, simulation at the last step. Logs: {r['logs']}")
    return "\n".join(lines)
