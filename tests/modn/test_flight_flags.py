"""Every flag of the four flight commands (`modn fly`, `modn onboard`, `modn sitl`, `modn bench`)
with bad values: each is exit status 2 and one line `modn CMD: error: ...` naming the flag (or,
for a file, the file), within seconds, never a traceback, never a flight or a wait
(docs/reliability.md, "Refused input").

The flags are read from the commands' own argparse parsers, so a new flag without a bad-value
case here fails :func:`test_every_flag_has_bad_values`. The cases run in this process through
``modn.cli.main``; the first step of real work of each command (the flight, the fleet's start,
the companion's loop, the benchmark) is replaced by a tripwire, so a bad value that slips
through fails its case at once instead of flying.
"""
from __future__ import annotations

import json
import time

import pytest

from modn.cli import build_parser, main

COMMANDS = ("fly", "onboard", "sitl", "bench")
#: a refusal must come this fast (wall seconds, in-process; the bundle is already on disk)
QUICK_S = 5.0
BINARY = b"\xff\xfe\x00\x81binary\x00" * 8


class Flew(Exception):
    """A bad value was accepted: the command started its real work."""


def _tripwire(*_a, **_k):
    raise Flew("the command started its work")


@pytest.fixture
def tripwires(monkeypatch):
    import bench.bench_report
    import ground.fly
    import onboard.loop
    import sitl_bridge.fleet

    monkeypatch.setattr(ground.fly, "simulate", _tripwire)  # fly: the pure simulation comes before the flight
    monkeypatch.setattr(onboard.loop.Agent, "run", _tripwire)
    monkeypatch.setattr(sitl_bridge.fleet.Fleet, "start", _tripwire)
    monkeypatch.setattr(bench.bench_report, "run_bench", _tripwire)
    monkeypatch.setattr(bench.bench_report, "default_bundle", _tripwire)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("flags")
    (d / "binary.json").write_bytes(BINARY)
    (d / "latin1.json").write_bytes('{"name": "caf\xe9"}'.encode("latin-1"))
    (d / "broken.json").write_text("{not json")
    (d / "a_file").write_text("not a folder")
    (d / "a_folder").mkdir()
    (d / "short.key").write_bytes(b"too short")
    (d / "short.key").chmod(0o600)  # private, so its length is what is refused
    (d / "open.key").write_bytes(b"k" * 32)
    (d / "open.key").chmod(0o644)  # readable by others: refused as ssh refuses such keys
    from mission import presets, sample_missions

    tiny = presets.get("tiny")
    (d / "tiny_mission.json").write_text(sample_missions(tiny, 1, 0).to_json(tiny))
    (d / "cal.json").write_text(json.dumps({"hover_w": 200.0, "forward_w": 120.0, "payload_w": 140.0, "usable_wh": 70.0,
                                            "residual_p99_w": 3.0, "samples": 40}))  # valid, carried by no bundle here
    return d


def flags_of(command: str) -> set[str]:
    """The long option strings of a command, from its parser (what `--help` lists)."""
    parser = build_parser([command])
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return {o for a in sub._actions for o in a.option_strings if o.startswith("--") and o != "--help"}


def V(*argv: str, base: bool = True) -> tuple[tuple[str, ...], bool]:
    """One bad case: argv after the command (``base``: after the command's valid base flags too)."""
    return argv, base


NUMBER_JUNK = ("x", "1e", "0x10", "")
FLOAT_JUNK = ("nan", "inf", "-inf", "x", "1_0")


def _numbers(flag: str, values) -> list:
    return [V(flag, v) for v in values]


class Paths:
    """The bad files of ``files`` and a valid bundle, by name."""

    def __init__(self, f, bundle) -> None:
        self.f = f
        self.missing = str(f / "missing" / "thing.json")
        self.binary, self.latin1, self.broken = str(f / "binary.json"), str(f / "latin1.json"), str(f / "broken.json")
        self.a_file, self.a_folder = str(f / "a_file"), str(f / "a_folder")
        self.b, self.good_mission = str(bundle), str(f / "tiny_mission.json")
        self.cal = str(f / "cal.json")


SEED = _numbers("--seed", ("-1", "4294967296", "1.5", *NUMBER_JUNK))
SPEED = _numbers("--speed", ("0", "-1", "1001", "1e9", *FLOAT_JUNK))


