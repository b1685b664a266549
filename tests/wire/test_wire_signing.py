"""wire.signing: one key loader, one signing clock, the verify-then-record check."""
from __future__ import annotations

import hashlib

import pytest
from pymavlink.dialects.v20 import common as M

from mission.errors import InputError
from wire.signing import (NEW_STREAM_WINDOW, SIGNING_EPOCH_UNIX, SignatureChecker, Verdict, load_key, random_key,
                          sign_outgoing, signing_timestamp)

KEY = hashlib.sha256(b"k").digest()


def test_key_from_bytes_raw_file_and_hex_file(tmp_path):
    key = random_key()
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "hex").write_text("  " + key.hex().upper() + "\n")
    for name in ("raw", "hex"):
        (tmp_path / name).chmod(0o600)
    assert load_key(key) == key == load_key(tmp_path / "raw") == load_key(str(tmp_path / "hex"))


@pytest.mark.parametrize("content, words", [
    (b"123", "expected 32 raw bytes or 64 hex digits"),
    (b"zz" * 32, "expected 32 raw bytes or 64 hex digits"),
    (b"ab" * 31 + b"\n", "found 63 bytes"),
])
def test_a_bad_key_file_is_an_input_error_naming_the_file(tmp_path, content, words):
    (tmp_path / "key").write_bytes(content)
    (tmp_path / "key").chmod(0o600)
    with pytest.raises(InputError, match=words) as exc:
        load_key(tmp_path / "key")
    assert str(tmp_path / "key") in str(exc.value)


def test_missing_key_file_and_wrong_length_bytes(tmp_path):
    with pytest.raises(InputError, match="cannot read signing key file .*missing"):
        load_key(tmp_path / "missing")
    with pytest.raises(InputError, match="32 bytes, got 31"):
        load_key(b"x" * 31)


def test_the_signing_clock_counts_10us_ticks_since_2015_and_never_goes_negative():
    assert signing_timestamp(SIGNING_EPOCH_UNIX) == 0
    assert signing_timestamp(SIGNING_EPOCH_UNIX + 1.5) == 150_000
    assert signing_timestamp(0.0) == 0  # a clock set before 2015: clamped, still packable
    assert abs(signing_timestamp() - signing_timestamp(None)) < 100_000


def _frame(mav, x=1.0) -> bytes:
    buf = M.MAVLink_local_position_ned_message(1, x, 0, 0, 0, 0, 0).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def test_sign_outgoing_frames_verify_and_pymavlink_agrees():
    mav = M.MAVLink(None, srcSystem=3, srcComponent=191)
    sign_outgoing(mav, KEY, link_id=7)
    frame = _frame(mav)
    assert frame[2] & M.MAVLINK_IFLAG_SIGNED and frame[-13] == 7
    checker = SignatureChecker(KEY)
    assert checker.verdict(frame, signing_timestamp()) is Verdict.GOOD
    rx = M.MAVLink(None)  # pymavlink's own check agrees that the signature is right
    rx.signing.secret_key = KEY
    assert rx.decode(bytearray(frame)).x == 1.0 and rx.signing.goodsig_count == 1


def test_the_checker_records_a_stream_only_after_its_signature_verified():
    own = signing_timestamp()
    checker = SignatureChecker(KEY)
    liar = M.MAVLink(None, srcSystem=1, srcComponent=1)
    sign_outgoing(liar, hashlib.sha256(b"wrong").digest(), link_id=0)
    liar.signing.timestamp = own + 10**9
    assert checker.verdict(_frame(liar), own) is Verdict.BAD_SIGNATURE
    assert checker.streams == {} and checker.newest == 0
    honest = M.MAVLink(None, srcSystem=1, srcComponent=1)
    sign_outgoing(honest, KEY, link_id=0)
    first = _frame(honest)
    assert checker.check(first, own) and not checker.check(first, own)
    assert checker.verdict(_frame(honest), own) is Verdict.GOOD
    honest2 = M.MAVLink(None, srcSystem=2, srcComponent=1)
    sign_outgoing(honest2, KEY, link_id=0)
    honest2.signing.timestamp = own - NEW_STREAM_WINDOW - 1
    assert checker.verdict(_frame(honest2), own) is Verdict.STALE
    assert dict(checker.counts) == {"bad_signature": 1, "good": 2, "replayed": 1, "stale": 1}
    assert KEY.hex() not in repr(checker) and repr(KEY) not in repr(checker)  # the key is never shown
