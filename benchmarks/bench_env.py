"""Environment throughput: agent-steps per second of the vectorised MissionEnv against the
plain per-drone reference (mission.reference, the authors' code's structure), side by side.

    .venv/bin/python benchmarks/bench_env.py [--repeats 5] [--seconds 0.4] [--malloc tuned|default]
        [--scenarios paper-fixed grid-8] [--envs 1 64 256 1024]

Both sides step random actions with autoreset and produce the encoded state each step.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from mission import MissionEnv, presets, sample_missions
from mission.reference import ReferenceMission
from mission.tables import markdown_header, markdown_row


def vector_rate(s, E, seconds):
    env = MissionEnv(s, num_envs=E)
    env.reset(seed=0)
    acts = np.random.default_rng(0).integers(0, 10, (64, E, s.n_drones))
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(acts[steps % 64])
        steps += 1
    return steps * E * s.n_drones / (time.perf_counter() - t0)


def reference_rate(s, E, seconds):
    rng = np.random.default_rng(0)
    m = sample_missions(s, E, 0)

    def fresh(i):
        return ReferenceMission(s, [tuple(c) for c in m.task_xy[i].tolist()], m.lengths[i].tolist())

    envs = [fresh(i) for i in range(E)]
    acts = rng.integers(0, 10, (64, E, s.n_drones)).tolist()
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a = acts[steps % 64]
        for i, env in enumerate(envs):
            _, done, trunc, _ = env.step(a[i])
            env.state()
            if done or trunc:
                envs[i] = fresh(i)
        steps += 1
    return steps * E * s.n_drones / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seconds", type=float, default=0.4, help="duration of one measurement")
    p.add_argument("--malloc", choices=["tuned", "default"], default="tuned",
                   help="tuned = the malloc thresholds the modn command sets (modn/alloc.py)")
    p.add_argument("--scenarios", nargs="+", default=["paper-fixed", "grid-8"], help="presets to measure")
    p.add_argument("--envs", type=int, nargs="+", default=[1, 64, 256, 1024], help="numbers of parallel missions E")
    args = p.parse_args()
    if args.malloc == "tuned":
        from modn.alloc import tune_malloc
        print(f"malloc tuned: {tune_malloc()}")
    print(markdown_header(["K", "E", "vectorised agent-steps/s", "reference agent-steps/s", "ratio"], align="rrrrr"))
    for name in args.scenarios:
        s = presets.get(name)
        for E in args.envs:
            vec, ref = [], []
            for _ in range(args.repeats):  # interleaved, so drift on a shared machine hits both
                vec.append(vector_rate(s, E, args.seconds))
                ref.append(reference_rate(s, E, args.seconds))
            v, r = statistics.median(vec), statistics.median(ref)
            print(markdown_row([s.n_drones, E, f"{v:,.0f}", f"{r:,.0f}", f"{v / r:.1f}x"]), flush=True)


if __name__ == "__main__":
    main()
