"""The two-machine recipe of docs/reproduction.md, on two hosts made on this machine: two network
namespaces joined by a veth pair, the second with its own host name and its own (empty) disk for
the study folder. `ray start --head` on host A, `ray start --address` on host B, then the same
`modn sweep` on A with `--address`: runs land on both hosts, B's runs come back to A's disk
whole, and every eval.json equals the one-process run's.

Needs root (CI and this machine run as root); elsewhere it is skipped with the reason.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SWEEP = ["sweep", "--scenario", "tiny", "--grid", "lr=0.001,0.003", "--grid", "num_envs=4", "--grid", "batch_size=16",
         "--grid", "psi=2", "--grid", "buffer_size=2000", "--grid", "eps_decay=0.001", "--grid", "window=10",
         "--seeds", "1", "--missions", "8", "--steps", "800", "--no-progress"]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0"}
TAG = f"m{os.getpid() % 100000}"
A, B = f"{TAG}a", f"{TAG}b"
IP_A, IP_B = "10.231.7.1", "10.231.7.2"


def sh(*cmd: str, timeout: float = 60, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout, env=ENV)
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} -> {r.returncode}: {r.stderr[-2000:]}")
    return r


def kill_namespace(ns: str) -> None:
    pids = sh("ip", "netns", "pids", ns, check=False).stdout.split()
    if pids:
        subprocess.run(["kill", "-9", *pids], capture_output=True)
    sh("ip", "netns", "del", ns, check=False)


@pytest.fixture
def two_hosts():
    if os.geteuid() != 0 or shutil.which("ip") is None or shutil.which("unshare") is None:
        pytest.skip("needs root with ip (iproute2) and unshare to make two hosts on this machine")
    tmp = Path(tempfile.mkdtemp(prefix="modn2h-", dir="/tmp"))  # short: Ray's socket paths are bounded
    try:
        sh("ip", "netns", "add", A)
        sh("ip", "netns", "add", B)
        sh("ip", "link", "add", f"{TAG}va", "type", "veth", "peer", "name", f"{TAG}vb")
        for ns, dev, ip in ((A, f"{TAG}va", IP_A), (B, f"{TAG}vb", IP_B)):
            sh("ip", "link", "set", dev, "netns", ns)
            sh("ip", "netns", "exec", ns, "ip", "addr", "add", f"{ip}/24", "dev", dev)
            sh("ip", "netns", "exec", ns, "ip", "link", "set", dev, "up")
            sh("ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up")
        (tmp / "study").mkdir()
        sh("ip", "netns", "exec", A, str(BIN / "ray"), "start", "--head", "--node-ip-address", IP_A, "--port", "6379",
           "--num-cpus", "1", "--include-dashboard", "false", "--temp-dir", str(tmp / "ray-a"), timeout=120)
        # host B: its own host name, and the study folder is an empty disk of its own (no shared disk)
        join = (f"hostname host-b && mount -t tmpfs none {tmp / 'study'} && exec {BIN / 'ray'} start "
                f"--address {IP_A}:6379 --node-ip-address {IP_B} --num-cpus 1 --temp-dir {tmp / 'ray-b'}")
        sh("ip", "netns", "exec", B, "unshare", "--uts", "--mount", "--propagation", "private", "sh", "-c", join,
           timeout=120)
        yield tmp
    except (AssertionError, subprocess.TimeoutExpired) as exc:
        if "Operation not permitted" in str(exc):
            pytest.skip(f"network namespaces are not permitted here: {exc}")
        raise
    finally:
        kill_namespace(B)
        kill_namespace(A)
        sh("ip", "link", "del", f"{TAG}va", check=False)
        shutil.rmtree(tmp, ignore_errors=True)


def clockless(doc):
    if isinstance(doc, dict):
        return {k: clockless(v) for k, v in doc.items() if k != "wall_time_s"}
    return doc


@pytest.mark.slow
def test_the_two_machine_recipe_runs_a_study_on_both_hosts(two_hosts, tmp_path):
    study = two_hosts / "study" / "out"
    r = sh("ip", "netns", "exec", A, sys.executable, "-m", "modn", *SWEEP, "--address", f"{IP_A}:6379",
           "--out", str(study), timeout=240)
    hosts = sorted(line.rsplit(" on ", 1)[1] for line in r.stdout.splitlines() if line.startswith("[sweep] "))
    assert len(hosts) == 2 and "host-b" in hosts and any(h != "host-b" for h in hosts), r.stdout
    serial = tmp_path / "serial"
    sh(sys.executable, "-m", "modn", *SWEEP, "--out", str(serial), timeout=240)
    runs = sorted(p.parent.relative_to(study) for p in study.glob("runs/*/seed0/eval.json"))
    assert len(runs) == 2
    for run in runs:  # host B's run is on A's disk, whole, and trained what one process trains
        for name in ("config.json", "metrics.csv", "attempts.jsonl", "checkpoints/latest.pt"):
            assert (study / run / name).is_file()
        assert clockless(json.loads((study / run / "eval.json").read_text())) == \
            clockless(json.loads((serial / run / "eval.json").read_text()))
    assert len(json.loads((study / "results.json").read_text())["rows"]) == 2
