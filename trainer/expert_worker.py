"""The optimum expert in a second process, so its solves overlap the gradient steps.

A DAgger step needs the expert's labels of the current states (to fly the expert's share and to
store them) and some gradient steps on the data so far; neither needs the other, so the trainer
sends the states here, runs its gradient steps, then collects the labels. The labels are a
function of the state alone (mission/expert.py), so the run is the same, bit for bit, with or
without this process: only the wall time changes. On the 2-core base station the solves (~28 ms
a step at E = 16 on paper-random) and the gradient steps (~19 ms) then run side by side.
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


class ExpertLabeller:
    """submit(env) then label(env): the optimum expert's (left, actions), solved here or in a worker."""

    def __init__(self, s: Scenario, expert, workers: int):
        self.expert, self.proc, self.conn, self._sent = expert, None, None, None
        self.remote_solves = 0
        if workers and isinstance(expert, OptimumExpert):
            # fork, not spawn: spawn re-imports the parent's main module, which breaks any script that
            # trains at import time; the child touches only numpy and mission/, never torch
            ctx = mp.get_context("fork")
            self.conn, child = ctx.Pipe()
            self.proc = ctx.Process(target=_serve, args=(expert, child), daemon=True)
            self.proc.start()
            child.close()

    @property
    def solves(self) -> int:
        return self.remote_solves if self.proc is not None else self.expert.solves

    def submit(self, env: MissionEnv) -> None:
        if self.proc is not None:
            self.conn.send((env.cell.copy(), np.asarray(env.pos).copy(), env.task_xy.copy(), env.remaining.copy()))
            self._sent = True

    def label(self, env: MissionEnv) -> tuple[np.ndarray, np.ndarray]:
        if self.proc is None:
            return self.expert.label(env)
        if not self._sent:
            self.submit(env)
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
