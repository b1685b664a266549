"""The adaptive in-flight reserve (docs/onboard.md, "The adaptive reserve").

The shield keeps every drone able to get home under the energy model. A real pack may drain
faster than the model says (a cold or aged battery, a heavier airframe, wind: `--faults
drain=F` in simulation). This module learns, from the flight so far, an upper bound r on

    real energy drawn / energy the model predicts for the actions flown,

and the shield keeps the return reserve for r instead of 1: ``r * ((1 + late) * B_R + margin)``
(``mission.safety.reserve_need``). It also learns how much time decisions lose (a decision that
waits for telemetry or a starved process leaves the drone hovering), as ``late``: the share of
the flight home that may go to hovering while decisions wait.

The bound, per drone, at a decision at simulated time t:

* measured D: energy used since the first decision, from two battery readings (BATTERY_STATUS
  ``energy_consumed``, 100 J steps);
* predicted Q: the model's energy (``mission.energy.airborne_step_energy``: a hover at the base
  costs P_H in the air) of each action executed since, each taking one step from its decision,
  plus P_H for the time decisions ran late (intervals longer than a step), counted up to the
  instant of the reading (it is older than the decision);
* r = max(1, (D + E + r0 (Q0 - Q)+) / max(Q, Q0)): E is the measurement's error budget (the
  100 J resolution of two readings and a share of a step's energy for the vehicle's timing); until
  Q0 = two hover steps of energy have been flown, a prudent prior r0 = 2 (the largest drain the
  study targets) stands in for the energy not yet seen.

If the real drain is a constant factor r_true and the readings err by at most E, then D <= r_true
Q_true + E, so r >= r_true once Q >= Q0; before that the prior covers drains up to r0. Everything is computed from the world states the decisions were taken on and the
actions executed, which the tlog holds: ``ground/replay.py`` rebuilds r decision by decision.

``ratio_bound_exact`` is the same bound for the pure simulation (MissionEnv, where the measured
energy is the model's by construction), so `modn fly`'s simulation vetoes as the fleet does.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from mission import Scenario
from mission.energy import airborne_step_energy, max_rate, min_move_energy
from mission.safety import clip_to_grid
from mission.grid import DISPLACEMENT, IS_MOVE

#: before the flight has shown anything, assume the pack may drain this much faster than modelled
PRIOR_RATIO = 2.0
#: the prior fills in for the energy not yet observed, up to this many hover steps of it: after two
#: steps of flight the bound is the data's alone
PRIOR_STEPS = 2.0
#: the readings' timing error, as a share of one step at the largest rate (the vehicle starts and
#: ends each action a little after the decision; a capture's payload switches on a command later)
TIMING_STEPS = 0.05
#: prior for the hover time decisions lose: this many steps of waiting over PRIOR_LATE_N steps
PRIOR_LATE_STEPS = 0.1
PRIOR_LATE_N = 10.0
#: BATTERY_STATUS.energy_consumed is rounded to 100 J (hJ): a difference of two readings errs by < 100 J
RESOLUTION_J = 100.0
#: actions whose timing is followed exactly; older ones have surely ended before any usable reading
WINDOW = 8


def error_budget(s: Scenario) -> float:
    """E in units: the 100 J resolution of a difference of two readings and TIMING_STEPS of a step
    at the largest rate."""
    return RESOLUTION_J / s.joules_per_unit + TIMING_STEPS * max_rate(s)


def ratio_bound(s: Scenario, measured, predicted):
    """r = max(1, (D + E + r0 (Q0 - Q)+) / max(Q, Q0)) for measured D and predicted Q (units,
    broadcast): the data's (D + E) / Q once Q0 = PRIOR_STEPS hover steps have been flown; before
    that the prior ratio r0 stands in for the energy not yet seen."""
    q0 = PRIOR_STEPS * s.p_hover
    d, q = np.asarray(measured, float), np.maximum(np.asarray(predicted, float), 0.0)
    return np.maximum(1.0, (d + error_budget(s) + PRIOR_RATIO * np.maximum(q0 - q, 0.0)) / np.maximum(q, q0))


def ratio_bound_exact(s: Scenario, used):
    """The bound when the measured energy is the model's (the pure simulation): D = Q = used."""
    return ratio_bound(s, used, used)


