"""`modn demo`, the README's main job, on a tiny budget: train -> export -> fly."""
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_trains_exports_and_flies_the_tiny_scenario(tmp_path):
    out = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "modn", "demo", "--scenario", "tiny", "--time-budget", "15",
                        "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert (out / "run" / "eval.json").is_file() and (out / "bundle" / "manifest.json").is_file()
    assert "passed = True" in p.stdout and "COMPLETED, 2/2 drones home, 0 reserve violations" in p.stdout


@pytest.mark.slow
def test_demo_refuses_an_existing_output_folder(tmp_path):
    p = subprocess.run([sys.executable, "-m", "modn", "demo", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and "already exists" in p.stderr and "Traceback" not in p.stderr
