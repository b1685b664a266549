"""Inference latency of a bundle: numpy runtime vs ONNX Runtime vs torch, side by side.

One *decision* is what the onboard loop does every step: encode the world state with
``mission.encoder.encode``, run the network, take the argmax. Measured at batch 1 for
one drone (its own network) and for the whole fleet in one call, every call timed on
its own (perf_counter_ns) so median and p99 are real percentiles. The runtimes take
turns in short rounds, so a burst of load from other jobs on this shared machine hits
all of them alike. All three run single-threaded (what a small companion computer
would give them, and the fastest choice at batch 1).

Cold start runs a fresh Python process per runtime: imports, bundle load (with hash
checks for numpy and ONNX Runtime) and one decision; its wall time and peak RSS (VmHWM)
are read in the child.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Callable

import numpy as np

from mission import MissionEnv, Scenario
from mission.baselines import planner_policy
from mission.encoder import encode
from onboard.runtime import load_bundle

RUNTIMES = ("numpy", "onnxruntime", "torch")
ROOT = Path(__file__).resolve().parents[1]


def world_states(s: Scenario, n: int = 256, seed: int = 0) -> list[tuple]:
    """n raw world states (the encoder's inputs, one mission each) from planner flights."""
    env = MissionEnv(s, num_envs=n)
    env.reset(seed=seed)
    steps = np.random.default_rng(seed).integers(0, 8, size=n)
    for t in range(int(steps.max())):
        env.step(np.where((steps > t)[:, None], planner_policy(env), 8))
    return [(env.task_xy[i].copy(), env.pos[i].copy(), env.last_action[i].copy(), env.remaining[i].copy(),
             env.battery[i].copy()) for i in range(n)]


def _torch_nets(bundle: Path, drone: int):
    import torch

    from export.torch_network import torch_network

    torch.set_num_threads(1)
    return torch_network(bundle, (drone,)), torch_network(bundle)


def decision_functions(bundle: Path, drone: int = 0) -> dict[str, dict[str, Callable]]:
    """{runtime: {"one": f(state) -> action, "fleet": f(state) -> (K,) actions}}."""
    fleet = load_bundle(bundle)
    one = load_bundle(bundle, drone=drone)
    s = fleet.scenario
    fns: dict[str, dict[str, Callable]] = {}

    fns["numpy"] = {"one": lambda st: one.act(encode(s, *st)),
                    "fleet": lambda st: fleet.act_fleet(encode(s, *st))[:, 0]}

    from export.onnx_graphs import load_bundle_onnx, ort_session
    from onboard.bundle import check_onnx_section
    m = fleet.manifest
    check_onnx_section(m, str(bundle))
    s_one = ort_session(load_bundle_onnx(bundle, m, m["onnx"]["drones"][drone]["file"]))
    s_fleet = ort_session(load_bundle_onnx(bundle, m, m["onnx"]["fleet"]["file"]))
    fns["onnxruntime"] = {
        "one": lambda st: int(s_one.run(None, {"obs": encode(s, *st)[None]})[0][0].argmax()),
        "fleet": lambda st: s_fleet.run(None, {"obs": encode(s, *st)[None]})[0][:, 0].argmax(-1)}

    import torch
    t_one, t_fleet = _torch_nets(bundle, drone)

    def torch_one(st):
        with torch.inference_mode():
            return int(t_one(torch.from_numpy(encode(s, *st)[None]))[0, 0].argmax())

    def torch_fleet(st):
        with torch.inference_mode():
            return t_fleet(torch.from_numpy(encode(s, *st)[None]))[:, 0].argmax(-1).numpy()

    fns["torch"] = {"one": torch_one, "fleet": torch_fleet}
    return fns


def _stats(ns: list[int]) -> dict:
    a = np.asarray(ns, dtype=np.float64) / 1e3
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)), "samples": int(a.size)}


