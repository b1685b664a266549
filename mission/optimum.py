"""The yardstick above the planner: the optimal makespan of a mission, and a proven lower bound.

Why the search is small (docs/optimum.md has the proofs): under the step rules of
``MissionEnv`` (docs/mission.md, "Step semantics") a task is a pool of units — any
number of drones may execute it in the same step, each taking one unit while any is
left — so drones interact only through how many units of each task they take. A drone
flies a Chebyshev metric (8 moves, 1 step each) and executes one unit per step, so a
drone that visits the task set S and takes u units finishes no earlier than
D(S) + u, where D(S) is the shortest open path from the base through S. Visiting a
task twice never helps (merge the visits; the triangle inequality), so without the
battery the optimum is the least T for which some multiset of K visit sets
S_1..S_K admits units x_kj >= 0 with sum_j x_kj <= T - D(S_k) and sum_k x_kj = L_j;
by max-flow / min-cut (Hall's condition) that holds iff, for every task set Q,
L(Q) <= sum_k max(0, T - D(S_k)) [S_k meets Q]. The drones are identical (same base,
same battery), so multisets suffice.

The battery only removes schedules, so this relaxed optimum is a lower bound of the
true one; :func:`optimal_rollout` then flies a witness schedule in the real
environment, and where it succeeds in exactly T steps the optimum is proven. Where
the battery binds (the witness fails) or the search is too large, it refuses with an
:class:`InputError` rather than report a number it cannot stand behind.

:func:`lower_bound` is cheap and holds for any grid and fleet: for every r >= 0,
the units of the tasks at distance >= r from the base can only be executed after
step r, and the drones' flights after step r start within distance r of the base
and must reach all those tasks, so
K (T - r) >= sum_{d_j >= r} L_j + MST_r, with MST_r the minimum spanning tree of
those tasks plus the ball of radius r around the base (contracted to one node).
"""
from __future__ import annotations

from functools import lru_cache
from itertools import combinations_with_replacement, permutations

import numpy as np

from .rollout import run_missions
from .env import MissionEnv
from .errors import InputError
from .grid import Action, step_towards
from .missions import Missions
from .scenario import Scenario

#: largest search (multisets x drones x task sets, array elements per candidate T) we run.
MAX_SEARCH = 10_000_000


def base_distances(s: Scenario, m: Missions) -> np.ndarray:
    """Chebyshev steps from the base to every task, (M, n_tasks)."""
    return np.abs(m.task_xy - np.asarray(s.base_xy)).max(axis=-1)


def task_distances(m: Missions) -> np.ndarray:
    """Chebyshev steps between tasks, (M, n_tasks, n_tasks)."""
    return np.abs(m.task_xy[:, :, None, :] - m.task_xy[:, None, :, :]).max(axis=-1)


def _mst_weight(w: np.ndarray) -> np.ndarray:
    """Prim's algorithm on M complete graphs at once: w (M, n, n) symmetric, inf = no edge."""
    M, n, _ = w.shape
    inside = np.zeros((M, n), bool)
    inside[:, 0] = True
    key = w[:, 0].copy()
    total = np.zeros(M)
    rows = np.arange(M)
    for _ in range(n - 1):
        k = np.where(inside, np.inf, key)
        j = k.argmin(axis=1)
        total += k[rows, j]
        inside[rows, j] = True
        key = np.minimum(key, w[rows, j])
    return total


def lower_bound(s: Scenario, m: Missions) -> np.ndarray:
    """A proven lower bound of the steps any policy needs to finish each mission, (M,) int.

    It ignores the battery and the step cap, so it bounds every terminated mission
    whether or not it succeeded (module docstring; docs/optimum.md).
    """
    m.check(s)
    K, L = s.n_drones, m.lengths.astype(float)
    d = base_distances(s, m).astype(float)
    dt = task_distances(m).astype(float)
    M, n = L.shape
    best = np.zeros(M)
    for r in range(int(d.max()) + 1):
        far = d >= r                                           # (M, n) tasks whose units come after step r
        w = np.full((M, n + 1, n + 1), np.inf)
        w[:, 1:, 1:] = np.where(far[:, :, None] & far[:, None, :], dt, np.inf)
        root = np.where(far, d - r, 0.0)                       # a near task joins at no cost and offers no shortcut
        w[:, 0, 1:] = root
        w[:, 1:, 0] = root
        need = (L * far).sum(axis=1) + _mst_weight(w)
        best = np.maximum(best, np.where(far.any(axis=1), r + np.ceil(need / K - 1e-9), 0))
    return best.astype(np.int64)


