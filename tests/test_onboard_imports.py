"""The companion's code path loads numpy + pymavlink + mission only: never torch or onnx."""
from __future__ import annotations

import subprocess
import sys

BLOCK = "import sys\nfor m in ('torch', 'onnx', 'onnxruntime'):\n    sys.modules[m] = None\n"
STRICT = "for m in ('matplotlib', 'sitl_bridge', 'trainer', 'export'):\n    sys.modules[m] = None\n"


def run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK + code], capture_output=True, text=True, timeout=60)


def test_onboard_modules_import_without_torch_onnx_or_the_fleet():
    p = run(STRICT + "import onboard.link, onboard.world, onboard.shield, onboard.loop, onboard.log, onboard.runtime\n"
            "print('ok')")
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr


def test_the_onboard_command_module_needs_no_torch():
    p = run("import argparse\nfrom modn.commands import onboard\nap = argparse.ArgumentParser()\n"
            "onboard.add_arguments(ap)\nap.parse_args(['--help'])")
    assert p.returncode == 0 and "--signing-key" in p.stdout, p.stderr


def test_modn_onboard_runs_without_torch():
    p = run("from modn.cli import main\nraise SystemExit(main(['onboard', '--help']))")
    assert p.returncode == 0 and "--signing-key" in p.stdout, p.stderr
    p = subprocess.run([sys.executable, "-c", "import sys\nfrom modn.cli import main\ntry:\n    main(['onboard', '--help'])\n"
                        "except SystemExit:\n    pass\nprint(sorted(m for m in ('torch', 'onnx', 'onnxruntime') if m in sys.modules))"],
                       capture_output=True, text=True, timeout=60)
    assert p.stdout.strip().splitlines()[-1] == "[]", p.stdout
