"""`modn report DIR` (docs/report.md): one self-contained, escaped page of whatever the folder
holds; a folder holding nothing is refused without writing; and the real `modn demo` ends with
a report.html that headless Chromium renders with the demo's numbers."""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mission import presets
from mission.errors import InputError
from report import build_page, write_report

from support.host import OLD_CLAIMS, assert_matches_this_host

EVIL = '<script>alert("x")</script>&'


# ---------------------------------------------------------------------------- folders as the steps write them
def _eval(steps: float = 6.0) -> dict:
    def b(policy, success, mean):
        return {"policy": policy, "success_rate": success, "mean_steps": mean, "median_steps": round(mean),
                "mean_energy_used": 10 * mean, "missions": 500}
    return {"policy": "greedy", "missions": 500, "success_rate": 0.987, "mean_steps": steps, "median_steps": 6.0,
            "mean_energy_used": 25.76, "stop": "budget", "selected": {"policy": "best-validation"},
            "baselines": {"random": b("random", 0.994, 146.19), "planner": b("planner", 1.0, 4.0),
                          "optimal": b("optimal", 1.0, 3.75), "bound": b("bound", 1.0, 3.5),
                          EVIL: b(EVIL, 0.5, 77.77)}}


def make_run(d: Path, with_eval: bool = True) -> Path:
    d.mkdir(parents=True)
    s = presets.get("tiny").to_dict()
    (d / "config.json").write_text(json.dumps({"scenario": s, "hyper": {"seed": 3}}))
    cols = "episodes,env_steps,updates,success_rate,mean_steps,mean_energy_left,loss,exploration,wall_time_s," \
           "greedy_success_rate,greedy_mean_steps"
    rows = [f"{50 * i},{1000 * i},{100 * i},{min(1, 0.3 + 0.1 * i):.2f},{90 / i:.2f},1500,0.05,0.9,{2.5 * i:.1f}," +
            ("1.0,6.0" if i % 4 == 0 else ",") for i in range(1, 9)]
    (d / "metrics.csv").write_text(cols + "\n" + "\n".join(rows) + "\n")
    if with_eval:
        (d / "eval.json").write_text(json.dumps(_eval()))
    return d


def make_bench(d: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d.mkdir(parents=True)
    lat = lambda m, p: {"median_us": m, "p99_us": p}  # noqa: E731
    doc = {"scenario": "tiny", "network": "14-64-64-10 float32", "n_drones": 2, "protocol": "test protocol",
           "machine": {"summary": "CPU Q; 3 cores (3 usable)", "cores": 3},
           "runtimes": {"numpy": {"decision_one_drone": lat(15.61, 33.6), "decision_fleet": lat(16.4, 38.5)},
                        "c": {"decision_one_drone": lat(0.83, 2.2), "decision_fleet": lat(1.5, 3.1)}},
           "ratios_median": {"c / numpy, one": 0.053}, "energy": []}
    (d / "bench.json").write_text(json.dumps(doc))
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [0, 1])
    fig.savefig(d / "bench.png")
    plt.close(fig)
    return d


def images(page: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)]


def assert_self_contained(page: str) -> None:
    low = page.lower()
    for bad in ("<script", "<link", "@import", "http://", "https://", "//fonts", "<iframe", "<object"):
        assert bad not in low, bad
    srcs = re.findall(r'src="([^"]*)"', page)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert all(png.startswith(b"\x89PNG\r\n\x1a\n") for png in images(page))


# ---------------------------------------------------------------------------- what the page shows
def test_a_training_run_shows_scenario_curves_and_every_baseline_escaped(tmp_path):
    run = make_run(tmp_path / "run")
    page = build_page(run)
    assert_self_contained(page)
    assert len(images(page)) == 1  # the training curves
    for text in ("98.7 %", "6.00", "146.19", "4.00", "3.75", "3.50", "optimal", "bound", "1.500x the planner",
                 "1.600x the optimal", "3 x 3", "65.7 Wh"):
        assert text in page, text
    assert "<script>" not in page and "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;&amp;" in page
    assert "77.77" in page  # an unknown baseline still gets its row


