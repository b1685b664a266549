"""Hostile bundles given to `modn bench` (docs/reliability.md): its readers of ONNX and
weights go through the bundle loader's checks, --bundle REL means REL beside the caller,
and a bundle without ONNX graphs is refused in one line before minutes of timing."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.inference_bench import cold_start, model_bytes
from onboard.bundle import BundleError, sha256_file


@pytest.fixture()
def b(untrained_bundle, tmp_path):
    dst = tmp_path / "here" / "bundle"
    shutil.copytree(untrained_bundle("tiny").path, dst)
    return dst


def _edit(b: Path, edit) -> None:
    m = json.loads((b / "manifest.json").read_text())
    edit(m)
    (b / "manifest.json").write_text(json.dumps(m))


def _bench(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    return subprocess.run([sys.executable, "-m", "modn", "bench", *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd, env=env)


def test_a_bundle_without_onnx_is_refused_in_one_line(b):
    _edit(b, lambda m: m.pop("onnx"))
    p = _bench("--bundle", str(b), "--repeats", "10", "--cold-runs", "1")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.count("\n") == 1 and "no 'onnx' section" in p.stderr and "usage:" not in p.stderr


def test_an_onnx_path_outside_the_bundle_is_refused(b):
    outside = b.parent.parent / "outside"
    outside.mkdir()
    shutil.copy(b / "drone_0.onnx", outside / "x.onnx")

    def edit(m):
        name = "../../outside/x.onnx"
        m["files"][name] = {"sha256": sha256_file(outside / "x.onnx"), "bytes": (outside / "x.onnx").stat().st_size}
        m["onnx"]["drones"][0]["file"] = name
    _edit(b, edit)
    p = _bench("--bundle", str(b), "--repeats", "10", "--cold-runs", "1")
    assert p.returncode == 2 and "outside the bundle" in p.stderr and "Traceback" not in p.stderr
    with pytest.raises(BundleError, match="outside the bundle"):
        model_bytes(b)


def test_the_cold_start_children_use_the_loader(b):
    """The ONNX and torch children read through onboard.bundle: a tampered graph fails there."""
    data = bytearray((b / "drone_0.onnx").read_bytes())
    data[-1] ^= 1
    (b / "drone_0.onnx").write_bytes(bytes(data))
    with pytest.raises(RuntimeError, match="sha256 mismatch"):
        cold_start(b, "onnxruntime", runs=1)


def test_a_relative_bundle_is_the_callers(b, monkeypatch):
    """The child runs in the project's folder; REL must still mean the caller's REL."""
    monkeypatch.chdir(b.parent)
    r = cold_start(Path("bundle"), "numpy", runs=1)
    assert r["runs"] == 1 and r["in_process_ms"] > 0
