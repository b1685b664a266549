"""Post-training int8 quantisation of a bundle's MLP for the C target (docs/embedded.md).

Weights: int8, symmetric, one scale per output channel (s_w[o] = max |w[:, o]| / 127), so
a channel with small weights keeps its resolution; this is what shrinks flash. Activations:
int16, one static scale per layer input (s_in = max |x| / 32767 over calibration states
held out from the parity states), rounded half away from zero and saturated on the device.
int16 rather than int8 activations because the measured cost of 8-bit activations was a
1-2 % loss of greedy agreement on trained paper-fixed networks (docs/embedded.md, "int8");
they cost no flash and a 16 x 8 -> 32 bit multiply-accumulate is one instruction on a
Cortex-M4/M7 (SMLABB). An output is acc * (s_in * s_w[o]) + b'[o] with acc the int32 sum
of the products; b' is the bias corrected for the mean error the rounding introduced on
the calibration states (Nagel et al., "Data-Free Quantization", bias correction).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.errors import InputError

ACT_MAX = 32767
W_MAX = 127


@dataclass
class QuantLayer:
    wq: np.ndarray          # (out, in) int8, row o = output channel o
    mult: np.ndarray        # (out,) float32: s_in * s_w[o]
    b: np.ndarray           # (out,) float32, bias-corrected
    inv_in_scale: float     # float32 value of 1 / s_in

    @property
    def flash_bytes(self) -> int:
        return self.wq.size + 4 * self.mult.size + 4 * self.b.size + 4


def _round_away(v: np.ndarray) -> np.ndarray:
    return np.where(v >= 0, np.floor(v + 0.5), -np.floor(0.5 - v))


def quantise_input(x: np.ndarray, inv_in_scale: float) -> np.ndarray:
    """What the device does to a layer's input: scale in float32, saturate, round half away from 0."""
    v = np.clip(np.asarray(x, np.float32) * np.float32(inv_in_scale), -ACT_MAX, ACT_MAX)
    return _round_away(v)


def quantise(layers: list[tuple[np.ndarray, np.ndarray]], calib_obs: np.ndarray) -> list[QuantLayer]:
    """``layers`` [(w (in, out), b (out,)) float32] and calibration inputs (n, in) -> quantised layers."""
    n_in_max = max(w.shape[0] for w, _ in layers)
    if W_MAX * ACT_MAX * n_in_max >= 2**31:
        raise InputError(f"the int8 target cannot represent this bundle: a layer with {n_in_max} inputs could overflow the int32 accumulator")
    x = np.asarray(calib_obs, np.float64)
    out = []
    for i, (w, b) in enumerate(layers):
        s_in = float(np.abs(x).max()) / ACT_MAX
        if not s_in > 0:
            s_in = 1.0 / ACT_MAX  # an input that is always zero: any scale represents it
        inv = float(np.float32(1.0 / s_in))
        s_w = np.abs(w).max(axis=0).astype(np.float64) / W_MAX
        s_w = np.where(s_w > 0, s_w, 1.0)
        wq = np.clip(np.round(w / s_w), -W_MAX, W_MAX).astype(np.int8)
        mult = (s_in * s_w).astype(np.float32)
        device = quantise_input(x, inv) @ wq.astype(np.float64) * mult.astype(np.float64)
        b_corr = (b.astype(np.float64) + (x @ w.astype(np.float64) - device).mean(axis=0)).astype(np.float32)
        out.append(QuantLayer(np.ascontiguousarray(wq.T), mult, b_corr, inv))
        x = x @ w.astype(np.float64) + b
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return out


def float_flash_bytes(layers: list[tuple[np.ndarray, np.ndarray]]) -> int:
    return sum(4 * (w.size + b.size) for w, b in layers)
