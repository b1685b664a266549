"""Post-training int8 quantisation of a bundle's MLP for the C target (docs/embedded.md, "int8").

Weights int8, one scale per output channel (s_w[o] = max |w[:, o]| / 127), rounded with
error compensation over the calibration states' inputs (GPTQ, Frantar et al. 2022: each
weight's rounding error is pushed onto the weights of the inputs not yet rounded, weighted
by the inputs' second moments) instead of to nearest. Activations int16 with one static
scale per layer input (max |x| / 32767 over calibration states drawn apart from the parity
states): 8-bit activations cost 1-2 % of greedy agreement on trained networks. Biases are
corrected for the mean error the rounding leaves on the calibration states (Nagel et al.,
"Data-Free Quantization"), layer by layer on the quantised path, so each layer also absorbs
its inputs' error.

The device runs integers only between the input and the Q-values: a hidden layer's output
is relu((acc * m[o] + c[o]) >> shift) saturated to int16, where acc is the int32 sum of
int16 x int8 products and m, c fold this layer's scales, its bias and the next layer's
input scale (rounded half up). The output layer is acc * mult[o] + b[o] in float32.
:func:`forward` is that arithmetic in numpy, bit for bit, so agreement is known here and the
gate checks the compiled C against it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mission.errors import InputError

ACT_MAX = 32767
W_MAX = 127
#: fixed-point multipliers of a hidden layer stay below 2^M_BITS (int32 with its sign)
M_BITS = 31
#: ... and keep at least 2^M_MIN_BITS for the largest (precision: 2^-22 relative)
M_MIN_BITS = 22
#: GPTQ's damping of the inputs' second-moment matrix, as a fraction of its mean diagonal
DAMP = 0.01


@dataclass
class QuantLayer:
    wq: np.ndarray                  # (out, in) int8, row o = output channel o
    inv_in_scale: float             # float32 1 / s_in (read by the device for the first layer only)
    bias: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (out,) in accumulator units
    m: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))     # hidden: (out,) fixed-point scale
    shift: int = 0                                                           # hidden
    mult: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))  # output: (out,) s_in * s_w
    b: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))     # output: (out,)

    @property
    def last(self) -> bool:
        return self.mult.size > 0

    def flash_bytes(self, layout: str = "wide") -> int:
        words = 4 * groups(self.wq.shape[1]) * self.wq.shape[0] * (2 if layout == "wide" else 1)
        return words + 4 * self.bias.size + (8 * self.mult.size if self.last else 4 * self.m.size)


def groups(n_in: int) -> int:
    """Groups of 4 inputs the kernel walks (inputs padded with zeros to a multiple of 4)."""
    return -(-int(n_in) // 4)


#: weight layouts the kernel reads (templates/modn_core.c, MODN_WIDE): int16 pairs (one SMLAD
#: per two multiply-adds, 2 bytes a weight) or packed int8 (SXTB16 first, 1 byte a weight)
LAYOUTS = ("wide", "packed")


def pack_weights(wq: np.ndarray, layout: str = "wide") -> np.ndarray:
    """(out, in) int8 -> uint32 words in the kernel's order (templates/modn_core.c ``sums``):
    outputs in blocks of 4, then 2, then 1; within a block, group by group (4 inputs), the
    outputs' words one after the other. wide: 2 words per group, int16 pairs (w0, w1), (w2, w3);
    packed: 1 word per group, bytes (w0, w2, w1, w3) so that SXTB16 gives (w0, w1) and SXTB16
    of the word rotated by 8 gives (w2, w3)."""
    n_out, n_in = wq.shape
    g = groups(n_in)
    w = np.zeros((n_out, 4 * g), np.int8)
    w[:, :n_in] = wq
    if layout == "wide":
        h = w.reshape(n_out, g, 2, 2).astype(np.int16).view(np.uint16).astype(np.uint32)
        words = (h[..., 0] | (h[..., 1] << 16)).reshape(n_out, g * 2)         # (out, g * 2)
    else:
        b = w.reshape(n_out, g, 4)[:, :, [0, 2, 1, 3]].astype(np.uint8).astype(np.uint32)
        words = b[..., 0] | (b[..., 1] << 8) | (b[..., 2] << 16) | (b[..., 3] << 24)   # (out, g)
    per = words.shape[1] // g
    out, o = [], 0
    for size in (4, 2, 1):
        while o + size <= n_out:
            block = words[o:o + size].reshape(size, g, per)
            out.append(block.transpose(1, 0, 2).ravel())   # group-major within the block
            o += size
    return np.concatenate(out).astype(np.uint32)


def _round_away(v: np.ndarray) -> np.ndarray:
    return np.where(v >= 0, np.floor(v + 0.5), -np.floor(0.5 - v))


def quantise_input(x: np.ndarray, inv_in_scale: float) -> np.ndarray:
    """What the device does to the first layer's input: scale in float32, saturate, round half away from 0."""
    v = np.clip(np.asarray(x, np.float32) * np.float32(inv_in_scale), -ACT_MAX, ACT_MAX)
    return _round_away(v).astype(np.int64)


