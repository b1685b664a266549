"""Fixtures shared by every test folder (docs/architecture.md, "Tests").

Being at tests/, this file also puts tests/ on sys.path, so any test imports its fakes and
helpers as ``from support.xxx import ...``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest


@dataclass(frozen=True)
class UntrainedBundle:
    scenario: Any   # mission.Scenario the bundle was exported for
    path: Path      # the bundle folder: shared by the whole session, copy it before damaging it
    manifest: dict  # what export returned (parity included)
    seed: int
    hidden: tuple[int, ...]

    def network(self):
        """The torch source network (rebuilt from the seed), to compare runtimes against."""
        from export.bundle_writer import untrained_network

        return untrained_network(self.scenario, self.seed, self.hidden)


@pytest.fixture(scope="session")
def untrained_bundle(tmp_path_factory):
    """``untrained_bundle(preset="tiny", seed=0, hidden=(64, 64), **scenario_changes)``: a bundle
    of freshly initialised networks, exported with ``export_untrained`` (the full parity gate)
    once per session for each distinct set of arguments, so test modules stop building their own."""
    made: dict[tuple, UntrainedBundle] = {}

    def get(preset: str = "tiny", seed: int = 0, hidden: tuple[int, ...] = (64, 64), **changes) -> UntrainedBundle:
        key = (preset, seed, tuple(hidden), tuple(sorted(changes.items())))
        if key not in made:
            from export.bundle_writer import export_untrained
            from mission import presets

            s = presets.get(preset)
            if changes:
                s = s.replace(**changes)
            out = tmp_path_factory.mktemp("untrained") / f"{preset}-seed{seed}"
            manifest = export_untrained(s, out, seed=seed, hidden=tuple(hidden))
            made[key] = UntrainedBundle(s, out, manifest, seed, tuple(hidden))
        return made[key]

    return get


@pytest.fixture(scope="session")
def tiny_demo(tmp_path_factory):
    """One real `modn demo` on the tiny scenario (train -> export -> fly -> report), run once per
    session for every test that reads it: (folder, the finished process). Read it, never change it."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("demo") / "d"
    p = subprocess.run([sys.executable, "-m", "modn", "demo", "--scenario", "tiny", "--time-budget", "15",
                        "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=400)
    assert p.returncode == 0 and (out / "report.html").is_file(), p.stdout[-3000:] + p.stderr[-3000:]
    return out, p


# ---------------------------------------------------------------------------- the two test tiers
# `pytest -q` runs everything (CI, the README); `pytest -q -m "not slow"` is the inner loop
# (docs/architecture.md, "Tests"). Both run on two xdist workers (pyproject.toml); tests that
# must not run beside each other, or that share an expensive session fixture, are kept on one
# worker by an xdist group, so a fixture is built once and no two Ray clusters start at once.

#: session fixtures costly enough that every test using one belongs on one worker
_GROUP_BY_FIXTURE = {"trained_bundle": "trained-bundle", "tiny_demo": "tiny-demo"}
#: test files that start a local Ray cluster (its ports are fixed by Ray)
_RAY_FILES = {"test_distributed.py", "test_two_hosts.py"}
#: an unmarked test slower than this is named at the end of the run: mark it slow, or make it cheaper
SLOW_S = 5.0


def pytest_collection_modifyitems(config, items):
    for item in items:
        group = next((g for f, g in _GROUP_BY_FIXTURE.items() if f in getattr(item, "fixturenames", ())), None)
        if item.path.name in _RAY_FILES:
            group = "ray"
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


_unmarked_slow: list[tuple[float, str]] = []


def pytest_runtest_logreport(report):
    """Runs where the results are gathered (the xdist controller too), so it sees every worker's tests."""
    if report.when in ("setup", "call") and report.passed and report.duration > SLOW_S \
            and "slow" not in report.keywords:
        _unmarked_slow.append((report.duration, f"{report.nodeid} ({report.when})"))


def pytest_terminal_summary(terminalreporter):
    if _unmarked_slow:
        terminalreporter.section(f"tests over {SLOW_S:g} s without @pytest.mark.slow (the quick tier)")
        for duration, name in sorted(_unmarked_slow, reverse=True):
            terminalreporter.line(f"{duration:6.1f} s  {name}")