def measure_latency(bundle: Path, drone: int = 0, repeats: int = 2000, rounds: int = 10,
                    runtimes=RUNTIMES, seed: int = 0) -> dict:
    """Median and p99 (µs) of one decision, per runtime and kind ("one", "fleet")."""
    fns = decision_functions(Path(bundle), drone)
    s = load_bundle(bundle, drone=drone).scenario
    states = world_states(s, 256, seed)
    # the same decisions from every runtime first: a benchmark of a wrong answer is worthless
    # (compared where the numpy Q-values' top-two gap exceeds 1e-4, as in the parity check)
    fleet_rt = load_bundle(bundle)
    for st in states[:32]:
        q = fleet_rt.q_fleet(encode(s, *st))[:, 0]
        top2 = np.sort(q, axis=-1)[:, -2:]
        decisive = top2[:, 1] - top2[:, 0] > 1e-4
        ref = q.argmax(-1)
        for rt in runtimes:
            one_ok = not decisive[drone] or fns[rt]["one"](st) == ref[drone]
            if not one_ok or not np.array_equal(fns[rt]["fleet"](st)[decisive], ref[decisive]):
                raise RuntimeError(f"{rt} decides differently from the numpy runtime on the same state")
    samples = {rt: {"one": [], "fleet": []} for rt in runtimes}
    per_round = max(1, repeats // rounds)
    clock = time.perf_counter_ns
    for r in range(rounds):
        for rt in runtimes:
            for kind in ("one", "fleet"):
                f, out = fns[rt][kind], samples[rt][kind]
                for _ in range(min(50, per_round)):  # warm caches and branch predictors
                    f(states[0])
                for i in range(per_round):
                    st = states[(r * per_round + i) % len(states)]
                    t0 = clock()
                    f(st)
                    out.append(clock() - t0)
    return {rt: {kind: _stats(v) for kind, v in kinds.items()} for rt, kinds in samples.items()}


_COLD = {
    "numpy": """
        from onboard.runtime import load_bundle
        rt = load_bundle(BUNDLE, drone=DRONE)
        s = rt.scenario
        act = lambda x: rt.act(x)
    """,
    "onnxruntime": """
        import pathlib
        import onnxruntime as ort
        from mission import Scenario
        from onboard.bundle import check_onnx_section, read_manifest, read_verified
        b = pathlib.Path(BUNDLE)
        m = read_manifest(b)  # the loader's checks: schema, paths inside the bundle, size + sha256
        s = Scenario.from_dict(m["scenario"])
        data = read_verified(b, m, check_onnx_section(m, str(b))["drones"][DRONE]["file"])
        o = ort.SessionOptions(); o.intra_op_num_threads = 1; o.inter_op_num_threads = 1
        sess = ort.InferenceSession(data, sess_options=o, providers=["CPUExecutionProvider"])
        act = lambda x: int(sess.run(None, {"obs": x[None]})[0][0].argmax())
    """,
    # a stand-alone torch deployment in its own process, reading the weights through the
    # bundle loader's checks (never np.load on an unchecked file): program text run by the
    # child, not an import of bench/
    "torch": """
        import pathlib
        import torch
        from mission import Scenario
        from onboard.bundle import load_drone_arrays, read_manifest
        from trainer.qnet import StackedQNet
        torch.set_num_threads(1)
        b = pathlib.Path(BUNDLE)
        m = read_manifest(b)
        s = Scenario.from_dict(m["scenario"])
        n = m["network"]
        net = StackedQNet(1, n["obs_size"], tuple(n["hidden"]), n["n_actions"]).eval()
        net.load_numpy_weights({k: a[None] for k, a in load_drone_arrays(b, m, (DRONE,))[0].items()})
        def act(x):
            with torch.inference_mode():
                return int(net(torch.from_numpy(x[None]))[0, 0].argmax())
    """,
}

_COLD_FRAME = """
import time
T0 = time.perf_counter()
import json, sys
BUNDLE, DRONE = sys.argv[1], int(sys.argv[2])
{body}
import numpy as np
from mission.encoder import encode
x = encode(s, np.zeros((s.n_tasks, 2)), np.full((s.n_drones, 2), s.grid_size - 1), np.full(s.n_drones, 8),
           np.full(s.n_tasks, s.task_length), np.full(s.n_drones, s.battery))
a = act(x)
seconds = time.perf_counter() - T0
hwm = int(next(l for l in open("/proc/self/status") if l.startswith("VmHWM")).split()[1])
heavy = sorted({{m.split(".")[0] for m in sys.modules}} & {{"torch", "onnx", "onnxruntime"}})
print(json.dumps({{"action": a, "seconds": seconds, "peak_rss_kb": hwm, "heavy_imports": heavy}}))
"""


def cold_start(bundle: Path, runtime: str, drone: int = 0, runs: int = 5, timeout_s: float = 120) -> dict:
    """Fresh-process cold start: median in-process seconds (imports + load + one decision),
    median wall time of the whole process (interpreter start-up included), peak RSS."""
    code = _COLD_FRAME.format(body=textwrap.dedent(_COLD[runtime]))
    inside, wall, rss, heavy = [], [], [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        # the child runs in ROOT: an absolute path keeps BUNDLE the caller's (docs/bench.md)
        p = subprocess.run([sys.executable, "-c", code, os.path.abspath(bundle), str(drone)], capture_output=True, text=True,
                           timeout=timeout_s, cwd=ROOT)
        wall.append(time.perf_counter() - t0)
        if p.returncode != 0:
            raise RuntimeError(f"cold start of {runtime} failed: {p.stderr.strip()[-500:]}")
        r = json.loads(p.stdout.strip().splitlines()[-1])
        inside.append(r["seconds"])
        rss.append(r["peak_rss_kb"])
        heavy = r["heavy_imports"]
    return {"in_process_ms": 1e3 * float(np.median(inside)), "process_wall_ms": 1e3 * float(np.median(wall)),
            "peak_rss_mb": float(np.median(rss)) / 1024, "runs": runs, "heavy_imports": heavy}


def model_bytes(bundle: Path, drone: int = 0) -> dict:
    """Bytes each runtime reads from disk: for one drone and for the whole fleet."""
    import io
    import zipfile

    import torch

    from onboard.bundle import check_onnx_section, read_manifest

    m = read_manifest(Path(bundle))
    check_onnx_section(m, str(bundle))
    with zipfile.ZipFile(Path(bundle) / "weights.npz") as z:
        mine = sum(i.file_size for i in z.infolist() if i.filename.startswith(f"d{drone}/"))
    one_net, fleet_net = _torch_nets(Path(bundle), drone)

    def saved(net) -> int:
        buf = io.BytesIO()
        torch.save(net.state_dict(), buf)
        return buf.getbuffer().nbytes

    return {
        "numpy": {"one": mine, "fleet": m["files"]["weights.npz"]["bytes"],
                  "what": "weights.npz (one drone: its .npy members)"},
        "onnxruntime": {"one": m["files"][m["onnx"]["drones"][drone]["file"]]["bytes"],
                        "fleet": m["files"][m["onnx"]["fleet"]["file"]]["bytes"],
                        "what": "drone_k.onnx / policy.onnx"},
        "torch": {"one": saved(one_net), "fleet": saved(fleet_net), "what": "torch.save(state_dict)"},
    }