def test_a_study_shows_its_table_with_an_optimum_column_and_its_plots(tmp_path):
    study = tmp_path / "study"
    make_run(study / "runs" / "psi_1" / "seed0")
    ms = lambda m, s=0.0: {"mean": m, "std": s, "values": [m]}  # noqa: E731
    row = {"variant": "psi=1", "scenario": "tiny", "reward_mode": "individual", "claim": EVIL,
           "success": ms(0.95, 0.05), "steps": ms(6.5, 0.5), "train_window_success": ms(1.0), "energy_used": ms(30.0),
           "train_wall_s": ms(5.0), "random": {"success_rate": 0.99, "mean_steps": 146.2},
           "planner": {"success_rate": 1.0, "mean_steps": 4.0}, "optimum": {"kind": "bound", "mean_steps": 3.5},
           "new_metric": 0.123}
    (study / "results.json").write_text(json.dumps({"study": "parameter", "title": "Parameter study", "seeds": 1,
                                                    "budget_s_per_run": 5, "eval_missions": 50, "rows": [row]}))
    shutil.copy(make_bench(tmp_path / "b") / "bench.png", study / "parameter-psi.png")
    page = build_page(study)
    assert_self_contained(page)
    for text in ("Parameter study", "95.0 ± 5.0 %", "6.50 ± 0.50", "optimum (≥: lower bound)", "≥ 3.50 steps",
                 "new metric", "0.123", "&lt;script&gt;"):
        assert text in page, text
    assert "Training</h2>" not in page  # the study's own runs are in its table, not one section each
    assert "Scenario</h2>" in page and len(images(page)) == 1


def test_a_bench_folder_shows_every_runtime_and_its_chart(tmp_path):
    page = build_page(make_bench(tmp_path / "b"))
    assert_self_contained(page)
    for text in ("15.6", "33.6", "0.8", "2.2", "CPU Q; 3 cores (3 usable)", "c / numpy, one 0.05x"):
        assert text in page, text
    assert len(images(page)) == 1


def test_a_bundle_shows_its_parity_gate_and_any_generated_target(tmp_path):
    d = tmp_path / "bundle"
    d.mkdir()
    par = {"source": "torch", "states": 1234, "tolerance": {"max_abs_dq": 1e-5}, "passed": True,
           "runtimes": {"onnxruntime fleet graph": {"max_abs_dq": 2.5e-7, "argmax_checked": 2468, "argmax_mismatch": 0,
                                                    "passed": True}}}
    target = {"quant": "int8", "drones": [0, 1], "weight_bytes": 5555,
              "parity": {"states": 300, "max_abs_dq": 0.0123, "argmax_agreement": 0.9967, "passed": True}}
    (d / "manifest.json").write_text(json.dumps({"format": "modn-bundle", "scenario": presets.get("tiny").to_dict(),
                                                 "network": {"obs_size": 14, "hidden": [64, 64], "n_actions": 10},
                                                 "parity": par, "targets": {"c": target}}))
    page = build_page(d)
    for text in ("1234", "2.5e-07", "2468", "onnxruntime fleet graph", "int8", "5555", "0.0123", "99.7 %"):
        assert text in page, text


def test_decision_logs_alone_draw_the_flight(tmp_path):
    d = tmp_path / "flight"
    make_run(tmp_path / "run")
    d.mkdir()
    for k in range(2):
        lines = [{"t": 0.1, "phase": "mission"}] + [
            {"t": i, "step": i, "drone": k, "state": {"pos": [[2 - min(i, 2), 2], [2, 2 - min(i, 2)]]}, "executed": 9 if i == 3 else 2}
            for i in range(4)] + [{"t": 9, "phase": "return"}]
        (d / f"drone{k}.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n{\"cut short")
    page = build_page(tmp_path)
    assert "Flight</h2>" in page and "Decision logs only" in page
    assert len(images(page)) == 2  # curves + flight picture