def energy_lower_bound(s: Scenario, m: Missions) -> np.ndarray:
    """A lower bound of the mean energy per drone of any finished mission, (M,): every unit
    is one execute step, and the flights cover at least the spanning tree of base and tasks."""
    d, dt = base_distances(s, m).astype(float), task_distances(m).astype(float)
    M, n = d.shape
    w = np.zeros((M, n + 1, n + 1))
    w[:, 1:, 1:], w[:, 0, 1:], w[:, 1:, 0] = dt, d, d
    move = min(s.diagonal_cost, s.straight_cost)
    return (m.lengths.sum(axis=1) * s.execute_cost + _mst_weight(w) * move) / s.n_drones


# ---------------------------------------------------------------------- the exact search
@lru_cache(maxsize=8)
def _search_tables(K: int, n: int):
    """Mission-independent tables: the multisets of K visit sets (as bitmasks) and which
    task sets Q each visit set meets."""
    sets = 1 << n
    combos = np.array(list(combinations_with_replacement(range(sets), K)), np.int64)  # (C, K)
    meets = (np.arange(sets)[:, None] & np.arange(sets)[None, :]) != 0                # (S, Q)
    members = [[j for j in range(n) if mask >> j & 1] for mask in range(sets)]
    return combos, meets, members


def search_size(s: Scenario) -> int:
    """Array elements the exact search touches per candidate makespan (see MAX_SEARCH)."""
    from math import comb

    sets = 2 ** s.n_tasks
    return comb(sets + s.n_drones - 1, s.n_drones) * s.n_drones * sets


def check_solvable(s: Scenario) -> None:
    """Raise InputError when the exact optimum of ``s`` is out of this module's reach."""
    size = search_size(s) if s.n_tasks <= 12 else MAX_SEARCH + 1
    if size > MAX_SEARCH:
        raise InputError(
            f"the exact optimum is computed only for small scenarios (K drones x n tasks with a search of at most "
            f"{MAX_SEARCH:,} elements; {s.name} has K = {s.n_drones}, {s.n_tasks} tasks); use --policy bound instead")


def _route_lengths(members, d: np.ndarray, dt: np.ndarray):
    """For one mission: D(S) and the best visiting order of every visit set S."""
    length = np.zeros(len(members))
    order: list[tuple[int, ...]] = []
    for mask, tasks in enumerate(members):
        best, best_order = (0.0 if not tasks else np.inf), ()
        for p in permutations(tasks) if tasks else ():
            cost = d[p[0]] + sum(dt[a, b] for a, b in zip(p, p[1:]))
            if cost < best:
                best, best_order = cost, p
        length[mask] = best
        order.append(best_order)
    return length, order


def _allocate(caps: list[int], visit: list[list[int]], need: np.ndarray) -> np.ndarray:
    """Units x[k, j] meeting every task's need within every drone's capacity (augmenting paths)."""
    K, n = len(caps), len(need)
    x = np.zeros((K, n), np.int64)
    left, short = list(caps), need.astype(np.int64).copy()

    def augment(j: int, seen: set) -> bool:
        # find a drone that can give task j one more unit, possibly by shifting another of its units
        for k in range(K):
            if j not in visit[k] or k in seen:
                continue
            seen.add(k)
            if left[k] > 0:
                left[k] -= 1
                x[k, j] += 1
                return True
            for j2 in visit[k]:
                if x[k, j2] > 0 and j2 != j:
                    x[k, j2] -= 1
                    x[k, j] += 1
                    if augment(j2, seen):
                        return True
                    x[k, j2] += 1
                    x[k, j] -= 1
        return False

    for j in range(n):
        while short[j] > 0:
            if not augment(j, set()):
                raise AssertionError("Hall's condition held but no allocation was found")
            short[j] -= 1
    return x


