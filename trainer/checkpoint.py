"""Checkpoints: one file holds the trained policy, its scenario and provenance, and (for
resume) the whole training state.

Written with ``torch.save`` of plain tensors and primitives only, read back with
``torch.load(weights_only=True)`` so loading never runs arbitrary pickled code. A file is
written to a temporary name, fsynced, renamed and the folder fsynced, so a crash or a
power cut never leaves half a checkpoint (trainer/durable.py).

Layout of the saved dict::

    format          "modn-trainer-checkpoint"
    schema_version  CHECKPOINT_SCHEMA
    scenario        Scenario.to_dict()
    hyper           Hyper.to_dict()
    net             {n_drones, obs_size, hidden, n_actions}
    policy          StackedQNet state_dict (the trained policy nets)
    provenance      {run_dir, seed, env_steps, episodes, updates, wall_time_s, eval, schema_version}
    train_state     optional: target nets, optimiser, replay, RNG states, env state, counters
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from mission import Scenario
from mission.errors import InputError

from .qnet import StackedQNet
from .durable import atomic_write

CHECKPOINT_FORMAT = "modn-trainer-checkpoint"
CHECKPOINT_SCHEMA = 1
LATEST = "latest.pt"


@dataclass
class Checkpoint:
    scenario: Scenario
    qnet: StackedQNet
    hyper: dict
    provenance: dict
    train_state: dict | None = None
    path: Path | None = None


def checkpoint_path(path: str | os.PathLike) -> Path:
    """A run directory means its latest checkpoint; a file means itself."""
    p = Path(path)
    if p.is_dir():
        p = p / "checkpoints" / LATEST
        if not p.is_file():
            raise InputError(f"{path} has no checkpoint (expected {p}); is it a training run directory?")
    elif not p.is_file():
        raise InputError(f"checkpoint {path} does not exist")
    return p


def save_checkpoint(path: str | os.PathLike, scenario: Scenario, qnet: StackedQNet, hyper: dict,
                    provenance: dict, train_state: dict | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": CHECKPOINT_FORMAT,
        "schema_version": CHECKPOINT_SCHEMA,
        "scenario": scenario.to_dict(),
        "hyper": dict(hyper),
        "net": {"n_drones": qnet.n_drones, "obs_size": qnet.obs_size, "hidden": list(qnet.hidden),
                "n_actions": qnet.n_actions},
        "policy": {k: v.detach().clone() for k, v in qnet.state_dict().items()},
        "provenance": {**provenance, "schema_version": CHECKPOINT_SCHEMA},
    }
    if train_state is not None:
        doc["train_state"] = train_state
    # write, fsync the file, rename, fsync the folder: a power cut leaves the old
    # checkpoint or the new one, never a torn file (trainer/durable.py)
    return atomic_write(path, lambda tmp: torch.save(doc, tmp))


def _scenario_difference(a: Scenario, b: Scenario) -> list[str]:
    da, db = a.to_dict(), b.to_dict()
    return sorted(k for k in set(da) | set(db) if da.get(k) != db.get(k))


def load_checkpoint(path: str | os.PathLike, scenario: Scenario | None = None,
                    with_train_state: bool = False) -> Checkpoint:
    """Load a run directory (its latest checkpoint) or a checkpoint file.

    Raises InputError with a clear message for a missing or corrupt file, another schema
    version, or (if ``scenario`` is given) a checkpoint trained on a different scenario.
    """
    p = checkpoint_path(path)
    try:
        doc = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a damaged file
        first = " ".join(str(exc).split()).split(". ")[0][:120]  # torch's messages run to paragraphs
        raise InputError(f"{p} is not a readable modn checkpoint ({type(exc).__name__}: {first})") from None
    if not isinstance(doc, dict) or doc.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{p} is not a modn trainer checkpoint")
    version = doc.get("schema_version")
    if version != CHECKPOINT_SCHEMA:
        raise InputError(f"{p} has checkpoint schema version {version!r}; this modn reads version {CHECKPOINT_SCHEMA}")
    try:
        saved = Scenario.from_dict(doc["scenario"])
        net = doc["net"]
        qnet = StackedQNet(net["n_drones"], net["obs_size"], tuple(net["hidden"]), net["n_actions"])
        qnet.load_state_dict(doc["policy"])
    except (KeyError, TypeError, RuntimeError) as exc:
        raise InputError(f"{p} is damaged: {type(exc).__name__}: {str(exc)[:200]}") from None
    if scenario is not None:
        diff = _scenario_difference(saved, scenario)
        if diff:
            raise InputError(f"{p} was trained on scenario {saved.name!r}, which differs from the given scenario "
                             f"{scenario.name!r} in: {', '.join(diff)}")
    qnet.eval()
    for param in qnet.parameters():
        param.requires_grad_(False)
    provenance = dict(doc.get("provenance", {}))
    return Checkpoint(scenario=saved, qnet=qnet, hyper=dict(doc.get("hyper", {})), provenance=provenance,
                      train_state=doc.get("train_state") if with_train_state else None, path=p)


def read_train_state(ckpt: Checkpoint) -> dict[str, Any]:
    if ckpt.train_state is None:
        raise InputError(f"{ckpt.path} holds no training state (it cannot be resumed)")
    return ckpt.train_state
