"""The parity bounds are per unit of the Q-values' scale (export/parity.py): float32 rounding of
a network whose values reach hundreds must pass, a real disagreement must not, at any scale."""
from __future__ import annotations

import numpy as np
import pytest

from export.parity import MAX_ABS_DQ, compare


@pytest.mark.parametrize("scale", [0.5, 1.0, 30.0, 300.0])
def test_float32_rounding_passes_and_a_real_error_fails_at_every_scale(scale):
    rng = np.random.default_rng(0)
    w = rng.normal(size=(64, 10)) / 8
    x = rng.normal(size=(5000, 64))
    reference = (x @ w) * scale                      # float64: the exact values
    rounded = ((x.astype(np.float32) @ w.astype(np.float32)) * np.float32(scale))  # float32 sums
    assert float(np.abs(reference - rounded).max()) > MAX_ABS_DQ or scale <= 1  # absolute bound too tight
    assert compare(reference, rounded)["passed"]
    wrong = rounded.copy()
    wrong[7, 3] += 1e-3 * max(1.0, scale)  # a thousand times the rounding: not float32's doing
    assert not compare(reference, wrong)["passed"]
