"""Checkpoints and bundles survive a power cut (docs/reliability.md, "What survives a
crash"): written beside the target, fsynced, renamed, then the folder fsynced; a failure
at any point leaves the old file and no temporary behind."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

import trainer.durable as durable
from mission import presets
from trainer.checkpoint import load_checkpoint, save_checkpoint
from trainer.qnet import StackedQNet
from mission.encoder import obs_size


@pytest.fixture()
def journal(monkeypatch):
    """Every fsync (by path) and rename, in order."""
    events = []
    real_fsync, real_open, real_replace = os.fsync, os.open, os.replace
    names = {}

    def opened(path, flags, *a):
        fd = real_open(path, flags, *a)
        names[fd] = str(path)
        return fd

    def fsync(fd):
        events.append(("fsync", names.get(fd, fd)))
        return real_fsync(fd)

    def replace(a, b):
        events.append(("rename", str(a), str(b)))
        return real_replace(a, b)

    monkeypatch.setattr(durable.os, "open", opened)
    monkeypatch.setattr(durable.os, "fsync", fsync)
    monkeypatch.setattr(durable.os, "replace", replace)
    return events


def _net(s):
    return StackedQNet(s.n_drones, obs_size(s), (8,))


def test_a_checkpoint_is_fsynced_then_renamed_then_its_folder_fsynced(tmp_path, journal):
    s = presets.get("tiny")
    path = save_checkpoint(tmp_path / "c" / "latest.pt", s, _net(s), {}, {})
    kinds = [e[0] for e in journal]
    assert kinds == ["fsync", "rename", "fsync"], journal
    tmp = journal[1][1]
    assert journal[0][1] == tmp and journal[1][2] == str(path) and journal[2][1] == str(path.parent)
    assert load_checkpoint(path).scenario == s


def test_a_failed_rename_keeps_the_old_checkpoint_and_leaves_no_temporary(tmp_path, monkeypatch):
    s = presets.get("tiny")
    path = save_checkpoint(tmp_path / "latest.pt", s, _net(s), {"run": 1}, {})
    before = path.read_bytes()

    def cut(a, b):
        raise OSError("power cut")
    monkeypatch.setattr(durable.os, "replace", cut)
    with pytest.raises(OSError, match="power cut"):
        save_checkpoint(path, s, _net(s), {"run": 2}, {})
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt"]


def test_a_bundle_is_fsynced_file_by_file_before_its_rename(tmp_path, journal):
    from export.bundle_writer import export_untrained

    out = tmp_path / "bundle"
    export_untrained(presets.get("tiny"), out, parity_states=8)
    renames = [i for i, e in enumerate(journal) if e[0] == "rename"]
    assert len(renames) == 1
    i = renames[0]
    tmp_dir = Path(journal[i][1])
    synced = {Path(e[1]) for e in journal[:i] if e[0] == "fsync"}
    assert {tmp_dir / p.name for p in out.iterdir()} | {tmp_dir} <= synced
    assert journal[i + 1] == ("fsync", str(out.parent))


def test_atomic_text_writes(tmp_path, journal):
    durable.atomic_write_text(tmp_path / "a.json", "{}\n")
    assert (tmp_path / "a.json").read_text() == "{}\n" and [e[0] for e in journal] == ["fsync", "rename", "fsync"]
