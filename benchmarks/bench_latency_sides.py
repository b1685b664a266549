"""Before and after, side by side in one run: the onboard decision latency (telemetry in ->
command out, autopilot+fleet links, unsigned and signed) of an earlier source tree and of this
one (docs/benchmarks.md, issue 27's latency target).

``bench_onboard.py --signing --against TREE`` runs ``bench_onboard.py --signing`` (this
script, so both trees are timed by the same code) once per scenario with ``PYTHONPATH=TREE``
(the earlier code: e.g. ``git archive REV | tar -x -C TREE``) and once on this tree, the two
alternating within each round and the order swapped every round, so both see the same load.
Every decision's times are pooled over the rounds; the bundles are made once and shared.
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from mission.tables import markdown_table

#: issue 27: signed p99 at most this (ms), and signing + checks cost at most this share of the p99
TARGET_P99_MS, TARGET_COST = 0.5, 0.10


def _run(script: Path, tree: Path | None, scenario: str, bundles: Path, decisions: int, out: Path) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    subprocess.run([sys.executable, str(script), "--signing", "--scenarios", scenario, "--bundles", str(bundles),
                    "--json", str(out), "--decisions", str(decisions)], env=env, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())[0]


def _pool(runs: list[dict], key: str) -> dict:
    """Percentiles of every decision of ``runs`` (dicts of one signing setting)."""
    wall = np.concatenate([r["samples"]["wall"] for r in runs])
    cpu = np.concatenate([r["samples"]["cpu"] for r in runs])
    cmd = np.concatenate([r["samples"]["command"] for r in runs])
    fleet = float(np.median([r["fleet_p50"] for r in runs]))
    return {"drones": runs[0]["drones"], "n": len(wall), "p50": float(np.median(wall)),
            "p99": float(np.percentile(wall, 99)), "cpu_p50": float(np.median(cpu)),
            "cpu_p99": float(np.percentile(cpu, 99)), "cmd_p50": float(np.nanmedian(cmd)),
            "cmd_p99": float(np.nanpercentile(cmd, 99)), "no_command": int(np.isnan(cmd).sum()), "fleet_p50": fleet,
            "key": key}


def _table(pooled: dict, scenarios) -> str:
    headers = ["scenario", "K", "links", "before: wall p50 ms", "p99 ms", "CPU p99 ms", "fleet parse p50 ms",
               "after: wall p50 ms", "p99 ms", "CPU p99 ms", "command out p50 / p99 ms", "fleet parse p50 ms",
               "p99 after / before", "after p99 <= 0.5 ms"]
    rows = []
    for n in scenarios:
        for key in ("unsigned", "signed"):
            b, a = pooled["before", n, key], pooled["after", n, key]
            met = "met" if a["p99"] <= TARGET_P99_MS else f"missed by {a['p99'] - TARGET_P99_MS:.3f} ms"
            rows.append([n, a["drones"], key, *(f"{b[k]:.3f}" for k in ("p50", "p99", "cpu_p99", "fleet_p50")),
                         *(f"{a[k]:.3f}" for k in ("p50", "p99", "cpu_p99")), f"{a['cmd_p50']:.3f} / {a['cmd_p99']:.3f}",
                         f"{a['fleet_p50']:.3f}", f"{a['p99'] / b['p99']:.2f}", met if key == "signed" else "-"])
    return markdown_table(headers, rows, align="lrl" + "r" * 10 + "l")


def _cost_table(pooled: dict, scenarios) -> str:
    headers = ["scenario", "K", "side", "signing + checks cost: wall p50", "wall p99", "CPU p50", "CPU p99",
               "<= 10 % of the p99"]
    rows = []
    for n in scenarios:
        for side in ("before", "after"):
            u, g = pooled[side, n, "unsigned"], pooled[side, n, "signed"]
            c = {k: (g[k] - u[k]) / u[k] * 100 for k in ("p50", "p99", "cpu_p50", "cpu_p99")}
            met = "met" if c["p99"] <= TARGET_COST * 100 else f"missed by {c['p99'] - TARGET_COST * 100:.1f} points"
            rows.append([n, u["drones"], side, *(f"{c[k]:+.1f} %" for k in ("p50", "p99", "cpu_p50", "cpu_p99")), met])
    return markdown_table(headers, rows, align="lrl" + "r" * 4 + "l")


def against_main(args, script: Path) -> int:
    from bench_onboard import make_bundles

    tree = Path(args.against).resolve()
    rev = (tree / ".rev").read_text().strip() if (tree / ".rev").exists() else str(tree)
    runs: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        bundles = Path(tmp) / "bundles"
        bundles.mkdir()
        make_bundles(bundles)
        for r in range(args.rounds):
            for n in args.scenarios:
                for side in (("before", "after") if r % 2 == 0 else ("after", "before")):
                    row = _run(script, tree if side == "before" else None, n, bundles, args.decisions,
                               Path(tmp) / f"{side}-{n}-{r}.json")
                    for key in ("unsigned", "signed"):
                        runs.setdefault((side, n, key), []).append(row[key])
    pooled = {k: _pool(v, k[2]) for k, v in runs.items()}
    load = os.getloadavg()
    text = "\n".join([
        _table(pooled, args.scenarios), "", _cost_table(pooled, args.scenarios), "",
        f"before = {rev}, after = this tree; {args.rounds} rounds x {args.decisions} decisions per scenario, side and "
        f"signing (pooled: {pooled['after', args.scenarios[0], 'signed']['n']} decisions per cell); load average "
        f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} just after; Python {platform.python_version()}, "
        f"numpy {np.__version__}."])
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps({"|".join(k): v for k, v in pooled.items()}))
    return 0
