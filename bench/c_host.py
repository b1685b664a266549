"""The C target on this machine, timed beside the numpy decision in one run.

The generated C is compiled with ``cc -O2`` together with a small timing harness (below)
that reads the same raw world states the numpy side decides on and times every call on
its own with clock_gettime(CLOCK_MONOTONIC), as export/inference_bench.py times numpy with
perf_counter_ns: batch 1, single thread, median and p99 of individual calls. Three kinds:
* ``act``: modn_encode + modn_act, the "decision" of `modn bench` (encode + forward + argmax);
* ``decide``: modn_decide, the whole onboard decision with the shield;
* ``fleet``: modn_encode once + modn_act for every drone in the build.
The two sides take turns in rounds so load from other jobs hits both alike.
"""
from __future__ import annotations

import json
import struct
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from mission.encoder import encode

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <stdint.h>
#include <time.h>
#include "modn_policy.h"

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static long peak_rss_kb(void)
{
    char line[256];
    long kb = -1;
    FILE *f = fopen("/proc/self/status", "r");
    while (f && fgets(line, sizeof line, f))
        if (sscanf(line, "VmHWM: %ld", &kb) == 1) break;
    if (f) fclose(f);
    return kb;
}

int main(int argc, char **argv)
{
    int64_t t_start = now_ns(), t_first = 0;
    uint32_t head[3], n, r, reps;
    struct modn_state *st;
    FILE *in, *out;
    int drone, d, sink = 0;
    if (argc != 5) return 2;
    drone = atoi(argv[3]);
    reps = (uint32_t)atoi(argv[4]);
    in = fopen(argv[1], "rb");
    out = fopen(argv[2], "wb");
    if (!in || !out || fread(head, sizeof head, 1, in) != 1 || head[2] != sizeof(struct modn_state)) return 3;
    n = head[1];
    st = malloc(n * sizeof *st);  /* the harness allocates; the policy never does */
    if (!st || fread(st, sizeof *st, n, in) != n) return 4;
    sink += modn_decide(drone, &st[0]);
    t_first = now_ns();
    for (r = 0; r < 200; ++r) sink += modn_decide(drone, &st[r % n]);  /* warm caches */
    for (r = 0; r < reps; ++r) {
        int64_t t[4];
        float obs[MODN_OBS_SIZE];
        const struct modn_state *s = &st[r % n];
        t[0] = now_ns();
        modn_encode(s, obs);
        sink += modn_act(drone, obs);
        t[1] = now_ns();
        sink += modn_decide(drone, s);
        t[2] = now_ns();
        modn_encode(s, obs);
        for (d = 0; d < MODN_N_DRONES; ++d)
            if (modn_drone_loaded(d)) sink += modn_act(d, obs);
        t[3] = now_ns();
        {
            int64_t dt[3];
            dt[0] = t[1] - t[0]; dt[1] = t[2] - t[1]; dt[2] = t[3] - t[2];
            fwrite(dt, sizeof dt, 1, out);
        }
    }
    fclose(out);
    printf("{\"first_decision_ms\": %.4f, \"peak_rss_kb\": %ld}\n", (t_first - t_start) / 1e6, peak_rss_kb());
    return sink == -12345 ? 5 : 0;
}
"""


def build_harness(c_dir: Path, work: Path) -> Path:
    """The timing harness linked with the generated C, built where every host build is (export/targets/host_c.py)."""
    from export.targets.host_c import compile_program

    (work / "bench_main.c").write_text(HARNESS)
    return compile_program(c_dir, work / "bench_main.c", work / "modn_c_bench")


def _stats(ns) -> dict:
    a = np.asarray(ns, dtype=np.float64) / 1e3
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "samples": int(a.size)}


def measure(c_dir: Path, bundle: Path, drone: int = 0, repeats: int = 2000, rounds: int = 10, seed: int = 0) -> dict:
    """C (act / decide / fleet) and numpy (act / decide) medians, interleaved in ``rounds``."""
    from export.targets.host_c import TIMING_CFLAGS, pack_state, state_type
    from export.targets.states import sample_world_states
    from onboard.runtime import load_bundle
    from onboard.shield import Shield

    rt = load_bundle(bundle, drone=drone)
    s = rt.scenario
    shield = Shield(s)
    states = sample_world_states(s, 256, seed)
    cls = state_type(s)
    per_round = max(1, repeats // rounds)
    samples = {k: [] for k in ("c_act", "c_decide", "c_fleet", "numpy_act", "numpy_decide")}
    with tempfile.TemporaryDirectory(prefix="modn-c-bench-") as tmp:
        tmp = Path(tmp)
        exe = build_harness(c_dir, tmp)
        blob = b"".join(bytes(pack_state(cls, *states.one(i))) for i in range(len(states)))
        (tmp / "in.bin").write_bytes(struct.pack("<3I", 0x4E444F4D, len(states), len(blob) // len(states)) + blob)
        clock = time.perf_counter_ns
        cold = []
        for _ in range(3):  # a fresh process: start, read the states, one decision
            t0 = time.perf_counter()
            p = subprocess.run([str(exe), str(tmp / "in.bin"), str(tmp / "cold.bin"), str(drone), "1"],
                               capture_output=True, text=True, timeout=60)
            cold.append((time.perf_counter() - t0, json.loads(p.stdout.strip().splitlines()[-1])))
        for r in range(rounds):
            p = subprocess.run([str(exe), str(tmp / "in.bin"), str(tmp / "out.bin"), str(drone), str(per_round)],
                               capture_output=True, text=True, timeout=300)
            if p.returncode != 0:
                raise RuntimeError(f"the C timing harness failed (exit {p.returncode}): {p.stderr[-500:]}")
            dt = np.fromfile(tmp / "out.bin", dtype="<i8").reshape(-1, 3)
            for j, k in enumerate(("c_act", "c_decide", "c_fleet")):
                samples[k].extend(dt[:, j].tolist())
            for i in range(50):
                rt.act(encode(s, *states.one(i % len(states))), drone)
            for i in range(per_round):
                args = states.one((r * per_round + i) % len(states))
                t0 = clock()
                rt.act(encode(s, *args), drone)
                t1 = clock()
                a = rt.act(encode(s, *args), drone)
                shield.filter(args[1][drone], args[4][drone], a)
                t2 = clock()
                samples["numpy_act"].append(t1 - t0)
                samples["numpy_decide"].append(t2 - t1)
    out = {k: _stats(v) for k, v in samples.items()}
    out["cold_start"] = {"in_process_ms": float(np.median([c[1]["first_decision_ms"] for c in cold])),
                         "process_wall_ms": 1e3 * float(np.median([c[0] for c in cold])),
                         "peak_rss_mb": float(np.median([c[1]["peak_rss_kb"] for c in cold])) / 1024,
                         "runs": len(cold), "heavy_imports": []}
    out["protocol"] = (f"{per_round * rounds} calls per kind in {rounds} interleaved rounds, each timed alone "
                       f"(C: clock_gettime in the harness, cc {' '.join(TIMING_CFLAGS)}; numpy: perf_counter_ns); "
                       "act = encode + forward + argmax, decide = act + shield")
    return out
