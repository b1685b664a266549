"""`modn quantise` (export/quantise.py, export/qat.py): the bundle records the network the int8
device runs, its ONNX, numpy, int8 and C agree, its gates refuse what they must, and nothing is
half-written on refusal."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from export.bundle_writer import export_untrained
from export.targets import int8
from mission import presets
from mission.errors import InputError
from modn.cli import main

QUICK = ["--steps", "200", "--rounds", "0", "--missions", "100"]


def shares_the_teacher(test):
    """slow, and on one xdist worker with the other users of the trained teacher (built once)."""
    return pytest.mark.slow(pytest.mark.xdist_group("quantise-teacher")(test))


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    """paper-fixed trained by `modn train` (its default, DAgger against the optimum) until it flies the
    optimum's 8 steps (a few thousand transitions), exported by `modn export`."""
    root = tmp_path_factory.mktemp("qteacher")
    run = subprocess.run([sys.executable, "-m", "modn", "train", "--scenario", "paper-fixed", "--out", str(root / "run"),
                          "--steps", "60000", "--time-budget", "900", "--eval-every-steps", "4000", "--hidden", "64,64",
                          "--stop-success", "1.0", "--stop-steps", "8.0", "--no-progress", "--json"],
                         capture_output=True, text=True, timeout=1000, check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    assert main(["export", str(root / "run"), "--out", str(root / "t"), "--parity-states", "500"]) == 0
    return root / "t"


@pytest.fixture(scope="module")
def qbundle(teacher, tmp_path_factory):
    out = tmp_path_factory.mktemp("q") / "q"
    assert main(["quantise", str(teacher), "--out", str(out), *QUICK]) == 0
    return out


def _manifest(path):
    return json.loads((path / "manifest.json").read_text())


def _scales(m, d):
    return [np.asarray(s, np.float64) for s in m["quantisation"]["grid"]["weight_scales"][f"d{d}"]]


@shares_the_teacher
def test_the_bundle_records_the_device_network_and_names_its_teacher(teacher, qbundle):
    from onboard.runtime import load_bundle

    m, t = _manifest(qbundle), _manifest(teacher)
    q = m["quantisation"]
    assert q["teacher"]["weights_sha256"] == t["files"]["weights.npz"]["sha256"]
    assert m["provenance"]["quantisation_aware_fine_tune_of"]["weights_sha256"] == t["files"]["weights.npz"]["sha256"]
    assert m["files"]["weights.npz"]["sha256"] != t["files"]["weights.npz"]["sha256"]
    rt = load_bundle(qbundle)
    for d in range(rt.scenario.n_drones):  # every weight is an int8 integer times its channel's scale
        for (w, _), s in zip(rt.layers(d), _scales(m, d)):
            v = w.astype(np.float64) / s
            assert np.abs(v - np.round(v)).max() < 1e-4 and np.abs(np.round(v)).max() <= 127
    overall = q["agreement"]["device_vs_recorded_overall"]
    assert overall["agreement_unseen"] >= 0.999 and overall["pairs"] == 44_000
    assert q["quality"]["gate"]["passed"] and m["parity"]["passed"]
    for name, v in q["agreement"].items():  # the held-out sets are counted without the fine-tune's states too
        if name != "device_vs_recorded_overall":
            assert v["device_vs_recorded"]["unseen_pairs"] == 4 * (v["states"] - v["seen_in_fine_tune"])


@shares_the_teacher
def test_onnx_numpy_int8_and_c_run_one_network(qbundle, tmp_path):
    import onnxruntime as ort

    from export.targets.build import (
        CALIBRATION_SEED_OFFSET,
        CALIBRATION_STATES,
        export_target,
    )
    from export.targets.states import sample_world_states
    from onboard.runtime import load_bundle

    rt = load_bundle(qbundle)
    s = rt.scenario
    x = sample_world_states(s, 2000, 123).obs(s)   # states neither the fine-tune nor the gates drew
    sess = ort.InferenceSession((qbundle / "policy.onnx").read_bytes(), providers=["CPUExecutionProvider"])
    q_onnx = sess.run(None, {"obs": x})[0]
    q_np = np.stack([rt.q_fleet(x)[d] for d in range(s.n_drones)])
    assert np.abs(q_onnx - q_np).max() <= 1e-5 * max(1.0, np.abs(q_np).max())
    calib = sample_world_states(s, CALIBRATION_STATES, CALIBRATION_SEED_OFFSET).obs(s)
    grids = {d: _scales(_manifest(qbundle), d) for d in range(s.n_drones)}
    dev = int8.quantise_fleet({d: rt.layers(d) for d in range(s.n_drones)}, calib, grids=grids)
    g_dev = np.stack([int8.forward(dev[d], x).argmax(-1) for d in range(s.n_drones)])
    assert (g_dev == q_np.argmax(-1)).mean() >= 0.999
    # the C target: accepted at its default gate, which for a fine-tuned bundle is 99.9 %
    c = export_target(qbundle, tmp_path / "c8", "c", quant="int8")["targets"]["c"]
    assert c["parity"]["passed"] and c["parity"]["min_agreement"] == 0.999 and "recorded grid" in c["int8_rounding"]
    assert c["parity"]["argmax_agreement"] >= 0.999


@shares_the_teacher
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None,
                    reason="no cross tools")
def test_the_recorded_network_on_the_emulated_m4_and_m7(qbundle):
    from bench.mcu import mcu_section

    r = mcu_section(qbundle, "int8", drone=0, n_states=20)
    assert r["int8_agreement"] >= 0.999
    for t in r["targets"].values():
        assert t["passed"] and t["max_abs_dq_vs_host_c"] == 0.0 and t["decide_equal_host_c"] == t["pairs"]


