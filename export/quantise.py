"""`modn quantise BUNDLE --out OUT`: a bundle whose policy IS the network the int8 device runs.

The teacher bundle's fleet is fine-tuned on its int8 grid (export/qat.py) and OUT records the
result: its float32 weights are the dequantised integers, so ONNX, the numpy runtime, the C
float32 build and the int8 build all run the same network, and the manifest's
``quantisation`` section says so (method, the teacher's weights sha256, the grid's scales,
the agreement and the quality measured here). OUT is a different policy from the teacher's,
so it is written only if it passes two gates:
* **device agreement**: on held-out states (the int8 export gate's own 1000, 5000 more, and
  5000 from the recorded network's own flights, each also counted without the states the
  fine-tune saw), the device's integer arithmetic (export.targets.int8.forward, bit for bit
  the C) chooses the recorded network's greedy action on >= 99.9 % of (state, drone) pairs;
* **quality** (export/quality_gate.py, the students' gate): the recorded network and the
  device's arithmetic, flown greedily on the same held-out missions as the teacher, keep the
  teacher's success rate within 1 point and its mean steps within 1 %.
Otherwise one line with the numbers, exit 2, nothing written.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mission import Scenario
from mission.errors import InputError

#: the device's greedy action equals the recorded network's on at least this share of held-out pairs
DEVICE_MIN_AGREEMENT = 0.999
#: held-out world states (export/targets/states.py seeds): the int8 gate's own, and more apart from it
HELD_OUT = (("int8 gate states (seed 0)", 0, 1000), ("more states (seed 7)", 7, 5000))
#: the recorded network's own flights (DAgger-style visited states), a seed the fine-tune never draws
OWN_FLIGHTS_SEED, OWN_FLIGHTS_STATES = 8_000_009, 5000


def float_q(layers: list, x: np.ndarray) -> np.ndarray:
    """The numpy runtime's forward (float32): (n, in) -> (n, 10)."""
    h = np.asarray(x, np.float32)
    for i, (w, b) in enumerate(layers):
        h = h @ w + b
        h = np.maximum(h, 0) if i < len(layers) - 1 else h
    return h


def device_nets(rec_layers: dict[int, list], grid, calib: np.ndarray) -> dict[int, list]:
    """The int8 networks the C target builds from the recorded bundle (the export's own path)."""
    from .targets.int8 import quantise_fleet

    return quantise_fleet(rec_layers, calib, grids={d: grid.weight_scales[d] for d in rec_layers})


def _agreement(a: np.ndarray, b: np.ndarray, seen: np.ndarray) -> dict[str, Any]:
    """(K, n) greedy actions of two policies, (n,) whether the fine-tune trained on that state."""
    same = a == b
    unseen = same[:, ~seen]
    return {"pairs": int(same.size), "agreement": float(same.mean()), "flips": int((~same).sum()),
            "unseen_pairs": int(unseen.size), "agreement_unseen": float(unseen.mean()) if unseen.size else None}


def held_out_agreement(s: Scenario, teacher, rec, grid, calib: np.ndarray, train_obs: np.ndarray) -> dict[str, Any]:
    """Device vs recorded network, recorded vs teacher and device vs teacher on every held-out set."""
    from .qat import _teacher_q, teacher_layers, visited_states_of
    from .targets.int8 import forward
    from .targets.states import sample_world_states

    layers = teacher_layers(rec)
    dev = device_nets(layers, grid, calib)
    seen_set = {row.tobytes() for row in np.ascontiguousarray(train_obs, np.float32)}
    sets = {name: sample_world_states(s, n, seed).obs(s) for name, seed, n in HELD_OUT}
    sets["the recorded network's own flights"] = visited_states_of(
        s, OWN_FLIGHTS_STATES, np.random.default_rng([OWN_FLIGHTS_SEED]), rec)
    out = {}
    for name, x in sets.items():
        x = np.ascontiguousarray(x, np.float32)
        seen = np.array([row.tobytes() in seen_set for row in x])
        g_rec = np.stack([float_q(layers[d], x).argmax(-1) for d in sorted(layers)])
        g_dev = np.stack([forward(dev[d], x).argmax(-1) for d in sorted(layers)])
        g_t = _teacher_q(teacher, x).argmax(-1)
        out[name] = {"states": len(x), "seen_in_fine_tune": int(seen.sum()),
                     "device_vs_recorded": _agreement(g_dev, g_rec, seen),
                     "recorded_vs_teacher": _agreement(g_rec, g_t, seen),
                     "device_vs_teacher": _agreement(g_dev, g_t, seen)}
    every = [v["device_vs_recorded"] for v in out.values()]
    flips, pairs = sum(v["flips"] for v in every), sum(v["pairs"] for v in every)
    out["device_vs_recorded_overall"] = {"pairs": pairs, "flips": flips, "agreement": 1 - flips / pairs}
    return out


