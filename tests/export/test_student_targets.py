"""Students (modn distill) and their flight-controller targets: the 16 x 16 shape's whole Lua
decision in one ArduPilot call, its int8 C decision on the emulated M4, and the command's gate
and bad input (nothing written on refusal)."""
from __future__ import annotations

import json
import shutil

import pytest

from export.bundle_writer import export_untrained
from export.targets.build import export_target
from mission import presets
from modn.cli import main


@pytest.fixture(scope="module")
def student_shape(tmp_path_factory):
    out = tmp_path_factory.mktemp("s16") / "b"
    export_untrained(presets.get("paper-fixed"), out, hidden=(16, 16), parity_states=200)
    return out


@pytest.mark.skipif(shutil.which("lua5.3") is None, reason="no lua5.3")
def test_a_16x16_decision_runs_in_one_ardupilot_call(student_shape, tmp_path):
    lua = export_target(student_shape, tmp_path / "lua", "lua", drone=0, parity_states=100)["targets"]["lua"]
    par = lua["parity"]
    assert par["passed"] and par["whole_decision_in_one_call"] and lua["rows_per_tick"] == 16 + 16 + 10
    assert par["vm_instructions"]["decision_max"] < 10_000


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None,
                    reason="no cross tools")
def test_a_16x16_int8_decision_fits_3000_m4_instructions_and_4kb(student_shape):
    from bench.mcu import mcu_section

    r = mcu_section(student_shape, "int8", drone=0, n_states=20)
    assert r["weight_bytes"] <= 4096
    for t in r["targets"].values():
        assert t["passed"] and t["max_abs_dq_vs_host_c"] == 0.0
    assert r["targets"]["cortex-m4"]["instructions_per_decision"] <= 3000


@pytest.mark.parametrize("argv, message", [
    (["--hidden", "16,x"], "--hidden: a comma-separated list"),
    (["--hidden", "0,16"], "--hidden: every width must be in"),
    (["--missions", "0"], "--missions must be >= 1"),
])
def test_distill_bad_flags_are_one_line_and_write_nothing(student_shape, tmp_path, capsys, argv, message):
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as exit_:
        main(["distill", str(student_shape), "--out", str(out), *argv])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and not out.exists()


def test_distill_refuses_a_missing_bundle(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["distill", str(tmp_path / "nothing"), "--out", str(tmp_path / "s")])
    assert exit_.value.code == 2 and "BUNDLE" in capsys.readouterr().err and not (tmp_path / "s").exists()


@pytest.mark.slow
def test_distill_writes_a_bundle_naming_its_teacher(tmp_path, capsys):
    s = presets.get("tiny")
    m = export_untrained(s, tmp_path / "t", parity_states=200)
    assert main(["distill", str(tmp_path / "t"), "--hidden", "8,8", "--out", str(tmp_path / "s"), "--rounds", "0",
                 "--steps", "50", "--missions", "20"]) == 0
    manifest = json.loads((tmp_path / "s" / "manifest.json").read_text())
    teacher = manifest["provenance"]["distilled_from"]
    assert teacher["weights_sha256"] == m["files"]["weights.npz"]["sha256"]
    assert manifest["network"]["hidden"] == [8, 8]
    assert manifest["provenance"]["distillation"]["quality"]["gate"]["passed"]
