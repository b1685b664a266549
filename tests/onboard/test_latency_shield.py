"""The onboard shield reads per-cell tables (onboard/shield.py, ``cell_tables``) instead of
building the batch action mask every decision: it must give exactly the batch rule's verdict
(``shield_actions``, what ``modn fly``'s simulation and the trainer use) on every cell and
action, at batteries on either side of each threshold to the last bit, for the nominal and
the adaptive reserve. A table entry that differed by one ulp would show here."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission import Scenario, presets
from onboard.shield import Shield, Verdict, cell_tables, shield_actions


def _thresholds(s: Scenario, r: float, late: float, m: float) -> np.ndarray:
    """(cells, 10) battery at which each action stops being allowed (the mask's left == need)."""
    tb = cell_tables(s)
    cost, br = np.array(tb.cost), np.array(tb.br_next)
    return cost * r + r * ((1.0 + late) * br + m)


def _check(s: Scenario, sh: Shield, ratio: float, late: float, extra: float, rng) -> int:
    n = s.grid_size
    r, lt, m = sh.terms(ratio, late, extra)
    edges = _thresholds(s, r, lt, m)
    cells = np.arange(n * n)
    pos = np.stack(np.divmod(cells, n), axis=-1)
    batteries = [np.nextafter(edges, -np.inf), edges, np.nextafter(edges, np.inf),
                 edges + rng.uniform(-3, 3, edges.shape), np.full(edges.shape, np.nan), np.zeros(edges.shape)]
    checked = 0
    for bat in batteries:
        p = np.broadcast_to(pos[:, None, :], (n * n, 10, 2))
        acts = np.broadcast_to(np.arange(10), (n * n, 10))
        want, vetoed = shield_actions(s, p, bat, acts, m, r, lt)
        for c in range(n * n):
            for a in range(10):
                got, verdict = sh.filter(pos[c], bat[c, a], a, ratio, late, extra)
                assert got == want[c, a], (s.name, c, a, bat[c, a], ratio, late, extra)
                assert (verdict is Verdict.RESERVE) == bool(vetoed[c, a])
                if verdict is not Verdict.RESERVE:
                    assert (verdict is Verdict.POLICY) == (got == a)
                checked += 1
    return checked


@pytest.mark.parametrize("name", ["paper-fixed", "grid-8", "density-10", "tiny", "grid-8-tight"])
@pytest.mark.parametrize("adaptive", [True, False])
def test_table_shield_is_the_batch_rule_bit_for_bit(name, adaptive):
    s = presets.get(name)
    rng = np.random.default_rng(7)
    for margin in (None, 0.0):
        sh = Shield(s, margin, adaptive=adaptive)
        for ratio, late, extra in ((1.0, 0.0, 0.0), (2.0, 0.0184, 0.0), (1.0372, 0.0051, 1.25)):
            assert _check(s, sh, ratio, late, extra, rng) == 6 * s.grid_size ** 2 * 10


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 8), st.floats(20, 2000), st.floats(0.5, 6), st.floats(0.1, 6), st.floats(0, 5),
       st.sampled_from(["flown", "full"]), st.floats(1.0, 3.0), st.floats(0.0, 0.5), st.floats(0, 2))
def test_table_shield_on_any_scenario(n, b, ph, pf, pe, clip, ratio, late, extra):
    s = Scenario(name="prop", grid_size=n, n_drones=2, n_tasks=1, task_length=10, battery=b, p_hover=ph,
                 p_forward=pf, p_execute=pe, clip_energy=clip)
    _check(s, Shield(s), ratio, late, extra, np.random.default_rng(0))


def test_out_of_range_inputs_take_the_batch_rule():
    s = presets.get("paper-fixed")
    sh = Shield(s)
    with pytest.raises(IndexError):  # as shield_actions does: no action 10
        sh.filter([2, 2], 100.0, 10)
