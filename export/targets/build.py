"""`modn export SRC --target c|lua`: add a generated target to a bundle, parity-gated.

SRC is a bundle (the source of truth) or a training run (exported to a bundle first).
Everything is staged in a hidden folder beside OUT: the bundle's files (verified against
their sha256 on the way), the generated files, the manifest with the new files' sha256
and the target's parity report. Only when the gate passes is the folder renamed to OUT,
so a failure leaves nothing half-written and an existing OUT untouched.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from mission import N_ACTIONS, Scenario
from mission.errors import InputError
from onboard.bundle import MANIFEST, BundleError, read_manifest, read_verified, sha256_file
from onboard.runtime import load_bundle
from onboard.shield import default_margin

from . import c_gen
from .int8 import LAYOUTS, float_flash_bytes, quantise_fleet
from .states import sample_world_states

TARGETS = ("c", "lua")
QUANTS = ("float32", "int8")
DEFAULT_STATES = 1000
CALIBRATION_SEED_OFFSET = 1_000_003  # calibration states are drawn apart from the parity states
#: GPTQ's second moments settle by here (trained paper-fixed: 98.3 % agreement at 1000, 98.8 % at 10 000)
CALIBRATION_STATES = 10_000


def representable(manifest: dict[str, Any], bundle: Path, target: str) -> None:
    """InputError unless the generated code can express this bundle's network exactly."""
    net, enc = manifest["network"], manifest["encoder"]
    problems = []
    if net.get("kind") != "mlp-q":
        problems.append(f"network kind {net.get('kind')!r} (only 'mlp-q' is generated)")
    if net.get("activation") != "relu":
        problems.append(f"activation {net.get('activation')!r} (only 'relu')")
    if net.get("dtype") != "float32":
        problems.append(f"dtype {net.get('dtype')!r} (only float32 weights are read)")
    if net.get("n_actions") != N_ACTIONS:
        problems.append(f"{net.get('n_actions')!r} outputs (the action table has {N_ACTIONS})")
    if enc.get("action_encoding") not in ("scaled", "onehot"):
        problems.append(f"action encoding {enc.get('action_encoding')!r}")
    sizes = [net.get("obs_size"), *net.get("hidden", []), net.get("n_actions")]
    layers = net.get("layers")
    if not isinstance(layers, list) or [L.get("w") for L in layers] != [[a, b] for a, b in zip(sizes[:-1], sizes[1:])]:
        problems.append("layer shapes that do not chain obs_size -> hidden -> n_actions")
    if problems:
        raise InputError(f"bundle {bundle}: the {target} target cannot represent " + "; ".join(problems))


def _stage_bundle(src: Path, stage: Path, checkpoint=None, parity_states_bundle: int = 10_000, seed: int = 0) -> None:
    """Copy a verified bundle into ``stage``, or export a training run there."""
    if (src / MANIFEST).is_file():
        if checkpoint is not None:
            raise InputError(f"{src} is a bundle; --checkpoint applies to a training run")
        manifest = read_manifest(src)
        for name in manifest["files"]:
            data = read_verified(src, manifest, name)
            (stage / name).parent.mkdir(parents=True, exist_ok=True)
            (stage / name).write_bytes(data)
        (stage / MANIFEST).write_bytes((src / MANIFEST).read_bytes())
    elif src.is_dir():
        from export.bundle_writer import export_run

        export_run(src, stage / "b", checkpoint=checkpoint, parity_states=parity_states_bundle, seed=seed)
        for p in (stage / "b").iterdir():
            p.rename(stage / p.name)
        (stage / "b").rmdir()
    else:
        raise InputError(f"{src}: neither a bundle (no {MANIFEST}) nor a training run directory")


#: the int8 gate of a quantisation-aware fine-tuned bundle (export/quantise.py): its policy is the device's network
GRID_MIN_AGREEMENT = 0.999


