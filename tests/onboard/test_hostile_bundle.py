"""Hostile bundles (docs/reliability.md, "Refused input"): every manifest section's schema
is checked before use, every named file stays inside the bundle (manifest included), npz
headers are checked against the manifest before anything is allocated, and the JSON is
bounded; each refusal is a BundleError (an InputError) naming the file, never a traceback."""
from __future__ import annotations

import io
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from mission.errors import InputError
from onboard import bundle as bundle_module
from onboard.bundle import BundleError, read_manifest, read_verified, sha256_file
from onboard.runtime import load_bundle


@pytest.fixture(scope="module")
def source(untrained_bundle):
    return untrained_bundle("tiny").path


@pytest.fixture()
def b(source, tmp_path):
    dst = tmp_path / "bundle"
    shutil.copytree(source, dst)
    return dst


def _m(b: Path) -> dict:
    return json.loads((b / "manifest.json").read_text())


def _w(b: Path, m: dict) -> None:
    (b / "manifest.json").write_text(json.dumps(m))


def _rehash(b: Path, name: str) -> None:
    m = _m(b)
    m["files"][name] = {"sha256": sha256_file(b / name), "bytes": (b / name).stat().st_size}
    _w(b, m)


def _npz_with(b: Path, key: str, member: bytes) -> None:
    """Rewrite weights.npz with one member replaced by raw ``member`` bytes, then fix the hash."""
    src = (b / "weights.npz").read_bytes()
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(src)) as zin, zipfile.ZipFile(out, "w") as zout:
        for info in zin.infolist():
            zout.writestr(info.filename, member if info.filename == f"{key}.npy" else zin.read(info))
    (b / "weights.npz").write_bytes(out.getvalue())
    _rehash(b, "weights.npz")


def _header(shape, descr="<f4", fortran=False, version=(1, 0)) -> bytes:
    buf = io.BytesIO()
    d = {"descr": descr, "fortran_order": fortran, "shape": tuple(shape)}
    if version == (1, 0):
        np.lib.format.write_array_header_1_0(buf, d)
    else:
        np.lib.format.write_array_header_2_0(buf, d)
    return buf.getvalue()


def _no_numpy_load(monkeypatch):
    """Any numpy-side read of a .npy would allocate what its header says: forbid them all."""
    def boom(*a, **k):
        raise AssertionError("an unchecked numpy read was attempted")
    monkeypatch.setattr(np.lib.format, "read_array", boom)
    monkeypatch.setattr(np, "load", boom)


# ------------------------------------------------------------------ memory: headers before allocation
def test_a_giant_declared_shape_is_refused_before_any_allocation(b, monkeypatch):
    """The issue's example: 200 000 x 1 000 000 floats declared in a small file, hashes recomputed."""
    _npz_with(b, "d0/w0", _header((200_000, 1_000_000)) + b"\0" * 100_000)
    _no_numpy_load(monkeypatch)
    with pytest.raises(BundleError, match=r"d0/w0 is shaped \(200000, 1000000\)"):
        load_bundle(b, drone=0)


def test_a_smaller_lie_is_refused_too(b, monkeypatch):
    w0 = _m(b)["arrays"]["d0/w0"]["shape"]
    _npz_with(b, "d0/w0", _header((w0[0] + 1, w0[1])) + b"\0" * 4 * (w0[0] + 1) * w0[1])
    _no_numpy_load(monkeypatch)
    with pytest.raises(BundleError, match="d0/w0 is shaped"):
        load_bundle(b, drone=0)


@pytest.mark.parametrize("kind", ["dtype", "fortran", "trailing", "truncated", "version3", "garbage"])
def test_other_lying_npy_members_are_refused(b, kind):
    shape = tuple(_m(b)["arrays"]["d0/b0"]["shape"])
    data = b"\0" * 4 * int(np.prod(shape))
    member = {
        "dtype": _header(shape, descr="<f8") + data + data,
        "fortran": _header(shape, fortran=True) + data,
        "trailing": _header(shape) + data + b"\0" * 64,
        "truncated": _header(shape) + data[:-4],
        "version3": b"\x93NUMPY\x03\x00" + _header(shape)[8:] + data,
        "garbage": b"\x93NUMPY\x01\x00\x10\x00{'descr': 1)}   \n" + data,
    }[kind]
    _npz_with(b, "d0/b0", member)
    with pytest.raises(BundleError, match="d0/b0"):
        load_bundle(b, drone=0)


