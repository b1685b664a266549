"""`modn onboard` as a process: says where it listens, stops cleanly on SIGTERM with a
summary, gives up when no fleet is heard, and refuses bad input with exit status 2."""
from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest



@pytest.fixture(scope="module")
def bundle(untrained_bundle):
    return untrained_bundle("tiny").path


def onboard(*args):
    return subprocess.Popen([sys.executable, "-m", "modn", "onboard", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_sigterm_ends_with_a_summary(bundle, tmp_path):
    p = onboard("--bundle", str(bundle), "--drone", "1", "--connect", "udpin:127.0.0.1:0", "--log", str(tmp_path / "l.jsonl"))
    first = json.loads(p.stdout.readline())
    assert first["event"] == "listening" and first["drone"] == 1
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 1, err
    summary = json.loads(out.strip().splitlines()[-1])["summary"]
    assert summary["phase"] == "aborted" and "SIGTERM" in summary["reason"]
    assert json.loads(open(tmp_path / "l.jsonl").read().splitlines()[-1])["summary"]["reason"] == summary["reason"]


def test_no_fleet_gives_up_within_its_timeout(bundle):
    p = onboard("--bundle", str(bundle), "--drone", "0", "--connect", "udpin:127.0.0.1:0", "--timeout", "2")
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 1 and json.loads(out.strip().splitlines()[-1])["summary"]["reason"] == "wall-clock timeout"


@pytest.mark.parametrize("args, words", [
    (["--drone", "5"], "drone"),
    (["--drone", "0", "--connect", "tcp:127.0.0.1:1"], "udpin"),
    (["--drone", "0", "--signing-key", "/nonexistent/key"], "signing key"),
])
def test_bad_input_exits_2_naming_it(bundle, args, words):
    p = onboard("--bundle", str(bundle), *args)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 2 and words in err