def _solve_one(s: Scenario, xy: np.ndarray, lengths: np.ndarray, start: int):
    """The relaxed optimum of one mission and a witness plan [(task, units), ...] per drone."""
    combos, meets, members = _search_tables(s.n_drones, s.n_tasks)
    d = np.abs(xy - np.asarray(s.base_xy)).max(axis=-1)
    dt = np.abs(xy[:, None] - xy[None]).max(axis=-1)
    length, order = _route_lengths(members, d, dt)
    q = np.arange(meets.shape[1])
    demand = np.array([lengths[members[mask]].sum() for mask in q])                    # L(Q)
    route = length[combos]                                                              # (C, K)
    for T in range(max(start, 1), s.max_steps + 1):
        cap = np.maximum(0.0, T - route)
        supply = sum(cap[:, k, None] * meets[combos[:, k]] for k in range(s.n_drones))  # (C, Q)
        ok = np.flatnonzero((supply >= demand - 1e-9).all(axis=1))
        if ok.size:
            c = combos[ok[0]]
            caps = [int(v) for v in cap[ok[0]]]
            x = _allocate(caps, [members[mask] for mask in c], lengths)
            plans = [[(j, int(x[k, j])) for j in order[mask] if x[k, j] > 0] for k, mask in enumerate(c)]
            return T, plans
    return None, None


def _scripted_policy(s: Scenario, m: Missions, plans: list[list[list[tuple[int, int]]]]):
    """A policy that flies each drone's plan: Chebyshev-shortest to each task, execute its
    units there, then home by the cheapest route (parking at the base is free)."""
    E, K = len(m), s.n_drones
    P = max(1, max(len(p) for mission in plans for p in mission))
    target = np.zeros((E, K, P, 2), np.int64)
    units = np.zeros((E, K, P), np.int64)
    for e, mission in enumerate(plans):
        for k, plan in enumerate(mission):
            for i, (j, u) in enumerate(plan):
                target[e, k, i], units[e, k, i] = m.task_xy[e, j], u
    ptr = np.zeros((E, K), np.int64)
    ek = np.ix_(np.arange(E), np.arange(K))

    def act(env: MissionEnv) -> np.ndarray:
        busy = ptr < P
        p = np.minimum(ptr, P - 1)
        busy &= units[ek[0], ek[1], p] > 0
        goal = target[ek[0], ek[1], p]
        pos = env.pos
        there = busy & np.all(pos == goal, axis=-1)
        a = np.where(busy, np.where(there, int(Action.EXECUTE), step_towards(pos, goal)), s.home_actions[env.cell])
        units[ek[0], ek[1], p] -= there
        ptr[:] += there & (units[ek[0], ek[1], p] == 0)
        return a
    return act


def optimal_rollout(s: Scenario, m: Missions) -> dict[str, np.ndarray]:
    """Fly the optimal schedule of every mission in the real environment.

    Returns what :func:`mission.rollout.run_missions` returns (success, steps with
    failures at the step cap, raw_steps, energy_used), plus ``optimum``: the proven optimal
    makespan (max_steps + 1 where no schedule finishes within the cap). Raises InputError
    where it cannot be proven (search too large, or the battery binds).
    """
    m.check(s)
    check_solvable(s)
    start = lower_bound(s, m)
    optimum = np.full(len(m), s.max_steps + 1, np.int64)
    plans = []
    for e in range(len(m)):
        T, plan = _solve_one(s, m.task_xy[e], m.lengths[e], int(start[e]))
        if T is not None:
            optimum[e] = T
        plans.append(plan or [[] for _ in range(s.n_drones)])
    result = run_missions(s, m, _scripted_policy(s, m, plans))
    feasible = optimum <= s.max_steps
    wrong = feasible & result["success"] & (result["raw_steps"] != optimum)
    if wrong.any():
        raise AssertionError(f"witness of mission {np.flatnonzero(wrong)[0]} took {result['raw_steps'][wrong][0]} steps, "
                             f"its optimum is {optimum[wrong][0]}")
    binds = feasible & ~result["success"]
    if binds.any():
        e = int(np.flatnonzero(binds)[0])
        raise InputError(f"{s.name}: the battery binds on mission {e} (an optimal schedule without it fails), so its "
                         f"exact optimum is not computed; use --policy bound (a proven lower bound) instead")
    result["optimum"] = optimum
    return result


def bound_result(s: Scenario, m: Missions) -> dict[str, np.ndarray]:
    """The lower bound in the shape of :func:`mission.rollout.run_missions`' result: no policy
    does better on any mission. ``success`` is an upper bound (False only where even the bound
    exceeds the step cap), ``steps`` and ``energy_used`` are lower bounds (failures at the cap)."""
    bound = lower_bound(s, m)
    success = bound <= s.max_steps
    energy = np.repeat(energy_lower_bound(s, m)[:, None], s.n_drones, axis=1)
    return {"success": success, "raw_steps": bound, "steps": np.where(success, bound, s.max_steps), "energy_used": energy}
