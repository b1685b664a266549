"""Parity: the exported networks must agree with their source on states the drones meet.

The source is the trainer's torch ``StackedQNet``. On >= 10 000 states drawn from the
mission environment, every other reading of the bundle — ONNX Runtime and onnx's
``ReferenceEvaluator`` (fleet graph and each drone's graph) and the numpy runtime (fleet
call and each drone loaded alone) — must give max |dQ| <= 1e-5 and the same greedy action
wherever the source's top-two Q gap exceeds 1e-4 (below that, float32 rounding may
legitimately flip a near-tie). Both bounds are per unit of the Q-values' scale,
max(1, max |Q|): float32 rounds relative to the size of what it sums, so a network whose
values reach 300 (a trained grid-8) differs from its source by ~300 times more, in absolute
terms, than one whose values stay near 1, for the same rounding.

:func:`compare` is the one comparison of an artifact's Q-values with its source's: the ONNX
graphs and the numpy runtime here, the C (float32 and int8) and Lua targets in
export/targets/ call it too, so "agrees" means the same thing for every artifact.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mission import MissionEnv, Scenario
from mission.baselines import planner_policy

MAX_ABS_DQ = 1e-5
ARGMAX_GAP = 1e-4
DEFAULT_STATES = 10_000


def sample_states(s: Scenario, n: int, seed: int) -> np.ndarray:
    """n encoded states (n, obs_size) from missions flown by a mix of random play and the
    planner (each drone picks one of the two per step), so both early and late mission
    states — low batteries, finished tasks — are covered."""
    envs = 250
    env = MissionEnv(s, num_envs=envs)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng([seed, 7])
    out = []
    for _ in range(-(-n // envs)):
        out.append(obs)
        random_a = rng.integers(0, 10, size=(envs, s.n_drones))
        a = np.where(rng.random((envs, s.n_drones)) < 0.5, random_a, planner_policy(env))
        obs, *_ = env.step(a)
    return np.concatenate(out)[:n].astype(np.float32)


_DEFAULT = -1e300  # "the module's MAX_ABS_DQ, read at call time"


def compare(reference: np.ndarray, other: np.ndarray, max_abs_dq: float | None = _DEFAULT,
            other_argmax: np.ndarray | None = None) -> dict[str, Any]:
    """max |dQ| and greedy-action agreement of ``other`` (..., 10) against ``reference``.
    ``passed``: max |dQ| <= ``max_abs_dq`` (None: not checked, e.g. int8) and the same argmax
    wherever the reference's top-two gap exceeds ARGMAX_GAP. ``other_argmax`` is the
    artifact's own greedy choice when it computes one (default: argmax of ``other``)."""
    if other.shape != reference.shape:
        raise ValueError(f"parity: output shaped {other.shape}, expected {reference.shape}")
    max_abs_dq = MAX_ABS_DQ if max_abs_dq == _DEFAULT else max_abs_dq
    scale = q_scale(reference)
    top2 = np.sort(reference, axis=-1)[..., -2:]
    gap = top2[..., 1] - top2[..., 0]
    decisive = gap > ARGMAX_GAP * scale
    chosen = other.argmax(-1) if other_argmax is None else np.asarray(other_argmax)
    agree = reference.argmax(-1) == chosen
    mismatch = ~agree & decisive
    dq = float(np.max(np.abs(reference.astype(np.float64) - other))) if np.isfinite(other).all() else float("inf")
    chosen_q = np.take_along_axis(reference, np.clip(chosen, 0, reference.shape[-1] - 1)[..., None], -1)[..., 0]
    spread = np.maximum(reference.max(-1) - reference.min(-1), 1e-12)
    return {"max_abs_dq": dq, "argmax_checked": int(decisive.sum()), "argmax_mismatch": int(mismatch.sum()),
            "argmax_agreement": float(agree.mean()),
            # what a flipped choice costs in the reference's own values, and how near a tie the flips were
            "q_regret_mean": float((reference.max(-1) - chosen_q).mean()),
            "q_regret_max": float((reference.max(-1) - chosen_q).max()),
            "flips_max_rel_gap": float((gap / spread)[~agree].max()) if (~agree).any() else 0.0,
            "q_scale": scale,
            "passed": bool((max_abs_dq is None or dq <= max_abs_dq * scale) and mismatch.sum() == 0)}


def q_scale(reference: np.ndarray) -> float:
    """What the parity bounds are per unit of: max(1, max |Q|) of the reference (module doc)."""
    return max(1.0, float(np.max(np.abs(reference)))) if reference.size else 1.0


def run_parity(qnet, bundle: Path, manifest: dict[str, Any], n_states: int = DEFAULT_STATES,
               seed: int = 0) -> dict[str, Any]:
    """Compare every runtime against torch on states from the environment; returns the
    report written into the manifest (``passed`` is False if any runtime disagrees)."""
    import torch

    from onboard.runtime import load_bundle

    from .onnx_graphs import load_bundle_onnx, ort_session, reference_eval

    s = Scenario.from_dict(manifest["scenario"])
    states = sample_states(s, n_states, seed)
    with torch.no_grad():
        ref = qnet.eval()(torch.from_numpy(states)).numpy()  # (K, n, 10)
    K = s.n_drones
    onnx_info = manifest["onnx"]
    fleet_model = load_bundle_onnx(bundle, manifest, onnx_info["fleet"]["file"])
    drone_models = [load_bundle_onnx(bundle, manifest, d["file"]) for d in onnx_info["drones"]]

    results = {
        "onnxruntime fleet graph": compare(ref, ort_session(fleet_model).run(None, {"obs": states})[0]),
        "onnxruntime drone graphs": compare(ref, np.stack([ort_session(m).run(None, {"obs": states})[0]
                                                           for m in drone_models])),
        "onnx ReferenceEvaluator fleet graph": compare(ref, reference_eval(fleet_model, states)),
        "onnx ReferenceEvaluator drone graphs": compare(ref, np.stack([reference_eval(m, states) for m in drone_models])),
        "numpy runtime fleet call": compare(ref, load_bundle(bundle).q_fleet(states)),
        "numpy runtime one drone each": compare(ref, np.stack([load_bundle(bundle, drone=k).q(states) for k in range(K)])),
    }
    return {
        "source": "torch StackedQNet float32 (trainer.qnet)",
        "states": len(states),
        "state_sampler": "mission.MissionEnv, 250 missions, each drone random or planner per step (p = 0.5)",
        "seed": seed,
        "tolerance": {"max_abs_dq": MAX_ABS_DQ, "argmax_where_top2_gap_exceeds": ARGMAX_GAP,
                      "per_unit_of": "max(1, max |Q|) of the source", "q_scale": q_scale(ref)},
        "q_range": [float(ref.min()), float(ref.max())],
        "runtimes": results,
        "passed": all(r["passed"] for r in results.values()),
    }
