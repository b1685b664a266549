"""Reading a policy bundle safely: the manifest, file hashes, and one drone's arrays.

numpy + json + hashlib only (this runs on the companion computer). Nothing here ever
unpickles or calls ``np.load``: after ``weights.npz``'s size and sha256 match the manifest,
each wanted ``.npy`` member's header is read and checked against the manifest's shape
before its bytes are read, then the array is checked again (its own sha256, finite
values) before the runtime sees it. Every manifest section's schema is checked before
use, every named file must stay inside the bundle (docs/reliability.md).

Bundle layout (schema version 1), written by ``export/``:

* ``manifest.json`` — describes everything else (see docs/export.md);
* ``weights.npz`` — plain float32 arrays, one set per drone: ``d{k}/w{i}`` shaped
  (in, out) and ``d{k}/b{i}`` shaped (out,), so drone k reads only its own members;
* ``policy.onnx`` (all drones, output (K, batch, 10)) and ``drone_{k}.onnx`` (one drone,
  output (batch, 10)) for ONNX runtimes; never read here.
"""
from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from mission.errors import InputError

BUNDLE_FORMAT = "modn-policy-bundle"
SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
WEIGHTS = "weights.npz"
_MAX_MANIFEST_BYTES = 16 * 1024 * 1024  # a manifest is a few kB; refuse to parse anything absurd
_ZIP_MAGIC = b"PK\x03\x04"


class BundleError(InputError):
    """A bundle that must not be used: names the file and what is wrong with it (a user
    input error: the CLI prints it as `modn: error: ...`, docs/architecture.md "Errors")."""


def array_key(drone: int, kind: str, layer: int) -> str:
    """Member name of one array in weights.npz: ``d3/w0``, ``d3/b2`` ..."""
    return f"d{drone}/{kind}{layer}"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def array_digest(a: np.ndarray) -> str:
    """sha256 of an array's little-endian C-order bytes (how it is stored in the npz)."""
    return sha256_bytes(np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes())


#: bounds of a manifest (docs/reliability.md): its JSON's nesting and each network size
MAX_JSON_DEPTH = 32
MAX_LAYER_WIDTH = 1 << 16
MAX_HIDDEN_LAYERS = 64
MAX_DRONES = 250  # MAVLink system ids, docs/mavlink.md
MAX_STALL_LIMIT = 1 << 20  # decisions; a mission is far shorter (mission.loopguard.stall_limit)
_HEX = frozenset("0123456789abcdef")


