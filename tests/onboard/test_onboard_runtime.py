"""The numpy runtime: loads a verified bundle, agrees with torch, loads one drone alone,
refuses bad bundles with a clear error, and never imports torch or onnx."""
from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from export.parity import sample_states
from mission import presets
from mission.encoder import obs_size
from mission.errors import InputError
from onboard.bundle import BundleError, array_digest, sha256_file
from onboard.runtime import check_encoder, load_bundle

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def made(untrained_bundle):
    """The session's paper-fixed bundle (K = 4) of seeded random weights, and its source network."""
    b = untrained_bundle("paper-fixed")
    return b.scenario, b.network(), b.path


@pytest.fixture()
def bundle(made, tmp_path):
    """A private copy that a test may damage."""
    dst = tmp_path / "b"
    shutil.copytree(made[2], dst)
    return dst


def _manifest(b: Path) -> dict:
    return json.loads((b / "manifest.json").read_text())


def _write_manifest(b: Path, m: dict) -> None:
    (b / "manifest.json").write_text(json.dumps(m))


def _rehash(b: Path, name: str = "weights.npz") -> None:
    """What an attacker (or a careless tool) would do: make the manifest match the file."""
    m = _manifest(b)
    m["files"][name] = {"sha256": sha256_file(b / name), "bytes": (b / name).stat().st_size}
    _write_manifest(b, m)


def test_fleet_and_single_drone_agree_with_torch(made):
    s, qnet, b = made
    states = sample_states(s, 500, seed=11)
    with torch.no_grad():
        ref = qnet(torch.from_numpy(states)).numpy()
    fleet = load_bundle(b)
    assert fleet.drones == tuple(range(4)) and fleet.scenario == s
    q = fleet.q_fleet(states)
    assert q.shape == (4, 500, 10) and q.dtype == np.float32
    assert np.abs(q - ref).max() <= 1e-5
    assert np.array_equal(fleet.act_fleet(states), ref.argmax(-1))
    assert fleet.q_fleet(states[0]).shape == (4, 1, 10)
    for k in range(4):
        one = load_bundle(b, drone=k)
        assert one.drones == (k,)
        assert one.q(states[0]).shape == (10,)
        assert np.abs(one.q(states) - ref[k]).max() <= 1e-5
        a = one.act(states[0])
        assert isinstance(a, int) and a == int(ref[k, 0].argmax())
        assert np.array_equal(one.act(states), ref[k].argmax(-1))


def test_one_drone_reads_only_its_own_arrays(made, monkeypatch):
    import onboard.bundle as bundle_module

    read = []
    original = bundle_module._read_member

    def spy(z, key, shape, path):
        read.append(key)
        return original(z, key, shape, path)

    monkeypatch.setattr(bundle_module, "_read_member", spy)
    load_bundle(made[2], drone=2)
    assert read and all(key.startswith("d2/") for key in read)
    assert sorted(read) == ["d2/b0", "d2/b1", "d2/b2", "d2/w0", "d2/w1", "d2/w2"]


def test_bad_observations_and_drone_indices(made):
    rt = load_bundle(made[2], drone=1)
    with pytest.raises(ValueError, match="obs must be shaped"):
        rt.q(np.zeros(5))
    with pytest.raises(ValueError, match="drone 0 is not loaded"):
        rt.q(np.zeros(obs_size(made[0])), drone=0)
    with pytest.raises(InputError, match="drone must be an index"):
        load_bundle(made[2], drone=4)
    with pytest.raises(ValueError, match="pass drone=k"):
        load_bundle(made[2]).q(np.zeros(obs_size(made[0])))


def test_scenario_must_match(made):
    s, _, b = made
    assert load_bundle(b, scenario=s).scenario == s
    with pytest.raises(ValueError, match="differ: battery"):
        load_bundle(b, scenario=s.replace(battery=1200.0))
    with pytest.raises(ValueError, match="not the requested 'tiny'"):
        load_bundle(b, scenario=presets.get("tiny"))


def test_encoder_layout_is_checked(bundle, made):
    m = _manifest(bundle)
    check_encoder(m, made[0])  # the real one passes
    m["encoder"]["layout"][4]["scale"] = "B_k / 1200, clipped"
    _write_manifest(bundle, m)
    with pytest.raises(BundleError, match="encoder layout differs"):
        load_bundle(bundle)