# ---------------------------------------------------------------------------- what is refused
def test_a_folder_holding_nothing_is_refused_and_nothing_is_written(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "other.json").write_text("{not json")  # not a file of ours: ignored, not judged
    with pytest.raises(InputError, match="holds nothing to report"):
        write_report(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "other.json"]
    with pytest.raises(InputError, match="does not exist"):
        write_report(tmp_path / "missing")


def test_a_broken_file_of_ours_is_named_and_nothing_is_written(tmp_path):
    run = make_run(tmp_path / "run")
    (run / "eval.json").write_text('{"success_rate": ')
    p = subprocess.run([sys.executable, "-m", "modn", "report", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "eval.json is not valid JSON" in p.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "report.html").exists() and not list(tmp_path.glob(".*tmp"))


def test_the_command_writes_dir_report_html_and_prints_its_path(tmp_path):
    make_run(tmp_path / "run", with_eval=False)
    p = subprocess.run([sys.executable, "-m", "modn", "report", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == str(tmp_path / "report.html")
    assert "not been evaluated" in (tmp_path / "report.html").read_text()


# ---------------------------------------------------------------------------- the real demo, in a real browser
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync")


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture
def demo(tiny_demo):
    return tiny_demo  # tests/conftest.py: one real demo per session, shared with tests/modn/test_demo.py


@pytest.mark.slow
def test_modn_demo_ends_with_the_report_path_and_says_nothing_fixed_about_the_machine(demo):
    out, p = demo
    assert p.stdout.strip().splitlines()[-1] == str(out / "report.html")
    page = (out / "report.html").read_text()
    for text in (p.stdout, p.stderr, page):
        for claim in OLD_CLAIMS:
            assert claim not in text
    assert_matches_this_host(json.loads((out / "machine.json").read_text()))


@pytest.fixture
def browser():
    """Requested before ``demo``, so a missing browser skips before the demo is run for it."""
    found = chromium()
    if found is None:
        pytest.skip("chromium not found: install it (Debian: apt-get install -y chromium) to render the report")
    return found


@pytest.mark.slow
def test_the_demo_report_renders_in_headless_chromium_with_the_demos_numbers(browser, demo, tmp_path):
    out, _ = demo
    url = (out / "report.html").resolve().as_uri()
    flags = [browser, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1200,3000"]
    dom = subprocess.run(flags + ["--dump-dom", url], capture_output=True, text=True, timeout=120, env=_quiet_env())
    assert dom.returncode == 0, dom.stderr[-2000:]
    ev = json.loads((out / "run" / "eval.json").read_text())
    flight = json.loads((out / "flight" / "report.json").read_text())
    parity = json.loads((out / "bundle" / "manifest.json").read_text())["parity"]
    text = re.sub(r"<[^>]+>", " ", dom.stdout)
    for want in (f"{100 * ev['success_rate']:.1f} %", f"{ev['mean_steps']:.2f}",
                 f"{ev['baselines']['planner']['mean_steps']:.2f}", f"{ev['baselines']['random']['mean_steps']:.2f}",
                 f"{parity['states']}", "fleet (ground truth)", f"{flight['tasks_done']}/{flight['n_tasks']}",
                 str(flight["steps"]), json.loads((out / "machine.json").read_text())["cpu"] or "Machine"):
        assert want in text, want
    assert len(re.findall(r"<img ", dom.stdout)) >= 2  # training curves + flight picture
    shot = tmp_path / "shot.png"
    s = subprocess.run(flags + [f"--screenshot={shot}", url], capture_output=True, text=True, timeout=120, env=_quiet_env())
    assert s.returncode == 0 and shot.is_file(), s.stderr[-2000:]
    from PIL import Image

    with Image.open(shot) as im:
        px = im.convert("L").resize((120, 300))
        values = list(px.tobytes())
    dark = sum(v < 200 for v in values) / len(values)
    assert dark > 0.02 and len(set(values)) > 20, f"screenshot looks blank ({dark:.3%} dark pixels)"


def _quiet_env() -> dict:
    env = dict(os.environ)
    env.pop("DBUS_SESSION_BUS_ADDRESS", None)
    return env
