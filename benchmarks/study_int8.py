"""Issue 28, "int8 that agrees": every rounding tried, side by side, on trained bundles.

    heavy .venv/bin/python benchmarks/study_int8.py BUNDLE [BUNDLE ...] [--tuned-drones 1] [--json OUT]

For each bundle the networks are quantised by each method from the export's calibration
states (export/targets/build.py: 10 000 world states, seed 1 000 003) and the integer
network (export.targets.int8.forward, the device's arithmetic bit for bit) is compared with
the bundle's float policy on states the calibration never saw: the export gate's own states
(seed 0, 1000) and 5000 more (seed 7). "all" counts every (state, drone) pair; "decisive"
leaves out the pairs whose float top-two Q gap is under export.parity.ARGMAX_GAP (1e-4, float
noise), the ones a user cannot care about. The tuned methods (torch, base station only) fit on
40 000 more visited states (seeds 1 000 003 and 2 000 003) and keep, per drone, their best
checkpoint on 5000 validation states (seed 3 000 003), so none of the reported states is seen:
* ``adaround``: each weight rounded up or down, chosen end to end (Nagel et al. 2020's
  rectified-sigmoid relaxation, annealed to hard choices) for the squared Q error plus a hinge
  keeping the float policy's greedy action ahead by half its float margin; biases re-fitted.
* ``qat``: straight-through fake quantisation from the GPTQ integers (Adam, cosine schedule).
``--bits`` adds the float network with only its weights rounded to nearest at 8-12 bits (what
precision the greedy action needs). Results print as one table row per bundle and method.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from export.parity import ARGMAX_GAP
from export.targets import int8
from export.targets.build import CALIBRATION_SEED_OFFSET, CALIBRATION_STATES
from export.targets.states import sample_world_states
from mission import Scenario
from mission.tables import markdown_table
from onboard.bundle import read_manifest
from onboard.runtime import load_bundle

ZETA, GAMMA = 1.1, -0.1  # AdaRound's stretch of the sigmoid


def float_q(layers, x):
    h = np.asarray(x, np.float32)
    for i, (w, b) in enumerate(layers):
        h = h @ w + b
        h = np.maximum(h, 0) if i < len(layers) - 1 else h
    return h


def measure(ref: np.ndarray, got: np.ndarray) -> dict:
    top2 = np.sort(ref, -1)[..., -2:]
    decisive = top2[..., 1] - top2[..., 0] > ARGMAX_GAP
    agree = ref.argmax(-1) == got.argmax(-1)
    return {"all": float(agree.mean()), "decisive": float(agree[decisive].mean()), "pairs": int(agree.size),
            "near_ties": int((~decisive).sum()), "flips": int((~agree).sum())}


def scales_of(layers, calib, inv0):
    """(s_in, s_w, s_out) per layer, as int8.quantise chooses them (max scales)."""
    x_f, out, s_in = calib.astype(np.float64), [], 1.0 / float(np.float32(inv0))
    for i, (w, b) in enumerate(layers):
        s_w = int8.weight_scales(w.astype(np.float64), x_f)
        z = x_f @ w + b
        if i == len(layers) - 1:
            return out + [(s_in, s_w, None)]
        x_f = np.maximum(z, 0)
        s_out = max(float(x_f.max()), 1e-12) / int8.ACT_MAX
        out.append((s_in, s_w, s_out))
        s_in = s_out
    return out


def rebuild(base, sc, wq_t, b_t):
    """QuantLayers with new integer weights (in, out) and float biases, the scales of ``base``."""
    out = []
    for L, (s_in, s_w, _), w, b in zip(base, sc, wq_t, b_t):
        wq = np.clip(np.round(w), -int8.W_MAX, int8.W_MAX).astype(np.int8).T
        if L.last:
            out.append(int8.QuantLayer(wq, L.inv_in_scale, bias=np.zeros(len(s_w), np.int64), mult=L.mult,
                                       b=np.asarray(b, np.float32)))
        else:
            out.append(int8.QuantLayer(wq, L.inv_in_scale, bias=np.round(b / (s_in * s_w)).astype(np.int64),
                                       m=L.m, shift=L.shift))
    return out


def _fake_forward(torch, x, weights, biases, sc):
    h = x
    for i, (w, b) in enumerate(zip(weights, biases)):
        z = h @ (w * torch.tensor(sc[i][1])) + b
        if i == len(weights) - 1:
            return z
        hs = torch.relu(z) / sc[i][2]   # int16 activations, straight through
        h = ((torch.clamp(torch.round(hs), 0, int8.ACT_MAX) - hs).detach() + hs) * sc[i][2]


def _task_loss(torch, q, t, margin=0.5, lam=10.0):
    a = t.argmax(-1, keepdim=True)
    rank = torch.relu(margin * (t.gather(-1, a) - t) - (q.gather(-1, a) - q)).sum(-1).mean()
    return ((q - t) ** 2).mean() + lam * rank


def tune(layers, calib, train_x, val_x, inv0, method: str, steps=5000, batch=1024, seed=0, every=500):
    """adaround or qat for one drone; returns (QuantLayers, validation flips, best step)."""
    import torch

    torch.manual_seed(seed)
    base, sc = int8.quantise(layers, calib, inv0), scales_of(layers, calib, inv0)
    x0 = torch.tensor(int8.quantise_input(train_x, inv0).astype(np.float64) * sc[0][0])
    qt = torch.tensor(float_q(layers, train_x).astype(np.float64))
    q_val = float_q(layers, val_x)
    B = [torch.tensor(L.b.astype(np.float64) if L.last else L.bias * s[0] * s[1], requires_grad=True)
         for L, s in zip(base, sc)]
    if method == "adaround":
        floor = [torch.tensor(np.floor(w.astype(np.float64) / s[1])) for (w, _), s in zip(layers, sc)]
        frac = [np.clip(w.astype(np.float64) / s[1] - f.numpy(), 1e-3, 1 - 1e-3) for (w, _), s, f in zip(layers, sc, floor)]
        V = [torch.tensor(np.log((f - GAMMA) / (ZETA - f)), requires_grad=True) for f in frac]  # h(V) = frac
        soft = lambda v: torch.clamp(torch.sigmoid(v) * (ZETA - GAMMA) + GAMMA, 0, 1)
        weights = lambda hard: [f + ((v >= 0).double() if hard else soft(v)) for f, v in zip(floor, V)]
        params = [{"params": V, "lr": 1e-2}, {"params": B, "lr": 1e-4}]
    else:
        V = [torch.tensor(L.wq.T.astype(np.float64), requires_grad=True) for L in base]
        weights = lambda hard: [v.round() if hard else (v.round() - v).detach() + v for v in V]
        params = [{"params": V, "lr": 3e-4}, {"params": B, "lr": 1e-5}]
    opt = torch.optim.Adam(params)
    gen = torch.Generator().manual_seed(seed)
    flips = lambda ql: int((int8.forward(ql, val_x).argmax(-1) != q_val.argmax(-1)).sum())
    best = (flips(base), base, 0)
    for step in range(1, steps + 1):
        frac_done = step / steps
        for g in opt.param_groups:
            g["lr"] = g.setdefault("lr0", g["lr"]) * (0.5 * (1 + math.cos(math.pi * frac_done)) if method == "qat" else 1)
        i = torch.randint(0, len(x0), (batch,), generator=gen)
        loss = _task_loss(torch, _fake_forward(torch, x0[i], weights(False), B, sc), qt[i])
        if method == "adaround" and frac_done >= 0.2:  # the pull to a hard choice, beta annealed 20 -> 2
            beta = 20 + (2 - 20) * (frac_done - 0.2) / 0.8
            loss = loss + 1e-3 * sum((1 - (2 * soft(v) - 1).abs() ** beta).sum() for v in V)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % every == 0 and (method == "qat" or frac_done >= 0.2):
            ql = rebuild(base, sc, [w.detach().numpy() for w in weights(True)], [b.detach().numpy() for b in B])
            f = flips(ql)
            if f <= best[0]:
                best = (f, ql, step)
    return best[1], best[0], best[2]


def bits_only(layers, x, bits: int):
    h = np.asarray(x, np.float64)
    for i, (w, b) in enumerate(layers):
        s = np.abs(w).max(0) / (2 ** (bits - 1) - 1)
        s = np.where(s > 0, s, 1.0)
        h = h @ (np.round(w / s) * s) + b
        h = np.maximum(h, 0) if i < len(layers) - 1 else h
    return h


def study_bundle(path: Path, tuned_drones: int, bits: bool) -> list[dict]:
    m = read_manifest(path)
    s, rt = Scenario.from_dict(m["scenario"]), load_bundle(path)
    D = s.n_drones
    layers = {d: rt.layers(d) for d in range(D)}
    calib = sample_world_states(s, CALIBRATION_STATES, CALIBRATION_SEED_OFFSET).obs(s)
    inv0 = int8.input_inv_scale(calib)
    evals = {"gate (seed 0, 1000)": sample_world_states(s, 1000, 0).obs(s),
             "held-out (seed 7, 5000)": sample_world_states(s, 5000, 7).obs(s)}
    ptq = {"gptq (today)": {}, "nearest": {"rounding": "nearest"}, "gptq, mse-clipped scales": {"scales": "mse"},
           "gptq, activations p99.99": {"act_percentile": 99.99}, "gptq, activations p99.9": {"act_percentile": 99.9}}
    rows = []

    def row(method, drones, forward, t0, extra=None):
        for name, x in evals.items():
            ref = np.stack([float_q(layers[d], x) for d in drones])
            rows.append({"bundle": str(path), "hidden": m["network"]["hidden"], "method": method, "drones": list(drones),
                         "states": name, **measure(ref, np.stack([forward(d, x) for d in drones])),
                         "seconds": round(time.time() - t0, 1), **(extra or {})})
            print(json.dumps(rows[-1]), flush=True)

    for method, kw in ptq.items():
        t0 = time.time()
        q = {d: int8.quantise(layers[d], calib, inv0, **kw) for d in range(D)}
        row(method, range(D), lambda d, x, q=q: int8.forward(q[d], x), t0)
    if bits:
        for b in (8, 9, 10, 12):
            row(f"float, weights only at {b} bits (nearest)", range(D), lambda d, x, b=b: bits_only(layers[d], x, b), time.time())
    if tuned_drones:
        train_x = np.concatenate([calib, sample_world_states(s, 30_000, 2 * CALIBRATION_SEED_OFFSET).obs(s)])
        val_x = sample_world_states(s, 5000, 3 * CALIBRATION_SEED_OFFSET).obs(s)
        drones = range(min(tuned_drones, D))
        for method in ("adaround", "qat"):
            t0 = time.time()
            res = {d: tune(layers[d], calib, train_x, val_x, inv0, method) for d in drones}
            base = {d: int8.quantise(layers[d], calib, inv0) for d in drones}
            row("gptq (today), same drones", drones, lambda d, x, base=base: int8.forward(base[d], x), t0)
            row(method, drones, lambda d, x, res=res: int8.forward(res[d][0], x), t0,
                {"validation_flips": [res[d][1] for d in drones], "best_step": [res[d][2] for d in drones]})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bundles", nargs="+", type=Path)
    p.add_argument("--tuned-drones", type=int, default=0, help="drones per bundle for adaround/qat (default: 0, skip)")
    p.add_argument("--bits", action="store_true", help="also the weights-only precision ablation")
    p.add_argument("--json", type=Path, default=None, help="write every row here")
    a = p.parse_args(argv)
    rows = [r for b in a.bundles for r in study_bundle(b, a.tuned_drones, a.bits)]
    print(markdown_table(["bundle", "hidden", "method", "drones", "states", "agreement (all)", "agreement (decisive)",
                          "flips / pairs", "near-ties"],
                         [[Path(r["bundle"]).name, "x".join(map(str, r["hidden"])), r["method"], len(r["drones"]),
                           r["states"], f"{r['all']:.2%}", f"{r['decisive']:.2%}", f"{r['flips']} / {r['pairs']}",
                           r["near_ties"]] for r in rows], align="lllll" + "r" * 4))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
