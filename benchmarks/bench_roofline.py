"""Roofline of the stacked ensemble's gradient step (docs/benchmarks.md, "Roofline").

How close is one double-DQN gradient step of the stacked ensemble (trainer/dqn.py) to what
this CPU can do with the same matrix shapes? Three things, measured interleaved in rounds
in one process (medians reported, so all see the same machine load):

* ``step``: the real stacked step (benchmarks/bench_trainer.py's ``stacked_step_fn``);
* ``gemm``: only the batched matmuls that step performs, with the same shapes, into
  preallocated outputs — three forwards per layer (policy on s and s', target on s'), the
  weight gradients of every layer and the input gradients of every layer but the first;
* ``peak``: one large single-thread fp32 GEMM (1024^3), the CPU's matmul ceiling.

FLOPs count 2 per multiply-add of those matmuls; everything else (ReLU, gather, loss,
Adam) is counted as overhead, not work. ``step / gemm`` is the fraction of the same-shape
matmul throughput the step reaches; ``gemm / peak`` says how much small shapes cost by
themselves.

Usage:
    .venv/bin/python benchmarks/bench_roofline.py [--rounds 7] [--steps 30] [--json-out FILE]
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from bench_trainer import loop_step_fn, stacked_step_fn


def gemm_shapes(K: int, obs: int, hidden: tuple[int, ...], B: int) -> list[tuple[int, int, int, int]]:
    """(K, M, N, P) of every batched matmul (K, M, N) @ (K, N, P) in one gradient step."""
    sizes = (obs, *hidden, 10)
    shapes = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        shapes += [(K, B, a, b)] * 3            # forward: policy(s), policy(s'), target(s')
        shapes.append((K, a, B, b))             # dW = x^T @ dy
        if i > 0:
            shapes.append((K, B, b, a))         # dx = dy @ W^T (not needed for the input layer)
    return shapes


def gemm_fn(shapes):
    g = torch.Generator().manual_seed(0)
    ops = [(torch.rand(K, M, N, generator=g), torch.rand(K, N, P, generator=g), torch.empty(K, M, P))
           for K, M, N, P in shapes]

    def step():
        for a, b, out in ops:
            torch.bmm(a, b, out=out)
    return step


def flops(shapes) -> float:
    return float(sum(2 * K * M * N * P for K, M, N, P in shapes))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--steps", type=int, default=30, help="gradient steps per round")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    p.add_argument("--json-out", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    hidden, B = tuple(args.hidden), args.batch
    big = torch.rand(1024, 1024), torch.rand(1024, 1024), torch.empty(1024, 1024)
    rows = []
    # K = 26 on grid-8: the paper's state (182 inputs) and with the reach segment (416)
    for K, obs in ((26, 182), (26, 416), (4, 28)):
        shapes = gemm_shapes(K, obs, hidden, B)
        work = flops(shapes)
        fns = {"step": stacked_step_fn(K, obs, hidden, B), "loop": loop_step_fn(K, obs, hidden, B),
               "gemm": gemm_fn(shapes), "peak": lambda: torch.mm(big[0], big[1], out=big[2])}
        per_call = {"step": work, "loop": work, "gemm": work, "peak": 2.0 * 1024 ** 3}
        reps = {"step": args.steps, "loop": args.steps, "gemm": args.steps, "peak": 3}
        for fn in fns.values():
            for _ in range(3):
                fn()
        rates = {k: [] for k in fns}
        for _ in range(args.rounds):
            for name, fn in fns.items():
                t0 = time.perf_counter()
                for _ in range(reps[name]):
                    fn()
                rates[name].append(reps[name] * per_call[name] / (time.perf_counter() - t0) / 1e9)
        g = {k: statistics.median(v) for k, v in rates.items()}
        row = {"K": K, "obs": obs, "hidden": list(hidden), "batch": B, "mflop_per_step": work / 1e6,
               **{f"{k}_gflops": v for k, v in g.items()},
               "step_over_gemm": g["step"] / g["gemm"], "step_over_peak": g["step"] / g["peak"],
               "gemm_over_peak": g["gemm"] / g["peak"], "step_over_loop": g["step"] / g["loop"],
               "best_possible_over_loop": g["gemm"] / g["loop"]}
        rows.append(row)
        print(f"K={K:2d} obs={obs:3d}: {work / 1e6:6.1f} MFLOP/step | stacked step {g['step']:5.2f} GFLOP/s, loop "
              f"{g['loop']:5.2f}, same-shape bmm only {g['gemm']:5.2f}, 1024^3 GEMM {g['peak']:5.2f} | step/gemm "
              f"{row['step_over_gemm']:.0%}, step/peak {row['step_over_peak']:.0%}, stacked/loop {row['step_over_loop']:.2f}x, "
              f"ceiling gemm/loop {row['best_possible_over_loop']:.2f}x", flush=True)
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump({"benchmark": "roofline", "rounds": args.rounds, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