def _scenario_cases(p: Paths) -> dict:
    return {
        "--scenario": [V("--scenario", "no-such-preset"), V("--scenario", p.binary), V("--scenario", p.latin1),
                       V("--scenario", p.missing), V("--scenario", p.broken)],
        "--authors-code": [V("--authors-code=yes")],
        "--set": [V("--set", "battery=-1"), V("--set", "no_such_field=1"), V("--set", "grid_size=nan"),
                  V("--set", "n_drones"), V("--set", "battery=1e999")],
        "--calibration": [V("--calibration", v) for v in (p.missing, p.binary, p.latin1, p.broken, p.a_folder,
                                                          p.good_mission)],
    }


def _fly_cases(p: Paths) -> dict:
    return {
        "--bundle": [V("--bundle", p.missing, base=False), V("--bundle", p.a_file, base=False),
                     V("--bundle", p.a_folder, base=False)],
        "--scenario": [V("--scenario", "no-such-preset"), V("--scenario", p.binary), V("--scenario", "paper-fixed")],
        "--mission": [V("--mission", p.missing), V("--mission", p.binary), V("--mission", p.latin1),
                      V("--mission", p.broken), V("--mission", p.a_folder)],
        "--seed": SEED,
        "--speed": SPEED,
        "--faults": [V("--faults", "drop=250"), V("--faults", "bogus"), V("--faults", "9:drop=5")],
        "--max-steps": _numbers("--max-steps", ("0", "-1", "1e3", "10000000000", *NUMBER_JUNK)),
        "--margin": _numbers("--margin", ("-1", "1e10", *FLOAT_JUNK)),
        "--timeout": _numbers("--timeout", ("0", "-2", "1", "1e12", *FLOAT_JUNK)),
        "--link": [V("--link", "pigeon"), V("--link", "")],
        "--sign": [V("--sign=yes")],
        "--signing-key": [V("--signing-key", p.missing), V("--signing-key", str(p.f / "short.key")),
                          V("--signing-key", str(p.f / "open.key")), V("--signing-key", p.a_folder)],
        "--logs": [V("--logs", p.a_file), V("--logs", p.a_file + "/sub")],
        "--gcs": [V("--gcs", "tcp:127.0.0.1:5760"), V("--gcs", "udpout:127.0.0.1:99999"), V("--gcs", "nonsense")],
        "--json": [V("--json=yes")],
        "--calibration": _bundle_calibration_cases(p),
    }


def _bundle_calibration_cases(p: Paths) -> list:
    """Beside a bundle --calibration only asks which model its shield trusts: bad files, and a good one it does not carry."""
    return [V("--calibration", v) for v in (p.missing, p.binary, p.latin1, p.broken, p.a_folder, p.good_mission, p.cal)]


def _onboard_cases(p: Paths) -> dict:
    return {
        "--calibration": _bundle_calibration_cases(p),
        "--bundle": [V("--bundle", p.missing, "--drone", "0", base=False),
                     V("--bundle", p.binary, "--drone", "0", base=False)],
        "--drone": [V("--bundle", p.b, "--drone", v, base=False) for v in ("-1", "2", "250", "1.5", *NUMBER_JUNK)],
        "--autopilot": [V("--bundle", p.b, "--drone", "0", "--autopilot", v, "--fleet", "udpout:127.0.0.1:9",
                          "--mission", p.good_mission, base=False)
                        for v in ("bogus", "/dev/null:12345", str(p.f / "no-such-tty") + ":57600", "udpin:300.1.1.1:0")]
                       + [V("--autopilot", "udpin:127.0.0.1:0")],  # with --connect: two ways to link
        "--fleet": [V("--fleet", "udpout:127.0.0.1:9"),  # without --autopilot
                    V("--bundle", p.b, "--drone", "0", "--autopilot", "udpin:127.0.0.1:0", "--fleet", "bogus",
                      "--mission", p.good_mission, base=False),
                    V("--bundle", p.b, "--drone", "0", "--autopilot", "udpin:127.0.0.1:0", "--fleet",
                      "udpout:127.0.0.1:99999", "--mission", p.good_mission, base=False)],
        "--mission": [V("--mission", p.broken)]
                     + [V("--bundle", p.b, "--drone", "0", "--autopilot", "udpin:127.0.0.1:0", "--fleet",
                          "udpout:127.0.0.1:9", "--mission", m, base=False) for m in (p.missing, p.binary, p.latin1, p.broken)],
        "--connect": [V("--bundle", p.b, "--drone", "0", "--connect", v, base=False)
                      for v in ("tcp:127.0.0.1:5760", "udpin:127.0.0.1:99999", "nonsense", "")],
        "--tlog": [V("--tlog", p.a_folder), V("--tlog", p.a_file + "/sub.tlog")],
        "--signing-key": [V("--signing-key", p.missing), V("--signing-key", str(p.f / "short.key")),
                          V("--signing-key", p.a_folder)],
        "--log": [V("--log", p.a_folder), V("--log", p.a_file + "/sub.jsonl")],
        "--speed": SPEED,
        "--start-at": _numbers("--start-at", ("-5", "1e10", *FLOAT_JUNK)),
        "--max-steps": _numbers("--max-steps", ("0", "-1", "1e3", *NUMBER_JUNK)),
        "--margin": _numbers("--margin", ("-1", *FLOAT_JUNK)),
        "--timeout": _numbers("--timeout", ("0", "-1", *FLOAT_JUNK)),
        "--reserve": [V("--reserve", "pessimistic"), V("--reserve", "")],
    }


