"""Post-training int8 quantisation of a bundle's MLP for the C target (docs/embedded.md).

Weights: symmetric, one scale per output channel (s_w[o] = max |w[:, o]| / 127), so a
channel with small weights keeps its resolution. Activations: one static scale per layer
input, s_in = max |x| / 127 over calibration states (held out from the parity states),
rounded half away from zero and saturated at +-127 on the device. An output is then
acc * (s_in * s_w[o]) + b[o] with acc the int32 sum of int8 products: one float multiply
per output, biases stay float32.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class QuantLayer:
    wq: np.ndarray          # (out, in) int8, row o = output channel o
    mult: np.ndarray        # (out,) float32: s_in * s_w[o]
    b: np.ndarray           # (out,) float32
    inv_in_scale: float     # float32 value of 1 / s_in

    @property
    def flash_bytes(self) -> int:
        return self.wq.size + 4 * self.mult.size + 4 * self.b.size + 4


def quantise(layers: list[tuple[np.ndarray, np.ndarray]], calib_obs: np.ndarray) -> list[QuantLayer]:
    """``layers`` [(w (in, out), b (out,))] float32 and calibration inputs (n, in) -> int8 layers."""
    x = np.asarray(calib_obs, np.float32)
    out = []
    for i, (w, b) in enumerate(layers):
        s_in = float(np.abs(x).max()) / 127.0
        if not s_in > 0:
            s_in = 1.0 / 127.0  # an input that is always zero: any scale represents it
        s_w = np.abs(w).max(axis=0) / 127.0
        s_w = np.where(s_w > 0, s_w, 1.0)
        wq = np.clip(np.round(w / s_w), -127, 127).astype(np.int8).T.copy()
        out.append(QuantLayer(wq, (s_in * s_w).astype(np.float32), b.astype(np.float32),
                              float(np.float32(1.0 / s_in))))
        x = x @ w + b
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return out


def float_flash_bytes(layers: list[tuple[np.ndarray, np.ndarray]]) -> int:
    return sum(4 * (w.size + b.size) for w, b in layers)
