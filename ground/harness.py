"""What every ground-side flight on one machine needs (``modn fly`` in ground/fly.py and
the planner flight's ``modn sitl`` process in ground/planner_flight.py): child processes
started with a JSON-lines stdout, read with a deadline, and always stopped by their own
pid; and the mission clock's epoch after the take-off (docs/onboard.md, "Run it")."""
from __future__ import annotations

import json
import math
import os
import select
import subprocess
import sys
import time
from pathlib import Path

from mission import Scenario

REPO_ROOT = Path(__file__).resolve().parents[1]
#: simulated seconds from fleet start by which every drone should be up (climb 10 m takes 4 s)
TAKEOFF_BUDGET_S = 12.0


def mission_epoch(s: Scenario) -> float:
    """The first step boundary after the take-off budget: every agent starts deciding there,
    so all K decide on one shared step grid."""
    return math.ceil(TAKEOFF_BUDGET_S / s.step_seconds) * s.step_seconds


def modn_command(*args: str, python: str | None = None) -> list[str]:
    return [python or sys.executable, "-m", "modn", *args]


def read_json_line(stream, deadline: float) -> dict | None:
    """The next JSON line a child prints (its stdout is a pipe), or None at EOF / deadline.
    Lines that are not JSON are skipped."""
    buf = b""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([stream], [], [], max(0.0, min(0.2, deadline - time.monotonic())))
        if not ready:
            continue
        chunk = os.read(stream.fileno(), 1)
        if not chunk:
            return None
        if chunk == b"\n":
            try:
                return json.loads(buf)
            except json.JSONDecodeError:
                buf = b""
                continue
        buf += chunk
    return None


class Children:
    """The child processes of one flight. ``with Children() as c:`` stops every one still
    running on the way out (terminate, then kill after ``grace_s``), whatever happened."""

    def __init__(self, grace_s: float = 5.0) -> None:
        self.procs: list[subprocess.Popen] = []
        self.grace_s = grace_s
        self._files: list = []

    def spawn(self, cmd: list[str], stderr_path: Path | None = None, **popen_kw) -> subprocess.Popen:
        """Start ``cmd`` with stdout a pipe (read it with :meth:`read_json`) and stderr to a file."""
        err = subprocess.DEVNULL
        if stderr_path is not None:
            err = open(stderr_path, "wb")
            self._files.append(err)
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, **popen_kw)
        self.procs.append(p)
        return p

    @staticmethod
    def read_json(p: subprocess.Popen, deadline: float) -> dict | None:
        return read_json_line(p.stdout, deadline)

    def wait_all(self, deadline: float) -> None:
        for p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass  # stop() ends it

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        end = time.monotonic() + self.grace_s
        for p in self.procs:
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for p in self.procs:
            if p.stdout:
                p.stdout.close()
        for f in self._files:
            f.close()
        self._files = []

    def __enter__(self) -> "Children":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
