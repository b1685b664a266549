"""Soak (docs/reliability.md, "Long flights"): ten grid-8 missions (K = 26) back to back
with --faults drop=10 in one long-lived process, and its memory, open file descriptors and
threads flat across them. Simulated time (ground/simflight.py: the fleet and all 26
agents on one manual clock) makes it fit in minutes and makes it deterministic; every
socket, log and clock a mission opens must be closed by the time it ends.

Marked slow: `pytest -m slow tests/ground/test_hostile_soak.py` (CI runs it)."""
from __future__ import annotations

import gc
import os
import threading

import pytest

from ground.fly import fly_mission

MISSIONS = int(os.environ.get("MODN_SOAK_MISSIONS", "10"))
STEPS = int(os.environ.get("MODN_SOAK_STEPS", "8"))  # decisions per mission: the cap keeps it in minutes


def _rss_kb() -> int:
    return int(next(line for line in open("/proc/self/status") if line.startswith("VmRSS")).split()[1])


def _fds() -> int:
    # Earlier tests in this worker process may leave sockets to the garbage collector; collect
    # them first so that what is counted is what the missions themselves keep open.
    gc.collect()
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.slow
def test_ten_grid8_missions_back_to_back_keep_memory_and_descriptors_flat(untrained_bundle, tmp_path):
    bundle = untrained_bundle("grid-8").path
    samples = []
    for i in range(MISSIONS):
        report = fly_mission(bundle, seed=i, faults="drop=10", max_steps=STEPS, log_dir=tmp_path / f"m{i}",
                             simulated=True, speed=20)
        assert report["drones_home"] == 26 and report["reserve_violations"] == 0, report["onboard"][:2]
        assert all(o["exit_code"] == 0 and not o["exceptions"] for o in report["onboard"]), report["onboard"]
        samples.append((_rss_kb(), _fds(), threading.active_count()))
    print("soak (rss_kb, fds, threads) after each mission:", samples)  # shown with -s
    rss, fds, threads = zip(*samples)
    assert len(set(fds)) == 1, fds          # no socket or log left open by any mission
    assert len(set(threads)) == 1, threads  # no thread left running
    # after the first mission has warmed the caches, memory does not grow with the missions
    growth_per_mission = (rss[-1] - rss[1]) / max(1, MISSIONS - 2)
    assert growth_per_mission < 2048, rss