def forward(layers: list[QuantLayer], obs: np.ndarray) -> np.ndarray:
    """The device's arithmetic, bit for bit: (n, in) float32 observations -> (n, out) float32 Q."""
    x = quantise_input(obs, layers[0].inv_in_scale)
    for L in layers:
        acc = x @ L.wq.T.astype(np.int64) + L.bias
        if L.last:
            return acc.astype(np.float32) * L.mult + L.b
        x = _requant(acc, L)
    raise ValueError("no output layer")


def _requant(acc: np.ndarray, L: QuantLayer) -> np.ndarray:
    """relu(floor((acc * m + 2^31) / 2^(32 + shift))) saturated to int16: the C (and SMMULR), exactly."""
    t = acc * L.m + (1 << 31)
    return np.where(t < 0, 0, np.minimum(t >> (32 + L.shift), ACT_MAX))


def _gptq(w: np.ndarray, x: np.ndarray, s_w: np.ndarray) -> np.ndarray:
    """(out, in) float weights, (n, in) calibration inputs, (out,) scales -> (out, in) int8."""
    h = x.T @ x / max(1, len(x))
    dead = np.diag(h) <= 0
    h[dead, dead] = 1.0
    h += DAMP * np.mean(np.diag(h)) * np.eye(len(h))
    u = np.linalg.cholesky(np.linalg.inv(h)).T        # upper factor of H^-1
    w = w.astype(np.float64).copy()
    q = np.zeros_like(w)
    for i in range(w.shape[1]):
        q[:, i] = np.clip(np.round(w[:, i] / s_w), -W_MAX, W_MAX)
        err = (w[:, i] - q[:, i] * s_w) / u[i, i]
        w[:, i + 1:] -= np.outer(err, u[i, i + 1:])
    return q.astype(np.int8)


def _check_accumulator(layers) -> None:
    n_in_max = max(w.shape[0] for w, _ in layers)
    if W_MAX * ACT_MAX * 4 * groups(n_in_max) >= 2**31:
        raise InputError(f"the int8 target cannot represent this bundle: a layer with {n_in_max} inputs could "
                         f"overflow the int32 accumulator (at most {max(0, 4 * ((2**31 - 1) // (W_MAX * ACT_MAX) // 4))} inputs)")


def _check_sum_range(n_in: int, bias: np.ndarray, i: int) -> None:
    """The bias-started sums must stay inside int32 for every input the device can see."""
    worst = W_MAX * ACT_MAX * 4 * groups(n_in)
    if np.abs(bias).max(initial=0) + worst >= 2**31:
        raise InputError(f"the int8 target cannot represent layer {i}: its bias ({np.abs(bias).max()} in accumulator "
                         "units) could overflow the int32 accumulator")


#: how the weights are rounded: "gptq" (error-compensated), "nearest", or "grid": the weights already
#: lie on a recorded int8 grid (a quantisation-aware fine-tuned bundle, export/quantise.py), read exactly
ROUNDINGS = ("gptq", "nearest", "grid")
#: how far from an integer w / s may be on a recorded grid (float32 storage of q x s is ~1e-7 relative)
GRID_TOLERANCE = 1e-3


def on_grid(w64: np.ndarray, s_w: np.ndarray, i: int) -> np.ndarray:
    """(in, out) float weights on the grid of ``s_w`` (out,) -> (out, in) int8; InputError if any is off it."""
    v = w64 / s_w
    q = np.round(v)
    off = np.abs(v - q).max(initial=0.0)
    if off > GRID_TOLERANCE or np.abs(q).max(initial=0) > W_MAX:
        raise InputError(f"the bundle's layer {i} weights are not on its recorded int8 grid (largest distance "
                         f"{off:.3g} of a step, largest |q| {np.abs(q).max(initial=0):.0f}): the bundle was edited "
                         "after its quantisation-aware fine-tune")
    return q.astype(np.int8).T


def weight_scales(w64: np.ndarray, x: np.ndarray, how: str = "max") -> np.ndarray:
    """(in, out) weights, (n, in) the layer's calibration inputs -> (out,) scales. "max": the
    largest |w| of the channel maps to 127; "mse": the clipped scale (0.6-1.0 of max) with the
    least output error x (w - q) on the calibration inputs (an option only: on six trained
    paper-fixed bundles its held-out agreement is 0.05-0.3 points below "max", docs/embedded.md)."""
    s_max = np.abs(w64).max(axis=0) / W_MAX
    s_max = np.where(s_max > 0, s_max, 1.0)
    if how == "max":
        return s_max
    h = x.T @ x / max(1, len(x))
    best, best_err = s_max.copy(), np.full(len(s_max), np.inf)
    for r in np.linspace(0.6, 1.0, 41):
        e = w64 - np.clip(np.round(w64 / (s_max * r)), -W_MAX, W_MAX) * (s_max * r)
        err = np.einsum("io,ij,jo->o", e, h, e)
        better = err < best_err
        best[better], best_err[better] = (s_max * r)[better], err[better]
    return best


