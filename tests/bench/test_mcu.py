"""The policy on emulated Cortex-M boards (QEMU mps2-an386 / mps2-an500) and `modn bench`'s
flight-controller sections. Skipped, with the reason, where the cross tools are missing."""
from __future__ import annotations

import json

import pytest

from bench.mcu import BOARDS, mcu_section, missing_tools, require_tools
from export.bundle_writer import export_untrained
from mission import presets
from mission.errors import InputError
from modn.cli import main

MISSING = missing_tools()
needs_tools = pytest.mark.skipif(bool(MISSING), reason=f"{' and '.join(MISSING)} not installed: apt-get install -y "
                                 "gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm")


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcu") / "paper"
    export_untrained(presets.get("paper-fixed"), out, parity_states=200)
    return out


@needs_tools
def test_paper_fixed_on_both_boards_agrees_and_fits(paper):
    r = mcu_section(paper, "float32", drone=0, n_states=120)
    assert set(r["targets"]) == {b.target for b in BOARDS}
    for name, t in r["targets"].items():
        assert t["passed"], name
        assert t["decide_equal_host_c"] == t["decide_equal_onboard"] == t["pairs"] == 120
        assert t["max_abs_dq_vs_host_c"] == 0.0  # the same IEEE float32 operations in the same order
        assert t["insns_per_tick"] == 40.0       # the harness's own check of the icount scale
        assert t["flash_bytes"] <= 64 * 1024 and t["ram_bytes"] <= 16 * 1024
        assert t["stack_static_bytes"] >= t["stack_measured_bytes"] > 0
        assert t["soft_double_routines"] == []  # float32 only: nothing for the M4's missing double FPU
        assert t["instructions_network_only"] > 6_600  # at least one instruction per multiply-add
    m4 = r["targets"]["cortex-m4"]
    assert m4["est_us_cpi2"] <= 1000.0  # <= 1 ms at 168 MHz even at two cycles per instruction


@needs_tools
@pytest.mark.slow
def test_int8_one_drone_uses_the_dsp_and_meets_its_budget_on_the_m4(paper):
    r = mcu_section(paper, "int8", drone=0, n_states=40)
    for name, t in r["targets"].items():
        # the boards run the SMLAD kernel, the host the portable C99 integers: the same Q bit for bit
        assert t["passed"] and t["max_abs_dq_vs_host_c"] == 0.0 and t["decide_equal_host_c"] == t["pairs"], name
        assert t["soft_double_routines"] == [], name  # no double anywhere in the image
    m4 = r["targets"]["cortex-m4"]
    assert m4["instructions_per_decision"] <= 10_000          # issue 28: whole modn_decide
    assert m4["instructions_act"] <= 8_000                    # issue 28: modn_act, one drone
    assert m4["instructions_network_only"] >= 6_528 * 0.75    # 16 multiply-adds in 13 instructions at best


@needs_tools
def test_int8_fleet_build_runs_the_same_on_the_boards(paper):
    r = mcu_section(paper, "int8", drone=None, n_states=60)
    assert r["weight_bytes"] <= 0.55 * r["float32_weight_bytes"]  # wide layout: int8 values in int16 pairs
    for t in r["targets"].values():
        assert t["decide_equal_host_c"] == t["pairs"] == 60 * 4 and t["max_abs_dq_vs_host_c"] == 0.0


@needs_tools
def test_grid8_k26_one_drone_within_5ms_on_the_m4(tmp_path):
    s = presets.get("grid-8")
    assert s.n_drones == 26
    export_untrained(s, tmp_path / "g8", parity_states=100)
    r = mcu_section(tmp_path / "g8", "float32", drone=3, n_states=20)
    m4 = r["targets"]["cortex-m4"]
    assert m4["passed"] and m4["est_us_cpi2"] <= 5000.0


@needs_tools
@pytest.mark.slow
def test_grid8_int8_whole_decision_within_20000_m4_instructions(tmp_path):
    export_untrained(presets.get("grid-8"), tmp_path / "g8", parity_states=100)
    r = mcu_section(tmp_path / "g8", "int8", drone=0, n_states=10)
    for t in r["targets"].values():
        assert t["passed"] and t["max_abs_dq_vs_host_c"] == 0.0
    assert r["targets"]["cortex-m4"]["instructions_per_decision"] <= 20_000  # issue 28


def test_missing_tools_are_named(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(InputError, match="arm-none-eabi-gcc and qemu-system-arm not found.*apt-get install"):
        require_tools()


@pytest.mark.slow
def test_bench_json_has_the_c_runtime_and_the_mcu_section(paper, capsys):
    assert main(["bench", "--bundle", str(paper), "--json", "--repeats", "40", "--cold-runs", "1",
                 "--mcu-states", "20", "--profile", "raspberry-pi-5"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["runtimes"]["c"]["decision_one_drone"]["median_us"] > 0
    assert r["runtimes"]["c"]["decision_one_drone_shielded"]["median_us"] > 0
    if MISSING:
        assert r["mcu"]["skipped"].startswith("skipped:")
        return
    for target in ("cortex-m4", "cortex-m7"):
        t = r["mcu"][target]
        assert {"flash_bytes", "ram_bytes", "instructions_per_decision", "est_us"} <= set(t)
    fc = r["mcu"]["energy"]["fc_mcu"]
    assert [e["target"] for e in fc] == ["cortex-m4", "cortex-m7"] and all(e["energy_per_decision_uj"] > 0 for e in fc)
    saved = r["mcu"]["energy"]["companion_standing_draw_saved"]
    assert saved[0]["companion"] == "raspberry-pi-5" and saved[0]["idle_w"] == 3.0