@shares_the_teacher
def test_a_fine_tune_that_loses_quality_is_refused(teacher, tmp_path, monkeypatch, capsys):
    """The fine-tune's own output with its last layer negated (still on the grid, so the device agrees with
    it): it flies the worst action, and the quality gate must refuse it."""
    import torch

    from export import qat

    real = qat.fine_tune

    def losing(*a, **k):
        rec, grid, record, obs = real(*a, **k)
        with torch.no_grad():
            rec.weights[-1].neg_()
            rec.biases[-1].neg_()
        return rec, grid, record, obs

    monkeypatch.setattr(qat, "fine_tune", losing)
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as exit_:
        main(["quantise", str(teacher), "--out", str(out), "--steps", "20", "--rounds", "0", "--missions", "50"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and "fails its quality gate" in err[-1] and not out.exists()
    assert not list(tmp_path.iterdir())  # no staging folder left behind


@shares_the_teacher
def test_a_grid_edited_after_the_fine_tune_is_refused_at_export(qbundle, tmp_path, capsys):
    edited = tmp_path / "edited"
    shutil.copytree(qbundle, edited)
    m = _manifest(edited)
    m["quantisation"]["grid"]["weight_scales"]["d0"][0][3] *= 1.37
    (edited / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(SystemExit) as exit_:
        main(["export", str(edited), "--target", "c", "--quant", "int8", "--out", str(tmp_path / "c8")])
    assert exit_.value.code == 2 and "not on its recorded int8 grid" in capsys.readouterr().err
    assert not (tmp_path / "c8").exists()


@shares_the_teacher
def test_a_fine_tuned_bundle_is_not_fine_tuned_again(qbundle, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["quantise", str(qbundle), "--out", str(tmp_path / "qq"), *QUICK])
    assert exit_.value.code == 2 and "already a quantisation-aware fine-tune" in capsys.readouterr().err


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    s = presets.get("paper-fixed")
    wide = tmp_path / "wide"
    export_untrained(s, wide, hidden=(520,), parity_states=20)   # 520 inputs overflow the int32 accumulator
    small = tmp_path / "small"
    export_untrained(s, small, hidden=(8, 8), parity_states=20)
    cases = [([str(tmp_path / "nothing"), "--out", str(tmp_path / "o1")], "BUNDLE"),
             ([str(wide), "--out", str(tmp_path / "o2")], "overflow the int32 accumulator"),
             ([str(small), "--out", str(small), "--force"], "must not be the teacher bundle"),
             ([str(small), "--out", str(wide)], "already exists"),
             ([str(small), "--out", str(tmp_path / "o3"), "--steps", "0"], "--steps must be >= 1")]
    for argv, message in cases:
        with pytest.raises(SystemExit) as exit_:
            main(["quantise", *argv])
        err = capsys.readouterr().err.strip()
        assert exit_.value.code == 2 and message in err and len(err.splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small", "wide"]


def test_weights_on_a_recorded_grid_are_read_exactly_and_off_grid_ones_refused():
    rng = np.random.default_rng(0)
    s_w = rng.uniform(0.001, 0.01, 6)
    q = rng.integers(-127, 128, (5, 6))
    w = (q * s_w).astype(np.float32)                      # stored as a bundle stores them
    assert (int8.on_grid(w.astype(np.float64), s_w, 0) == q.T).all()
    w[2, 3] += 0.3 * s_w[3]
    with pytest.raises(InputError, match="not on its recorded int8 grid"):
        int8.on_grid(w.astype(np.float64), s_w, 0)


def test_the_fine_tunes_forward_is_the_device_arithmetic(tmp_path):
    """GridNet (what the fine-tune trains) against int8.forward (bit for bit the C) on one network."""
    import torch

    from export import qat
    from export.targets.states import sample_world_states
    from export.torch_network import torch_network

    s = presets.get("paper-fixed")
    export_untrained(s, tmp_path / "u", hidden=(32, 32), parity_states=20)
    teacher = torch_network(tmp_path / "u")
    calib = sample_world_states(s, 2000, 1).obs(s)
    layers = qat.teacher_layers(teacher)
    grid = qat.make_grid(layers, calib)
    net = qat.GridNet(*qat._start(layers, calib, grid), grid)
    x = sample_world_states(s, 500, 2).obs(s)
    with torch.no_grad():
        q_fake = net(qat.device_input(x, grid)).numpy()
    rec = qat.teacher_layers(qat.to_qnet(net))
    dev = int8.quantise_fleet(rec, calib, grids={d: grid.weight_scales[d] for d in rec})
    q_dev = np.stack([int8.forward(dev[d], x) for d in sorted(rec)])
    scale = max(1.0, float(np.abs(q_dev).max()))
    assert np.abs(q_fake - q_dev).max() <= 2e-3 * scale   # int16 rounding of the activations only
    assert (q_fake.argmax(-1) == q_dev.argmax(-1)).mean() >= 0.99


@shares_the_teacher
def test_a_plain_bundle_under_the_int8_bar_is_pointed_to_modn_quantise(teacher, tmp_path, monkeypatch, capsys):
    # every weight rounded to 0: the int8 network's choice no longer depends on the state, far under the bar
    monkeypatch.setattr(int8, "_gptq", lambda w, x, s_w: np.zeros(w.shape, np.int8))
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as exit_:
        main(["export", str(teacher), "--target", "c", "--quant", "int8", "--drone", "0", "--out", str(out),
              "--target-states", "200"])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and "modn quantise BUNDLE --out QBUNDLE" in err and len(err.splitlines()) == 1
    assert not out.exists() and not list(tmp_path.iterdir())
