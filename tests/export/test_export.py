"""modn export: a self-describing, parity-checked bundle, written all at once or not at all."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import export.parity
from export.bundle_writer import export_bundle, export_run
from export.onnx_graphs import load_checked_onnx, ort_session
from mission import action_table, presets
from mission.encoder import encode as encoder_encode, layout, obs_size
from mission.errors import InputError
from modn.cli import main
from onboard.bundle import sha256_file
from onboard.runtime import load_bundle
from trainer.checkpoint import save_checkpoint
from trainer.qnet import StackedQNet


def _qnet(s, seed=0, hidden=(64, 64)):
    torch.manual_seed(seed)
    return StackedQNet(s.n_drones, obs_size(s), hidden)


@pytest.fixture(scope="module")
def tiny_bundle(untrained_bundle):
    b = untrained_bundle("tiny")
    return b.scenario, b.network(), b.path, b.manifest


def test_manifest_describes_the_bundle(tiny_bundle):
    s, q, out, manifest = tiny_bundle
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk == json.loads(json.dumps(manifest))
    assert on_disk["schema_version"] == 1 and on_disk["format"] == "modn-policy-bundle"
    assert on_disk["scenario"] == s.to_dict()
    assert on_disk["encoder"]["layout"] == layout(s) and on_disk["encoder"]["obs_size"] == obs_size(s)
    assert on_disk["actions"] == action_table()
    net = on_disk["network"]
    assert (net["n_drones"], net["obs_size"], net["hidden"], net["n_actions"], net["dtype"]) == (2, obs_size(s), [64, 64], 10, "float32")
    assert on_disk["geo"]["cell_size_m"] == s.cell_size_m and on_disk["geo"]["origin_lat_deg"] == s.origin_lat_deg
    assert on_disk["provenance"]["untrained"] is True and on_disk["provenance"]["seed"] == 0
    assert set(on_disk["files"]) == {"weights.npz", "policy.onnx", "drone_0.onnx", "drone_1.onnx"}
    assert {p.name for p in out.iterdir()} == set(on_disk["files"]) | {"manifest.json"}
    for name, f in on_disk["files"].items():
        assert f["sha256"] == sha256_file(out / name) and f["bytes"] == (out / name).stat().st_size
    assert sorted(on_disk["arrays"]) == sorted(f"d{k}/{p}{i}" for k in range(2) for i in range(3) for p in "wb")


def test_parity_is_recorded_and_passes(tiny_bundle):
    par = tiny_bundle[3]["parity"]
    assert par["passed"] and par["states"] >= 10_000
    assert len(par["runtimes"]) == 6
    for r in par["runtimes"].values():
        assert r["max_abs_dq"] <= 1e-5 and r["argmax_mismatch"] == 0 and r["argmax_checked"] > 1000


def test_onnx_graphs_check_and_take_any_batch(tiny_bundle):
    s, q, out, _ = tiny_bundle
    x = np.random.default_rng(0).random((7, obs_size(s)), dtype=np.float32)
    with torch.no_grad():
        ref = q(torch.from_numpy(x)).numpy()
    fleet = load_checked_onnx(out / "policy.onnx")  # onnx.checker full check inside
    assert fleet.opset_import[0].version == 17
    assert np.abs(ort_session(fleet).run(None, {"obs": x})[0] - ref).max() <= 1e-5
    for k in range(2):
        sess = ort_session(load_checked_onnx(out / f"drone_{k}.onnx"))
        assert sess.run(None, {"obs": x[:1]})[0].shape == (1, 10)
        assert np.abs(sess.run(None, {"obs": x})[0] - ref[k]).max() <= 1e-5


def test_onnx_with_external_data_is_refused(tiny_bundle, tmp_path):
    model = onnx.load(tiny_bundle[2] / "drone_0.onnx")
    onnx.save_model(model, tmp_path / "ext.onnx", save_as_external_data=True, all_tensors_to_one_file=True,
                    location="ext.data", size_threshold=0)
    assert (tmp_path / "ext.data").is_file()
    with pytest.raises(InputError, match="uses external data"):
        load_checked_onnx(tmp_path / "ext.onnx")


def test_refuses_to_overwrite_unless_forced(tiny_bundle, tmp_path):
    s, q = tiny_bundle[0], tiny_bundle[1]
    out = tmp_path / "b"
    export_bundle(s, q, out, parity_states=500)
    first = sha256_file(out / "weights.npz")
    with pytest.raises(InputError, match="already exists; pass --force"):
        export_bundle(s, q, out, parity_states=500)
    export_bundle(s, _qnet(s, seed=9), out, parity_states=500, force=True)
    assert sha256_file(out / "weights.npz") != first
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not a modn bundle"):
        export_bundle(s, q, other, parity_states=500, force=True)
    assert (other / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b", "notes"]  # no temp folders left


def test_network_must_fit_the_scenario_and_be_finite(tmp_path):
    s = presets.get("tiny")
    with pytest.raises(InputError, match="reads 28 inputs"):
        export_bundle(s, StackedQNet(2, 28), tmp_path / "x")
    with pytest.raises(InputError, match="network has 3 drones"):
        export_bundle(s, StackedQNet(3, obs_size(s)), tmp_path / "x")
    q = _qnet(s)
    with torch.no_grad():
        q.weights[1][0, 0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN or inf weights in w1"):
        export_bundle(s, q, tmp_path / "x")
    assert list(tmp_path.iterdir()) == []


def test_failed_parity_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(export.parity, "MAX_ABS_DQ", -1.0)  # no runtime can pass this
    s = presets.get("tiny")
    with pytest.raises(RuntimeError, match="parity check failed, bundle not written"):
        export_bundle(s, _qnet(s), tmp_path / "b", parity_states=300)
    assert list(tmp_path.iterdir()) == []


def _run_dir(tmp_path: Path, s, q) -> Path:
    run = tmp_path / "run"
    save_checkpoint(run / "checkpoints" / "latest.pt", s, q, {"lr": 1e-3},
                    {"run_dir": str(run), "seed": 7, "env_steps": 1234, "episodes": 50,
                     "eval": {"success_rate": 0.5, "missions": 100}})
    return run


def test_export_run_carries_provenance(tmp_path):
    s = presets.get("tiny")
    q = _qnet(s, seed=4)
    run = _run_dir(tmp_path, s, q)
    m = export_run(run, tmp_path / "b", parity_states=500)
    prov = m["provenance"]
    assert prov["seed"] == 7 and prov["env_steps"] == 1234 and prov["episodes"] == 50
    assert prov["eval"]["success_rate"] == 0.5 and prov["hyper"] == {"lr": 1e-3}
    x = np.random.default_rng(1).random((4, obs_size(s)), dtype=np.float32)
    with torch.no_grad():
        ref = q(torch.from_numpy(x)).numpy()
    assert np.abs(load_bundle(tmp_path / "b").q_fleet(x) - ref).max() <= 1e-5


def test_cli_export_and_its_errors(tmp_path, capsys):
    s = presets.get("tiny")
    run = _run_dir(tmp_path, s, _qnet(s))
    assert main(["export", str(run), "--out", str(tmp_path / "b"), "--parity-states", "500"]) == 0
    out = capsys.readouterr().out
    assert "numpy runtime fleet call" in out and "weights.npz" in out
    assert load_bundle(tmp_path / "b").drones == (0, 1)
    with pytest.raises(SystemExit) as e:
        main(["export", str(tmp_path / "no-run"), "--out", str(tmp_path / "c")])
    assert e.value.code == 2 and "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["export", str(run), "--checkpoint", "nope.pt", "--out", str(tmp_path / "c")])
    assert "checkpoint nope.pt not found" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


@pytest.mark.slow
def test_train_then_export_end_to_end(tmp_path, capsys):
    """The real flow: `modn train` writes a run, `modn export` bundles it (~10 s)."""
    run, out = tmp_path / "run", tmp_path / "bundle"
    assert main(["train", "--scenario", "tiny", "--episodes", "50", "--out", str(run), "--no-progress"]) == 0
    assert main(["export", str(run), "--out", str(out)]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["parity"]["passed"] and m["parity"]["states"] >= 10_000
    assert m["provenance"]["episodes"] >= 50 and "eval" in m["provenance"]
    rt = load_bundle(out, drone=1, scenario=presets.get("tiny"))
    assert 0 <= rt.act(np.zeros(obs_size(presets.get("tiny")), np.float32)) < 10


def test_edited_onnx_graph_fails_its_hash(tiny_bundle, tmp_path):
    import shutil

    from export.onnx_graphs import load_bundle_onnx

    b = tmp_path / "b"
    shutil.copytree(tiny_bundle[2], b)
    m = json.loads((b / "manifest.json").read_text())
    assert load_bundle_onnx(b, m, "drone_1.onnx").graph.node
    data = bytearray((b / "drone_1.onnx").read_bytes())
    data[-5] ^= 0xFF
    (b / "drone_1.onnx").write_bytes(bytes(data))
    with pytest.raises(InputError, match="sha256 mismatch"):
        load_bundle_onnx(b, m, "drone_1.onnx")


@pytest.mark.parametrize("hidden", [(32,), (16, 24, 8)])
def test_other_architectures_and_onehot_encoding(tmp_path, hidden):
    s = presets.get("tiny").replace(action_encoding="onehot", name="tiny-onehot")
    q = _qnet(s, seed=2, hidden=hidden)
    m = export_bundle(s, q, tmp_path / "b", parity_states=500)
    assert m["parity"]["passed"] and m["network"]["hidden"] == list(hidden)
    assert m["encoder"]["obs_size"] == obs_size(s) == 2 * 2 + 2 * 2 + 2 * 10 + 2 + 2
    x = np.random.default_rng(3).random((5, obs_size(s)), dtype=np.float32)
    with torch.no_grad():
        ref = q(torch.from_numpy(x)).numpy()
    assert np.abs(load_bundle(tmp_path / "b", drone=1).q(x) - ref[1]).max() <= 1e-5
    with pytest.raises(InputError, match="action_encoding"):
        load_bundle(tmp_path / "b", scenario=presets.get("tiny"))


def test_a_reach_features_bundle_carries_its_segment_and_decides_as_trained(tmp_path):
    """The optional encoder segment travels in the manifest; the runtime, fed by
    mission.encoder for the bundle's scenario, decides what the trained network decides."""
    from mission import MissionEnv
    s = presets.get("tiny").replace(reach_features=True, name="tiny-reach")
    q = _qnet(s, seed=4)
    m = export_bundle(s, q, tmp_path / "b", parity_states=500)
    assert m["parity"]["passed"] and m["encoder"]["layout"][-1]["name"] == "reach"
    env = MissionEnv(s, num_envs=1)
    env.reset(seed=5)
    rt = load_bundle(tmp_path / "b", drone=0)
    for _ in range(10):
        obs = encoder_encode(s, env.task_xy[0], env.pos[0], env.last_action[0], env.remaining[0], env.battery[0])
        with torch.no_grad():
            want = int(q(torch.from_numpy(obs[None]))[0, 0].argmax())
        assert int(rt.q(obs[None])[0].argmax()) == want
        env.step(np.full((1, s.n_drones), want))
    with pytest.raises(InputError, match="reach_features"):
        load_bundle(tmp_path / "b", scenario=presets.get("tiny"))


def test_a_bundle_loads_back_into_torch(tiny_bundle):
    """export.torch_network rebuilds the trainer's network from a verified bundle (the torch row of `modn bench`)."""
    from export.torch_network import torch_network

    s, q, out, _ = tiny_bundle
    x = np.random.default_rng(2).random((6, obs_size(s)), dtype=np.float32)
    with torch.no_grad():
        ref = q(torch.from_numpy(x)).numpy()
        fleet = torch_network(out)(torch.from_numpy(x)).numpy()
        one = torch_network(out, (1,))(torch.from_numpy(x)).numpy()
    assert np.abs(fleet - ref).max() <= 1e-6 and np.abs(one[0] - ref[1]).max() <= 1e-6