def _json_depth(value: Any) -> int:
    """Nesting depth of parsed JSON, walked without recursion (a hostile document must not
    exhaust the stack here either)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        deepest = max(deepest, d)
        if isinstance(v, dict):
            stack.extend((x, d + 1) for x in v.values())
        elif isinstance(v, list):
            stack.extend((x, d + 1) for x in v)
    return deepest


def load_json_bounded(path: Path, max_bytes: int = _MAX_MANIFEST_BYTES, what: str = "JSON") -> Any:
    """Parse a JSON file of at most ``max_bytes`` and ``MAX_JSON_DEPTH`` levels, or raise BundleError."""
    size = path.stat().st_size
    if size > max_bytes:
        raise BundleError(f"{path}: {size} bytes, larger than {max_bytes}: not a modn {what}")
    with open(path, "rb") as f:
        raw = f.read(max_bytes + 1)
    if len(raw) > max_bytes:
        raise BundleError(f"{path}: grew past {max_bytes} bytes while being read")
    try:
        value = json.loads(raw.decode("utf-8"))
    except RecursionError:
        raise BundleError(f"{path}: JSON nested more than {MAX_JSON_DEPTH} levels deep") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        raise BundleError(f"{path}: not valid JSON ({' '.join(str(exc).split())[:200]})") from None
    if _json_depth(value) > MAX_JSON_DEPTH:
        raise BundleError(f"{path}: JSON nested more than {MAX_JSON_DEPTH} levels deep")
    return value


def check_name(where: str, name: Any, what: str = "file") -> Path:
    """A manifest-named file as a relative path, refused unless it is a plain name that
    cannot leave the bundle (no absolute path, no '..'): checked before anything is opened."""
    if not isinstance(name, str) or not name or len(name) > 255 or "\x00" in name:
        raise BundleError(f"{where}: {what} name {name!r} is not a file name")
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts or name.startswith("/"):
        raise BundleError(f"{where}: {what} {name!r} points outside the bundle; refusing it")
    return rel


def inside(bundle: Path, name: Any, what: str = "file") -> Path:
    """The path of a manifest-named file, refused unless it is a plain relative name that
    stays inside the bundle: no absolute path, no '..', no symlink anywhere on the way."""
    rel = check_name(f"bundle {bundle}", name, what)
    root = Path(bundle)
    path = root / rel
    probe = root
    for part in rel.parts:
        probe = probe / part
        if probe.is_symlink():
            raise BundleError(f"bundle {bundle}: {what} {name!r} is a symlink; a bundle holds its own files")
    try:
        resolved, base = path.resolve(), root.resolve()
    except (OSError, RuntimeError) as exc:
        raise BundleError(f"bundle {bundle}: cannot resolve {name!r} ({exc})") from None
    if base != resolved and base not in resolved.parents:
        raise BundleError(f"bundle {bundle}: {what} {name!r} resolves outside the bundle; refusing it")
    return path


def _is_int(v: Any, low: int, high: int) -> bool:
    return not isinstance(v, bool) and isinstance(v, int) and low <= v <= high


def _is_sha256(v: Any) -> bool:
    return isinstance(v, str) and len(v) == 64 and set(v) <= _HEX


def check_sections(manifest: dict[str, Any], where: str) -> None:
    """The schema of every section this package reads (types and ranges), before any use."""
    def bad(what: str) -> None:
        raise BundleError(f"{where}: {what}")

    for section, kind in (("scenario", dict), ("encoder", dict), ("actions", list), ("network", dict),
                          ("files", dict), ("arrays", dict)):
        if not isinstance(manifest.get(section), kind):
            bad(f"missing or malformed section {section!r} (must be a JSON {'object' if kind is dict else 'array'})")
    net = manifest["network"]
    hidden = net.get("hidden")
    if not (_is_int(net.get("n_drones"), 1, MAX_DRONES) and _is_int(net.get("obs_size"), 1, MAX_LAYER_WIDTH)
            and _is_int(net.get("n_actions"), 1, MAX_LAYER_WIDTH) and isinstance(hidden, list)
            and len(hidden) <= MAX_HIDDEN_LAYERS and all(_is_int(h, 1, MAX_LAYER_WIDTH) for h in hidden)):
        bad(f"network section needs positive integers n_drones (at most {MAX_DRONES}), obs_size, n_actions and a list "
            f"of at most {MAX_HIDDEN_LAYERS} hidden widths, each in [1, {MAX_LAYER_WIDTH}]")
    for name, entry in manifest["files"].items():
        check_name(where, name)
        if not (isinstance(entry, dict) and _is_sha256(entry.get("sha256")) and _is_int(entry.get("bytes"), 0, 1 << 40)):
            bad(f"files[{name!r}] needs a 64-hex-digit sha256 and a byte count")
    for key, entry in manifest["arrays"].items():
        shape = entry.get("shape") if isinstance(entry, dict) else None
        if not (isinstance(entry, dict) and _is_sha256(entry.get("sha256")) and entry.get("dtype") == "float32"
                and isinstance(shape, list) and 1 <= len(shape) <= 2 and all(_is_int(d, 0, MAX_LAYER_WIDTH) for d in shape)):
            bad(f"arrays[{key!r}] needs a shape (1 or 2 sizes), dtype float32 and a 64-hex-digit sha256")
    if "loop_guard" in manifest:
        guard = manifest["loop_guard"]
        if not (isinstance(guard, dict) and _is_int(guard.get("stall_limit"), 1, MAX_STALL_LIMIT)):
            bad(f"loop_guard section needs an integer stall_limit in [1, {MAX_STALL_LIMIT}] (decisions without "
                f"a task unit done before the planner takes over)")
    if "onnx" in manifest:
        check_onnx_section(manifest, where)


def check_onnx_section(manifest: dict[str, Any], where: str) -> dict[str, Any]:
    """The ``onnx`` section (for readers of the graphs): its files listed, one per drone."""
    onnx = manifest.get("onnx")
    if not isinstance(onnx, dict):
        raise BundleError(f"{where}: no 'onnx' section: this bundle carries no ONNX graphs")
    fleet, drones = onnx.get("fleet"), onnx.get("drones")
    k = manifest.get("network", {}).get("n_drones")
    files = manifest.get("files", {})
    entries = [fleet, *drones] if isinstance(drones, list) else []
    if not (isinstance(fleet, dict) and isinstance(drones, list) and len(drones) == k
            and all(isinstance(e, dict) and isinstance(e.get("file"), str) and e["file"] in files for e in entries)
            and all(e.get("drone") == i for i, e in enumerate(drones))):
        raise BundleError(f"{where}: 'onnx' section needs a fleet graph and one graph per drone "
                          "(drone index and a file listed under 'files')")
    return onnx


def read_manifest(bundle: Path) -> dict[str, Any]:
    """Parse and check the manifest: format, schema version, and every section's schema."""
    bundle = Path(bundle)
    if not bundle.is_dir():
        raise BundleError(f"bundle {bundle}: not a directory")
    if not (bundle / MANIFEST).exists() and not (bundle / MANIFEST).is_symlink():
        raise BundleError(f"bundle {bundle}: no {MANIFEST}")
    path = inside(bundle, MANIFEST, "manifest")
    if not path.is_file():
        raise BundleError(f"bundle {bundle}: {MANIFEST} is not a regular file")
    manifest = load_json_bounded(path, what="manifest")
    if not isinstance(manifest, dict) or manifest.get("format") != BUNDLE_FORMAT:
        raise BundleError(f"{path}: not a modn policy bundle (format must be {BUNDLE_FORMAT!r})")
    version = manifest.get("schema_version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise BundleError(f"{path}: schema_version must be an integer, got {version!r}")
    if version > SCHEMA_VERSION:
        raise BundleError(f"{path}: bundle schema version {version} is newer than this modn reads "
                          f"({SCHEMA_VERSION}); upgrade modn on this computer")
    if version < SCHEMA_VERSION:
        raise BundleError(f"{path}: bundle schema version {version} is older than supported ({SCHEMA_VERSION}); re-export it")
    check_sections(manifest, str(path))
    return manifest


def read_verified(bundle: Path, manifest: dict[str, Any], name: str) -> bytes:
    """Read one listed file and check its size and sha256 against the manifest.

    Returns the bytes that were checked, so what is used is exactly what was verified
    (no window for the file to change between the check and the load).
    """
    entry = manifest["files"].get(name) if isinstance(name, str) else None
    if not isinstance(entry, dict) or not _is_sha256(entry.get("sha256")) or not _is_int(entry.get("bytes"), 0, 1 << 40):
        raise BundleError(f"bundle {bundle}: manifest lists no sha256/bytes for {name!r}")
    path = inside(Path(bundle), name)
    if not path.is_file():
        raise BundleError(f"bundle {bundle}: {name} is missing (or not a regular file)")
    if path.stat().st_size != entry["bytes"]:  # checked before reading: never slurp a replaced giant file
        raise BundleError(f"{path}: {path.stat().st_size} bytes, manifest says {entry['bytes']} (truncated or replaced)")
    with open(path, "rb") as f:
        data = f.read(entry["bytes"] + 1)
    if len(data) != entry["bytes"]:
        raise BundleError(f"{path}: {len(data)} bytes, manifest says {entry['bytes']} (truncated or replaced)")
    digest = sha256_bytes(data)
    if digest != entry["sha256"]:
        raise BundleError(f"{path}: sha256 mismatch (file edited or corrupted): {digest[:16]}... != {entry['sha256'][:16]}...")
    return data


def _open_zip(data: bytes, path: Path) -> zipfile.ZipFile:
    """weights.npz (already verified bytes) as a zip of plain .npy members, or BundleError."""
    if data[:4] != _ZIP_MAGIC:
        hint = " (looks like a pickle)" if data[:1] == b"\x80" else ""
        raise BundleError(f"{path}: not an .npz archive{hint}; refusing to load it")
    try:
        z = zipfile.ZipFile(io.BytesIO(data))
        for info in z.infolist():
            if not info.filename.endswith(".npy"):
                raise BundleError(f"{path}: member {info.filename!r} is not a .npy array")
    except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, EOFError) as exc:
        raise BundleError(f"{path}: damaged zip archive ({exc})") from None
    return z