def activation_max(x_f: np.ndarray, percentile: float | None = None) -> float:
    """The value a hidden layer's int16 output maps to 32767: the calibration maximum, or a
    percentile of it (saturating above; an option only: on six trained paper-fixed bundles
    99.99 % moves agreement by at most 0.1 point either way, 99.9 % loses up to 0.46 held-out)."""
    return float(x_f.max() if percentile is None else np.percentile(x_f, percentile))


def quantise(layers: list[tuple[np.ndarray, np.ndarray]], calib_obs: np.ndarray,
             inv_in_scale: float | None = None, rounding: str = "gptq", scales: str = "max",
             act_percentile: float | None = None, grid: list[np.ndarray] | None = None) -> list[QuantLayer]:
    """``layers`` [(w (in, out), b (out,)) float32] and calibration inputs (n, in) -> quantised layers.
    ``inv_in_scale`` fixes the first layer's input scale (shared by the drones of one build);
    ``scales`` and ``act_percentile``: weight_scales and activation_max; ``grid`` (rounding "grid"): each
    layer's recorded weight scales, the weights read exactly and the biases as they are (no correction:
    the device then runs the bundle's own network, up to int16 activations)."""
    if (rounding == "grid") != (grid is not None):
        raise ValueError("rounding 'grid' and a grid go together")
    _check_accumulator(layers)
    x_f = np.asarray(calib_obs, np.float64)                      # the float network's activations
    inv = float(np.float32(inv_in_scale if inv_in_scale is not None else input_inv_scale(calib_obs)))
    x_q = quantise_input(calib_obs, inv)                         # the device's integer activations
    s_in = 1.0 / inv
    out = []
    for i, (w, b) in enumerate(layers):
        w64, b64 = w.astype(np.float64), b.astype(np.float64)
        s_w = np.asarray(grid[i], np.float64) if grid is not None else weight_scales(w64, x_q * s_in, scales)
        if grid is not None:
            wq = on_grid(w64, s_w, i)
        elif rounding == "gptq":
            wq = _gptq(w64.T, x_q * s_in, s_w)
        else:
            wq = np.clip(np.round(w64 / s_w), -W_MAX, W_MAX).astype(np.int8).T
        acc = x_q @ wq.T.astype(np.int64)
        z_f = x_f @ w64 + b64
        if i == len(layers) - 1:
            mult = (s_in * s_w).astype(np.float32)
            device = acc.astype(np.float32) * mult
            b_corr = (z_f - device).mean(axis=0).astype(np.float32) if grid is None else b.astype(np.float32)
            out.append(QuantLayer(wq, inv, bias=np.zeros(len(mult), np.int64), mult=mult, b=b_corr))
            break
        b_corr = b64 + (z_f - acc * (s_in * s_w) - b64).mean(axis=0) if grid is None else b64
        bias = np.round(b_corr / (s_in * s_w)).astype(np.int64)          # the sums start here
        _check_sum_range(w.shape[0], bias, i)
        acc = acc + bias
        x_f = np.maximum(z_f, 0.0)
        s_next = max(activation_max(x_f, act_percentile), 1e-12) / ACT_MAX
        r = s_in * s_w / s_next
        # the device keeps the high word of acc * m + 2^31 (rounded) and shifts it by ``shift``
        # more (floor): shift 0 whenever m keeps >= M_MIN_BITS of precision, so the rounding is exact
        shift = int(np.floor(np.log2((2.0**M_BITS - 1) / r.max()))) - 32
        if shift < 0:
            raise InputError(f"the int8 target cannot represent layer {i}: its scale ratio {r.max():.3g} (input "
                             "scale x weight scale / output scale) needs a fixed-point multiplier over 31 bits")
        shift = int(np.clip(M_MIN_BITS - np.floor(np.log2(r.max() * 2.0**32)) - 1, 0, min(shift, 31)))
        m = np.round(r * 2.0**(32 + shift)).astype(np.int64)
        L = QuantLayer(wq, inv, bias=bias, m=m, shift=shift)
        out.append(L)
        x_q = _requant(acc, L)
        s_in = s_next
    return out


def input_inv_scale(calib_obs: np.ndarray) -> float:
    s_in = float(np.abs(np.asarray(calib_obs, np.float64)).max()) / ACT_MAX
    return float(np.float32(1.0 / s_in)) if s_in > 0 else 1.0


def quantise_fleet(nets: dict[int, list], calib_obs: np.ndarray, rounding: str = "gptq",
                   grids: dict[int, list] | None = None) -> dict[int, list[QuantLayer]]:
    """Every drone's network quantised with one input scale (the observation is shared); ``grids``: each
    drone's recorded weight scales (a fine-tuned bundle), read exactly instead of rounded."""
    inv = input_inv_scale(calib_obs)
    if grids is not None:
        return {d: quantise(L, calib_obs, inv, "grid", grid=grids[d]) for d, L in nets.items()}
    return {d: quantise(L, calib_obs, inv, rounding) for d, L in nets.items()}


def float_flash_bytes(layers: list[tuple[np.ndarray, np.ndarray]]) -> int:
    return sum(4 * (w.size + b.size) for w, b in layers)
