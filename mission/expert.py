"""The expert a learner imitates: the optimum re-solved from any mid-mission state.

``OptimumExpert(s).actions(env)`` gives, for every drone of every mission in a
``MissionEnv``, the first action of an optimal schedule from the mission's *current*
state: drones where they are, tasks with the units they have left. It is
mission/optimum.py's relaxation (docs/optimum.md) with one change: the drones no longer
start together at the base, so they are not interchangeable and the search runs over
ordered K-tuples of visit sets instead of multisets. Following it from any state finishes
in exactly the optimal number of steps (each joint action starts an optimal schedule, so
the optimum left falls by one every step), so the learner is taught from the states it
reaches itself (DAgger), not only from the start.

Ties: many schedules are optimal, and four independent networks cannot agree on an
arbitrary pick. The expert breaks them the same way every time: the feasible tuple with
the least total route length, then the first in index order; units by augmenting paths in
drone order; a drone with no units left flies home, as the planner's drones do.

The battery is ignored, as in the relaxation: where it binds the expert's schedule is not
proven feasible, and :func:`check_expert` refuses (``InputError``) rather than teach it.
The search touches (2^n)^(K+1) array elements; beyond :data:`MAX_EXPERT_SEARCH` it refuses too.
"""
from __future__ import annotations

from functools import lru_cache
from itertools import permutations

import numpy as np

from .env import MissionEnv
from .errors import InputError
from .grid import Action, step_towards
from .scenario import Scenario

#: largest search (ordered tuples of visit sets x task sets) the expert runs per makespan
MAX_EXPERT_SEARCH = 2_000_000


def expert_search_size(s: Scenario) -> int:
    return (2 ** s.n_tasks) ** (s.n_drones + 1)


def expert_fits(s: Scenario) -> bool:
    """Whether the optimum expert's exact search is small enough for ``s`` (the battery is checked apart)."""
    return s.n_tasks <= 12 and expert_search_size(s) <= MAX_EXPERT_SEARCH


@lru_cache(maxsize=16)  # one run asks up to three times (the printed choice, the run's check, the expert itself)
def check_expert(s: Scenario) -> None:
    """Refuse a scenario the optimum expert cannot teach, naming what to use instead (a refusal raises,
    so only scenarios it can teach are remembered)."""
    if not expert_fits(s):
        raise InputError(
            f"the optimum expert re-solves every mid-mission state exactly and handles only small scenarios "
            f"((2^tasks)^(drones+1) <= {MAX_EXPERT_SEARCH:,}; {s.name} has {s.n_drones} drones and {s.n_tasks} tasks): "
            f"use --expert rollout (imitate multiagent rollout over the planner), --expert planner (imitate the "
            f"planner) or --profile fast (DQN, reinforcement learning alone)")
    from . import optimum
    from .missions import sample_missions

    m = sample_missions(s, 64, np.random.default_rng(0))
    try:
        optimum.optimal_rollout(s, m)  # refuses where the battery binds on the relaxed optimum
    except InputError as exc:
        raise InputError(f"the optimum expert cannot teach {s.name}: {exc}; train with --profile fast (DQN) instead") from None


@lru_cache(maxsize=16)
def _tables(n: int):
    sets = 1 << n
    meets = ((np.arange(sets)[:, None] & np.arange(sets)[None, :]) != 0).astype(np.float64)  # (S, Q)
    members = [[j for j in range(n) if mask >> j & 1] for mask in range(sets)]
    return meets, members


