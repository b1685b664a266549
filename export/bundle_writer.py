"""Checkpoint -> bundle: weights.npz, the ONNX graphs, manifest.json; parity-checked.

Everything is written into a hidden temporary folder beside ``out_dir`` and renamed into
place only after the parity check passed, every file and the folder fsynced first and the
parent after (trainer/durable.py), so a failed or interrupted export, or a power cut,
never leaves a half-written bundle and never destroys an existing one.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from mission import N_ACTIONS, Scenario
from mission.errors import InputError
from mission.encoder import obs_size
from onboard.bundle import BUNDLE_FORMAT, MANIFEST, WEIGHTS, array_digest, array_key, sha256_file

from trainer.durable import durable_replace

from .manifest import build_manifest, network_section
from .onnx_graphs import OPSET, INPUT, OUTPUT, check_onnx_bytes, drone_onnx, fleet_onnx
from .parity import DEFAULT_STATES, run_parity

FLEET_ONNX = "policy.onnx"


def drone_onnx_name(k: int) -> str:
    return f"drone_{k}.onnx"


def json_default(o: Any):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"provenance value of type {type(o).__name__} is not JSON-serialisable")


def _check_network(s: Scenario, qnet) -> dict[str, np.ndarray]:
    if qnet.n_drones != s.n_drones:
        raise InputError(f"the network has {qnet.n_drones} drones, scenario {s.name!r} has {s.n_drones}")
    if qnet.obs_size != obs_size(s):
        raise InputError(f"the network reads {qnet.obs_size} inputs, scenario {s.name!r} encodes {obs_size(s)}")
    if qnet.n_actions != N_ACTIONS:
        raise InputError(f"the network has {qnet.n_actions} outputs, mission has {N_ACTIONS} actions")
    weights = qnet.numpy_weights()
    bad = [k for k, a in weights.items() if not np.isfinite(a).all()]
    if bad:
        raise InputError(f"the network holds NaN or inf weights in {', '.join(bad)}; refusing to export it")
    return weights


def _write_files(tmp: Path, s: Scenario, qnet, weights: dict[str, np.ndarray]):
    K, n_layers = s.n_drones, len(qnet.hidden) + 1
    per_drone = {array_key(k, kind, i): np.ascontiguousarray(weights[f"{kind}{i}"][k], dtype=np.float32)
                 for k in range(K) for i in range(n_layers) for kind in ("w", "b")}
    np.savez(tmp / WEIGHTS, **per_drone)
    arrays = {key: {"shape": list(a.shape), "dtype": "float32", "sha256": array_digest(a)} for key, a in per_drone.items()}

    graphs = {FLEET_ONNX: fleet_onnx(qnet)} | {drone_onnx_name(k): drone_onnx(qnet, k) for k in range(K)}
    for name, data in graphs.items():
        try:  # onnx.checker full check before it is ever written
            check_onnx_bytes(data, name)
        except InputError as exc:  # a graph we just built is wrong: our bug, not the user's input
            raise RuntimeError(f"the exporter built an invalid graph: {exc}") from exc
        (tmp / name).write_bytes(data)
    onnx_info = {
        "opset": OPSET,
        "external_data": False,
        "fleet": {"file": FLEET_ONNX, "input": INPUT, "input_shape": ["batch", qnet.obs_size],
                  "output": OUTPUT, "output_shape": [K, "batch", N_ACTIONS]},
        "drones": [{"drone": k, "file": drone_onnx_name(k), "input": INPUT, "input_shape": ["batch", qnet.obs_size],
                    "output": OUTPUT, "output_shape": ["batch", N_ACTIONS]} for k in range(K)],
    }
    files = {name: {"sha256": sha256_file(tmp / name), "bytes": (tmp / name).stat().st_size}
             for name in [WEIGHTS, *graphs]}
    return files, arrays, onnx_info


def _write_manifest(tmp: Path, manifest: dict[str, Any]) -> None:
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, default=json_default) + "\n", encoding="utf-8")


def _is_bundle(path: Path) -> bool:
    try:
        return json.loads((path / MANIFEST).read_text()).get("format") == BUNDLE_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def place_bundle(tmp: Path, out: Path, force: bool) -> None:
    if out.exists():
        if not force:
            raise InputError(f"{out} already exists; pass --force to replace it")
        if not (_is_bundle(out) or (out.is_dir() and not any(out.iterdir()))):
            raise InputError(f"{out} exists and is not a modn bundle; refusing to replace it")
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        out.rename(old)
        durable_replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        durable_replace(tmp, out)


def export_bundle(scenario: Scenario, qnet, out_dir, provenance: dict[str, Any] | None = None, *,
                  force: bool = False, parity_states: int = DEFAULT_STATES, seed: int = 0,
                  calibration=None, sections: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write a parity-checked bundle of ``qnet`` (a trainer.qnet.StackedQNet) for ``scenario``;
    ``calibration``: the mission.calibration.CalibrationFile a calibrated scenario came from, if known;
    ``sections``: further top-level manifest sections (e.g. ``quantisation``, export/quantise.py).

    Returns the manifest. Raises ValueError (and writes nothing) if the network does not
    fit the scenario, holds non-finite weights, or fails the parity check.
    """
    out = Path(out_dir)
    if parity_states < 1:
        raise InputError(f"parity_states must be >= 1, got {parity_states}")
    weights = _check_network(scenario, qnet)
    from mission.calibration import manifest_section

    cal_section = manifest_section(scenario, calibration)  # before anything is staged
    tmp = new_stage(out, force)
    try:
        files, arrays, onnx_info = _write_files(tmp, scenario, qnet, weights)
        network = network_section(scenario.n_drones, qnet.obs_size, qnet.hidden, qnet.n_actions)
        manifest = build_manifest(scenario, network, files, arrays, onnx_info, dict(provenance or {}), cal_section)
        manifest.update(sections or {})
        json.dumps(manifest, default=json_default)  # fail on bad provenance before any parity work
        _write_manifest(tmp, manifest)
        manifest["parity"] = run_parity(qnet, tmp, manifest, n_states=parity_states, seed=seed)
        if not manifest["parity"]["passed"]:
            failed = {k: v for k, v in manifest["parity"]["runtimes"].items() if not v["passed"]}
            raise RuntimeError(f"parity check failed, bundle not written: {json.dumps(failed)}")
        _write_manifest(tmp, manifest)
        place_bundle(tmp, out, force)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return manifest


