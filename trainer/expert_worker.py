"""The optimum expert in a second process, so its solves overlap the gradient steps.

A DAgger step needs the expert's labels of the current states (to fly the expert's share and to
store them) and some gradient steps on the data so far; neither needs the other, so the trainer
sends the states here, runs its gradient steps, then collects the labels. The labels are a
function of the state alone (mission/expert.py), so the run is the same, bit for bit, with or
without this process: only the wall time changes. On the 2-core base station the solves (~28 ms
a step at E = 16 on paper-random) and the gradient steps (~19 ms) then run side by side.

An expert whose labels dominate the step (rollout over the planner: ~125 ms a step at E = 16 with 10
drones on 8x8, against a few ms of gradient steps) is split instead: the worker labels the second half
of the missions while the trainer runs its gradient steps and labels the first half. Its labels are
a function of each mission's own state too, so the split changes nothing but the wall time either.
"""
from __future__ import annotations

import multiprocessing as mp

import numpy as np

from mission import MissionEnv, Scenario
from mission.expert import OptimumExpert


def _serve(expert, conn) -> None:
    while True:
        msg = conn.recv()
        if msg is None:
            return
        left, first = expert.solve_many(*msg)
        conn.send((left, first, expert.solves))


def _serve_half(expert, s: Scenario, conn) -> None:
    """Label the missions of each env state received (the second half of the trainer's missions)."""
    while True:
        state = conn.recv()
        if state is None:
            return
        left, actions = expert.label(_env_of(s, state))
        conn.send((left, actions, expert.solves))


def _env_of(s: Scenario, state: dict) -> MissionEnv:
    """An env holding exactly the missions of ``state`` (MissionEnv.get_state of some rows)."""
    env = MissionEnv(s, num_envs=len(state["cell"]), autoreset=False)
    env.set_state(state)
    return env


def _rows(state: dict, rows: slice) -> dict:
    return {k: (v if k == "rng" else v[rows]) for k, v in state.items()}


class ExpertLabeller:
    """submit(env) then label(env): the optimum expert's (left, actions), solved here or in a worker."""

    def __init__(self, s: Scenario, expert, workers: int):
        self.expert, self.proc, self.conn, self._sent = expert, None, None, None
        self.scenario, self.remote_solves = s, 0
        #: the optimum's solves all go to the worker; a splitting expert's labels are shared with it
        self.split = bool(workers) and getattr(expert, "splits", False)
        if workers and (isinstance(expert, OptimumExpert) or self.split):
            # fork, not spawn: spawn re-imports the parent's main module, which breaks any script that
            # trains at import time; the child touches only numpy and mission/, never torch
            ctx = mp.get_context("fork")
            self.conn, child = ctx.Pipe()
            serve, args = (_serve_half, (expert, s, child)) if self.split else (_serve, (expert, child))
            self.proc = ctx.Process(target=serve, args=args, daemon=True)
            self.proc.start()
            child.close()

    @property
    def solves(self) -> int:
        if self.proc is None:
            return self.expert.solves
        return self.remote_solves + (self.expert.solves if self.split else 0)

    def submit(self, env: MissionEnv) -> None:
        if self.proc is None:
            return
        if self.split:
            self.conn.send(_rows(env.get_state(), slice(env.num_envs // 2, None)))
        else:
            self.conn.send((env.cell.copy(), np.asarray(env.pos).copy(), env.task_xy.copy(), env.remaining.copy()))
        self._sent = True

    def label(self, env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
        if self.proc is None:
            return self.expert.label(env)
        if not self._sent:
            self.submit(env)
        if self.split:
            half = env.num_envs // 2
            mine = self.expert.label(_env_of(self.scenario, _rows(env.get_state(), slice(None, half)))) if half else None
            left, actions, self.remote_solves = self.conn.recv()
            self._sent = False
            if mine is None:
                return left, actions
            return np.concatenate([mine[0], left]), np.concatenate([mine[1], actions])
        left, first, self.remote_solves = self.conn.recv()
        self._sent = False
        return left, self.expert.actions_to(env, first)

    def close(self) -> None:
        if self.proc is not None:
            try:
                self.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self.proc.join(timeout=5)
            if self.proc.is_alive():
                self.proc.terminate()
            self.proc = None
