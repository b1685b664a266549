"""modn bench: the energy arithmetic, the budgets a policy must meet onboard, and the command."""
from __future__ import annotations

import json
import math

import pytest

from bench.bench_report import markdown
from bench.inference_bench import RUNTIMES, measure_latency
from bench.power_profiles import PROFILES, PowerProfile, decision_energy, parse_profile, profile_by_name
from mission import presets
from mission.errors import InputError
from modn.cli import main


@pytest.fixture(scope="module")
def bundle(untrained_bundle):
    return untrained_bundle("paper-fixed").path


def test_energy_arithmetic_by_hand():
    s = presets.get("paper-fixed")
    p = PowerProfile("board", active_w=10.0, idle_w=2.0, speed_factor=2.0, source="test", estimate="")
    e = decision_energy(p, s, decision_s_here=1e-3, mission_steps=100)
    flight = s.hover_watts * s.step_seconds  # ~186 W x 2.83 s
    assert math.isclose(e["flight_energy_per_step_j"], flight)
    assert math.isclose(e["decision_ms_on_board"], 2.0)
    assert math.isclose(e["energy_per_decision_mj"], 20.0)  # 10 W x 2 ms
    assert math.isclose(e["inference_over_flight_ppm"], 1e6 * 0.02 / flight)
    assert math.isclose(e["standing_draw_share_of_hover_pct"], 100 * 2.0 / s.hover_watts)
    battery_j = s.battery_wh * 3600
    assert math.isclose(e["standing_battery_pct_per_mission"], 100 * 2.0 * 100 * s.step_seconds / battery_j)
    assert math.isclose(e["decision_share_of_step_pct"], 100 * 2e-3 / s.step_seconds)


def test_every_builtin_profile_names_its_source():
    for p in PROFILES:
        p.validate()
        assert len(p.source) > 40 and p.estimate  # the speed factors at least are estimates
    assert profile_by_name("raspberry-pi-4").idle_w == 2.7
    with pytest.raises(InputError, match="unknown power profile"):
        profile_by_name("pi-9")
    assert parse_profile("mine=5,2,3").speed_factor == 3.0
    with pytest.raises(InputError, match="NAME=ACTIVE_W,IDLE_W,SPEED_FACTOR"):
        parse_profile("mine=5,2")
    with pytest.raises(InputError, match="exceeds active_w"):
        parse_profile("mine=1,2,3")


def test_onboard_budgets_hold_with_wide_margins(bundle):
    """Energy per decision <= 1e-4 of the step's flight energy at 10x the measured latency,
    and the decision <= 1 % of the step period, on every board profile."""
    s = presets.get("paper-fixed")
    lat = measure_latency(bundle, repeats=200, rounds=4)
    assert set(lat) == set(RUNTIMES)
    for rt in RUNTIMES:
        for kind in ("one", "fleet"):
            assert 0 < lat[rt][kind]["median_us"] <= lat[rt][kind]["p99_us"]
    decision_s = lat["numpy"]["one"]["median_us"] * 1e-6
    for p in PROFILES:
        e = decision_energy(p, s, 10 * decision_s, mission_steps=s.max_steps)
        assert e["energy_per_decision_mj"] / 1e3 <= 1e-4 * e["flight_energy_per_step_j"], p.name
        assert e["decision_share_of_step_pct"] <= 1.0, p.name
    assert decision_s <= 0.01 * s.step_seconds


@pytest.mark.slow
def test_cli_bench_on_a_bundle_writes_json_markdown_and_png(bundle, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["bench", "--bundle", str(bundle), "--repeats", "100", "--cold-runs", "1", "--json",
                 "--profile", "raspberry-pi-5", "--profile", "myboard=5,1.5,4", "--out", str(out)]) == 0
    r = json.loads(capsys.readouterr().out)
    assert set(r["runtimes"]) == set(RUNTIMES) | {"c"}  # + the C target (docs/embedded.md)
    assert [e["profile"] for e in r["energy"]] == ["raspberry-pi-5", "myboard"]
    numpy_cold = r["runtimes"]["numpy"]["cold_start"]
    assert numpy_cold["heavy_imports"] == [] and r["runtimes"]["torch"]["cold_start"]["heavy_imports"] == ["torch"]
    assert numpy_cold["peak_rss_mb"] < r["runtimes"]["torch"]["cold_start"]["peak_rss_mb"]
    assert r["runtimes"]["numpy"]["model_bytes"]["one"] < r["runtimes"]["numpy"]["model_bytes"]["fleet"]
    assert json.loads((out / "bench.json").read_text())["scenario"] == "paper-fixed"
    assert "| numpy |" in (out / "bench.md").read_text()
    assert (out / "bench.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "standing draw" in markdown(r)


@pytest.mark.slow
def test_cli_bench_defaults_to_an_untrained_bundle(capsys):
    assert main(["bench", "--scenario", "tiny", "--repeats", "50", "--cold-runs", "1", "--no-embedded"]) == 0
    text = capsys.readouterr().out
    assert "untrained tiny bundle" in text and "| raspberry-pi-4 |" in text and "| torch |" in text


def test_cli_bench_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["bench", "--bundle", str(tmp_path), "--repeats", "50"])
    assert e.value.code == 2 and "no manifest.json" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bench", "--profile", "pi-9"])
    assert "unknown power profile" in capsys.readouterr().err
