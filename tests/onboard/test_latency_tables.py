"""bench_onboard.py and bench_latency_sides.py print their tables through mission.tables.markdown_table
(issue 25, one table renderer): the text must be what their hand-made tables printed (those
functions, as of 163d1eb, kept here as the reference), on rows with every kind of cell."""
# ruff: noqa: ISC004 - the reference functions are the old code as it was
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
TARGET_P99_MS, TARGET_COST = 0.5, 0.10


def _load(name: str):
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))  # the scripts import each other as scripts do
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def ref_table(rows: list[dict]) -> str:
    names = list(rows[0]["stages"])
    out = ["| scenario | drones | obs | frames in | p50 ms | p90 ms | p99 ms | max ms | p99 / 2 ms budget | "
           + " | ".join(f"{n} (p50 ms)" for n in names) + " |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(names)]
    for r in rows:
        out.append(f"| {r['scenario']} | {r['drones']} | {r['obs']} | {r['frames']} | {r['p50']:.3f} | {r['p90']:.3f} | "
                   f"{r['p99']:.3f} | {r['max']:.3f} | {r['p99'] / 2.0:.2f} | "
                   + " | ".join(f"{r['stages'][n]:.4f}" for n in names) + " |")
    return "\n".join(out)


def ref_side_by_side(pairs) -> str:
    out = ["| scenario | drones | radio: frames in | wall p50 ms | wall p99 ms | CPU p50 ms | CPU p99 ms | "
           "autopilot+fleet: frames in | wall p50 ms | wall p99 ms | CPU p50 ms | CPU p99 ms | CPU p99 ratio (new / radio) "
           "| fleet frames per step | fleet parse per step (p50 ms) |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r, a in pairs:
        out.append(f"| {r['scenario']} | {r['drones']} | {r['frames']} | {r['p50']:.3f} | {r['p99']:.3f} | "
                   f"{r['cpu_p50']:.3f} | {r['cpu_p99']:.3f} | "
                   f"{a['frames']} | {a['p50']:.3f} | {a['p99']:.3f} | {a['cpu_p50']:.3f} | {a['cpu_p99']:.3f} | "
                   f"{a['cpu_p99'] / r['cpu_p99']:.2f} | {a['fleet_frames']} | {a['fleet_p50']:.3f} |")
    return "\n".join(out)


def ref_signed_side_by_side(pairs) -> str:
    """Unsigned and signed autopilot+fleet runs of one scenario, interleaved in one process."""
    out = ["| scenario | drones | unsigned wall p50 ms | wall p99 ms | CPU p50 ms | CPU p99 ms | fleet parse p50 ms | "
           "signed wall p50 ms | wall p99 ms | CPU p50 ms | CPU p99 ms | fleet parse p50 ms | "
           "signing + checks: CPU p50 / p99 cost | frames refused (signed run) |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for u, g in pairs:
        c50 = (g["cpu_p50"] - u["cpu_p50"]) / u["cpu_p50"] * 100
        c99 = (g["cpu_p99"] - u["cpu_p99"]) / u["cpu_p99"] * 100
        out.append(f"| {u['scenario']} | {u['drones']} | {u['p50']:.3f} | {u['p99']:.3f} | {u['cpu_p50']:.3f} | "
                   f"{u['cpu_p99']:.3f} | {u['fleet_p50']:.3f} | {g['p50']:.3f} | {g['p99']:.3f} | "
                   f"{g['cpu_p50']:.3f} | {g['cpu_p99']:.3f} | {g['fleet_p50']:.3f} | {c50:+.1f} % / {c99:+.1f} % | "
                   f"{g['refused'] or 'none'} |")
    return "\n".join(out)


def ref_sides_table(pooled: dict, scenarios) -> str:
    out = ["| scenario | K | links | before: wall p50 ms | p99 ms | CPU p99 ms | fleet parse p50 ms | "
           "after: wall p50 ms | p99 ms | CPU p99 ms | command out p50 / p99 ms | fleet parse p50 ms | "
           "p99 after / before | after p99 <= 0.5 ms |",
           "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for n in scenarios:
        for key in ("unsigned", "signed"):
            b, a = pooled["before", n, key], pooled["after", n, key]
            met = "met" if a["p99"] <= TARGET_P99_MS else f"missed by {a['p99'] - TARGET_P99_MS:.3f} ms"
            out.append(f"| {n} | {a['drones']} | {key} | {b['p50']:.3f} | {b['p99']:.3f} | {b['cpu_p99']:.3f} | "
                       f"{b['fleet_p50']:.3f} | {a['p50']:.3f} | {a['p99']:.3f} | {a['cpu_p99']:.3f} | "
                       f"{a['cmd_p50']:.3f} / {a['cmd_p99']:.3f} | {a['fleet_p50']:.3f} | {a['p99'] / b['p99']:.2f} | "
                       f"{met if key == 'signed' else '-'} |")
    return "\n".join(out)


def ref_cost_table(pooled: dict, scenarios) -> str:
    out = ["| scenario | K | side | signing + checks cost: wall p50 | wall p99 | CPU p50 | CPU p99 | <= 10 % of the p99 |",
           "|---|---:|---|---:|---:|---:|---:|---|"]
    for n in scenarios:
        for side in ("before", "after"):
            u, g = pooled[side, n, "unsigned"], pooled[side, n, "signed"]
            c = {k: (g[k] - u[k]) / u[k] * 100 for k in ("p50", "p99", "cpu_p50", "cpu_p99")}
            met = "met" if c["p99"] <= TARGET_COST * 100 else f"missed by {c['p99'] - TARGET_COST * 100:.1f} points"
            out.append(f"| {n} | {u['drones']} | {side} | {c['p50']:+.1f} % | {c['p99']:+.1f} % | {c['cpu_p50']:+.1f} % | "
                       f"{c['cpu_p99']:+.1f} % | {met} |")
    return "\n".join(out)


ROW = {"scenario": "grid-8", "drones": 26, "obs": 100, "frames": 4, "p50": 1.23456, "p90": 2.1, "p99": 3.3, "max": 9.9,
       "stages": {"parse datagram": 0.12345, "shield": 1.0}, "cpu_p50": 1.1, "cpu_p99": 2.2, "fleet_frames": 125,
       "fleet_p50": 4.4, "refused": {"seq_jump": 8}}
OTHER = dict(ROW, scenario="paper-fixed", drones=4, refused={}, cpu_p99=2.5, p99=0.4321)


def _pooled() -> dict:
    out = {}
    for n, scale in (("paper-fixed", 1.0), ("grid-8", 2.0)):
        for side in ("before", "after"):
            for key in ("unsigned", "signed"):
                out[side, n, key] = {"drones": 4 if n == "paper-fixed" else 26, "p50": scale + len(side) / 7,
                                     "p99": scale * (0.3 + len(key) / 30), "cpu_p50": 1.5 * scale,
                                     "cpu_p99": scale + len(key) / 9, "cmd_p50": 0.3, "cmd_p99": 0.45,
                                     "fleet_p50": 3.0 * scale}
    return out


def test_bench_onboard_tables_print_what_they_printed():
    b = _load("bench_onboard")
    assert b.table([ROW, OTHER]) == ref_table([ROW, OTHER])
    assert b.side_by_side([(ROW, OTHER), (OTHER, ROW)]) == ref_side_by_side([(ROW, OTHER), (OTHER, ROW)])
    assert b.signed_side_by_side([(ROW, OTHER), (OTHER, ROW)]) == ref_signed_side_by_side([(ROW, OTHER), (OTHER, ROW)])


@pytest.mark.parametrize("scenarios", [["paper-fixed"], ["paper-fixed", "grid-8"]])
def test_bench_latency_sides_tables_print_what_they_printed(scenarios):
    s = _load("bench_latency_sides")
    pooled = _pooled()
    assert s._table(pooled, scenarios) == ref_sides_table(pooled, scenarios)
    assert s._cost_table(pooled, scenarios) == ref_cost_table(pooled, scenarios)
