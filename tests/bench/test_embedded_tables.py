"""The embedded reports' tables come from the one renderer (mission.tables, issue 25): every table
line has its header's column count, skipped builds included."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from bench import embedded

ROOT = Path(__file__).resolve().parents[2]


def _board(**more):
    return {"board": "mps2-an386", "mhz": 168.0, "flash_bytes": 18752, "ram_bytes": 1180, "instructions_per_decision": 7920.0,
            "instructions_network_only": 7720.0, "instructions_act": 7720.0, "est_us": 47.1, "est_us_cpi2": 94.3,
            "decide_equal_host_c": 40, "decide_equal_onboard": 40, "pairs": 40, **more}


def _tables(text: str) -> list[list[str]]:
    """The Markdown tables of ``text``, each as its lines."""
    out, cur = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cur.append(line)
        elif cur:
            out.append(cur)
            cur = []
    return out


def _columns_agree(table: list[str]) -> bool:
    counts = {line.replace("\\|", "").count("|") for line in table}
    return len(counts) == 1 and table[1].startswith("|---")


def test_bench_embedded_section_tables():
    timing = {"median_us": 2.0}
    r = {"runtimes": {"c": {"decision_one_drone": timing, "decision_one_drone_shielded": timing}},
         "c_host": {"numpy_decision_in_same_run": timing, "numpy_shielded_in_same_run": timing,
                    "c_over_numpy_speedup": 1.0, "c_over_numpy_speedup_shielded": 1.0, "protocol": "p"},
         "mcu": {"config": "float32", "cortex-m4": _board(), "cortex-m7": _board(board="mps2-an500"),
                 "int8": {"skipped": "the int8 gate refused it"},
                 "energy": {"fc_mcu": [], "companion_standing_draw_saved": []}}}
    tables = _tables(embedded.markdown(r))
    assert len(tables) == 1 and len(tables[0]) == 2 + 3 and all(_columns_agree(t) for t in tables)
    assert "the int8 gate refused it" in tables[0][-1]


@pytest.mark.slow  # the script imports the whole export stack (~2 s of CPU)
def test_benchmark_script_tables():
    spec = importlib.util.spec_from_file_location("bench_embedded", ROOT / "benchmarks" / "bench_embedded.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    timing = {"median_us": 3.0}
    row = {"scenario": "paper-fixed", "macs": 6528, "int8_gate": "passed at the default bar (99.9%)",
           "host": {k: timing for k in ("numpy_act", "c_act", "numpy_decide", "c_decide")},
           "mcu_float32_drone0": {"cortex-m4": _board()}, "mcu_int8_drone0": {"skipped": "no cross tools"},
           "int8": {"weight_bytes": 1, "float32_weight_bytes": 2, "weight_bytes_ratio": 0.5,
                    "parity": {"argmax_agreement": 0.999, "flips_max_rel_gap": 0.01, "q_regret_mean": 0.0,
                               "q_regret_max": 0.1, "below_reserve": 0}},
           "lua": {"decision_median": 6188, "decision_max": 6200, "max_per_step_call": 6200, "rows_per_tick": 42,
                   "neurons": 42, "module_heap_kb": 40.0, "decide_mismatch": 0}}
    tables = _tables(mod.markdown([row], "cmd", "machine"))
    assert [len(t) for t in tables] == [3, 4, 3, 3] and all(_columns_agree(t) for t in tables)