def test_a_header_in_format_2_0_is_read(b):
    shape = tuple(_m(b)["arrays"]["d1/b0"]["shape"])
    original = load_bundle(b, drone=1)
    bias = np.asarray(original._single[0][0][1], dtype="<f4")
    _npz_with(b, "d1/b0", _header(shape, version=(2, 0)) + bias.tobytes())
    again = load_bundle(b, drone=1)
    assert np.array_equal(again._single[0][0][1], bias)


# ------------------------------------------------------------------ schema before use
@pytest.mark.parametrize("edit, words", [
    (lambda m: m["arrays"].__setitem__("d0/w0", "x"), r"arrays\['d0/w0'\]"),          # the example
    (lambda m: m["arrays"]["d0/w0"].__setitem__("shape", "64"), r"arrays\['d0/w0'\]"),
    (lambda m: m["arrays"]["d0/w0"].__setitem__("shape", [10**12, 1]), r"arrays\['d0/w0'\]"),
    (lambda m: m["arrays"]["d0/w0"].__setitem__("sha256", 5), r"arrays\['d0/w0'\]"),
    (lambda m: m["files"].__setitem__("weights.npz", []), r"files\['weights.npz'\]"),
    (lambda m: m["files"]["weights.npz"].__setitem__("bytes", "112"), r"files\['weights.npz'\]"),
    (lambda m: m["files"]["weights.npz"].__setitem__("bytes", -1), r"files\['weights.npz'\]"),
    (lambda m: m["network"].__setitem__("hidden", [64] * 1000), "network section"),
    (lambda m: m["network"].__setitem__("hidden", [10**9]), "network section"),
    (lambda m: m["network"].__setitem__("n_drones", 300), "network section"),
    (lambda m: m.__setitem__("onnx", "none"), "'onnx' section"),
    (lambda m: m["onnx"].__setitem__("drones", [{"drone": 0, "file": 3}]), "'onnx' section"),
    (lambda m: m.__setitem__("files", None), "'files'"),
    (lambda m: m.__setitem__("scenario", []), "'scenario'"),
    (lambda m: m["scenario"].__setitem__("n_drones", 300), "n_drones"),
    (lambda m: m["scenario"].__setitem__("grid_size", 100000), "grid_size"),
    (lambda m: m["scenario"]["airframe"].__setitem__("mass_kg", None), "airframe.mass_kg"),
    (lambda m: m["scenario"].__setitem__("airframe", 1), "airframe"),
])
def test_malformed_sections_are_refused_naming_the_entry(b, edit, words):
    m = _m(b)
    edit(m)
    _w(b, m)
    with pytest.raises(BundleError, match=words) as exc:
        load_bundle(b)
    assert "\n" not in str(exc.value)


