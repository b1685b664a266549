"""One decision from a world state, as a pure function: state -> encoder -> Q-values -> argmax
-> shield (docs/onboard.md, "One decision"). The loop flies it; ``ground/replay.py`` runs the
same function on a state rebuilt from a tlog, so a replay cannot drift from what flew."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mission import Action, Scenario
from mission.encoder import encode
from wire.fleetnet import HOLD_ACTION, PARK_ACTION

from .shield import Shield, Verdict
from .world import WorldState


class Decision(NamedTuple):
    q: np.ndarray | None
    chosen: int | None
    executed: int          # the grid action flown; HOLD_ACTION / PARK_ACTION for a hold or a park
    verdict: Verdict | None
    why: str               # 'hold', 'non-finite', 'park' or 'policy'


def decide(rt, shield: Shield, s: Scenario, drone: int, state: WorldState) -> Decision:
    if not state.ok:
        return Decision(None, None, HOLD_ACTION, None, "hold")
    obs = encode(s, state.task_xy, state.pos, state.last_action, state.remaining, state.battery)
    q = np.asarray(rt.q(obs), dtype=np.float64).reshape(-1)
    if q.shape != (10,) or not np.all(np.isfinite(q)):
        return Decision(q, None, HOLD_ACTION, None, "non-finite")
    chosen = int(q.argmax())
    # the reserve the shield keeps is the adaptive one the world model learned (onboard/reserve.py)
    executed, verdict = shield.filter(state.pos[drone], state.battery[drone], chosen,
                                      state.drain_ratio, state.late, state.extra_steps)
    at_base = tuple(state.pos[drone]) == s.base_xy
    if at_base and executed == Action.HOVER and shield.must_park(state.battery[drone], state.drain_ratio,
                                                                 state.extra_steps):
        # the grid parks a hovering drone at the base for free; a real one hovers at altitude and
        # drains p_hover per step, so once another step would eat into its reserve it lands
        return Decision(q, chosen, PARK_ACTION, verdict, "park")
    return Decision(q, chosen, int(executed), verdict, "policy")
