"""Reading a policy bundle safely: the manifest, file hashes, and one drone's arrays.

numpy + json + hashlib only (this runs on the companion computer). Nothing here ever
unpickles: ``weights.npz`` is opened with ``allow_pickle=False`` after its sha256 and
size match the manifest, and every array is checked again (shape, dtype, its own sha256,
finite values) before the runtime sees it.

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
_NPY_MAGIC = b"\x93NUMPY"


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


def read_manifest(bundle: Path) -> dict[str, Any]:
    """Parse and check the manifest's frame: format, schema version, the required sections."""
    path = Path(bundle) / MANIFEST
    if not Path(bundle).is_dir():
        raise BundleError(f"bundle {bundle}: not a directory")
    if not path.is_file():
        raise BundleError(f"bundle {bundle}: no {MANIFEST}")
    if path.stat().st_size > _MAX_MANIFEST_BYTES:
        raise BundleError(f"{path}: larger than {_MAX_MANIFEST_BYTES} bytes, not a modn manifest")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BundleError(f"{path}: not valid JSON ({exc})") from None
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
    for section, kind in (("scenario", dict), ("encoder", dict), ("actions", list), ("network", dict),
                          ("files", dict), ("arrays", dict)):
        if not isinstance(manifest.get(section), kind):
            raise BundleError(f"{path}: missing or malformed section {section!r}")
    net = manifest["network"]
    sizes = [net.get("n_drones"), net.get("obs_size"), net.get("n_actions")]
    hidden = net.get("hidden")
    if not isinstance(hidden, list) or any(isinstance(v, bool) or not isinstance(v, int) or v < 1
                                           for v in sizes + hidden):
        raise BundleError(f"{path}: network section needs positive integers n_drones, obs_size, n_actions and a hidden list")
    return manifest


def read_verified(bundle: Path, manifest: dict[str, Any], name: str) -> bytes:
    """Read one listed file and check its size and sha256 against the manifest.

    Returns the bytes that were checked, so what is used is exactly what was verified
    (no window for the file to change between the check and the load).
    """
    entry = manifest["files"].get(name)
    if not isinstance(entry, dict) or "sha256" not in entry or "bytes" not in entry:
        raise BundleError(f"bundle {bundle}: manifest lists no sha256/bytes for {name}")
    path = Path(bundle) / name
    if path.is_symlink() or not path.is_file():
        raise BundleError(f"bundle {bundle}: {name} is missing (or not a regular file)")
    if path.stat().st_size != entry["bytes"]:  # checked before reading: never slurp a replaced giant file
        raise BundleError(f"{path}: {path.stat().st_size} bytes, manifest says {entry['bytes']} (truncated or replaced)")
    data = path.read_bytes()
    if len(data) != entry["bytes"]:
        raise BundleError(f"{path}: {len(data)} bytes, manifest says {entry['bytes']} (truncated or replaced)")
    digest = sha256_bytes(data)
    if digest != entry["sha256"]:
        raise BundleError(f"{path}: sha256 mismatch (file edited or corrupted): {digest[:16]}... != {entry['sha256'][:16]}...")
    return data


def _open_npz(data: bytes, path: Path) -> np.lib.npyio.NpzFile:
    """Open weights.npz (already verified bytes) refusing anything but a zip of plain .npy members."""
    if data[:4] != _ZIP_MAGIC:
        hint = " (looks like a pickle)" if data[:1] == b"\x80" else ""
        raise BundleError(f"{path}: not an .npz archive{hint}; refusing to load it")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    raise BundleError(f"{path}: member {info.filename!r} is not a .npy array")
                with z.open(info) as m:
                    if m.read(6) != _NPY_MAGIC:
                        raise BundleError(f"{path}: member {info.filename!r} is not a .npy array (pickle?)")
    except zipfile.BadZipFile as exc:
        raise BundleError(f"{path}: damaged zip archive ({exc})") from None
    return np.load(io.BytesIO(data), allow_pickle=False)


def layer_shapes(manifest: dict[str, Any]) -> list[tuple[tuple[int, int], tuple[int]]]:
    """[(w shape, b shape)] per layer, from the manifest's network section."""
    net = manifest["network"]
    sizes = [net["obs_size"], *net["hidden"], net["n_actions"]]
    return [((a, b), (b,)) for a, b in zip(sizes[:-1], sizes[1:])]


def load_drone_arrays(bundle: Path, manifest: dict[str, Any], drones: tuple[int, ...]) -> list[dict[str, np.ndarray]]:
    """Verify weights.npz, then read and check only the given drones' arrays.

    Returns one dict per drone {"w0": (in, out), "b0": (out,), ...}, float32.
    """
    net = manifest["network"]
    if net.get("dtype") != "float32":
        raise BundleError(f"bundle {bundle}: network dtype {net.get('dtype')!r} is not supported (float32)")
    path = Path(bundle) / WEIGHTS
    data = read_verified(bundle, manifest, WEIGHTS)
    shapes = layer_shapes(manifest)
    out = []
    try:
        npz = _open_npz(data, path)
    except ValueError as exc:  # numpy's own refusal (e.g. object arrays need pickle)
        raise BundleError(f"{path}: {exc}") from None
    with npz:
        for k in drones:
            arrays = {}
            for i, (w_shape, b_shape) in enumerate(shapes):
                for kind, shape in (("w", w_shape), ("b", b_shape)):
                    key = array_key(k, kind, i)
                    entry = manifest["arrays"].get(key)
                    if entry is None or key not in npz.files:
                        raise BundleError(f"{path}: array {key} missing from the manifest or the archive")
                    try:
                        a = npz[key]
                    except ValueError as exc:
                        raise BundleError(f"{path}: array {key}: {exc}") from None
                    if a.dtype != np.float32:
                        raise BundleError(f"{path}: array {key} has dtype {a.dtype}, expected float32")
                    if a.shape != shape or list(shape) != list(entry.get("shape", [])):
                        raise BundleError(f"{path}: array {key} is shaped {a.shape}, the network needs {shape}")
                    if array_digest(a) != entry.get("sha256"):
                        raise BundleError(f"{path}: array {key} does not match its sha256 in the manifest")
                    if not np.isfinite(a).all():
                        raise BundleError(f"{path}: array {key} holds NaN or inf values")
                    arrays[f"{kind}{i}"] = a
            out.append(arrays)
    return out
