"""The optimum expert in a second process, so its solves overlap the gradient steps.

A DAgger step needs the expert's labels of the current states (to fly the expert's share and to
store them) and some gradient steps on the data so far; neither needs the other, so the trainer
sends the states here, runs its gradient steps, then collects the labels. The labels are a
function of the state alone (mission/expert.py), so the run is the same, bit for bit, with or
without this process: only the wall time changes. On the 2-core base station the solves (~28 ms
a step at E = 16 on paper-random) and the gradient steps (~19 ms) then run side by side.

An expert whose labels dominate the step (rollout over the planner: ~125 ms a step at E = 16 with 10
drones on 8x8) is split instead: the worker labels the last missions while the trainer runs its
gradient steps and labels the first ones. How many each takes follows the measured times (the trainer
keeps fewer rows, the longer its gradient steps take), so both finish together. Its labels are a
function of each mission's own state too, so the split changes nothing but the wall time either.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
import time

import numpy as np

from mission import MissionEnv, Scenario
from mission.env import state_rows
from mission.expert import OptimumExpert


def _quiet_child() -> None:
    """A Ctrl-C reaches the whole process group: the trainer turns it into a checkpoint and then closes
    this process itself, so the worker ignores SIGINT (not SIGTERM: close() and multiprocessing's exit
    handler end a worker that does not answer with it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _serve(conn, answer) -> None:
    """Answer every message from the trainer until it sends None or is gone."""
    _quiet_child()
    while True:
        try:
            msg = conn.recv()
        except EOFError:  # the trainer is gone
            return
        if msg is None:
            return
        conn.send(answer(msg))


def _solve(expert):
    """The optimum's answer to (cells, positions, tasks, remaining): (left, first joint actions, solves)."""
    return lambda msg: (*expert.solve_many(*msg), expert.solves)


def _label_rows(expert, s: Scenario):
    """The answer to an env state (the trainer's last rows): (left, actions, solves, seconds it took)."""
    def answer(state):
        start = time.perf_counter()
        left, actions = expert.label(MissionEnv.from_state(s, state))
        return left, actions, expert.solves, time.perf_counter() - start
    return answer


class ExpertLabeller:
    """submit(env) then label(env): the optimum expert's (left, actions), solved here or in a worker."""

    def __init__(self, s: Scenario, expert, workers: int):
        self.expert, self.proc, self.conn, self._sent = expert, None, None, None
        self.scenario, self.remote_solves = s, 0
        self.kept: int | None = None  # split: the rows the trainer labels itself (the worker takes the rest)
        self._cost = {"own": None, "worker": None}  # split: seconds a row, smoothed
        self._submitted_at, self._state = 0.0, None
        #: the optimum's solves all go to the worker; a splitting expert's labels are shared with it
        self.split = bool(workers) and getattr(expert, "splits", False)
        if workers and (isinstance(expert, OptimumExpert) or self.split):
            # fork, not spawn: spawn re-imports the parent's main module, which breaks any script that
            # trains at import time; the child touches only numpy and mission/, never torch
            ctx = mp.get_context("fork")
            self.conn, child = ctx.Pipe()
            answer = _label_rows(expert, s) if self.split else _solve(expert)
            self.proc = ctx.Process(target=_serve, args=(child, answer), daemon=True)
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
            if self.kept is None:
                self.kept = env.num_envs // 2
            self._state = env.get_state()  # label() takes the trainer's rows from the same copy
            self._send(state_rows(self._state, slice(self.kept, None)))
            self._submitted_at = time.perf_counter()
        else:
            self._send((env.cell.copy(), np.asarray(env.pos).copy(), env.task_xy.copy(), env.remaining.copy()))
        self._sent = True

    def label(self, env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
        if self.proc is None:
            return self.expert.label(env)
        if not self._sent:
            self.submit(env)
        if self.split:
            return self._label_split(env)
        left, first, self.remote_solves = self._receive()
        self._sent = False
        return left, self.expert.actions_to(env, first)

    def _send(self, msg) -> None:
        try:
            self.conn.send(msg)
        except OSError:  # BrokenPipeError: the worker is gone
            self._lost()

    def _receive(self):
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            self._lost()

    def _lost(self):
        self.proc.join(timeout=1)
        raise RuntimeError(f"the expert's second process ended (exit code {self.proc.exitcode}) before it "
                           "answered; --expert-workers 0 labels in the trainer's own process") from None

    def _label_split(self, env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
        kept, start = self.kept, time.perf_counter()
        busy = start - self._submitted_at  # the trainer's own work since submit (its gradient steps)
        own_rows = state_rows(self._state, slice(None, kept))
        mine = self.expert.label(MissionEnv.from_state(self.scenario, own_rows)) if kept else None
        own = time.perf_counter() - start
        left, actions, self.remote_solves, worker = self._receive()
        self._sent = False
        self._rebalance(env.num_envs, kept, own, worker, busy)
        if mine is None:
            return left, actions
        return np.concatenate([mine[0], left]), np.concatenate([mine[1], actions])

    def _rebalance(self, n: int, kept: int, own: float, worker: float, busy: float) -> None:
        """Choose the next split so that the trainer (busy + its rows) and the worker (its rows) take as
        long: worker rows w with w * c_worker = busy + (n - w) * c_own, the worker keeping at least one."""
        def smooth(name: str, value: float) -> float:
            old = self._cost[name]
            self._cost[name] = value if old is None else 0.8 * old + 0.2 * value
            return self._cost[name]

        c_worker = smooth("worker", worker / (n - kept))
        c_own = smooth("own", own / kept) if kept else (self._cost["own"] or c_worker)
        w = (busy + n * c_own) / (c_worker + c_own) if c_worker + c_own > 0 else n / 2
        self.kept = int(min(n - 1, max(0, round(n - w))))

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
