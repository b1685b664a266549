"""One training of a study, (variant, seed, reward mode), as a self-contained task: the unit
that `modn reproduce` runs one after another or hands to Ray workers (docs/reproduction.md).

A task only needs its RunSpec (plain picklable data) and writes only its own run directory,
so it can run in any process on any machine, and run again: a finished run (eval.json) is
returned as it is, an interrupted one (a checkpoint) is resumed, and otherwise it starts
over. Every attempt appends a line to RUN_DIR/attempts.jsonl (host, pid, time; and CPU seconds
when it finished), which is how a retry after a lost worker shows up in the progress line.
"""
from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from mission import Scenario

from .durable import atomic_write
from .hyper import Hyper
from .run import Budget, train

#: the files of a run directory a study needs back when the task ran on another machine
RUN_FILES = ("config.json", "metrics.csv", "eval.json", "attempts.jsonl", "checkpoints/latest.pt")


@dataclass(frozen=True)
class RunSpec:
    study: str
    variant: str
    seed: int
    run_dir: str
    scenario: Scenario
    hyper: Hyper
    budget: Budget
    driver_host: str = ""  # the machine gathering the results; another host sends its files back

    @property
    def label(self) -> str:
        return f"{self.variant} seed {self.seed}"


def _record(run_dir: Path, **fields) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "attempts.jsonl", "a") as f:
        f.write(json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "time": time.time(), **fields}) + "\n")


def _attempts(run_dir: Path) -> int:
    with open(run_dir / "attempts.jsonl") as f:
        return sum(1 for line in f if '"started"' in line)


def train_one(spec: RunSpec, progress: bool = False) -> dict:
    """Train (or resume, or just read) one run; returns its eval.json, the attempt count and the host."""
    run_dir = Path(spec.run_dir)
    attempts, cpu = 0, time.process_time()
    if not (run_dir / "eval.json").is_file():
        _record(run_dir, event="started")
        attempts = _attempts(run_dir)
        resume = (run_dir / "checkpoints" / "latest.pt").is_file()
        summary = train(run_dir, None if resume else spec.scenario, None if resume else spec.hyper, spec.budget,
                        resume=resume, progress=progress)
        if summary["eval"] is None:
            raise RuntimeError(f"{spec.label}: training stopped by {summary['stop']} before the end; "
                               "the checkpoint is kept and the next run of the study resumes it")
        _record(run_dir, event="finished", cpu_s=round(time.process_time() - cpu, 3))
    host = socket.gethostname()
    result = {"eval": json.loads((run_dir / "eval.json").read_text()), "attempts": attempts, "host": host,
              "cpu_s": round(time.process_time() - cpu, 3)}
    if spec.driver_host and host != spec.driver_host:  # no shared disk assumed: ship the run back
        result["files"] = {name: (run_dir / name).read_bytes() for name in RUN_FILES if (run_dir / name).is_file()}
    return result


def store_run_files(run_dir: str | os.PathLike, files: dict[str, bytes]) -> None:
    """Write the files a remote task sent back, each atomically (eval.json last: it marks the run done)."""
    run_dir = Path(run_dir)
    for name in sorted(files, key=lambda n: n == "eval.json"):
        path = run_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.is_file() and path.read_bytes() == files[name]:
            continue
        atomic_write(path, lambda tmp, data=files[name]: tmp.write_bytes(data))
