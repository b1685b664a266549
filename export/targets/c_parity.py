"""The C target's parity gate: the generated code, compiled here, against the numpy runtime
and the onboard shield on the same raw world states (docs/embedded.md, "Parity").

Both kinds: the C encoder's vector equals mission.encoder.encode's bit for bit except the
battery segment (float32 arithmetic on a float32 battery: within 2 float32 steps); the C
shield equals the float32 shield rule (shield_table.py) on the C network's own argmax, and
no decision leaves less than the return reserve + margin in float64. float32: Q-values
within 1e-5 of the numpy runtime and the same argmax wherever the top-two gap exceeds 1e-4
(export.parity.compare), and ``modn_decide`` equal to the onboard shielded action (either
side of a near-tie; the float32 shield's extra caution of <= 2 float32 steps of battery
counted apart). int8: Q-values bit-identical to int8.forward (the integer arithmetic in
numpy) and greedy agreement with the float network >= the bar on every (state, drone).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from export.parity import compare
from mission import Scenario
from mission.encoder import layout

from .host_c import CPolicy, compile_shared
from .shield_table import shield_f32, shield_tables
from .states import WorldStates, above_reserve, onboard_decisions

MAX_ABS_DQ = 1e-5
INT8_MIN_AGREEMENT = 0.995
#: the battery feature is b * (1/B) in float32 on the device, in float64 onboard
BATTERY_ULPS = 2


def run_c_policy(lib: CPolicy, states: WorldStates, drones) -> dict[str, np.ndarray]:
    n, D = len(states), len(drones)
    obs = np.zeros((n, lib.n_obs), np.float32)
    q = np.full((n, D, 10), np.nan, np.float32)
    act = np.full((n, D), -9, np.int64)
    decide = np.full((n, D), -9, np.int64)
    for i in range(n):
        st = lib.state(*states.one(i))
        x = lib.encode(st)
        if x is None:
            raise RuntimeError(f"modn_encode refused parity state {i}")
        obs[i] = x
        for j, d in enumerate(drones):
            qq = lib.q(d, x)
            if qq is not None:
                q[i, j] = qq
            act[i, j] = lib.act(d, x)
            decide[i, j] = lib.decide(d, st)
    return {"obs": obs, "q": q, "act": act, "decide": decide}


def encoder_ulps(s: Scenario, got: np.ndarray, ref: np.ndarray) -> tuple[int, int]:
    """(float32 steps between the C and numpy vectors outside the battery segment, inside it)."""
    steps = np.abs(got.view(np.int32).astype(np.int64) - ref.astype(np.float32).view(np.int32).astype(np.int64))
    bat = np.zeros(got.shape[-1], bool)
    for seg in layout(s):
        if seg["name"] == "battery":
            bat[seg["offset"]:seg["offset"] + seg["size"]] = True
    return int(steps[:, ~bat].max(initial=0)), int(steps[:, bat].max(initial=0))


def _shield_report(s, states, drones, got, executed, alternative, margin) -> dict:
    act_t, min_b = shield_tables(s, margin)
    pos, bat = states.pos[:, list(drones)], states.battery[:, list(drones)].astype(np.float32)
    own = shield_f32(s, act_t, min_b, pos, bat, np.clip(got["act"], 0, 9))
    # the float32 shield's extra caution: the onboard (float64) choice, shielded by the float32 rule
    cautious = [shield_f32(s, act_t, min_b, pos, bat, np.clip(a, 0, 9)) for a in (executed, alternative)]
    onboard_ok = (got["decide"] == executed) | (got["decide"] == alternative)
    cautious_ok = (got["decide"] == cautious[0]) | (got["decide"] == cautious[1])
    return {"shield_equal_on_own_argmax": int((got["decide"] == own).sum()),
            "decide_equal_onboard": int((got["decide"] == executed).sum()),
            "decide_near_tie_other_side": int(((got["decide"] != executed) & onboard_ok).sum()),
            "decide_float32_shield_caution": int((~onboard_ok & cautious_ok).sum()),
            "decide_mismatch": int((~onboard_ok & ~cautious_ok).sum()),
            "below_reserve": int((~above_reserve(s, states, drones, got["decide"], margin)).sum())}


def c_parity(s: Scenario, rt, c_dir: Path, drones: tuple[int, ...], quant: str, states: WorldStates,
             margin: float, min_agreement: float = INT8_MIN_AGREEMENT, qnets: dict | None = None) -> dict:
    with tempfile.TemporaryDirectory(prefix="modn-c-parity-") as tmp:
        lib = CPolicy(compile_shared(c_dir, Path(tmp) / "modn_policy.so"), s)
        got = run_c_policy(lib, states, drones)
        bad_drone = [lib.decide(d, lib.state(*states.one(0))) for d in (-1, s.n_drones)]
        null_state = lib.decide(drones[0], None)
        kernel = lib.kernel()
    ref_obs = states.obs(s)
    q_ref, executed, alternative = onboard_decisions(s, rt, states, drones, margin)
    cmp = compare(q_ref, got["q"], None if quant == "int8" else MAX_ABS_DQ, other_argmax=got["act"])
    ulps, bat_ulps = encoder_ulps(s, got["obs"], ref_obs)
    report = {"states": len(states), "drones": list(drones), "quant": quant, "kernel": kernel,
              "encoder_max_float32_steps": ulps, "encoder_battery_max_float32_steps": bat_ulps,
              **{k: cmp[k] for k in ("max_abs_dq", "argmax_agreement", "argmax_checked", "q_regret_mean",
                                     "q_regret_max", "flips_max_rel_gap")},
              "argmax_mismatch_where_decisive": cmp["argmax_mismatch"],
              **_shield_report(s, states, drones, got, executed, alternative, margin),
              "shield_changed_action": int((executed != q_ref.argmax(-1)).sum()),  # clipped or vetoed
              "bad_drone_returns": bad_drone, "null_state_returns": null_state}
    pairs = got["decide"].size
    checks = {"encoder bit-identical (battery within 2 float32 steps)": ulps == 0 and bat_ulps <= BATTERY_ULPS,
              "C shield = float32 shield rule on the C argmax": report["shield_equal_on_own_argmax"] == pairs,
              "never below the reserve": report["below_reserve"] == 0,
              "bad drone index and NULL give -1": bad_drone == [-1, -1] and null_state == -1}
    if quant == "int8":
        from .int8 import forward

        emulated = np.stack([forward(qnets[d], got["obs"]) for d in drones], axis=1)
        report["max_abs_dq_vs_integer_model"] = float(np.abs(emulated.astype(np.float64) - got["q"]).max())
        report["min_agreement"] = min_agreement
        checks["Q bit-identical to the integer model (int8.forward)"] = report["max_abs_dq_vs_integer_model"] == 0.0
        checks[f"int8 argmax agreement >= {min_agreement:.1%}"] = report["argmax_agreement"] >= min_agreement
    else:
        checks[f"max |dQ| <= {MAX_ABS_DQ:g} x max(1, |Q|), the same argmax where the top-two gap > 1e-4 x the same"] = cmp["passed"]
        checks["modn_decide = onboard shielded action"] = report["decide_mismatch"] == 0
    report["checks"] = checks
    report["passed"] = all(checks.values())
    return report
