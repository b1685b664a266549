"""Fixtures of the ground tests: bundles the flights fly (shared by test_fly.py and test_fly_links.py)."""
from __future__ import annotations

import subprocess
import sys

import pytest

from mission import presets


@pytest.fixture(scope="session")
def trained_bundle(tmp_path_factory):
    """paper-fixed trained with `modn train` (its default method, DAgger against the optimum),
    exported with `modn export`. The budget and the validation schedule are in collected
    transitions, not seconds, so a busy machine trains the same policy (slower), not a worse
    one; it stops at the first validation that flies the optimum's 8 steps (4 000 transitions
    here, about 5 s; the 60 000 and the time budget only cap it)."""
    root = tmp_path_factory.mktemp("trained")
    run = subprocess.run([sys.executable, "-m", "modn", "train", "--scenario", "paper-fixed", "--out", str(root / "run"),
                          "--steps", "60000", "--time-budget", "900", "--eval-every-steps", "4000",
                          "--stop-success", "1.0", "--stop-steps", "8.0", "--no-progress", "--json"],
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


@pytest.fixture(scope="session")
def low_battery_unguarded(low_battery_bundle, tmp_path_factory):
    """The same random weights with no loop guard in the manifest (a bundle exported before it):
    the networks fly alone, so the shield -- not the planner -- is what brings them home."""
    import json
    import shutil

    copy = tmp_path_factory.mktemp("unguarded") / "bundle"
    shutil.copytree(low_battery_bundle, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    del manifest["loop_guard"]
    (copy / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return copy
