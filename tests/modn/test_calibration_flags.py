"""`--calibration CAL.json` on train, evaluate, export, fly and onboard (docs/energy.md, "A
calibration through the commands"), through the real CLI in this process and real files:

* a run trained with a calibration keeps its file; its bundle's manifest records the fit, the
  document's and the file's sha256 and the model the shield trusts (the scenario's);
* a run on the preset's model takes a calibration on export and evaluate; a calibrated run, and
  a bundle, refuse any other one (exit 2, one line), and a bundle refuses one it does not carry;
* a bad calibration file is one line naming the file and why, exit 2, nothing written.
The flight itself is replaced by a tripwire: what is tested is what happens before it."""
from __future__ import annotations

import hashlib
import json
import shutil

import pytest

from mission import Scenario, calibration, presets
from modn.cli import main

COMMANDS = ("train", "evaluate", "export", "fly", "onboard")
pytestmark = pytest.mark.slow  # two tiny trainings and two exports (14 s) before the first test


class Flew(Exception):
    """The command got past every check and started its flight."""


def _doc(hover=200.0, **changes):
    return {"hover_w": hover, "forward_w": 120.0, "payload_w": 150.0, "usable_wh": 80.0, "residual_p99_w": 3.0,
            "samples": 40, "hover_w_sd": 1.0, "forward_w_sd": 0.8, "payload_w_sd": 0.6, "usable_wh_sd": 0.3} | changes


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Two calibrations, a calibrated and a nominal tiny run (a few hundred transitions: the weights do
    not matter here) and their bundles."""
    d = tmp_path_factory.mktemp("calflags")
    (d / "cal.json").write_text(json.dumps(_doc(), indent=2))
    (d / "other.json").write_text(json.dumps(_doc(hover=230.0)))
    for name, extra in (("calrun", ["--calibration", str(d / "cal.json")]), ("nomrun", [])):
        assert main(["train", "--scenario", "tiny", "--steps", "300", "--no-progress", "--json",
                     "--out", str(d / name), *extra]) == 0
    assert main(["export", str(d / "calrun"), "--out", str(d / "calbundle"), "--parity-states", "200"]) == 0
    assert main(["export", str(d / "nomrun"), "--out", str(d / "nombundle"), "--parity-states", "200"]) == 0
    return d


def _refused(argv, capsys) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1, (argv, err)
    assert err[0].startswith(f"modn {argv[0]}: error: ") and "Traceback" not in err[0], err
    return err[0]


def _manifest(bundle):
    return json.loads((bundle / "manifest.json").read_text())


def test_a_calibrated_runs_bundle_records_the_calibration_whole(made):
    d = made
    cf = calibration.load(d / "cal.json")
    assert (d / "calrun" / calibration.RUN_FILE).read_bytes() == (d / "cal.json").read_bytes()
    m = _manifest(d / "calbundle")
    s = Scenario.from_dict(m["scenario"])
    sec = m["calibration"]
    assert s.name == f"tiny+cal-{cf.tag}" and sec["id"] == cf.tag
    assert sec["sha256"] == cf.cal.digest
    assert sec["file"]["sha256"] == hashlib.sha256((d / "cal.json").read_bytes()).hexdigest()
    assert sec["fit"] == json.loads((d / "cal.json").read_text())
    for k, v in calibration.model_of(s).items():  # the model the shield trusts is the fitted one
        assert v == pytest.approx(_doc()[k], rel=1e-9) and sec["model"][k] == pytest.approx(v, rel=1e-12)
    assert _manifest(d / "nombundle")["calibration"] is None


def test_a_nominal_run_takes_a_calibration_on_export_and_evaluate(made, tmp_path, capsys):
    d = made
    assert main(["export", str(d / "nomrun"), "--out", str(tmp_path / "b"), "--parity-states", "200",
                 "--calibration", str(d / "other.json")]) == 0
    sec = _manifest(tmp_path / "b")["calibration"]
    other = calibration.load(d / "other.json")
    assert sec["sha256"] == other.cal.digest and sec["fit"]["hover_w"] == 230.0
    capsys.readouterr()
    assert main(["evaluate", str(d / "nomrun"), "--missions", "5", "--json", "--calibration", str(d / "other.json")]) == 0
    assert json.loads(capsys.readouterr().out)["scenario"] == f"tiny+cal-{other.tag}"
    # the same calibration again beside a run or a bundle that carries it: accepted
    assert main(["evaluate", str(d / "calrun"), "--missions", "5", "--json", "--calibration", str(d / "cal.json")]) == 0
    assert main(["export", str(d / "calrun"), "--out", str(tmp_path / "c"), "--parity-states", "200",
                 "--calibration", str(d / "cal.json")]) == 0
    assert _manifest(tmp_path / "c")["calibration"] == {**_manifest(d / "calbundle")["calibration"],
                                                         "file": {"name": "cal.json", "sha256": sec_file(d)}}


def sec_file(d):
    return hashlib.sha256((d / "cal.json").read_bytes()).hexdigest()


@pytest.fixture
def tripwires(monkeypatch):
    import ground.fly
    import onboard.loop

    def flew(*_a, **_k):
        raise Flew

    monkeypatch.setattr(ground.fly, "fly_mission", flew)
    monkeypatch.setattr(onboard.loop.Agent, "run", flew)


def _bundle_argv(command, bundle):
    return {"fly": ["fly", "--bundle", str(bundle)],
            "onboard": ["onboard", "--bundle", str(bundle), "--drone", "0", "--connect", "udpin:127.0.0.1:0"]}[command]


@pytest.mark.parametrize("command", ["fly", "onboard"])
def test_a_bundle_flies_its_own_calibration_and_refuses_another(made, command, tripwires, capsys):
    d = made
    cal, other = str(d / "cal.json"), str(d / "other.json")
    with pytest.raises(Flew):  # the one it carries, and none at all: the flight starts
        main(_bundle_argv(command, d / "calbundle") + ["--calibration", cal])
    with pytest.raises(Flew):
        main(_bundle_argv(command, d / "calbundle"))
    line = _refused(_bundle_argv(command, d / "calbundle") + ["--calibration", other], capsys)
    assert other in line and "is not the calibration" in line and "calbundle" in line
    line = _refused(_bundle_argv(command, d / "nombundle") + ["--calibration", cal], capsys)
    assert "its scenario's own energy model" in line and "--calibration" in line


def test_an_edited_calibration_section_is_refused(made, tmp_path, tripwires, capsys):
    d = made
    b = tmp_path / "edited"
    shutil.copytree(d / "calbundle", b)
    m = _manifest(b)
    m["calibration"]["model"]["usable_wh"] *= 1.5  # promise a bigger pack than the shield's scenario holds
    (b / "manifest.json").write_text(json.dumps(m))
    line = _refused(["fly", "--bundle", str(b), "--calibration", str(d / "cal.json")], capsys)
    assert "does not match its scenario" in line


def test_a_run_refuses_a_calibration_other_than_its_own(made, tmp_path, capsys):
    d = made
    other = str(d / "other.json")
    for argv in (["evaluate", str(d / "calrun"), "--missions", "5"],
                 ["export", str(d / "calrun"), "--out", str(tmp_path / "x")],
                 ["train", "--resume", "--out", str(d / "calrun")],
                 ["export", str(d / "calbundle"), "--target", "c", "--out", str(tmp_path / "x")],
                 ["export", str(d / "calrun"), "--target", "c", "--out", str(tmp_path / "x")]):
        line = _refused(argv + ["--calibration", other], capsys)
        assert other in line, line
        assert not (tmp_path / "x").exists()
    line = _refused(["train", "--resume", "--out", str(d / "nomrun"), "--calibration", str(d / "cal.json")], capsys)
    assert "preset's own model" in line


BAD = {
    "not JSON": ("{\"hover_w\": 200,", "not JSON"),
    "missing keys": (json.dumps({"hover_w": 200.0, "forward_w": 120.0}), "missing payload_w"),
    "negative power": (json.dumps(_doc(forward_w=-120.0)), "forward_w must be a positive number"),
    "not text": (b"\x89PNG\r\n\x1a\n\x00\xff\xfe" * 8, "not a text file"),
    "folder": (None, "it is a folder"),
}


@pytest.mark.parametrize("kind", list(BAD))
def test_a_bad_calibration_file_is_one_line_and_nothing_is_written(made, kind, tmp_path, tripwires, capsys):
    d = made
    content, why = BAD[kind]
    f = tmp_path / "bad.json"
    if content is None:
        f.mkdir()
    elif isinstance(content, bytes):
        f.write_bytes(content)
    else:
        f.write_text(content)
    out = tmp_path / "out"
    argvs = {"train": ["train", "--scenario", "tiny", "--steps", "10", "--out", str(out)],
             "evaluate": ["evaluate", str(d / "nomrun"), "--missions", "5"],
             "export": ["export", str(d / "nomrun"), "--out", str(out)],
             "fly": _bundle_argv("fly", d / "calbundle") + ["--logs", str(out)],
             "onboard": _bundle_argv("onboard", d / "calbundle") + ["--log", str(out)]}
    before = sorted(p.name for p in d.rglob("*"))
    for command in COMMANDS:
        line = _refused(argvs[command] + ["--calibration", str(f)], capsys)
        assert str(f) in line and why in line, (command, line)
        assert not out.exists(), command
    assert sorted(p.name for p in d.rglob("*")) == before


def test_every_command_documents_the_flag(capsys):
    for command in COMMANDS:
        capsys.readouterr()
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert "--calibration CAL.json" in capsys.readouterr().out, command


def test_presets_are_untouched_by_a_calibration(made):
    cf = calibration.load(made / "cal.json")
    s = presets.get("tiny")
    assert calibration.for_run(s, None, "run") is s and calibration.tag_of(s) is None
    assert calibration.for_run(calibration.apply(s, cf.cal), cf, "run").name == f"tiny+cal-{cf.tag}"
