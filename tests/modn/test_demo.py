"""`modn demo`, the README's main job, on a tiny budget: train -> export -> fly."""
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_trains_exports_and_flies_the_tiny_scenario(tiny_demo):
    out, p = tiny_demo  # one real demo per session (tests/conftest.py), also read by tests/report/
    assert (out / "run" / "eval.json").is_file() and (out / "bundle" / "manifest.json").is_file()
    assert "passed = True" in p.stdout and "COMPLETED, 2/2 drones home, 0 reserve violations" in p.stdout


@pytest.mark.slow
def test_demo_refuses_an_existing_output_folder(tmp_path):
    p = subprocess.run([sys.executable, "-m", "modn", "demo", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and "already exists" in p.stderr and "Traceback" not in p.stderr
