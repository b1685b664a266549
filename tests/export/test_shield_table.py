"""The float32 shield table is never less conservative than the float64 onboard shield: a
search for a counter-example over every cell, every action and battery levels of the
scenario (a sweep over [-B, 2B] and every float32 near each cell's threshold), and the
compiled C shield on the same near-threshold batteries."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from export.targets.shield_table import float64_thresholds, shield_f32, shield_tables
from mission import N_ACTIONS, presets
from onboard.shield import default_margin, shield_actions

SCENARIOS = ("paper-fixed", pytest.param("grid-8", marks=pytest.mark.slow))


def _grid(s):
    n = s.grid_size
    cells = np.arange(n * n)
    return np.repeat(np.stack(np.divmod(cells, n), -1), N_ACTIONS, axis=0), np.tile(np.arange(N_ACTIONS), n * n)


def _near_thresholds(b_star: np.ndarray, t: np.ndarray, k: int = 40) -> np.ndarray:
    """(pairs, 4k) float64 batteries: k doubles either side of b*, and the doubles of k float32s either side of T."""
    finite = np.isfinite(b_star)
    base = np.where(finite, b_star, 0.0)
    d64 = [base]
    up, dn = base.copy(), base.copy()
    for _ in range(k):
        up, dn = np.nextafter(up, np.inf), np.nextafter(dn, -np.inf)
        d64 += [up, dn]
    f = np.where(np.isfinite(t) & finite, t, np.float32(0)).astype(np.float32)
    up32, dn32 = f.copy(), f.copy()
    d32 = []
    for _ in range(k):
        up32, dn32 = np.nextafter(up32, np.float32(np.inf)), np.nextafter(dn32, np.float32(-np.inf))
        d32 += [up32.astype(np.float64), dn32.astype(np.float64)]
    return np.stack(d64 + d32, axis=1)


@pytest.mark.parametrize("name", SCENARIOS)
def test_no_battery_level_lets_float32_allow_what_float64_vetoes(name):
    s = presets.get(name)
    margin = default_margin(s)
    act, t = shield_tables(s, margin)
    _, b_star = float64_thresholds(s, margin)
    pos, raw = _grid(s)
    sweep = np.linspace(-s.battery, 2 * s.battery, 1501)
    for batteries in (np.broadcast_to(sweep, (len(raw), len(sweep))), _near_thresholds(b_star, t)):
        p = np.repeat(pos[:, None, :], batteries.shape[1], axis=1)
        a = np.repeat(raw[:, None], batteries.shape[1], axis=1)
        exact, _ = shield_actions(s, p, batteries, a, margin)        # float64, the onboard shield
        f32 = shield_f32(s, act, t, p, batteries.astype(np.float32), a)
        home = s.home_actions[p[..., 0] * s.grid_size + p[..., 1]]
        # the only allowed difference: float32 flies home where float64 would still allow the action
        differ = f32 != exact
        assert not (differ & (f32 != home)).any(), "float32 allowed an action the float64 shield vetoes"
        # and the extra caution is tiny: only within two float32 steps of the threshold
        gap = (np.nextafter(np.nextafter(b_star.astype(np.float32), np.float32(np.inf)), np.float32(np.inf))
               .astype(np.float64) - b_star)
        assert np.all(batteries[differ] - np.repeat(b_star[:, None], batteries.shape[1], 1)[differ] <=
                      np.repeat(gap[:, None], batteries.shape[1], 1)[differ] + 1e-12)


def test_the_compiled_c_shield_is_the_table(tmp_path):
    if shutil.which("cc") is None:
        pytest.skip("no host C compiler")
    from export.bundle_writer import export_untrained
    from export.targets.build import export_target
    from export.targets.host_c import CPolicy, compile_shared
    from export.targets.states import sample_world_states

    s = presets.get("paper-fixed")
    export_untrained(s, tmp_path / "b", parity_states=100)
    export_target(tmp_path / "b", tmp_path / "c", "c", parity_states=20)
    lib = CPolicy(compile_shared(tmp_path / "c", tmp_path / "p.so"), s)
    margin = default_margin(s)
    act, t = shield_tables(s, margin)
    _, b_star = float64_thresholds(s, margin)
    st = lib.state(*sample_world_states(s, 1, seed=2).one(0))
    pos, raw = _grid(s)
    near = _near_thresholds(b_star, t, k=4)
    p = np.repeat(pos[:, None, :], near.shape[1], axis=1)
    a = np.repeat(raw[:, None], near.shape[1], axis=1)
    exact, _ = shield_actions(s, p, near, a, margin)
    table = shield_f32(s, act, t, p, near.astype(np.float32), a)
    got = np.empty_like(table)
    for i in range(len(raw)):
        st.drone_xy[0], st.drone_xy[1] = int(pos[i, 0]), int(pos[i, 1])
        for j, b in enumerate(near[i]):
            st.battery[0] = float(b)
            got[i, j] = lib.lib.modn_shield(0, st, int(raw[i]))
    home = s.home_actions[p[..., 0] * s.grid_size + p[..., 1]]
    assert np.array_equal(got, table) and np.all((got == exact) | (got == home))
