"""The C99 target: the whole onboard decision in generated C, gated against numpy + the shield."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from export.bundle_writer import export_untrained
from export.targets.build import export_target
from export.targets.host_c import CPolicy, compile_shared, find_cc
from export.targets.states import onboard_decisions, sample_world_states
from mission import presets
from mission.encoder import encode, layout
from mission.errors import InputError
from modn.cli import main
from onboard.bundle import sha256_file
from onboard.runtime import load_bundle

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no host C compiler (cc): apt-get install -y gcc")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("c") / "b"
    export_untrained(presets.get("paper-fixed"), out, parity_states=300)
    return out


@pytest.fixture(scope="module")
def c_float(bundle, tmp_path_factory):
    out = tmp_path_factory.mktemp("c") / "with-c"
    return out, export_target(bundle, out, "c", parity_states=300)


def _lib(c_dir: Path, tmp: Path):
    return CPolicy(compile_shared(c_dir, tmp / "p.so"), load_bundle(c_dir).scenario)


def test_float_target_is_recorded_and_its_gate_passed(c_float):
    out, m = c_float
    info = m["targets"]["c"]
    assert info["parity"]["passed"] and info["quant"] == "float32" and info["drones"] == [0, 1, 2, 3]
    assert info["parity"]["encoder_max_float32_steps"] == 0 and info["parity"]["encoder_battery_max_float32_steps"] <= 2
    assert info["parity"]["max_abs_dq"] <= 1e-5
    assert info["parity"]["decide_mismatch"] == 0 and info["parity"]["shield_changed_action"] > 0
    on_disk = json.loads((out / "manifest.json").read_text())
    for name in ("modn_policy.c", "modn_policy.h", "weights.npz", "policy.onnx"):
        assert on_disk["files"][name]["sha256"] == sha256_file(out / name)
    load_bundle(out)  # still a valid bundle for the numpy runtime
    header = (out / "modn_policy.h").read_text()
    for macro in ("MODN_N_DRONES 4", "MODN_OBS_SIZE 28", "MODN_N_ACTIONS 10"):
        assert f"#define {macro}" in header
    assert "malloc" not in (out / "modn_policy.c").read_text()


def test_fresh_states_q_within_1e5_and_decisions_equal_onboard(c_float, tmp_path):
    out, _ = c_float
    lib, rt = _lib(out, tmp_path), load_bundle(out)
    s = rt.scenario
    states = sample_world_states(s, 200, seed=77)  # not the gate's states
    q_ref, executed, alternative = onboard_decisions(s, rt, states, (0, 1, 2, 3))
    for i in range(len(states)):
        st = lib.state(*states.one(i))
        x = lib.encode(st)
        assert np.abs(x - states.obs(s)[i]).max() <= 1e-6 if i < 5 else True
        for d in range(4):
            q = lib.q(d, x)
            assert np.abs(q - q_ref[i, d]).max() <= 1e-5
            assert lib.decide(d, st) in (executed[i, d], alternative[i, d])


def test_bad_drone_null_and_out_of_range_state(c_float, tmp_path):
    out, _ = c_float
    lib = _lib(out, tmp_path)
    s = lib.s
    states = sample_world_states(s, 3, seed=1)
    st = lib.state(*states.one(0))
    assert [lib.decide(d, st) for d in (-1, 4, 1000)] == [-1, -1, -1]
    assert lib.decide(0, None) == -1
    assert lib.lib.modn_act(0, None) == -1 and lib.lib.modn_q(0, None, None) == -1
    assert lib.q(5, np.zeros(28, np.float32)) is None
    st.drone_xy[0] = s.grid_size  # off the grid
    assert lib.decide(0, st) == -2
    st.drone_xy[0] = 0
    st.battery[1] = float("nan")
    assert lib.decide(0, st) == -2
    st.battery[1] = 10.0
    st.last_action[2] = 10
    assert lib.decide(0, st) == -2


def test_one_drone_build_holds_only_its_network(bundle, tmp_path):
    m = export_target(bundle, tmp_path / "d2", "c", drone=2, parity_states=100)
    assert m["targets"]["c"]["drones"] == [2]
    lib = _lib(tmp_path / "d2", tmp_path)
    st = lib.state(*sample_world_states(lib.s, 1, seed=3).one(0))
    assert lib.decide(2, st) >= 0 and lib.decide(1, st) == -1
    assert lib.lib.modn_drone_loaded(2) == 1 and lib.lib.modn_drone_loaded(0) == 0


def test_int8_agreement_reserve_and_flash(bundle, tmp_path):
    m = export_target(bundle, tmp_path / "q8", "c", quant="int8", parity_states=500)
    info = m["targets"]["c"]
    par = info["parity"]
    assert par["passed"] and par["argmax_agreement"] >= 0.995 and par["below_reserve"] == 0
    assert par["shield_equal_on_own_argmax"] == 500 * 4 and par["max_abs_dq_vs_integer_model"] == 0.0
    assert par["kernel"] == "portable"  # the host has no SMLAD: the C99 integer path
    assert info["int8_weights"] == "wide" and info["weight_bytes_ratio"] <= 0.55
    assert "#define MODN_INT8 1" in (tmp_path / "q8" / "modn_policy.h").read_text()


def test_int8_packed_weights_are_half_the_flash_and_the_same_integers(bundle, tmp_path):
    m = export_target(bundle, tmp_path / "p8", "c", quant="int8", int8_weights="packed", parity_states=200)
    info = m["targets"]["c"]
    assert info["parity"]["passed"] and info["parity"]["max_abs_dq_vs_integer_model"] == 0.0
    assert info["weight_bytes_ratio"] <= 0.30


def test_no_double_in_the_generated_c(c_float):
    import re

    out, _ = c_float
    for name in ("modn_policy.c", "modn_policy.h"):
        code = re.sub(r"/\*.*?\*/", "", (out / name).read_text(), flags=re.DOTALL)  # comments may say the word
        assert not re.search(r"\bdouble\b", code), name


def test_an_encoder_segment_the_c_target_does_not_know_is_refused(bundle, tmp_path, monkeypatch):
    from export.targets import c_gen

    monkeypatch.delitem(c_gen.C_SEGMENTS, "remaining")
    with pytest.raises(InputError, match="no encoder for segment 'remaining'"):
        export_target(bundle, tmp_path / "never", "c", parity_states=20)
    assert not (tmp_path / "never").exists()


def test_int8_under_the_bar_writes_nothing(bundle, tmp_path, monkeypatch):
    import export.targets.int8

    monkeypatch.setattr(export.targets.int8, "W_MAX", 3)  # 3-bit weights, to nearest: far under the bar
    monkeypatch.setattr(export.targets.int8, "_gptq", lambda w, x, s_w: np.clip(np.round(w / s_w[:, None]), -3, 3)
                        .astype(np.int8))
    out = tmp_path / "never"
    with pytest.raises(InputError, match="int8 C target fails its parity gate.*greedy agreement"):
        export_target(bundle, out, "c", quant="int8", parity_states=300)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_an_accumulator_the_int8_path_cannot_hold_is_refused(bundle, tmp_path, monkeypatch, capsys):
    import export.targets.int8

    monkeypatch.setattr(export.targets.int8, "ACT_MAX", 2**24)  # 127 * 2^24 * 28 inputs > 2^31
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as exit_:
        main(["export", str(bundle), "--target", "c", "--quant", "int8", "--out", str(out)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "int32 accumulator" in err and len(err.splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_bundle_the_target_cannot_represent_is_refused(bundle, tmp_path):
    odd = tmp_path / "odd"
    shutil.copytree(bundle, odd)
    m = json.loads((odd / "manifest.json").read_text())
    m["network"]["activation"] = "tanh"
    (odd / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(InputError, match="cannot represent activation 'tanh'"):
        export_target(odd, tmp_path / "out", "c", parity_states=50)
    assert not (tmp_path / "out").exists()


def test_reach_and_onehot_encoders(tmp_path):
    s = presets.get("tiny").replace(reach_features=True, action_encoding="onehot")
    export_untrained(s, tmp_path / "b", parity_states=200)
    m = export_target(tmp_path / "b", tmp_path / "c", "c", parity_states=300)
    par = m["targets"]["c"]["parity"]
    assert par["passed"] and par["encoder_max_float32_steps"] == 0 and par["decide_mismatch"] == 0


def test_reach_segment_equals_the_python_encoder_on_any_board(tmp_path):
    """The C encoder's distance field (two sweeps) against mission.encoder's table look-ups: tasks in
    corners, on one cell together, some or all finished, drones on the edges (their moves clipped)."""
    s = presets.get("paper-random").replace(grid_size=7, n_drones=3, n_tasks=5, reach_features=True)
    export_untrained(s, tmp_path / "b", parity_states=50)
    export_target(tmp_path / "b", tmp_path / "c", "c", parity_states=50)
    lib = _lib(tmp_path / "c", tmp_path)
    rng, n = np.random.default_rng(5), s.grid_size
    reach = next(seg for seg in layout(s) if seg["name"] == "reach")
    at = slice(reach["offset"], reach["offset"] + reach["size"])
    for i in range(400):
        task_xy = rng.integers(0, n, size=(s.n_tasks, 2))
        if i % 4 == 0:
            task_xy[:] = task_xy[0]                      # every task on one cell
        pos = rng.choice([0, n - 1, int(rng.integers(0, n))], size=(s.n_drones, 2))
        remaining = rng.integers(0, s.task_length + 1, size=s.n_tasks) * (i % 5 != 0)  # all finished every 5th
        args = (task_xy, pos, rng.integers(0, 10, size=s.n_drones), remaining, np.full(s.n_drones, s.battery))
        assert np.array_equal(lib.encode(lib.state(*args))[at], encode(s, *args)[at]), (i, args)


def test_cli_export_target_and_its_errors(bundle, tmp_path, capsys):
    assert main(["export", str(bundle), "--target", "c", "--drone", "1", "--out", str(tmp_path / "c1"),
                 "--target-states", "100"]) == 0
    assert "modn_decide = onboard shielded action" in capsys.readouterr().out
    for argv, message in (
            (["export", str(bundle), "--target", "c", "--drone", "9", "--out", str(tmp_path / "c9")], "--drone must be in [0, 3]"),
            (["export", str(tmp_path / "nothing"), "--target", "c", "--out", str(tmp_path / "x")], "neither a bundle"),
            (["export", str(bundle), "--quant", "int8", "--out", str(tmp_path / "y")], "add --target c")):
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and message in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c1"]


def test_find_cc_names_the_fix(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(InputError, match="apt-get install -y gcc"):
        find_cc()
