"""Run a study's trainings as Ray tasks: a local Ray with N workers, or an existing cluster
(docs/reproduction.md, "Running on several machines"). Ray is an optional extra.

Ray does the scheduling and the fault handling: each training is one task needing one CPU;
a task whose worker process (or machine) dies is run again up to MAX_RETRIES times, and the
retry resumes from the run's last checkpoint if one reached the disk. An exception raised
by the training itself is not retried: it is a bug or bad input, and it stops the study.
"""
from __future__ import annotations

import dataclasses
import logging
import socket
from collections.abc import Iterable, Iterator

from mission.errors import InputError

from .study_task import RunSpec, store_run_files, train_one

EXTRA = "pip install -e '.[cluster]'"
#: retries of a task lost with its worker (Ray's own default is 3 as well; stated here on purpose)
MAX_RETRIES = 3
#: object store of a local Ray: run results are small, and the machine is shared
LOCAL_OBJECT_STORE_BYTES = 256 * 2**20


def import_ray():
    try:
        import ray
    except ImportError:
        raise InputError(f"--workers above 1 and --address need Ray, the optional 'cluster' extra: {EXTRA}") from None
    return ray


def check_address(address: str) -> None:
    """Fail in a second with one line when nothing listens at HOST:PORT (Ray itself retries for minutes)."""
    if address == "auto":
        return  # Ray looks up the cluster started on this machine and fails at once when there is none
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise InputError(f"--address {address!r}: expected HOST:PORT (e.g. 10.0.0.1:6379), ray://HOST:PORT or auto")
    try:
        socket.create_connection((host, int(port)), timeout=3).close()
    except OSError as exc:
        raise InputError(f"--address {address}: no Ray cluster answers there ({exc.strerror or exc}); "
                         "start one with `ray start --head` (docs/reproduction.md)") from None


def _task(spec: RunSpec) -> dict:
    return train_one(spec, progress=False)


class RayRunner:
    """``run(specs)`` yields (spec, result) as the tasks finish, in the order they finish."""

    def __init__(self, workers: int | None, address: str | None = None):
        """``workers``: the local Ray's CPUs, or on a cluster a cap on trainings in flight (None: the cluster's size)."""
        if workers is not None and workers < 1:
            raise InputError(f"--workers must be >= 1, got {workers}")
        if workers is None and address is None:
            raise InputError("a local Ray needs a number of --workers")
        self.ray = import_ray()
        if address is not None:
            check_address(address)
        self.workers, self.address = workers, address
        self.driver_host = socket.gethostname()

    def _connect(self) -> None:
        ray = self.ray
        common = {"logging_level": logging.WARNING, "log_to_driver": False, "configure_logging": True}
        try:
            if self.address is None:
                ray.init(num_cpus=self.workers, include_dashboard=False, ignore_reinit_error=False,
                         object_store_memory=LOCAL_OBJECT_STORE_BYTES, **common)
            else:
                ray.init(address=self.address, **common)
        except ConnectionError as exc:
            raise InputError(f"--address {self.address}: {str(exc).splitlines()[0]}") from None

    def run(self, specs: Iterable[RunSpec]) -> Iterator[tuple[RunSpec, dict]]:
        ray = self.ray
        queue = [s for s in specs]
        if not queue:
            return
        self._connect()
        try:
            task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_task)
            # locally --workers is the Ray's size; on a cluster it caps the trainings in flight
            flight: dict = {}
            while queue or flight:
                while queue and (self.workers is None or len(flight) < self.workers):
                    spec = queue.pop(0)
                    spec = dataclasses.replace(spec, driver_host=self.driver_host)
                    flight[task.remote(spec)] = spec
                done, _ = ray.wait(list(flight), num_returns=1)
                spec = flight.pop(done[0])
                yield spec, self._result(spec, done[0])
        finally:
            ray.shutdown()

    def _result(self, spec: RunSpec, ref) -> dict:
        ray = self.ray
        try:
            result = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # the training raised: show its own message
            cause = getattr(exc, "cause", None)
            if isinstance(cause, Exception):
                raise cause from None
            raise RuntimeError(f"{spec.label}: {exc}") from None
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError) as exc:
            raise RuntimeError(f"{spec.label}: lost its worker {MAX_RETRIES + 1} times ({type(exc).__name__}); "
                               "rerun the same command to resume") from None
        if "files" in result:
            store_run_files(spec.run_dir, result.pop("files"))
        return result


class SerialRunner:
    """The same contract in this process, one training after another (no Ray needed)."""

    def __init__(self, progress: bool = True):
        self.progress = progress

    def run(self, specs: Iterable[RunSpec]) -> Iterator[tuple[RunSpec, dict]]:
        for spec in specs:
            yield spec, train_one(spec, progress=self.progress)


def make_runner(workers: int | None, address: str | None, progress: bool):
    """Serial for one worker on this machine; Ray for more workers or a cluster."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    if address is None and workers in (None, 1):
        return SerialRunner(progress)
    return RayRunner(workers, address)
