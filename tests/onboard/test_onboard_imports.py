"""The companion's code path loads numpy + pymavlink + mission (+ wire) only: `import onboard`
and every module in it work with the base-station packages and the other layers blocked
(docs/architecture.md, "Layers")."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# Everything the companion must never need: heavy base-station libraries and every package
# of ours above onboard/ or beside it.
BLOCKED = ("torch", "onnx", "onnxruntime", "matplotlib", "trainer", "export", "bench", "sitl_bridge", "ground", "modn")

# None in sys.modules makes `import X` (and `import X.y`) raise ImportError at once.
BLOCK = f"import sys\nfor m in {BLOCKED!r}:\n    sys.modules[m] = None\n"


def run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)


def test_import_onboard_and_all_its_modules_with_everything_else_blocked():
    code = BLOCK + (
        "import importlib, pkgutil\n"
        "import onboard\n"
        "names = sorted(m.name for m in pkgutil.iter_modules(onboard.__path__, 'onboard.'))\n"
        "for name in names:\n"
        "    importlib.import_module(name)\n"
        "print(','.join(names))\n")
    p = run(code)
    assert p.returncode == 0, p.stderr
    loaded = p.stdout.strip().split(",")
    assert {"onboard.runtime", "onboard.bundle", "onboard.loop", "onboard.link"} <= set(loaded), loaded


def test_the_block_really_blocks():
    """The check above cannot pass by accident: a blocked package fails to import."""
    for name in BLOCKED:
        p = run(BLOCK + f"import {name}\n")
        assert p.returncode != 0 and f"import of {name} halted" in p.stderr, name


def test_the_onboard_command_module_needs_no_torch():
    torch_blocked = "import sys\nfor m in ('torch', 'onnx', 'onnxruntime'):\n    sys.modules[m] = None\n"
    p = run(torch_blocked + "import argparse\nfrom modn.commands import onboard\nap = argparse.ArgumentParser()\n"
            "onboard.add_arguments(ap)\nap.parse_args(['--help'])")
    assert p.returncode == 0 and "--signing-key" in p.stdout, p.stderr


def test_modn_onboard_runs_without_torch():
    p = run("import sys\nfor m in ('torch', 'onnx', 'onnxruntime'):\n    sys.modules[m] = None\n"
            "from modn.cli import main\nraise SystemExit(main(['onboard', '--help']))")
    assert p.returncode == 0 and "--signing-key" in p.stdout, p.stderr
    p = run("import sys\nfrom modn.cli import main\ntry:\n    main(['onboard', '--help'])\n"
            "except SystemExit:\n    pass\nprint(sorted(m for m in ('torch', 'onnx', 'onnxruntime') if m in sys.modules))")
    assert p.stdout.strip().splitlines()[-1] == "[]", p.stdout
