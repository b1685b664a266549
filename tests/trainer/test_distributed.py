"""Studies on Ray workers (docs/reproduction.md): the same results as one worker, a killed
worker retried, finished runs never retrained, and clear errors for a missing cluster or a
missing Ray. A two-variant sweep on the tiny scenario with a --steps budget keeps each test short."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from modn.cli import main
from trainer.checkpoint import load_checkpoint

pytest.importorskip("ray")

# fast-learning settings as single-value grid axes; two learning rates make two variants
SWEEP = ["sweep", "--scenario", "tiny", "--grid", "lr=0.001,0.003", "--grid", "num_envs=4", "--grid", "batch_size=16",
         "--grid", "psi=2", "--grid", "buffer_size=2000", "--grid", "eps_decay=0.001", "--grid", "window=10",
         "--seeds", "1", "--missions", "8", "--no-progress"]
STEPS = ["--steps", "800"]
ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}


def modn(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "modn", *args], capture_output=True, text=True, timeout=timeout, env=ENV)


def run_dirs(out: Path) -> list[Path]:
    return sorted(p.parent for p in out.glob("runs/*/seed*/config.json"))


def clockless(doc):
    """eval.json without its wall-clock fields: what must not depend on where a run ran."""
    if isinstance(doc, dict):
        return {k: clockless(v) for k, v in doc.items() if k != "wall_time_s"}
    return doc


def same_runs(a: Path, b: Path) -> None:
    dirs_a, dirs_b = run_dirs(a), run_dirs(b)
    assert [d.relative_to(a) for d in dirs_a] == [d.relative_to(b) for d in dirs_b] and len(dirs_a) == 2
    for da, db in zip(dirs_a, dirs_b):
        assert clockless(json.loads((da / "eval.json").read_text())) == clockless(json.loads((db / "eval.json").read_text()))
        wa = load_checkpoint(da, with_train_state=True).train_state["policy"]
        wb = load_checkpoint(db, with_train_state=True).train_state["policy"]
        assert all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("one") / "study"
    r = modn(*SWEEP, *STEPS, "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.slow
def test_two_workers_give_the_eval_json_of_one(one_worker, tmp_path):
    out = tmp_path / "study"
    r = modn(*SWEEP, *STEPS, "--workers", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    same_runs(one_worker, out)
    # the two learning rates really trained two different policies
    a, b = run_dirs(out)
    wa = load_checkpoint(a, with_train_state=True).train_state["policy"]
    wb = load_checkpoint(b, with_train_state=True).train_state["policy"]
    assert any(not torch.equal(wa[k], wb[k]) for k in wa)
    progress = [line for line in r.stdout.splitlines() if line.startswith("[sweep] ")]
    assert len(progress) == 2 and all("env steps" in line for line in progress)
    assert len(json.loads((out / "results.json").read_text())["rows"]) == 2


@pytest.mark.slow
def test_a_killed_worker_is_retried_and_the_study_completes(one_worker, tmp_path):
    out = tmp_path / "study"
    proc = subprocess.Popen([sys.executable, "-m", "modn", *SWEEP, *STEPS, "--workers", "2", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        attempts = out / "runs" / "lr_0.001_num_envs_4_batch_size_16_psi_2_buffer_size_2000_eps_decay_0.001_window_10" \
            / "seed0" / "attempts.jsonl"
        deadline = time.monotonic() + 90
        while not attempts.is_file() or '"started"' not in attempts.read_text():
            assert time.monotonic() < deadline and proc.poll() is None, "the run never started"
            time.sleep(0.02)
        assert not (attempts.parent / "eval.json").exists()  # killed mid-run, not after it
        os.kill(json.loads(attempts.read_text().splitlines()[0])["pid"], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    started = [json.loads(line) for line in attempts.read_text().splitlines() if '"started"' in line]
    assert len(started) == 2 and started[0]["pid"] != started[1]["pid"]
    assert "attempt 2" in stdout
    same_runs(one_worker, out)  # the retry trained the very same policy
    assert len(json.loads((out / "results.json").read_text())["rows"]) == 2


@pytest.mark.slow
def test_rerunning_a_finished_study_trains_nothing(one_worker):
    before = {d: (d / "eval.json").stat().st_mtime_ns for d in run_dirs(one_worker)}
    r = modn(*SWEEP, *STEPS, "--workers", "2", "--out", str(one_worker))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("done before, reusing") == 2 and " 1/" not in r.stdout
    assert {d: (d / "eval.json").stat().st_mtime_ns for d in run_dirs(one_worker)} == before


def test_address_of_a_missing_cluster_is_a_one_line_error(tmp_path, capsys):
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.monotonic()
    with pytest.raises(SystemExit) as exc:
        main([*SWEEP, *STEPS, "--address", f"127.0.0.1:{port}", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and time.monotonic() - start < 10
    assert f"--address 127.0.0.1:{port}: no Ray cluster answers there" in err[-1] and "Traceback" not in "".join(err)
    assert not (tmp_path / "s").exists()


def test_without_ray_more_workers_name_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(SystemExit) as exc:
        main([*SWEEP, *STEPS, "--workers", "2", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "pip install -e '.[cluster]'" in err
    assert not (tmp_path / "s").exists()