def late_share(s: Scenario, hover_steps_per_step) -> np.ndarray:
    """Hover steps lost per step -> share of B_R: a flight home of B_R takes at most B_R / e_min moves."""
    return np.asarray(hover_steps_per_step, float) * s.p_hover / min_move_energy(s)


def late_share_exact(s: Scenario, steps) -> np.ndarray:
    """The waiting share when every decision is on time (the pure simulation): the prior alone."""
    return late_share(s, PRIOR_LATE_STEPS / (np.asarray(steps, float) + PRIOR_LATE_N))


def _profile(s: Scenario, pos, executed):
    """(model energy, share of the step in forward flight) of ``executed`` from cell ``pos``, batched."""
    pos = np.asarray(pos, np.int64)
    a = clip_to_grid(s, pos, np.asarray(executed, np.int64))
    nxt = np.clip(pos + DISPLACEMENT[a], 0, s.grid_size - 1)
    energy = airborne_step_energy(s, pos, nxt, a)
    steps = np.abs(nxt - pos).sum(axis=-1)  # 2: a diagonal flies the whole step, 1: a straight move 1/sqrt(2) of it
    fly = np.where(IS_MOVE[a], np.where(steps == 2, 1.0, np.where(steps == 1, math.sqrt(0.5), 0.0)), 0.0)
    return energy, fly


@lru_cache(maxsize=64)
def _profile_table(s: Scenario) -> list:
    """[cell][action] -> (energy, fly) of every action from every cell, once per scenario (a commit
    reads one entry instead of a dozen numpy calls on one drone)."""
    n = s.grid_size
    pos = np.broadcast_to(np.stack(np.divmod(np.arange(n * n), n), axis=-1)[:, None, :], (n * n, 10, 2))
    energy, fly = _profile(s, pos, np.broadcast_to(np.arange(10), (n * n, 10)))
    return [list(zip(e, f)) for e, f in zip(energy.tolist(), fly.tolist())]


def step_profile(s: Scenario, pos, executed: int) -> tuple[float, float]:
    """(model energy, forward-flight share) of the own drone's step: the table's entry, the same
    numbers as the batch computation (tests/onboard/test_latency_reserve.py)."""
    n, x, y = s.grid_size, int(pos[0]), int(pos[1])
    if 0 <= x < n and 0 <= y < n and 0 <= executed < 10:
        return _profile_table(s)[x * n + y][executed]
    energy, fly = _profile(s, pos, executed)
    return float(energy), float(fly)