def _sitl_cases(p: Paths) -> dict:
    return {
        **_scenario_cases(p),
        "--mission": [V("--mission", m) for m in (p.missing, p.binary, p.latin1, p.broken, p.a_folder)],
        "--seed": SEED,
        "--speed": SPEED,
        "--duration": _numbers("--duration", ("0", "-1", "1e10", *FLOAT_JUNK)),
        "--until-done": [V("--until-done=yes")],
        "--out": [V("--out", v) for v in ("tcp:127.0.0.1:1", "127.0.0.1:0", "udpout:127.0.0.1:70000", "x:y:z", "")],
        "--bind": [V("--bind", v) for v in ("udpout:127.0.0.1:1", "127.0.0.1:70000", "bad host:1", "")],
        "--serial": [V("--serial=yes"), V("--serial", "--tcp")],
        "--tcp": [V("--tcp=yes"), V("--tcp", "--udp-each")],
        "--udp-each": [V("--udp-each=yes"), V("--udp-each", "--serial")],
        "--fleet-net": [V("--fleet-net", v) for v in ("tcp:127.0.0.1:1", "127.0.0.1:70000", "nonsense:")],
        "--tlog": [V("--tlog", p.a_folder), V("--tlog", p.a_file + "/sub.tlog")],
        "--signing-key": [V("--signing-key", p.missing), V("--signing-key", str(p.f / "short.key"))],
        "--faults": [V("--faults", "drop=250"), V("--faults", "bogus"), V("--faults", "9:drop=5")],
        "--report": [V("--report", p.a_folder), V("--report", p.a_file + "/r.json")],
        "--rate": [V("--rate", v) for v in ("GLOBAL_POSITION_INT=-1", "GLOBAL_POSITION_INT=nan", "NOPE=1",
                                            "GLOBAL_POSITION_INT", "GLOBAL_POSITION_INT=1e9")],
        "--link-timeout": _numbers("--link-timeout", ("0", "-1", "1e9", *FLOAT_JUNK)),
        "--battery-margin-wh": _numbers("--battery-margin-wh", ("-1", "1e9", *FLOAT_JUNK)),
    }


def _bench_cases(p: Paths) -> dict:
    return {
        "--bundle": [V("--bundle", p.missing), V("--bundle", p.a_file), V("--bundle", p.a_folder)],
        **_scenario_cases(p),
        "--drone": _numbers("--drone", ("-1", "2", "250", "1.5", *NUMBER_JUNK)),
        "--repeats": _numbers("--repeats", ("9", "0", "-1", "100000000", *NUMBER_JUNK)),
        "--cold-runs": _numbers("--cold-runs", ("0", "-1", "1001", *NUMBER_JUNK)),
        "--profile": [V("--profile", v) for v in ("no-such-board", "x=1,2", "x=a,p.b,c", "x=-1,1,1", "x=nan,1,1", "=")],
        "--mcu-states": _numbers("--mcu-states", ("0", "-1", "100001", *NUMBER_JUNK)),
        "--no-embedded": [V("--no-embedded=yes")],
        "--json": [V("--json=yes")],
        "--out": [V("--out", p.a_file), V("--out", p.a_file + "/sub")],
    }


def cases(f, bundle) -> dict[str, dict[str, list]]:
    """command -> flag -> bad cases. ``f``: the folder of bad files; ``bundle``: a valid bundle."""
    p = Paths(f, bundle)
    return {"fly": _fly_cases(p), "onboard": _onboard_cases(p), "sitl": _sitl_cases(p), "bench": _bench_cases(p)}


def base_args(command: str, bundle) -> list[str]:
    """Valid flags a case's bad value is added to (onboard: a free port, not the default 14551)."""
    return {"fly": ["--bundle", str(bundle)],
            "onboard": ["--bundle", str(bundle), "--drone", "0", "--connect", "udpin:127.0.0.1:0"],
            "sitl": ["--scenario", "tiny"],
            "bench": ["--scenario", "tiny"]}[command]


