"""Key files a team can manage (docs/security.md, "Keys"): `modn keygen` writes 32 random bytes
readable by their owner only and never overwrites; every loader refuses a key file others may
read, in one line naming it; the key is never printed and never lands in a tlog."""
from __future__ import annotations

import json
import os
import stat

import pytest
from pymavlink.dialects.v20 import common as M

from mission.errors import InputError
from modn.cli import main
from wire.signing import carries_key, load_key, write_key
from wire.tlog import TlogWriter, read_tlog


def test_keygen_writes_a_private_key_and_never_overwrites(tmp_path, capsys):
    out = tmp_path / "fleet.key"
    old = os.umask(0)  # even a umask that lets everyone read cannot open it up
    try:
        assert main(["keygen", "--out", str(out)]) == 0
    finally:
        os.umask(old)
    printed = capsys.readouterr().out
    key = out.read_bytes()
    assert len(key) == 32 and stat.S_IMODE(out.stat().st_mode) == 0o600
    assert key.hex() not in printed and key.hex().upper() not in printed  # never printed
    assert json.loads(printed)["key_file"] == str(out) and load_key(out) == key
    with pytest.raises(SystemExit) as exc:
        main(["keygen", "--out", str(out)])
    assert exc.value.code == 2 and "never overwritten" in capsys.readouterr().err
    assert out.read_bytes() == key
    assert main(["keygen", "--out", str(tmp_path / "other.key")]) == 0
    assert (tmp_path / "other.key").read_bytes() != key  # random, not derived


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o606])
def test_a_key_file_others_may_use_is_refused_in_one_line_naming_it(tmp_path, mode):
    f = tmp_path / "open.key"
    f.write_bytes(os.urandom(32))
    f.chmod(mode)
    with pytest.raises(InputError) as exc:
        load_key(f, flag="--signing-key")
    text = str(exc.value)
    assert "\n" not in text and str(f) in text and "chmod 600" in text and text.startswith("--signing-key: ")
    f.chmod(0o600)
    assert len(load_key(f)) == 32


def test_a_folder_or_an_unreadable_key_is_one_line(tmp_path):
    with pytest.raises(InputError, match="not a regular file"):
        load_key(tmp_path)
    with pytest.raises(InputError, match="cannot read signing key file"):
        load_key(tmp_path / "nothing.key")
    with pytest.raises(InputError, match="exists"):
        write_key(tmp_path, os.urandom(32))


def test_the_cli_refuses_an_open_key_before_anything_starts(tmp_path, capsys):
    f = tmp_path / "open.key"
    f.write_bytes(os.urandom(32))
    f.chmod(0o644)
    for argv in (["sitl", "--scenario", "tiny", "--signing-key", str(f)],
                 ["onboard", "--bundle", str(tmp_path), "--drone", "0", "--signing-key", str(f)],
                 ["fly", "--bundle", str(tmp_path), "--signing-key", str(f)]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2 and len(err.splitlines()) == 1, (argv, err)
        assert argv[0] in err and ("open to group or others" in err or "bundle" in err), err


def test_setup_signing_never_lands_in_a_tlog(tmp_path):
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    key = os.urandom(32)
    setup = mav.setup_signing_encode(1, 1, key, 12345).pack(mav)
    beat = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    assert carries_key(setup) and not carries_key(beat)
    from sitl_bridge.endpoints import FleetNetwork
    from sitl_bridge.memnet import MemoryNet

    net = MemoryNet()
    w = TlogWriter(tmp_path / "fleet.tlog")
    hub = FleetNetwork(sock=net.endpoint(("127.0.0.1", 1)), tlog=w, now=lambda: 1.0)
    a, b = net.endpoint(("127.0.0.1", 2)), net.endpoint(("127.0.0.1", 3))
    b.sendto(beat, ("127.0.0.1", 1))  # b joins the radio
    a.sendto(setup + beat, ("127.0.0.1", 1))
    hub.pump()
    w.close()
    data = (tmp_path / "fleet.tlog").read_bytes()
    records, _ = read_tlog(tmp_path / "fleet.tlog")
    assert key not in data and len(records) == 2  # the two heartbeats only