class ReserveEstimator:
    """One drone's drain ratio and decision lateness, updated at every decision it commits.

    Each committed action i starts at its decision t_i and is taken to last one step (or until
    the next decision, if that comes sooner); between its end and the next decision the drone
    hovers. A reading taken at t_b has seen the model energy of every action that ended by t_b and, of
    one under way, its profile so far (a move flies first, then hovers the rest of the step; the
    vehicle's delay in starting it is in the error budget): that is Q.
    """

    def __init__(self, scenario: Scenario):
        s = self.s = scenario
        self.dt = s.step_seconds
        self.t0: float | None = None      # time of the first decision
        self.used0 = 0.0                  # energy used at that decision's reading, plus the hover until it
        self.settled = 0.0                # model energy of the actions older than the window
        self.recent: list[tuple] = []  # (start t, model energy, share of the step in forward flight)
        self._whole: list[float] = []  # recent[i]'s energy once recent[i + 1] is decided (predicted_by)
        self.steps = 0                    # actions committed
        self.overrun = 0.0                # steps lost between decisions (intervals beyond one step)
        self.max_overrun = 0.0
        self.ratio, self.late, self.extra = PRIOR_RATIO, float(late_share_exact(scenario, 0)), 0.0
        # the bound's constants (properties of the scenario, computed on every read)
        self._budget, self._q0, self._min_move = error_budget(s), PRIOR_STEPS * s.p_hover, min_move_energy(s)

    def predicted_by(self, t_b: float, now: float) -> float:
        """Q: the model energy surely drawn by ``t_b`` since the first decision (units).

        An action followed by a decision at or before ``t_b`` has drawn all it will: its
        ``_drawn`` is the one worked out when that decision committed (the same float, as
        ``min(t_b, x)`` is ``x`` for every time ``x`` it reads); only the others (the last one,
        or all after an old reading) are computed here. The sum runs in the same order."""
        q = self.settled
        recent, whole = self.recent, self._whole
        last = len(recent) - 1
        for i, (start, energy, fly) in enumerate(recent):
            if i < last and recent[i + 1][0] <= t_b:
                q += whole[i]
            else:
                q += self._drawn(start, energy, fly, recent[i + 1][0] if i < last else now, t_b)
        return q

    def _drawn(self, start: float, energy: float, fly: float, nxt: float, t_b: float) -> float:
        """Model energy drawn by ``t_b`` of an action decided at ``start`` (``energy`` in all, of which
        the first ``fly`` of the step is forward flight and the rest even), followed by the next
        decision at ``nxt``: the action's profile up to its end, then hover until ``nxt``."""
        end = min(start + self.dt, nxt)
        f = min(max((min(t_b, end) - start) / self.dt, 0.0), 1.0)
        s = self.s
        if fly > 0:  # a move: forward flight for ``fly`` of the step, hover for the rest
            q = s.p_forward * min(f, fly) + (energy - s.p_forward * fly) / max(1.0 - fly, 1e-12) * max(f - fly, 0.0)
        else:
            q = energy * f
        return q + s.p_hover * max(0.0, min(t_b, nxt) - (start + self.dt)) / self.dt

    def bound(self, t: float, battery: float, age: float) -> tuple[float, float, float]:
        """(ratio, late share, extra hover steps) for a decision at ``t`` on a battery reading
        ``battery`` (units) ``age`` seconds old."""
        s = self.s
        if self.t0 is None or not (math.isfinite(age) and math.isfinite(battery)):
            return self.ratio, self.late, self.extra
        q = self.predicted_by(t - age, t)
        d = (s.battery - battery) - self.used0
        if math.isfinite(d) and math.isfinite(q):  # ratio_bound's operations on plain floats (numpy per call costs more)
            q = max(q, 0.0)
            self.ratio = max(1.0, (d + self._budget + PRIOR_RATIO * max(self._q0 - q, 0.0)) / max(q, self._q0))
        else:
            self.ratio = float(ratio_bound(s, d, q))
        rate = (self.overrun + PRIOR_LATE_STEPS) / (self.steps + PRIOR_LATE_N)
        self.late = rate * s.p_hover / self._min_move  # late_share of one value
        self.extra = min(self.max_overrun, 2.0)
        return self.ratio, self.late, self.extra

    def commit(self, t: float, pos: np.ndarray, executed: int, battery: float, age: float) -> None:
        """The own drone executed ``executed`` at cell ``pos`` after deciding at ``t``."""
        s = self.s
        if self.t0 is None:
            if not (math.isfinite(age) and math.isfinite(battery)):
                return  # no reading yet: the baseline waits for one
            self.t0 = t
            # the reading is ``age`` old: the drone hovered (waiting for the start) since it
            self.used0 = (s.battery - battery) + s.p_hover * age / self.dt
        else:
            over = max(0.0, (t - self.recent[-1][0]) / self.dt - 1.0)
            self.overrun += over
            self.max_overrun = max(self.max_overrun, over)
        energy, fly = step_profile(s, pos, int(executed))
        if self.recent:  # the previous action is followed now: all it draws is known
            self._whole.append(self._drawn(*self.recent[-1], float(t), math.inf))
        self.recent.append((float(t), energy, fly))
        if len(self.recent) > WINDOW:  # ended long before any reading that is fresh enough to use
            self.recent.pop(0)
            self.settled += self._whole.pop(0)
        self.steps += 1

    def to_log(self) -> dict:
        return {"drain_ratio": round(self.ratio, 4), "late": round(self.late, 4), "extra_steps": round(self.extra, 3)}
