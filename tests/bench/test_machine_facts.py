"""What a command says about the machine is measured (docs/report.md, "Machine facts"): the
facts match /proc and os, the CPU accounting adds up, `modn bench` prints no fixed sentence,
and its latency chart is on a log axis with every runtime's median and p99 on it."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench import machine
from bench.bench_report import latency_panel
from bench.machine import CpuWatch, cpu_model, describe, machine_facts, meminfo_mb
from support.host import OLD_CLAIMS, assert_matches_this_host

def test_machine_facts_match_proc_and_os():
    assert_matches_this_host(machine_facts())


def test_cpu_model_and_memory_parse_other_kernels_formats():
    arm = "processor\t: 0\nBogoMIPS\t: 108.00\nFeatures\t: fp asimd\n\nHardware\t: BCM2835\nModel\t: Raspberry Pi 4 Model B Rev 1.4\n"
    assert cpu_model(arm) == "BCM2835"
    x86 = "processor\t: 0\nmodel name\t: AMD EPYC 7B13\n\nprocessor\t: 1\nmodel name\t: AMD EPYC 7B13\n"
    assert cpu_model(x86) == "AMD EPYC 7B13"
    assert meminfo_mb("MemTotal:       2048000 kB\nMemFree: 10 kB\nMemAvailable:   1024000 kB\n") == \
        {"memory_total_mb": 2000.0, "memory_available_mb": 1000.0}
    assert meminfo_mb("") == {"memory_total_mb": None, "memory_available_mb": None}


def test_other_processes_cpu_is_the_machines_busy_time_minus_ours(monkeypatch):
    """Exact arithmetic on scripted readings: 300 busy ticks (3 s at 100 Hz) of which this
    process used 1 s over 2 s of wall time on 4 cores -> 2 s, 25 % of the cores, by others."""
    ticks = iter([(1000, 5000), (1300, 5800)])
    own = iter([10.0, 11.0])
    clock = iter([100.0, 102.0])
    monkeypatch.setattr(machine, "_proc_stat_jiffies", lambda stat=None: next(ticks))
    monkeypatch.setattr(machine, "_own_cpu_s", lambda: next(own))
    monkeypatch.setattr(machine.time, "monotonic", lambda: next(clock))
    monkeypatch.setattr(machine.os, "cpu_count", lambda: 4)
    monkeypatch.setattr(machine.os, "sysconf", lambda name: 100)
    monkeypatch.setattr(machine, "_loadavg", lambda: [1.0, 1.0, 1.0])
    with CpuWatch() as w:
        pass
    r = w.result()
    assert r["wall_s"] == 2.0 and r["own_cpu_s"] == 1.0
    assert r["machine_busy_cpu_s"] == 3.0 and r["other_cpu_s"] == 2.0 and r["other_share_of_cores_pct"] == 25.0
    text = describe({"cpu": "X", "cores": 4, "cores_usable": 4, "memory_total_mb": 4096}, r)
    assert "other processes used 2.0 CPU-s (25 % of all cores)" in text and "this process 1.0 CPU-s" in text


def test_proc_stat_busy_excludes_idle_and_iowait():
    stat = "cpu  100 5 50 1000 40 3 2 7 0 0\ncpu0 1 1 1 1 1 1 1 1 0 0\n"
    assert machine._proc_stat_jiffies(stat) == (100 + 5 + 50 + 3 + 2 + 7, 100 + 5 + 50 + 3 + 2 + 7 + 1000 + 40)


def test_our_own_cpu_is_counted_as_ours():
    """Spinning in this process shows up as our CPU time, not as other processes'."""
    with CpuWatch() as w:
        t0 = os.times()
        while os.times().user + os.times().system - t0.user - t0.system < 0.3:
            pass
    r = w.result()
    assert r["own_cpu_s"] >= 0.3
    if r["machine_busy_cpu_s"] is not None:
        assert r["other_cpu_s"] >= 0 and r["machine_busy_cpu_s"] >= r["own_cpu_s"] - 0.05


def _fake_report(extra_runtime: bool) -> dict:
    def lat(med, p99):
        return {"median_us": med, "p99_us": p99}

    runtimes = {"numpy": {"decision_one_drone": lat(15.0, 30.0), "decision_fleet": lat(16.0, 40.0)},
                "onnxruntime": {"decision_one_drone": lat(18.0, 100.0), "decision_fleet": lat(20.0, 60.0)},
                "torch": {"decision_one_drone": lat(47.0, 4000.0), "decision_fleet": lat(48.0, 390.0)}}
    if extra_runtime:  # as another issue's C runtime adds itself, with a kind of its own
        runtimes["c"] = {"decision_one_drone": lat(0.8, 2.0), "decision_fleet": lat(1.5, 3.0),
                         "decision_one_drone_shielded": lat(1.2, 2.5)}
    return {"runtimes": runtimes, "n_drones": 2}


@pytest.mark.parametrize("extra_runtime", [False, True])
def test_latency_chart_is_log_scaled_with_median_and_p99_for_every_runtime(extra_runtime):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = _fake_report(extra_runtime)
    fig, ax = plt.subplots()
    latency_panel(ax, r)
    assert ax.get_yscale() == "log"
    assert [t.get_text() for t in ax.get_xticklabels()] == list(r["runtimes"])
    labels = {t.get_text() for t in ax.texts}
    for x in r["runtimes"].values():
        for v in x.values():
            for us in (v["median_us"], v["p99_us"]):
                want = f"{us / 1000:.2g} ms" if us >= 1000 else f"{us:.3g} µs"
                assert want in labels, (want, sorted(labels))
    lo, hi = ax.get_ylim()
    all_us = [u for x in r["runtimes"].values() for v in x.values() for u in v.values()]
    assert lo < min(all_us) and hi > max(all_us)  # nothing drawn off the axis
    plt.close(fig)


@pytest.mark.slow
def test_modn_bench_outputs_measure_the_machine_and_say_nothing_fixed(tmp_path):
    out = tmp_path / "b"
    p = subprocess.run([sys.executable, "-m", "modn", "bench", "--scenario", "tiny", "--repeats", "20", "--cold-runs", "1",
                        "--out", str(out), "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    texts = {"stdout": p.stdout, "stderr": p.stderr, "bench.md": (out / "bench.md").read_text(),
             "bench.json": (out / "bench.json").read_text()}
    for name, text in texts.items():
        for claim in OLD_CLAIMS:
            assert claim not in text, f"{name} still says {claim!r}"
    report = json.loads(p.stdout)
    m = report["machine"]
    assert_matches_this_host(m)
    during = m["during"]
    assert during["wall_s"] > 0 and during["own_cpu_s"] > 0 and len(during["loadavg_before"]) == 3
    assert m["summary"] in texts["bench.md"] and m["cpu"] in texts["bench.md"]
    assert (out / "bench.png").read_bytes().startswith(b"\x89PNG")
