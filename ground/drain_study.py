"""The drain study (docs/energy.md, "The study"): fly the fleet with packs that drain F times
faster than the energy model says, adaptive reserve beside the nominal one, and count what the
ground truth saw: reserve violations, packs below zero, tasks done and mission steps.

Every flight is the planner as a policy runtime (ground/planner_runtime.py: it never looks at
its battery) on the one-process manual clock (ground/simflight.py), so a flight's numbers do not
depend on the machine's load; ``benchmarks/bench_drain.py`` sweeps it.
"""
from __future__ import annotations

import time

from mission import Scenario, presets

from .harness import mission_epoch
from .planner_runtime import PlannerRuntime
from .report import mission_steps, reserve_violations
from .simflight import SimFlight


#: (preset, battery): the tightest battery the planner's mission allows with the exact model
#: (mission/presets.py, the -tight presets; grid-5 measured the same way: 110), and 25 % more
CASES = (("paper-fixed", 102), ("paper-fixed", 128), ("grid-5", 110), ("grid-5", 138),
         ("grid-8", 124), ("grid-8", 155))
DRAINS = (1.0, 1.3, 1.6, 2.0)
#: `modn reproduce drain --quick`: the tightest batteries at K = 4 and 10, exact model and the worst drain
QUICK_CASES, QUICK_DRAINS = (("paper-fixed", 102), ("grid-5", 110)), (1.0, 2.0)


def fly_drained(s: Scenario, drain: float, reserve: str = "adaptive", seed: int = 0) -> dict:
    """One mission of ``s`` (drawn from ``seed``) with every pack draining ``drain`` x the model."""
    from onboard.loop import AgentConfig

    cfg = AgentConfig(start_at=mission_epoch(s))
    cfg.reserve = reserve
    t0 = time.monotonic()
    flight = SimFlight([PlannerRuntime(s, (k,)) for k in range(s.n_drones)], config=cfg, seed=seed,
                       faults=None if drain == 1.0 else f"drain={drain!r}", links="vehicle")
    summaries, truth, _ = flight.run(sim_s=mission_epoch(s) + s.max_steps * s.step_seconds + 300)
    steps = mission_steps(truth, mission_epoch(s), s.step_seconds)
    ratios = [sm["reserve"]["drain_ratio"] for sm in summaries if isinstance(sm.get("reserve"), dict)]
    return {"scenario": s.name, "K": s.n_drones, "battery": s.battery, "drain": drain, "reserve": reserve,
            "seed": seed, "violations": reserve_violations(truth),
            "below_zero": sum(d["battery_units"] < 0 for d in truth["drones"]),
            "home": sum(bool(d["at_home"]) for d in truth["drones"]),
            "tasks_done": int(truth["tasks_done"]), "n_tasks": s.n_tasks,
            "steps": None if steps is None else round(steps, 3),
            "min_left": round(min(d["battery_units"] for d in truth["drones"]), 2),
            "ratio_min": None if not ratios else round(min(ratios), 4),
            "parked_with_work": sum("task units left" in (sm.get("reason") or "") for sm in summaries),
            "wall_s": round(time.monotonic() - t0, 2)}


def sweep(cases, drains, reserves=("nominal", "adaptive"), seeds=(0,)):
    """``cases``: (preset name, battery) pairs. Yields one result per flight."""
    for name, battery in cases:
        s = presets.get(name).replace(battery=float(battery))
        for seed in seeds:
            for drain in drains:
                for reserve in reserves:
                    yield fly_drained(s, drain, reserve, seed)