def device_policy(dev: dict[int, list]):
    """The int8 device's greedy choice for every drone of every mission: ``fn(env) -> (E, K)``."""
    from .targets.int8 import forward

    def act(env) -> np.ndarray:
        obs = np.asarray(env.observe(), np.float32)
        return np.stack([forward(dev[d], obs).argmax(-1) for d in sorted(dev)], axis=1)
    return act


def quality(s: Scenario, teacher, rec, dev: dict[int, list], missions: int) -> dict[str, Any]:
    """Teacher, recorded network and device arithmetic flown greedily on the same held-out missions."""
    from mission.baselines import planner_policy, run_missions, summarize
    from trainer.evaluate import eval_missions, evaluate_greedy, report_dict

    from .quality_gate import gate

    m = eval_missions(s, missions)
    # all three as the flight controller flies them: the networks alone (its C and Lua decisions have
    # no loop guard, docs/embedded.md), so the device's arithmetic is compared like for like
    q = {"teacher": evaluate_greedy(s, teacher, missions, guard=False),
         "recorded": evaluate_greedy(s, rec, missions, guard=False),
         "device_int8": report_dict(summarize(s, "int8 device", run_missions(s, m, device_policy(dev)))),
         "planner": report_dict(summarize(s, "planner", run_missions(s, m, planner_policy))),
         "missions": missions, "split": "test (trainer.evaluate.EVAL_SEED)"}
    q["gate"] = {"recorded": gate(q["teacher"], q["recorded"]), "device_int8": gate(q["teacher"], q["device_int8"])}
    q["gate"]["passed"] = q["gate"]["recorded"]["passed"] and q["gate"]["device_int8"]["passed"]
    return q


def _line(agree: dict, qual: dict) -> str:
    t, r, d = qual["teacher"], qual["recorded"], qual["device_int8"]
    o = agree["device_vs_recorded_overall"]
    return (f"device int8 agrees with the recorded network on {o['agreement']:.3%} of {o['pairs']} held-out pairs "
            f"({o['flips']} flips; unseen pairs {o['agreement_unseen']:.3%}); teacher {t['success_rate']:.1%} in "
            f"{t['mean_steps']:.2f} steps, recorded {r['success_rate']:.1%} in {r['mean_steps']:.2f}, device "
            f"{d['success_rate']:.1%} in {d['mean_steps']:.2f}, planner {qual['planner']['mean_steps']:.2f}, on "
            f"{qual['missions']} held-out missions")


def _overall_unseen(agree: dict) -> None:
    every = [v["device_vs_recorded"] for k, v in agree.items() if k != "device_vs_recorded_overall"]
    pairs = sum(v["unseen_pairs"] for v in every)
    same = sum(v["agreement_unseen"] * v["unseen_pairs"] for v in every if v["unseen_pairs"])
    agree["device_vs_recorded_overall"]["agreement_unseen"] = same / pairs if pairs else 0.0
    agree["device_vs_recorded_overall"]["unseen_pairs"] = pairs


