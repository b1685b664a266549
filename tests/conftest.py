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
