"""onboard/decision.py decides from the world model's plain lists (no numpy call per value): on
random fleets -- stale and unheard vehicles, ties of Q-values, non-finite Q-values, batteries on
either side of the shield's and the park's thresholds -- its observation must have the bits of
mission.encoder.encode's, and its decision must be the one the array code it replaced takes (kept
here as the reference), also for the same state without the lists (a replay's)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mission import Action, presets, sample_missions
from mission.encoder import encode, obs_size
from mission.geo import cell_to_ned
from onboard.decision import Decision, decide, encode_state
from onboard.fleetlink import MissionBoard
from onboard.link import VehicleTelemetry
from onboard.shield import Shield
from onboard.world import WorldModel
from wire.fleetnet import HOLD_ACTION, PARK_ACTION


def reference_decide(rt, shield, s, drone, state) -> Decision:
    """decide() as it was before the plain lists (numpy all the way)."""
    if not state.ok:
        return Decision(None, None, HOLD_ACTION, None, "hold")
    obs = encode(s, state.task_xy, state.pos, state.last_action, state.remaining, state.battery)
    q = np.asarray(rt.q(obs), dtype=np.float64).reshape(-1)
    if q.shape != (10,) or not np.all(np.isfinite(q)):
        return Decision(q, None, HOLD_ACTION, None, "non-finite")
    chosen = int(q.argmax())
    executed, verdict = shield.filter(state.pos[drone], state.battery[drone], chosen,
                                      state.drain_ratio, state.late, state.extra_steps)
    at_base = tuple(state.pos[drone]) == s.base_xy
    if at_base and executed == Action.HOVER and shield.must_park(state.battery[drone], state.drain_ratio,
                                                                 state.extra_steps):
        return Decision(q, chosen, PARK_ACTION, verdict, "park")
    return Decision(q, chosen, int(executed), verdict, "policy")


class RandomNet:
    """A network's shape with random weights; ``mode`` makes ties, NaN / inf or a wrong shape."""

    def __init__(self, s, rng):
        self.w = rng.normal(size=(obs_size(s), 10)).astype(np.float32)
        self.rng, self.mode = rng, "plain"

    def draw(self) -> None:
        """This state's case (every call on it then answers alike)."""
        rng = self.rng
        self.mode = str(rng.choice(["plain", "plain", "tie", "round", "bad", "shape"]))
        self.at, self.sign = int(rng.integers(0, 10)), float(rng.choice([1.0, -1.0]))
        self.bad = float(rng.choice([np.nan, np.inf, -np.inf]))

    def q(self, obs):
        assert obs.dtype == np.float32
        q = obs @ self.w
        if self.mode == "tie":
            q[self.at] = q.max()
        elif self.mode == "round":  # all equal, signed zeros among them
            q = np.round(q * 0.0) * np.float32(self.sign)
        elif self.mode == "bad":
            q[self.at] = self.bad
        elif self.mode == "shape":
            q = q[:9]
        return q


class FakeLink:
    def __init__(self, s, board):
        self.vehicles = {k + 1: VehicleTelemetry(k + 1) for k in range(s.n_drones)}
        self.tasks = board


def _fly(s, link, rng, now):
    for k, v in link.vehicles.items():
        if rng.random() < 0.02:
            continue  # not heard this step
        x, y = rng.integers(0, s.grid_size, size=2)
        if k == 1 and rng.random() < 0.4:
            x, y = s.base_xy  # the own drone at the base: where it may park
        north, east = (float(a) for a in cell_to_ned(s, x, y))
        v.north, v.east, v.down = north + rng.normal() * s.cell_size_m / 5, east, -10.0
        v.position_at, v.battery_at = now - float(rng.choice([0.0, 0.1, 30.0], p=[0.6, 0.38, 0.02])), now
        # batteries anywhere from full to empty, the own one often close to the reserve's edge
        used = rng.uniform(0.0, 1.05) if k != 1 or rng.random() < 0.5 else rng.uniform(0.85, 1.0)
        v.energy_consumed_hj = int(used * s.battery * s.joules_per_unit / 100.0)


@pytest.mark.parametrize("name", ["paper-fixed", "density-10", "grid-8", "tiny"])
def test_decision_from_plain_lists_is_the_array_decision(name):
    s = presets.get(name)
    rng = np.random.default_rng(21)
    m = sample_missions(s, 1, 5)
    board = MissionBoard(s, m.task_xy[0], m.lengths[0])
    link, world, shield, rt = FakeLink(s, board), WorldModel(s, 0, 2.0, 4.0), Shield(s), RandomNet(s, rng)
    seen = set()
    for step in range(400):
        now = 10.0 + step * s.step_seconds
        _fly(s, link, rng, now)
        if rng.random() < 0.2:
            board.credit(int(rng.integers(0, s.n_drones)), int(rng.integers(0, s.n_tasks)), int(rng.integers(1, 4)))
        state = world.observe(link, now)
        rt.draw()
        if state.ok:
            assert state.plain is not None
            obs = encode(s, state.task_xy, state.pos, state.last_action, state.remaining, state.battery)
            got = encode_state(s, state)
            assert got.dtype == obs.dtype and np.array_equal(got.view(np.int32), obs.view(np.int32))
        want = reference_decide(rt, shield, s, 0, state)
        for st in (state, dataclasses.replace(state, plain=None)):
            d = decide(rt, shield, s, 0, st)
            assert (d.chosen, d.executed, d.verdict, d.why) == (want.chosen, want.executed, want.verdict, want.why)
            assert (d.q is None) == (want.q is None) and (d.q is None or np.array_equal(d.q, want.q, equal_nan=True))
        seen.add(want.why)
        seen.add(str(want.verdict))
        world.commit(state, want.executed if want.why == "policy" else int(Action.HOVER))
    assert {"hold", "non-finite", "policy"} <= seen
    if name != "tiny":
        assert "park" in seen and "Verdict.RESERVE" in seen, seen


def test_batteries_beyond_the_clip_and_nan_encode_alike():
    s = presets.get("paper-fixed")
    rng = np.random.default_rng(2)
    m = sample_missions(s, 1, 0)
    board = MissionBoard(s, m.task_xy[0], m.lengths[0])
    link, world = FakeLink(s, board), WorldModel(s, 0, 2.0, 4.0)
    _fly(s, link, rng, 10.0)
    state = world.observe(link, 10.0)
    for battery in ([2.0 * s.battery, -3.0 * s.battery, math.nan, -0.0], [math.inf, -math.inf, 0.0, s.battery]):
        tasks, remaining, cells, last, _ = state.plain
        st = dataclasses.replace(state, battery=np.array(battery), plain=(tasks, remaining, cells, last, battery))
        with np.errstate(invalid="ignore"):
            want = encode(s, st.task_xy, st.pos, st.last_action, st.remaining, st.battery)
        assert np.array_equal(encode_state(s, st).view(np.int32), want.view(np.int32))