def _read_member(z: zipfile.ZipFile, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    """One .npy member, its header read and checked against ``shape`` float32 BEFORE any
    array is allocated (a header may declare any shape: docs/reliability.md)."""
    try:
        info = z.getinfo(f"{key}.npy")
    except KeyError:
        raise BundleError(f"{path}: array {key} missing from the archive") from None
    want = int(np.prod(shape, dtype=np.int64)) * 4
    try:
        with z.open(info) as m:
            version = np.lib.format.read_magic(m)
            if version == (1, 0):
                header_shape, fortran, dtype = np.lib.format.read_array_header_1_0(m)
            elif version == (2, 0):
                header_shape, fortran, dtype = np.lib.format.read_array_header_2_0(m)
            else:
                raise BundleError(f"{path}: array {key}: .npy format version {version} is not supported")
            if dtype != np.dtype("<f4"):
                raise BundleError(f"{path}: array {key} has dtype {dtype}, expected float32 (little-endian)")
            if tuple(header_shape) != tuple(shape) or fortran:
                raise BundleError(f"{path}: array {key} is shaped {tuple(header_shape)}, the network needs {tuple(shape)}")
            if info.file_size != m.tell() + want:  # the member holds exactly that array, nothing appended
                raise BundleError(f"{path}: array {key}: member holds {info.file_size - m.tell()} data bytes, its shape needs {want}")
            raw = m.read(want)
    except BundleError:
        raise
    except Exception as exc:  # numpy's header parser on hostile bytes raises ValueError, SyntaxError,
        # tokenize.TokenError, ...; whatever it is, this member is not a plain .npy array
        raise BundleError(f"{path}: array {key}: not a plain .npy array ({' '.join(str(exc).split())[:200]})") from None
    if len(raw) != want:
        raise BundleError(f"{path}: array {key} is truncated")
    return np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32)