def test_truncated_weights(bundle):
    data = (bundle / "weights.npz").read_bytes()
    (bundle / "weights.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(BundleError, match="truncated or replaced"):
        load_bundle(bundle, drone=0)


def test_edited_weights_fail_the_hash(bundle):
    data = bytearray((bundle / "weights.npz").read_bytes())
    data[len(data) // 3] ^= 0x01
    (bundle / "weights.npz").write_bytes(bytes(data))
    with pytest.raises(BundleError, match="sha256 mismatch"):
        load_bundle(bundle)


def test_edited_array_with_rehashed_file_fails_the_array_hash(bundle):
    with np.load(bundle / "weights.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["d1/w0"] = arrays["d1/w0"] + np.float32(0.5)
    np.savez(bundle / "weights.npz", **arrays)
    _rehash(bundle)
    with pytest.raises(BundleError, match="d1/w0 does not match its sha256"):
        load_bundle(bundle, drone=1)


def test_newer_schema_is_refused(bundle):
    m = _manifest(bundle)
    m["schema_version"] = 2
    _write_manifest(bundle, m)
    with pytest.raises(BundleError, match="schema version 2 is newer"):
        load_bundle(bundle)


def test_nan_and_inf_weights_are_refused(bundle):
    with np.load(bundle / "weights.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["d0/b1"] = arrays["d0/b1"].copy()
    arrays["d0/b1"][3] = np.nan
    arrays["d0/w2"] = arrays["d0/w2"].copy()
    arrays["d0/w2"][0, 0] = np.inf
    np.savez(bundle / "weights.npz", **arrays)
    m = _manifest(bundle)
    for key in ("d0/b1", "d0/w2"):
        m["arrays"][key]["sha256"] = array_digest(arrays[key])
    _write_manifest(bundle, m)
    _rehash(bundle)
    with pytest.raises(BundleError, match="NaN or inf"):
        load_bundle(bundle, drone=0)


class _Boom:
    def __reduce__(self):  # would run on unpickling; the loader must never get that far
        return (exec, ("raise SystemExit('unpickled!')",))


def test_pickle_disguised_as_npz_is_never_unpickled(bundle):
    (bundle / "weights.npz").write_bytes(pickle.dumps({"d0/w0": _Boom()}))
    _rehash(bundle)
    with pytest.raises(BundleError, match="not an .npz archive .looks like a pickle"):
        load_bundle(bundle)


def test_object_array_inside_npz_is_refused(bundle):
    with zipfile.ZipFile(bundle / "weights.npz", "a") as z:
        with z.open("d0/w0.npy.bak", "w") as f:
            f.write(pickle.dumps(_Boom()))
    _rehash(bundle)
    with pytest.raises(BundleError, match="is not a .npy array"):
        load_bundle(bundle)


def test_wrong_shape_and_dtype_are_refused(bundle):
    with np.load(bundle / "weights.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["d3/w1"] = arrays["d3/w1"].astype(np.float64)
    np.savez(bundle / "weights.npz", **arrays)
    _rehash(bundle)
    with pytest.raises(BundleError, match="dtype float64, expected float32"):
        load_bundle(bundle, drone=3)


def test_missing_manifest_and_foreign_json(tmp_path):
    with pytest.raises(BundleError, match="no manifest.json"):
        load_bundle(tmp_path)
    (tmp_path / "manifest.json").write_text('{"hello": 1}')
    with pytest.raises(BundleError, match="not a modn policy bundle"):
        load_bundle(tmp_path)


_ISOLATED = textwrap.dedent("""
    import importlib.abc, json, sys, time
    t0 = time.perf_counter()
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in ("torch", "onnx", "onnxruntime"):
                raise ImportError("blocked on the companion computer: " + name)
    sys.meta_path.insert(0, Block())
    from onboard.runtime import load_bundle
    from mission import encoder
    rt = load_bundle(sys.argv[1], drone=0)
    s = rt.scenario
    import numpy as np
    obs = encoder.encode(s, np.zeros((s.n_tasks, 2)), np.full((s.n_drones, 2), s.grid_size - 1),
                         np.full(s.n_drones, 8), np.full(s.n_tasks, s.task_length), np.full(s.n_drones, s.battery))
    a = rt.act(obs)
    print(json.dumps({"action": a, "seconds": time.perf_counter() - t0,
                      # VmHWM, not ru_maxrss: Linux carries ru_maxrss over from the forking parent
                      "rss_kb": int(next(l for l in open("/proc/self/status") if l.startswith("VmHWM")).split()[1]),
                      "heavy": sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "onnx", "onnxruntime"))}))
""")


def test_runtime_imports_no_torch_or_onnx_and_starts_fast(made):
    t = subprocess.run([sys.executable, "-c", _ISOLATED, str(made[2])], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert t.returncode == 0, t.stderr
    r = json.loads(t.stdout)
    assert r["heavy"] == [] and 0 <= r["action"] < 10
    # budgets with wide margins (targets: 300 ms, 50 MB); the machine is shared
    assert r["seconds"] < 3.0
    assert r["rss_kb"] < 100 * 1024


def test_a_drone_needs_only_the_manifest_and_the_weights(made, tmp_path):
    for name in ("manifest.json", "weights.npz"):
        shutil.copy(made[2] / name, tmp_path / name)
    rt = load_bundle(tmp_path, drone=3)
    assert 0 <= rt.act(np.zeros(obs_size(made[0]), np.float32)) < 10


def test_malformed_manifest_sections_are_named(bundle):
    m = _manifest(bundle)
    m["network"]["hidden"] = "64,64"
    _write_manifest(bundle, m)
    with pytest.raises(BundleError, match="network section needs positive integers"):
        load_bundle(bundle)
    m["network"]["hidden"] = [64, 64]
    del m["arrays"]
    _write_manifest(bundle, m)
    with pytest.raises(BundleError, match="malformed section 'arrays'"):
        load_bundle(bundle)
