"""The CLI's error contract (docs/architecture.md, "Errors"): only InputError is the user's
fault (`modn: error: ...`, exit 2, no traceback); any other exception, a plain ValueError
included, is a bug and keeps its traceback (exit 1)."""
from __future__ import annotations

import subprocess
import sys

import pytest

import modn.commands.scenario as scenario_command
from mission.errors import InputError
from modn.cli import main


def _raising(exc):
    def run(args):
        raise exc
    return run


def test_a_plain_value_error_inside_a_command_is_not_a_usage_error(monkeypatch, capsys):
    monkeypatch.setattr(scenario_command, "run", _raising(ValueError("an internal bug")))
    with pytest.raises(ValueError, match="an internal bug"):
        main(["scenario"])
    assert "modn: error" not in capsys.readouterr().err


def test_an_input_error_is_a_usage_error(monkeypatch, capsys):
    monkeypatch.setattr(scenario_command, "run", _raising(InputError("--thing is wrong")))
    with pytest.raises(SystemExit) as exc:
        main(["scenario"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "modn scenario: error: --thing is wrong" in err and "Traceback" not in err


def _cli(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)


def test_a_bug_prints_its_traceback_and_exits_1():
    p = _cli("import modn.commands.scenario as m\n"
             "def run(args):\n    raise ValueError('an internal bug')\n"
             "m.run = run\n"
             "from modn.cli import main\nraise SystemExit(main(['scenario']))")
    assert p.returncode == 1
    assert "Traceback" in p.stderr and "ValueError: an internal bug" in p.stderr and "modn: error" not in p.stderr


def test_real_input_errors_and_argparse_errors_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "modn", "bench", "--bundle", str(tmp_path)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "no manifest.json" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "modn", "bench", "--repeats", "many"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "invalid int value" in p.stderr and "Traceback" not in p.stderr
