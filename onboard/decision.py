"""One decision from a world state, as a pure function: state -> encoder -> Q-values -> argmax
-> shield (docs/onboard.md, "One decision"). The loop flies it; ``ground/replay.py`` runs the
same function on a state rebuilt from a tlog, so a replay cannot drift from what flew."""
from __future__ import annotations

from functools import lru_cache
from math import isfinite
from typing import NamedTuple

import numpy as np

from mission import Action, Scenario
from mission.baselines import planner_actions
from mission.encoder import column_scales, encode, obs_size
from mission.loopguard import MissionStallCounter
from wire.fleetnet import HOLD_ACTION, PARK_ACTION

from .shield import Shield, Verdict
from .world import WorldState


class Decision(NamedTuple):
    q: np.ndarray | None
    chosen: int | None
    executed: int          # the grid action flown; HOLD_ACTION / PARK_ACTION for a hold or a park
    verdict: Verdict | None
    why: str               # 'hold', 'non-finite', 'park', 'policy' or 'planner' (the loop guard's handover)


#: the largest observation encoded from the plain lists: each value costs ~1.4 k instructions there,
#: mission.encoder's numpy path ~70 k in all (callgrind: 60 k vs 71 k at 28 values, paper-fixed;
#: 263 k vs 74 k at 182, grid-8), so the lists pay only for the smallest fleets
PLAIN_ENCODE_MAX = 32


@lru_cache(maxsize=64)
def _plain_scales(s: Scenario) -> tuple[list, list] | None:
    """mission.encoder's one-multiply scales of one state as Python floats, split before the
    batteries (which are clipped); None where that path does not apply (one-hot actions, reach)
    or costs more than the array path (more than PLAIN_ENCODE_MAX values)."""
    if s.action_encoding != "scaled" or s.reach_features or obs_size(s) > PLAIN_ENCODE_MAX:
        return None
    scale, lo = column_scales(s)
    return scale[:lo].tolist(), scale[lo:].tolist()


def encode_state(s: Scenario, state: WorldState) -> np.ndarray:
    """``mission.encoder.encode`` of the state, from its plain lists when the world model made
    them: the same float64 products (an int times a float is the float of the int times it, as
    numpy casts), the batteries clipped as np.maximum then np.minimum do (NaN stays NaN), then
    rounded to float32 once -- the same bits (tests/onboard/test_latency_decide.py); a call per
    value of Python instead of a dozen numpy calls on arrays of a few dozen values."""
    scales = _plain_scales(s)
    if state.plain is None or scales is None:
        return encode(s, state.task_xy, state.pos, state.last_action, state.remaining, state.battery)
    tasks, remaining, cells, last, battery = state.plain
    head, tail = scales
    values = tasks + [v for c in cells for v in c] + last + remaining
    x = [v * f for v, f in zip(values, head)]
    x += [min(max(b * f, -1.0), 1.0) for b, f in zip(battery, tail)]
    return np.array(x, np.float32)


def planner_choice(s: Scenario, drone: int, state: WorldState) -> int:
    """The planner's action for ``drone`` on the board the companion holds (mission.baselines)."""
    return int(planner_actions(s, state.task_xy[None], state.remaining[None], state.pos[None])[0, drone])


def decide(rt, shield: Shield, s: Scenario, drone: int, state: WorldState,
           guard: MissionStallCounter | None = None) -> Decision:
    """``guard``: the mission's loop guard (mission.loopguard), told the board's remaining units at
    every decision on a fit state; once it has handed the mission over, the planner chooses (the
    shield still filters) and the network is not run."""
    if not state.ok:
        return Decision(None, None, HOLD_ACTION, None, "hold")
    if guard is not None:
        left = sum(state.plain[1]) if state.plain is not None else int(state.remaining.sum())
        handed = guard.update(left)
    else:
        handed = False
    if handed:
        q, chosen = None, planner_choice(s, drone, state)
    else:
        obs = encode_state(s, state)
        q = np.asarray(rt.q(obs), dtype=np.float64).reshape(-1)
        if q.shape != (10,):
            return Decision(q, None, HOLD_ACTION, None, "non-finite")
        values = q.tolist()
        if not all(map(isfinite, values)):  # np.all(np.isfinite(q))
            return Decision(q, None, HOLD_ACTION, None, "non-finite")
        chosen = values.index(max(values))  # q.argmax(): the first of the largest (all finite here)
    if state.plain is not None:  # the own cell and battery as Python numbers (the arrays' values)
        cell, battery = state.plain[2][drone], state.plain[4][drone]
    else:
        cell, battery = tuple(state.pos[drone]), state.battery[drone]
    # the reserve the shield keeps is the adaptive one the world model learned (onboard/reserve.py)
    executed, verdict = shield.filter(cell, battery, chosen, state.drain_ratio, state.late, state.extra_steps)
    if cell == s.base_xy and executed == Action.HOVER and shield.must_park(battery, state.drain_ratio,
                                                                             state.extra_steps):
        # the grid parks a hovering drone at the base for free; a real one hovers at altitude and
        # drains p_hover per step, so once another step would eat into its reserve it lands
        return Decision(q, chosen, PARK_ACTION, verdict, "park")
    return Decision(q, chosen, int(executed), verdict, "planner" if handed else "policy")