def recorded_grid(manifest: dict[str, Any], drones) -> dict[int, list] | None:
    """Each drone's recorded int8 weight scales (a `modn quantise` bundle), or None for any other bundle."""
    if "quantisation" not in manifest:
        return None
    net = manifest["network"]
    outs = [*net["hidden"], net["n_actions"]]
    try:
        scales = manifest["quantisation"]["grid"]["weight_scales"]
        grid = {d: [np.asarray(v, np.float64) for v in scales[f"d{d}"]] for d in drones}
    except (KeyError, TypeError, ValueError):
        grid = None
    if grid is None or any([len(v) for v in g] != outs or not all(np.isfinite(v).all() and (v > 0).all() for v in g)
                           for g in grid.values()):
        raise InputError("the bundle's quantisation section is malformed: grid.weight_scales needs, per drone "
                         f"d<k>, one list of positive scales per layer, of sizes {outs}")
    return grid


def _int8_bar(given: float | None, grid) -> float:
    """--int8-min-agreement, else the default: 99.5 % after the fact, 99.9 % for a fine-tuned bundle (its
    policy is the device's network)."""
    if given is not None:
        return given
    from .c_parity import INT8_MIN_AGREEMENT

    return INT8_MIN_AGREEMENT if grid is None else GRID_MIN_AGREEMENT


def _generate_c(s: Scenario, rt, drones, quant: str, margin: float, note: str, stage: Path, seed: int,
                n_states: int, min_agreement: float, weights: str = "wide", grid=None) -> dict[str, Any]:
    from .c_parity import c_parity

    layers = {d: rt.layers(d) for d in drones}
    float_bytes = sum(float_flash_bytes(L) for L in layers.values())
    nets: dict[int, list] = layers
    if quant == "int8":
        calib = sample_world_states(s, CALIBRATION_STATES, seed + CALIBRATION_SEED_OFFSET).obs(s)
        nets = quantise_fleet(layers, calib, grids=grid)
        weight_bytes = sum(q.flash_bytes(weights) for L in nets.values() for q in L)
    else:
        weight_bytes = float_bytes
    (stage / c_gen.HEADER).write_text(c_gen.header(s, drones, quant, note), encoding="utf-8")
    (stage / c_gen.SOURCE).write_text(c_gen.source(s, nets, quant, margin, note, weights), encoding="utf-8")
    states = sample_world_states(s, n_states, seed)
    parity = c_parity(s, rt, stage, drones, quant, states, margin, min_agreement, nets if quant == "int8" else None)
    if not parity["passed"]:
        failed = [k for k, ok in parity["checks"].items() if not ok]
        hint = ("; `modn quantise BUNDLE --out QBUNDLE` fine-tunes a network that int8 keeps (docs/embedded.md)"
                if quant == "int8" and grid is None else "")
        raise InputError(f"the {quant} C target fails its parity gate ({'; '.join(failed)}): greedy agreement "
                         f"{parity['argmax_agreement']:.2%}, max |dQ| {parity['max_abs_dq']:.2g}, "
                         f"{parity['decide_mismatch']} decisions differ, {parity['below_reserve']} below the reserve, "
                         f"on {parity['states']} states x {len(drones)} drones; nothing written{hint}")
    int8_info = {"int8_weights": weights, "int8_rounding": "the bundle's recorded grid (quantisation-aware fine-tune)"
                 if grid is not None else "GPTQ post-training"}
    return {"files": [c_gen.SOURCE, c_gen.HEADER], "quant": quant, "drones": list(drones),
            **(int8_info if quant == "int8" else {}),
            "weight_bytes": weight_bytes, "float32_weight_bytes": float_bytes,
            "weight_bytes_ratio": weight_bytes / float_bytes, "shield_margin": margin,
            "state_sampler": "mission.MissionEnv random/planner mix, 1 in 4 batteries redrawn in [0, B] "
                             "(export/targets/states.py)", "seed": seed, "parity": parity}