def _route_table(start: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """D[k, S]: the shortest open path from drone k's cell through the task set S (Held-Karp).

    start (K, n) Chebyshev steps drone -> task, dt (n, n) task -> task."""
    K, n = start.shape
    sets = 1 << n
    end = np.full((K, sets, n), np.inf)  # end[k, S, j]: through S, ending at j in S
    for j in range(n):
        end[:, 1 << j, j] = start[:, j]
    for mask in range(1, sets):
        for j in range(n):
            if mask >> j & 1 and mask != 1 << j:
                prev = mask ^ (1 << j)
                end[:, mask, j] = (end[:, prev, :] + dt[:, j]).min(axis=1)
    D = end.min(axis=2)
    D[:, 0] = 0.0
    return D


def _half(per_drone: np.ndarray, drones, zero: np.ndarray | None = None) -> np.ndarray:
    """Sums over the drones ``drones`` of per_drone[k, S_k], for every tuple of their visit sets in
    index order: (S^len(drones),) + per_drone's trailing shape (the task sets Q, or nothing)."""
    tail = per_drone.shape[2:]
    acc = np.zeros((1,) + tail, per_drone.dtype) if zero is None else zero.astype(per_drone.dtype)
    for k in drones:
        acc = (acc[:, None] + per_drone[k][None]).reshape((-1,) + tail)
    return acc


@lru_cache(maxsize=16)
def _check_order(n: int) -> tuple[int, ...]:
    """The task sets other than all tasks, smallest first (measured: the single tasks cut the most pairs soonest)."""
    full = (1 << n) - 1
    return tuple(sorted(range(1, full), key=lambda q: (q.bit_count(), q)))


def _first_makespan(start: np.ndarray, demand: np.ndarray, members) -> int:
    """The least T that meets every task set Q on its own, each drone flying straight to Q's
    nearest task: sum_k max(0, T - min_{j in Q} d_kj) >= L(Q). A lower bound of the makespan."""
    T = 1
    for q in range(1, len(members)):
        near = start[:, members[q]].min(axis=1)                     # (K,)
        while np.maximum(0, T - near).sum() < demand[q]:
            T += 1
    return T


def _allocate(caps, visit, need) -> np.ndarray:
    from .optimum import _allocate as allocate

    return allocate(caps, visit, need)


def solve_state(s: Scenario, drone_xy: np.ndarray, task_xy: np.ndarray, remaining: np.ndarray):
    """(T, first) for one state: the least makespan left (battery ignored) and every drone's
    first task of the schedule the tie-break picks (-1: nothing left to do, fly home)."""
    open_ = np.flatnonzero(remaining > 0)
    K, n = len(drone_xy), len(open_)
    if n == 0:
        return 0, np.full(K, -1)
    xy, need = task_xy[open_], remaining[open_].astype(np.int64)
    start = np.abs(drone_xy[:, None, :] - xy[None, :, :]).max(axis=-1).astype(float)
    dt = np.abs(xy[:, None, :] - xy[None, :, :]).max(axis=-1).astype(float)
    D = _route_table(start, dt)                                     # (K, S)
    meets, members = _tables(n)
    sets = 1 << n
    demand = (((np.arange(sets)[:, None] >> np.arange(n)) & 1) @ need).astype(np.int16)  # L(Q), (Q,)
    # meet in the middle: the tuples of the first half of the drones against those of the second,
    # both in index order, so (i, j) flattens to the index order of the whole tuple
    left, right = range(K // 2), range(K // 2, K)
    route = (_half(D, left, np.zeros(1)) [:, None] + _half(D, right, np.zeros(1))[None, :]).ravel()
    T = _first_makespan(start, demand, members)
    full = sets - 1
    while True:
        cap = np.maximum(0, T - D).astype(np.int16)                 # (K, S)
        a, b = _half(cap[..., None] * meets, left), _half(cap[..., None] * meets, right)
        # the all-tasks set first (one number per pair), then one set at a time on the pairs still
        # standing (most fail early, so this touches far fewer elements than all sets on all pairs)
        i, j = np.nonzero(a[:, None, full] + b[None, :, full] >= demand[full])
        for q in _check_order(n):
            if not len(i):
                break
            keep = a[i, q] + b[j, q] >= demand[q]
            i, j = i[keep], j[keep]
        if len(i):
            cand = i * len(b) + j
            best = int(cand[np.argmin(route[cand])])
            break
        T += 1
    tup = np.unravel_index(best, (sets,) * K)
    caps = [int(np.maximum(0, T - D[k, tup[k]])) for k in range(K)]
    x = _allocate(caps, [members[m] for m in tup], need)
    first = np.full(K, -1)
    for k in range(K):
        mine = [j for j in members[tup[k]] if x[k, j] > 0]
        if mine:
            order = min(permutations(mine), key=lambda p: start[k, p[0]] + sum(dt[a, b] for a, b in zip(p, p[1:])))
            first[k] = open_[order[0]]
    return T, first


class OptimumExpert:
    """Expert actions for a vectorised env, one optimum re-solve per distinct state (cached)."""

    name = "optimum"

    def __init__(self, s: Scenario):
        check_expert(s)
        self.s = s
        self._cache: dict[bytes, tuple[int, np.ndarray]] = {}
        self.solves = 0  # distinct states solved (the expert's cost, counted)

    def solve_many(self, cell: np.ndarray, pos: np.ndarray, task_xy: np.ndarray, rem: np.ndarray):
        """(E,) optimal makespan left and (E, K) task each drone heads for (-1: home), from the
        arrays of a MissionEnv's state (cell, pos, task_xy, remaining)."""
        left = np.empty(len(cell), np.int64)
        out = np.empty((len(cell), self.s.n_drones), np.int64)
        for e in range(len(cell)):
            key = cell[e].tobytes() + task_xy[e].tobytes() + rem[e].tobytes()
            hit = self._cache.get(key)
            if hit is None:
                hit = solve_state(self.s, pos[e], task_xy[e], rem[e])
                self._cache[key] = hit
                self.solves += 1
            left[e], out[e] = hit
        return left, out

    def first_tasks(self, env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
        return self.solve_many(env.cell, env.pos, env.task_xy, env.remaining)

    def actions_to(self, env: MissionEnv, first: np.ndarray) -> np.ndarray:
        """(E, K) actions: towards (then execute) each drone's first task, home where it has none."""
        pos = env.pos
        goal = np.take_along_axis(env.task_xy, np.maximum(first, 0)[..., None].repeat(2, axis=-1), axis=1)
        there = np.all(pos == goal, axis=-1)
        act = np.where(there, int(Action.EXECUTE), step_towards(pos, goal))
        return np.where(first >= 0, act, self.s.home_actions[env.cell])

    def label(self, env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
        """(E,) optimal makespan left from each mission's state and (E, K) the expert's actions."""
        left, first = self.first_tasks(env)
        return left, self.actions_to(env, first)

    def actions(self, env: MissionEnv) -> np.ndarray:
        return self.label(env)[1]