def check_source(src: Path, out: Path, force: bool) -> dict[str, Any]:
    """The teacher's manifest, or InputError before anything is computed or written."""
    from onboard.bundle import BundleError, read_manifest

    from .targets.build import representable

    if out.exists() and not force:
        raise InputError(f"--out {out} already exists; pass --force to replace it")
    if out.resolve() == src.resolve():
        raise InputError("--out must not be the teacher bundle itself (the fine-tune records a different network)")
    try:
        manifest = read_manifest(src)
    except BundleError as exc:
        raise InputError(f"BUNDLE {src}: {exc}") from None
    representable(manifest, src, "int8")
    if "quantisation" in manifest:
        raise InputError(f"BUNDLE {src} is already a quantisation-aware fine-tune (of teacher "
                         f"{manifest['quantisation']['teacher']['weights_sha256'][:16]}); quantise its teacher instead")
    from .targets.int8 import _check_accumulator

    _check_accumulator([(np.zeros((manifest["network"]["obs_size"], 1)), None)]
                       + [(np.zeros((h, 1)), None) for h in manifest["network"]["hidden"]])
    return manifest


def grid_section(grid, teacher_manifest: dict, src: Path) -> dict[str, Any]:
    return {"kind": "int8 quantisation-aware fine-tune",
            "teacher": {"bundle": str(src.resolve()), "weights_sha256": teacher_manifest["files"]["weights.npz"]["sha256"],
                        "hidden": teacher_manifest["network"].get("hidden")},
            "grid": {"weights": "w = q x s, q an integer in [-127, 127], s one float64 scale per output channel "
                                "(weights.npz holds float32(q x s)); the C target reads q back exactly",
                     "activations": "int16, one scale per layer input, calibrated at export as for any bundle",
                     "weight_scales": {f"d{d}": [np.asarray(s, np.float64).tolist() for s in per]
                                       for d, per in enumerate(grid.weight_scales)}}}


def quantise_bundle(src, out, cfg=None, missions: int = 500, force: bool = False, seed: int = 0,
                    log=None) -> dict[str, Any]:
    """Fine-tune BUNDLE on its int8 grid, gate it, write OUT; returns OUT's manifest."""
    from .bundle_writer import export_bundle
    from .qat import FineTuneSettings, fine_tune, teacher_layers
    from .targets.build import CALIBRATION_SEED_OFFSET, CALIBRATION_STATES
    from .targets.states import sample_world_states
    from .torch_network import torch_network

    src, out = Path(src), Path(out)
    cfg = cfg or FineTuneSettings()
    cfg.check()
    if missions < 1:
        raise InputError(f"--missions must be >= 1, got {missions}")
    manifest = check_source(src, out, force)
    s = Scenario.from_dict(manifest["scenario"])
    teacher = torch_network(src)
    # the export's own calibration states: the grid's scales are the ones `--quant int8` would choose
    calib = sample_world_states(s, CALIBRATION_STATES, CALIBRATION_SEED_OFFSET).obs(s)
    rec, grid, record, train_obs = fine_tune(s, teacher, calib, cfg, log)
    agree = held_out_agreement(s, teacher, rec, grid, calib, train_obs)
    _overall_unseen(agree)
    qual = quality(s, teacher, rec, device_nets(teacher_layers(rec), grid, calib), missions)
    line = _line(agree, qual)
    if agree["device_vs_recorded_overall"]["agreement_unseen"] < DEVICE_MIN_AGREEMENT:
        raise InputError(f"the fine-tune fails its device-agreement gate ({line}; needs >= "
                         f"{DEVICE_MIN_AGREEMENT:.1%} on unseen pairs); nothing written")
    if not qual["gate"]["passed"]:
        from .quality_gate import RULE

        raise InputError(f"the fine-tune fails its quality gate ({line}; {RULE}); nothing written")
    section = grid_section(grid, manifest, src) | {
        "fine_tune": record, "agreement": agree, "quality": qual, "device_min_agreement": DEVICE_MIN_AGREEMENT,
        "summary": line}
    provenance = dict(manifest.get("provenance") or {}) | {"quantisation_aware_fine_tune_of": section["teacher"]}
    if log:
        log(line)
    # the teacher's calibration section as it is (the energy model the shield trusts did not change)
    sections = {"quantisation": section, "calibration": manifest.get("calibration")}
    return export_bundle(s, rec, out, provenance, force=force, seed=seed, sections=sections)