def layer_shapes(manifest: dict[str, Any]) -> list[tuple[tuple[int, int], tuple[int]]]:
    """[(w shape, b shape)] per layer, from the manifest's network section."""
    net = manifest["network"]
    sizes = [net["obs_size"], *net["hidden"], net["n_actions"]]
    return [((a, b), (b,)) for a, b in zip(sizes[:-1], sizes[1:])]


def load_drone_arrays(bundle: Path, manifest: dict[str, Any], drones: tuple[int, ...]) -> list[dict[str, np.ndarray]]:
    """Verify weights.npz, then read and check only the given drones' arrays.

    Returns one dict per drone {"w0": (in, out), "b0": (out,), ...}, float32. Every shape
    is the network section's, checked in the manifest and in each .npy header before the
    array is read, so no declared size is ever allocated unchecked.
    """
    net = manifest["network"]
    if net.get("dtype") != "float32":
        raise BundleError(f"bundle {bundle}: network dtype {net.get('dtype')!r} is not supported (float32)")
    path = Path(bundle) / WEIGHTS
    shapes = layer_shapes(manifest)
    for k in drones:  # the manifest first: nothing is read for a bundle that contradicts itself
        for i, (w_shape, b_shape) in enumerate(shapes):
            for kind, shape in (("w", w_shape), ("b", b_shape)):
                key = array_key(k, kind, i)
                entry = manifest["arrays"].get(key)
                if entry is None:
                    raise BundleError(f"{path}: array {key} missing from the manifest")
                if list(shape) != entry["shape"]:
                    raise BundleError(f"{path}: manifest shapes array {key} {entry['shape']}, the network needs {list(shape)}")
    data = read_verified(bundle, manifest, WEIGHTS)
    out = []
    with _open_zip(data, path) as z:
        for k in drones:
            arrays = {}
            for i, (w_shape, b_shape) in enumerate(shapes):
                for kind, shape in (("w", w_shape), ("b", b_shape)):
                    key = array_key(k, kind, i)
                    a = _read_member(z, key, shape, path)
                    if array_digest(a) != manifest["arrays"][key]["sha256"]:
                        raise BundleError(f"{path}: array {key} does not match its sha256 in the manifest")
                    if not np.isfinite(a).all():
                        raise BundleError(f"{path}: array {key} holds NaN or inf values")
                    arrays[f"{kind}{i}"] = a
            out.append(arrays)
    return out
