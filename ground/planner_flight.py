"""Fly mission's planner over MAVLink with the scripted pilot, step by step on the
simulated clock, and compare what the fleet measured with what the grid world says.

Used by the tests and by ``benchmarks/bench_sitl.py`` (the highest speed-up at which a
mission still runs correctly). The plan is the planner's grid actions until every task
is done, then each drone's cheapest way home; a drone that is home with nothing to do
lands (the grid parks it for free, a real drone lands and stops its motors).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as M

from mission import Action, Missions, MissionEnv, Scenario, step_energy
from mission.baselines import planner_policy
from mission.errors import InputError
from mission.grid import DISPLACEMENT, MOVES

from sitl_bridge.fleet import Fleet
from wire.ids import VEHICLE_COMPONENT

from .harness import REPO_ROOT, Children, modn_command
from .pilot import ScriptedPilot
from .report import mission_steps


@dataclass
class Plan:
    actions: np.ndarray  # (steps, K) grid actions
    positions: np.ndarray  # (steps + 1, K, 2) cells before each step and after the last
    units: np.ndarray  # (K,) grid energy of the whole plan per drone
    task_steps: int  # steps until every task was done (the env's mission length)


def make_plan(s: Scenario, missions: Missions) -> Plan:
    env = MissionEnv(s, num_envs=1, autoreset=False)
    env.reset(missions=missions)
    actions, positions = [], [env.pos[0].copy()]
    task_steps = None
    for _ in range(s.max_steps):
        a = planner_policy(env)
        actions.append(a[0].copy())
        _, _, _, _, info = env.step(a)
        positions.append(env.pos[0].copy())
        if info["ended"][0]:
            task_steps = int(info["steps"][0])
            break
    if task_steps is None or env.remaining.sum() > 0:
        raise InputError("the planner does not finish this mission within max_steps")
    pos = positions[-1].copy()
    base = np.array(s.base_xy)
    while not np.all(pos == base):  # everyone home along the cheapest route
        a = s.home_actions[pos[:, 0] * s.grid_size + pos[:, 1]]
        actions.append(a.copy())
        pos = np.clip(pos + DISPLACEMENT[a], 0, s.grid_size - 1)
        positions.append(pos.copy())
    acts, poss = np.array(actions), np.array(positions)
    units = np.zeros(s.n_drones)
    for i, a in enumerate(acts):
        units += step_energy(s, poss[i], poss[i + 1], a)
    return Plan(acts, poss, units, task_steps)


@dataclass
class FlightResult:
    speed: float
    tasks_done: bool
    task_steps_env: int
    task_steps_fleet: float | None
    energy_j: np.ndarray  # measured by the fleet over the step phase (+ landing), per drone
    expected_j: np.ndarray  # grid units * joules_per_unit + landing energy
    max_late_s: float  # worst lateness of a step's commands, simulated seconds
    violations: int

    @property
    def energy_error(self) -> float:
        return float(np.max(np.abs(self.energy_j - self.expected_j) / self.expected_j))

    @property
    def correct(self) -> bool:
        return (self.tasks_done and self.task_steps_fleet is not None
                and abs(self.task_steps_fleet - self.task_steps_env) <= 0.5
                and self.energy_error <= 0.01 and self.violations == 0)


@dataclass
class FlightLog:
    t0: float  # simulated time step 0 was due
    max_late_s: float


def fly_plan(pilot: ScriptedPilot, plan: Plan, s: Scenario, speed: float, timeout_s: float = 120.0) -> FlightLog:
    """Take off, fly every step of the plan on the simulated clock, land everyone."""
    K = s.n_drones
    pilot.take_off_all(s, timeout=timeout_s)
    step = s.step_seconds
    t0 = pilot.sim_time() + 0.5  # leave the pilot a moment before step 0
    capturing = np.zeros(K, bool)
    landed = np.zeros(K, bool)
    base = np.array(s.base_xy)
    max_late = 0.0
    deadline = pilot.monotonic() + timeout_s  # the pilot's wall clock: real, or a simulated flight's
    for i, acts in enumerate(plan.actions):
        due = t0 + i * step
        while pilot.sim_time() < due:  # wait for the step on the simulated clock
            pilot.pump(min(0.005, max(0.0, (due - pilot.sim_time()) / speed)))
        max_late = max(max_late, pilot.sim_time() - due)
        for k in range(K):
            sysid, a = k + 1, int(acts[k])
            if capturing[k] and a != Action.EXECUTE:
                pilot.capture(sysid, False, wait_ack=False)
                capturing[k] = False
            if a in MOVES:
                x, y = plan.positions[i + 1, k]
                pilot.goto_cell(sysid, s, int(x), int(y))
            elif a == Action.EXECUTE and not capturing[k]:
                pilot.capture(sysid, True, wait_ack=False)
                capturing[k] = True
            elif a == Action.HOVER and np.all(plan.positions[i, k] == base) and not landed[k]:
                pilot.mavs[sysid].command_long_send(sysid, VEHICLE_COMPONENT, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)  # parked
                landed[k] = True
        if pilot.monotonic() > deadline:
            raise TimeoutError("the flight took too long")
    end = t0 + len(plan.actions) * step
    while pilot.sim_time() < end:  # the last step's moves finish
        pilot.pump(0.005)
    for k in range(K):  # everyone is home now: land the rest, all at once
        if not landed[k]:
            pilot.mavs[k + 1].command_long_send(k + 1, VEHICLE_COMPONENT, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    disarmed = lambda: all(  # noqa: E731
        pilot.get(k, "HEARTBEAT") is not None and not pilot.get(k, "HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED for k in range(1, K + 1))
    if not pilot.wait(disarmed, max(5.0, 60.0 / speed + 5)):
        raise TimeoutError("not every vehicle landed")
    return FlightLog(t0, max_late)


def judge(plan: Plan, s: Scenario, speed: float, log: FlightLog, report: dict, land_mps: float = 1.0) -> FlightResult:
    """Compare the fleet's ground truth with the grid world. Before step 0 a drone only
    climbed and hovered (hover power from its take-off to t0), so its energy over the
    step phase is the total minus that; after the plan it lands (landing energy)."""
    hover_w = s.p_hover * s.unit_watts
    used = np.array([d["energy_used_j"] for d in report["drones"]])
    before = np.array([(log.t0 - d["takeoff_at_s"]) * hover_w for d in report["drones"]])
    expected = plan.units * s.joules_per_unit + s.altitude_m / land_mps * hover_w
    steps = mission_steps(report, log.t0, s.step_seconds)
    return FlightResult(speed=speed, tasks_done=report["all_tasks_done"], task_steps_env=plan.task_steps,
                        task_steps_fleet=steps, energy_j=used - before, expected_j=expected,
                        max_late_s=log.max_late_s, violations=sum(report["violation_counts"].values()))


def fly_and_judge(fleet: Fleet, pilot: ScriptedPilot, plan: Plan, timeout_s: float = 120.0) -> FlightResult:
    """Fly with an in-process fleet and judge its final report."""
    log = fly_plan(pilot, plan, fleet.scenario, fleet.speed, timeout_s)
    return judge(plan, fleet.scenario, fleet.speed, log, fleet.stop(), fleet.vehicle_config.land_mps)


def fly_with_sitl_process(s: Scenario, missions: Missions, plan: Plan, speed: float, timeout_s: float = 120.0,
                          python: str | None = None) -> FlightResult:
    """The fleet as its own `modn sitl` process (as a deployment runs it), judged from the
    ground-truth report it writes when it stops."""
    import json
    import os
    import signal
    import tempfile
    from pathlib import Path

    from wire.address import free_udp_port

    with tempfile.TemporaryDirectory() as tmp, Children() as children:
        mission, report = Path(tmp) / "mission.json", Path(tmp) / "truth.json"
        mission.write_text(missions.to_json(s))
        port = free_udp_port()
        pilot = ScriptedPilot(port, s.n_drones, speed=speed)
        try:
            proc = children.spawn(modn_command("sitl", "--mission", str(mission), "--speed", repr(speed),
                                               "--out", str(port), "--report", str(report), python=python),
                                  stderr_path=Path(tmp) / "sitl.stderr", cwd=REPO_ROOT,
                                  env=dict(os.environ, PYTHONPATH=str(REPO_ROOT)))
            started = children.read_json(proc, time.monotonic() + min(60.0, timeout_s))
            if not started or started.get("event") != "started":
                raise RuntimeError(f"modn sitl did not start: {(Path(tmp) / 'sitl.stderr').read_text()[-2000:]}")
            log = fly_plan(pilot, plan, s, speed, timeout_s)
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
            return judge(plan, s, speed, log, json.loads(report.read_text()))
        finally:
            pilot.close()
