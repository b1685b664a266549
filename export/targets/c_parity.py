"""The C target's parity gate: the generated code, compiled here, against the numpy runtime
and the onboard shield on the same raw world states (docs/embedded.md, "Parity").

float32: the C encoder's vector equals mission.encoder.encode's bit for bit, Q-values are
within 1e-5 and the greedy action is the same wherever the top-two gap exceeds 1e-4, and
``modn_decide`` equals the onboard shielded action on every state (at a near-tie, the
shielded action of either side). int8: greedy agreement >= 99.5 % of (state, drone)
pairs, the C shield equals the onboard shield applied to the int8 network's own choice,
and no shielded action leaves less than the return reserve.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from mission import Scenario

from .host_c import CPolicy, compile_shared
from .states import ARGMAX_GAP, WorldStates, above_reserve, onboard_decisions

MAX_ABS_DQ = 1e-5
INT8_MIN_AGREEMENT = 0.995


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


def c_parity(s: Scenario, rt, c_dir: Path, drones: tuple[int, ...], quant: str, states: WorldStates,
             margin: float, min_agreement: float = INT8_MIN_AGREEMENT) -> dict:
    from onboard.shield import shield_actions

    with tempfile.TemporaryDirectory(prefix="modn-c-parity-") as tmp:
        lib = CPolicy(compile_shared(c_dir, Path(tmp) / "modn_policy.so"), s)
        got = run_c_policy(lib, states, drones)
        bad_drone = [lib.decide(d, lib.state(*states.one(0))) for d in (-1, s.n_drones)]
        null_state = lib.decide(drones[0], None)
    ref_obs = states.obs(s)
    q_ref, executed, alternative = onboard_decisions(s, rt, states, drones, margin)
    top2 = np.sort(q_ref, axis=-1)[..., -2:]
    decisive = top2[..., 1] - top2[..., 0] > ARGMAX_GAP
    agree = got["act"] == q_ref.argmax(-1)
    decide_ok = (got["decide"] == executed) | (got["decide"] == alternative)
    own_shield, _ = shield_actions(s, states.pos[:, list(drones)], states.battery[:, list(drones)],
                                   np.clip(got["act"], 0, 9), margin)
    reserve_ok = above_reserve(s, states, drones, got["decide"], margin)
    finite = bool(np.isfinite(got["q"]).all())
    # what a flipped choice costs in the float network's own values: Q(best) - Q(chosen), and
    # how close to a tie the flips were (top-two gap / the state's Q spread)
    chosen_q = np.take_along_axis(q_ref, np.clip(got["act"], 0, 9)[..., None], -1)[..., 0]
    regret = q_ref.max(-1) - chosen_q
    rel_gap = (top2[..., 1] - top2[..., 0]) / np.maximum(q_ref.max(-1) - q_ref.min(-1), 1e-12)
    report = {
        "states": len(states), "drones": list(drones), "quant": quant,
        "encoder_max_abs_diff": float(np.abs(got["obs"].astype(np.float64) - ref_obs).max()),
        "max_abs_dq": float(np.abs(got["q"].astype(np.float64) - q_ref).max()) if finite else float("inf"),
        "argmax_agreement": float(agree.mean()),
        "argmax_checked": int(decisive.sum()),
        "argmax_agreement_where_gap_over_1pct_of_spread": float(agree[rel_gap > 0.01].mean()) if (rel_gap > 0.01).any() else 1.0,
        "flips_max_rel_gap": float(rel_gap[~agree].max()) if (~agree).any() else 0.0,
        "q_regret_mean": float(regret.mean()), "q_regret_max": float(regret.max()),
        "argmax_mismatch_where_decisive": int((~agree & decisive).sum()),
        "decide_equal_onboard": int((got["decide"] == executed).sum()),
        "decide_near_tie_other_side": int(((got["decide"] != executed) & decide_ok).sum()),
        "decide_mismatch": int((~decide_ok).sum()),
        "shield_equal_on_own_argmax": int((got["decide"] == own_shield).sum()),
        "shield_changed_action": int((executed != q_ref.argmax(-1)).sum()),  # clipped or vetoed
        "below_reserve": int((~reserve_ok).sum()),
        "bad_drone_returns": bad_drone, "null_state_returns": null_state,
    }
    pairs = got["decide"].size
    checks = {
        "encoder bit-identical": report["encoder_max_abs_diff"] == 0.0,
        "C shield = onboard shield on the C argmax": report["shield_equal_on_own_argmax"] == pairs,
        "never below the reserve": report["below_reserve"] == 0,
        "bad drone index and NULL give -1": bad_drone == [-1, -1] and null_state == -1,
    }
    if quant == "int8":
        report["min_agreement"] = min_agreement
        checks[f"int8 argmax agreement >= {min_agreement:.1%}"] = report["argmax_agreement"] >= min_agreement
    else:
        checks[f"max |dQ| <= {MAX_ABS_DQ:g}"] = report["max_abs_dq"] <= MAX_ABS_DQ
        checks["same argmax where the top-two gap > 1e-4"] = report["argmax_mismatch_where_decisive"] == 0
        checks["modn_decide = onboard shielded action"] = report["decide_mismatch"] == 0
    report["checks"] = checks
    report["passed"] = all(checks.values())
    return report