def export_target(src, out, target: str, quant: str = "float32", drone: int | None = None, force: bool = False,
                  parity_states: int = DEFAULT_STATES, seed: int = 0, checkpoint=None,
                  parity_states_bundle: int = 10_000, int8_min_agreement: float | None = None,
                  int8_weights: str = "wide") -> dict[str, Any]:
    """Write OUT = the bundle of SRC plus the ``target`` files; returns the new manifest."""
    from export.bundle_writer import json_default, place_bundle

    src, out = Path(src), Path(out)
    if target not in TARGETS:
        raise InputError(f"--target must be one of {', '.join(TARGETS)}, got {target!r}")
    if quant not in QUANTS:
        raise InputError(f"--quant must be one of {', '.join(QUANTS)}, got {quant!r}")
    if int8_weights not in LAYOUTS:
        raise InputError(f"--int8-weights must be one of {', '.join(LAYOUTS)}, got {int8_weights!r}")
    if quant == "int8" and target != "c":
        raise InputError("--quant int8 is a C target option (the Lua applet runs float weights)")
    if int8_min_agreement is not None and not 0.5 <= int8_min_agreement <= 1.0:
        raise InputError(f"--int8-min-agreement must be in [0.5, 1], got {int8_min_agreement}")
    if parity_states < 10:
        raise InputError(f"--parity-states must be >= 10 for a target, got {parity_states}")
    from export.bundle_writer import new_stage

    stage = new_stage(out, force)
    try:
        _stage_bundle(src, stage, checkpoint, parity_states_bundle, seed)
        try:
            manifest = read_manifest(stage)
            s = Scenario.from_dict(manifest["scenario"])
            representable(manifest, src, target)
            rt = load_bundle(stage)
        except BundleError as exc:
            raise InputError(str(exc).replace(str(stage), str(src))) from None
        if drone is not None and (isinstance(drone, bool) or not 0 <= drone < s.n_drones):
            raise InputError(f"--drone must be in [0, {s.n_drones - 1}] for this bundle, got {drone}")
        drones = tuple(range(s.n_drones)) if drone is None else (int(drone),)
        grid = recorded_grid(manifest, drones) if quant == "int8" else None
        int8_min_agreement = _int8_bar(int8_min_agreement, grid)
        margin = default_margin(s)
        note = f"scenario {s.name}, weights.npz sha256 {manifest['files']['weights.npz']['sha256'][:16]}"
        if target == "c":
            info = _generate_c(s, rt, drones, quant, margin, note, stage, seed, parity_states, int8_min_agreement,
                               int8_weights, grid)
        else:
            from .lua_gen import generate_lua

            info = generate_lua(s, rt, drones, margin, note, stage, seed, parity_states)
        for name in info["files"]:
            manifest["files"][name] = {"sha256": sha256_file(stage / name), "bytes": (stage / name).stat().st_size}
        manifest.setdefault("targets", {})[target] = info
        (stage / MANIFEST).write_text(json.dumps(manifest, indent=2, default=json_default) + "\n", encoding="utf-8")
        try:
            place_bundle(stage, out, force)
        except ValueError as exc:
            raise InputError(str(exc)) from None
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
    return manifest


def summary(out, target: str, manifest: dict[str, Any]) -> str:
    info = manifest["targets"][target]
    par = info["parity"]
    lines = [f"bundle {out}: {target} target for drones {info['drones']}"
             + (f", {info['quant']} weights {info['weight_bytes']} bytes ({info['weight_bytes_ratio']:.0%} of float32)"
                if target == "c" else "")]
    for name in info["files"]:
        f = manifest["files"][name]
        lines.append(f"  {name:<16} {f['bytes']:>9} bytes  sha256 {f['sha256'][:16]}")
    lines.append(f"parity on {par['states']} world states: max |dQ| {par['max_abs_dq']:.2e}, "
                 f"decisions equal to onboard {par['decide_equal_onboard']} / {par['states'] * len(info['drones'])}")
    for check, ok in par["checks"].items():
        lines.append(f"  [{'x' if ok else ' '}] {check}")
    if target == "lua":
        vm = par["vm_instructions"]
        lines.append(f"Lua VM instructions per decision {vm['decision_median']}, at most {vm['max_per_step_call']} per "
                     f"step() of {info['rows_per_tick']} neurons (ArduPilot SCR_VM_I_COUNT default {par['vm_budget']}); "
                     f"module heap {vm['module_heap_kb']:.0f} KB")
    return "\n".join(lines)