def test_deeply_nested_or_huge_manifests_are_refused(b):
    m = _m(b)
    m["provenance"] = json.loads("[" * 40 + "]" * 40)
    _w(b, m)
    with pytest.raises(BundleError, match="nested more than"):
        read_manifest(b)
    (b / "manifest.json").write_text('{"a": ' * 100_000 + "1" + "}" * 100_000)  # RecursionError in json
    with pytest.raises(BundleError, match="nested more than"):
        read_manifest(b)
    (b / "manifest.json").write_bytes(b" " * (bundle_module._MAX_MANIFEST_BYTES + 1))
    with pytest.raises(BundleError, match="larger than"):
        read_manifest(b)
    (b / "manifest.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(BundleError, match="not valid JSON"):
        read_manifest(b)


# ------------------------------------------------------------------ paths inside the bundle
def test_a_manifest_symlinked_out_of_the_bundle_is_refused(b, tmp_path):
    outside = tmp_path / "outside.json"
    shutil.move(b / "manifest.json", outside)
    (b / "manifest.json").symlink_to(outside)
    with pytest.raises(BundleError, match="symlink"):
        load_bundle(b)


def test_a_bundle_folder_reached_through_a_symlink_still_loads(b, tmp_path):
    (tmp_path / "link").symlink_to(b)
    assert load_bundle(tmp_path / "link", drone=0).drones == (0,)


@pytest.mark.parametrize("name", ["../../outside/x.onnx", "/etc/passwd", "sub/../../x.onnx", "", "a\x00b"])
def test_named_files_outside_the_bundle_are_refused(b, tmp_path, name):
    """The issue's example: an ONNX path ../../outside/x.onnx, listed with a matching hash."""
    outside = tmp_path / "outside"
    outside.mkdir(exist_ok=True)
    shutil.copy(b / "drone_0.onnx", outside / "x.onnx")
    m = _m(b)
    m["files"][name] = {"sha256": sha256_file(outside / "x.onnx"), "bytes": (outside / "x.onnx").stat().st_size}
    m["onnx"]["drones"][0]["file"] = name
    _w(b, m)
    with pytest.raises(BundleError, match="outside the bundle|not a file name"):
        read_manifest(b)
    with pytest.raises(BundleError):
        read_verified(b, m, name)


def test_a_symlinked_member_inside_a_subfolder_is_refused(b, tmp_path):
    (tmp_path / "real").mkdir()
    shutil.copy(b / "drone_0.onnx", tmp_path / "real" / "x.onnx")
    (b / "sub").symlink_to(tmp_path / "real")
    m = _m(b)
    m["files"]["sub/x.onnx"] = {"sha256": sha256_file(b / "drone_0.onnx"), "bytes": (b / "drone_0.onnx").stat().st_size}
    _w(b, m)
    with pytest.raises(BundleError, match="symlink"):
        read_verified(b, read_manifest(b), "sub/x.onnx")


def test_every_onnx_reader_goes_through_the_checks(b, tmp_path):
    from export.onnx_graphs import load_bundle_onnx

    outside = tmp_path / "x.onnx"
    shutil.copy(b / "drone_0.onnx", outside)
    m = _m(b)
    name = "../x.onnx"
    m["files"][name] = {"sha256": sha256_file(outside), "bytes": outside.stat().st_size}
    with pytest.raises(BundleError, match="outside the bundle"):
        load_bundle_onnx(b, m, name)


# ------------------------------------------------------------------ fuzz
_json = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**12), st.floats(), st.text(max_size=6)),
                     lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c, max_size=4)),
                     max_leaves=12)
_SECTIONS = ["scenario", "encoder", "actions", "network", "files", "arrays", "onnx", "format", "schema_version"]


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(_SECTIONS), st.one_of(st.none(), st.text(max_size=12)), _json), max_size=4))
@pytest.mark.slow
def test_random_manifests_load_or_are_refused_cleanly(source, tmp_path_factory, edits):
    """Random values dropped into random places of a real manifest: a runtime or an InputError."""
    b = tmp_path_factory.mktemp("fz") / "b"
    shutil.copytree(source, b)
    m = _m(b)
    for section, key, value in edits:
        if key is None or not isinstance(m.get(section), dict):
            m[section] = value
        else:
            target = m[section]
            if key in target and isinstance(target[key], dict) and isinstance(value, dict):
                target[key].update(value)
            else:
                target[key] = value
    _w(b, m)
    try:
        rt = load_bundle(b, drone=0)
    except InputError as exc:
        assert "\n" not in str(exc) and "Traceback" not in str(exc)
        return
    assert rt.q(np.zeros(rt.obs_size, np.float32)).shape == (10,)


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.integers(0, 10**6), st.binary(min_size=1, max_size=16), st.sampled_from(["flip", "insert", "cut"]))
def test_random_weights_bytes_with_matching_hashes_load_or_are_refused(source, tmp_path_factory, at, noise, how):
    """weights.npz damaged anywhere, its hash recomputed (as an attacker would)."""
    b = tmp_path_factory.mktemp("fw") / "b"
    shutil.copytree(source, b)
    data = bytearray((b / "weights.npz").read_bytes())
    i = at % len(data)
    if how == "flip":
        data[i:i + len(noise)] = bytes(x ^ y for x, y in zip(data[i:i + len(noise)], noise))
    elif how == "insert":
        data[i:i] = noise
    else:
        del data[i:i + len(noise) * 64]
    (b / "weights.npz").write_bytes(bytes(data))
    _rehash(b, "weights.npz")
    try:
        rt = load_bundle(b, drone=0)
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    assert np.isfinite(rt.q(np.zeros(rt.obs_size, np.float32))).all()