@pytest.fixture(scope="module")
def bundle(untrained_bundle):
    return untrained_bundle("tiny").path  # 2 drones


@pytest.mark.parametrize("command", COMMANDS)
def test_every_flag_has_bad_values(command, files, tmp_path):
    table = cases(files, tmp_path)[command]  # the table only: no bundle needed
    flags = flags_of(command)
    assert not flags - set(table), f"modn {command}: flags without a bad-value case: {sorted(flags - set(table))}"
    assert not set(table) - flags, f"modn {command}: cases for flags it does not have: {sorted(set(table) - flags)}"
    assert all(table[flag] for flag in flags)


#: flags whose refusal names the file or the value given rather than the flag itself
NAMES_THE_VALUE = {"--scenario", "--set", "--bundle", "--mission", "--signing-key", "--calibration"}


def _refusal(command: str, argv: list[str], capsys) -> tuple[str, float]:
    t0 = time.monotonic()
    with pytest.raises(SystemExit) as exit_info:
        main([command, *argv])
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, (argv, exit_info.value.code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, (argv, err)
    assert lines[0].startswith(f"modn {command}: error: "), (argv, err)
    assert "Traceback" not in err and "usage:" not in err, (argv, err)
    return lines[0], elapsed


@pytest.mark.parametrize("command", COMMANDS)
def test_every_bad_value_is_a_quick_one_line_exit_2(command, files, bundle, tripwires, capsys):
    problems = []
    for flag, bad in cases(files, bundle)[command].items():
        for argv, with_base in bad:
            full = (base_args(command, bundle) if with_base else []) + list(argv)
            try:
                line, elapsed = _refusal(command, full, capsys)
            except Flew:
                problems.append(f"{full}: accepted, the command started its work")
                continue
            except AssertionError as exc:
                problems.append(f"{full}: {exc}")
                continue
            except Exception as exc:  # noqa: BLE001 -- a traceback is the failure this test is for
                problems.append(f"{full}: traceback: {type(exc).__name__}: {exc}")
                continue
            value = argv[argv.index(flag) + 1] if flag in argv and argv.index(flag) + 1 < len(argv) else None
            named = flag in line or (flag in NAMES_THE_VALUE and value and value in line)
            if not named:
                problems.append(f"{full}: the message does not name {flag}: {line}")
            if elapsed > QUICK_S:
                problems.append(f"{full}: took {elapsed:.1f} s")
    assert not problems, "\n".join(problems)


def test_the_issues_offenders_are_refused_by_name(files, bundle, tripwires, capsys):
    """The examples of issue 25: each one a flag's range, said by the flag's name."""
    b = str(bundle)
    offenders = [("sitl", ["--link-timeout", "0"], "--link-timeout"), ("sitl", ["--link-timeout", "-1"], "--link-timeout"),
                 ("sitl", ["--battery-margin-wh", "-1"], "--battery-margin-wh"),
                 ("fly", ["--bundle", b, "--margin", "-1"], "--margin"), ("fly", ["--bundle", b, "--margin", "nan"], "--margin"),
                 ("fly", ["--bundle", b, "--timeout", "0"], "--timeout"), ("fly", ["--bundle", b, "--timeout", "-2"], "--timeout"),
                 ("fly", ["--bundle", b, "--seed", "-1"], "--seed"), ("fly", ["--bundle", b, "--max-steps", "0"], "--max-steps"),
                 ("onboard", base_args("onboard", b) + ["--timeout", "-1"], "--timeout"),
                 ("onboard", base_args("onboard", b) + ["--start-at", "-5"], "--start-at")]
    for command, argv, flag in offenders:
        line, _ = _refusal(command, argv, capsys)
        assert f"error: {flag}: " in line, line


def test_the_docs_flags_tables_are_the_declarations():
    """docs/onboard.md and docs/sitl.md hold the tables `flags_table` prints (regenerate them with it)."""
    from pathlib import Path

    from ground.fly_settings import FlySettings
    from mission.settings import flags_table
    from onboard.settings import AgentConfig, CompanionRun
    from sitl_bridge.settings import SitlRun, VehicleConfig

    docs = Path(__file__).resolve().parents[2] / "docs"
    onboard, sitl = (docs / "onboard.md").read_text(), (docs / "sitl.md").read_text()
    assert flags_table(CompanionRun, AgentConfig) in onboard, "docs/onboard.md: regenerate the modn onboard table"
    assert flags_table(FlySettings) in onboard, "docs/onboard.md: regenerate the modn fly table"
    assert flags_table(SitlRun, VehicleConfig) in sitl, "docs/sitl.md: regenerate the modn sitl table"
