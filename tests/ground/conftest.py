"""Fixtures of the ground tests: bundles the flights fly (shared by test_fly.py and test_fly_links.py)."""
from __future__ import annotations

import subprocess
import sys

import pytest

from mission import presets


@pytest.fixture(scope="session")
def trained_bundle(tmp_path_factory):
    """paper-fixed trained with `modn train`, exported with `modn export`. The budget is in
    collected transitions, not seconds, so a busy machine trains the same policy (slower), not
    a worse one; ~60k transitions reach 100 % greedy success here (the time budget only caps it)."""
    root = tmp_path_factory.mktemp("trained")
    run = subprocess.run([sys.executable, "-m", "modn", "train", "--scenario", "paper-fixed", "--out", str(root / "run"),
                          "--steps", "60000", "--time-budget", "900", "--no-progress", "--json"],
                         capture_output=True, text=True, timeout=1000)
    assert run.returncode == 0, run.stderr[-2000:]
    exp = subprocess.run([sys.executable, "-m", "modn", "export", str(root / "run"), "--out", str(root / "bundle")],
                         capture_output=True, text=True, timeout=300)
    assert exp.returncode == 0, exp.stderr[-2000:]
    return root / "bundle"


@pytest.fixture(scope="session")
def low_battery_bundle(untrained_bundle):
    """Random weights on tiny with a small battery: the shield has work to do."""
    return untrained_bundle("tiny", seed=1, battery=100.0).path  # a seed that flies away from home