def export_run(run_dir, out_dir, checkpoint=None, calibration=None, **kwargs) -> dict[str, Any]:
    """Export a training run: its latest checkpoint, or ``checkpoint`` (a file path, or a
    name inside RUN_DIR or RUN_DIR/checkpoints). Read by the trainer's own loader.
    ``calibration`` (a mission.calibration.CalibrationFile, `--calibration`): a run on the preset's
    model is exported with it; a calibrated run refuses another (mission.calibration.for_run)."""
    from trainer.checkpoint import load_checkpoint

    run = Path(run_dir)
    if not run.is_dir():
        raise InputError(f"run directory {run} does not exist")
    path = run
    if checkpoint is not None:
        candidates = [Path(checkpoint), run / checkpoint, run / "checkpoints" / checkpoint]
        path = next((c for c in candidates if c.is_file()), None)
        if path is None:
            raise InputError(f"checkpoint {checkpoint} not found (looked in ., {run}, {run / 'checkpoints'})")
    ckpt = load_checkpoint(path)
    provenance = {"run_dir": str(run.resolve()), "checkpoint": str(ckpt.path)} | dict(ckpt.provenance or {})
    if ckpt.hyper:
        provenance.setdefault("hyper", _plain(ckpt.hyper))
    from mission import calibration as cal

    scenario = cal.for_run(ckpt.scenario, calibration, f"run {run}")
    kept = cal.stored_in(run) if calibration is None and cal.tag_of(scenario) else None
    calibration = calibration or (kept if kept is not None and kept.tag == cal.tag_of(scenario) else None)
    return export_bundle(scenario, ckpt.qnet, out_dir, provenance, calibration=calibration, **kwargs)


def _plain(obj: Any) -> Any:
    """Hyperparameters as JSON data (a dataclass, a dict or anything with __dict__)."""
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, dict):
        return obj
    return dict(getattr(obj, "__dict__", {})) or repr(obj)


def untrained_network(scenario: Scenario, seed: int = 0, hidden: tuple[int, ...] = (64, 64)):
    """The freshly initialised (torch-seeded) networks that ``export_untrained`` exports:
    tests compare a bundle's runtimes against this source network."""
    import torch

    from trainer.qnet import StackedQNet

    torch.manual_seed(seed)
    return StackedQNet(scenario.n_drones, obs_size(scenario), hidden)


def export_untrained(scenario: Scenario, out_dir, seed: int = 0, hidden: tuple[int, ...] = (64, 64),
                     **kwargs) -> dict[str, Any]:
    """A bundle of freshly initialised networks (the trainer's default architecture) for
    ``scenario``: for benchmarks and tests, where the cost of a forward pass matters and
    the weights' values do not. Its provenance says so."""
    qnet = untrained_network(scenario, seed, hidden)
    provenance = {"untrained": True, "seed": seed, "note": "random initial weights (nn.Linear init), not a trained policy"}
    return export_bundle(scenario, qnet, out_dir, provenance, **kwargs)


def new_stage(out: Path, force: bool) -> Path:
    """A fresh staging folder beside ``out`` (same file system, so the final rename is atomic),
    refusing an existing ``out`` unless ``force``. Nothing is written to ``out`` itself until
    the staged bundle has passed its checks."""
    if out.exists() and not force:
        raise InputError(f"{out} already exists; pass --force to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(stage, 0o777 & ~umask)  # mkdtemp's 0700 would make the bundle private to its writer
    return stage
