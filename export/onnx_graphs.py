"""The ONNX graphs of a bundle, and the one safe way to open them again.

Two kinds of graph, both with a dynamic batch axis and opset 17:

* ``policy.onnx`` — all K networks stacked: input ``obs`` (batch, obs_size) shared by
  all drones, output ``q`` (K, batch, 10), one broadcast MatMul + Add per layer;
* ``drone_{k}.onnx`` — drone k's network alone: ``obs`` (batch, obs_size) -> ``q``
  (batch, 10), what one drone's companion computer would carry.

Weights are embedded (never external data), so each file is self-contained and its
sha256 in the manifest covers everything the graph computes.
"""
from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch
from torch import nn

from mission.errors import InputError

OPSET = 17
INPUT, OUTPUT = "obs", "q"


class DroneNet(nn.Module):
    """One drone's slice of a StackedQNet (same parameters, copied), as a plain MLP."""

    def __init__(self, qnet, k: int):
        super().__init__()
        self.ws = nn.ParameterList([nn.Parameter(w.detach()[k].clone(), requires_grad=False) for w in qnet.weights])
        self.bs = nn.ParameterList([nn.Parameter(b.detach()[k, 0].clone(), requires_grad=False) for b in qnet.biases])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.ws) - 1
        for i, (w, b) in enumerate(zip(self.ws, self.bs)):
            x = torch.addmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x


class FleetNet(nn.Module):
    """All K networks of a StackedQNet as broadcast matmuls (no baddbmm scale factors,
    so the graph is MatMul/Add/Relu only); the parity check holds it to the source."""

    def __init__(self, qnet):
        super().__init__()
        self.ws = nn.ParameterList([nn.Parameter(w.detach().clone(), requires_grad=False) for w in qnet.weights])
        self.bs = nn.ParameterList([nn.Parameter(b.detach().clone(), requires_grad=False) for b in qnet.biases])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.unsqueeze(0)  # (1, batch, obs) broadcasts against (K, obs, out)
        last = len(self.ws) - 1
        for i, (w, b) in enumerate(zip(self.ws, self.bs)):
            x = torch.matmul(x, w) + b
            if i < last:
                x = torch.relu(x)
        return x


def _to_onnx(module: nn.Module, obs_size: int, out_axes: dict[int, str]) -> bytes:
    buf = io.BytesIO()
    dummy = torch.zeros(2, obs_size, dtype=torch.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch's TorchScript-exporter deprecation notice
        torch.onnx.export(module.eval(), (dummy,), buf, input_names=[INPUT], output_names=[OUTPUT],
                          dynamic_axes={INPUT: {0: "batch"}, OUTPUT: out_axes}, opset_version=OPSET,
                          dynamo=False, do_constant_folding=True)
    return buf.getvalue()


def fleet_onnx(qnet) -> bytes:
    """The stacked network of all K drones: obs (batch, obs) -> q (K, batch, 10)."""
    return _to_onnx(FleetNet(qnet), qnet.obs_size, {1: "batch"})


def drone_onnx(qnet, k: int) -> bytes:
    """Drone k's network alone: obs (batch, obs) -> q (batch, 10)."""
    return _to_onnx(DroneNet(qnet, k), qnet.obs_size, {0: "batch"})


def check_onnx_bytes(data: bytes, what: str) -> onnx.ModelProto:
    """Parse, refuse external data, and run onnx's full checker (with shape inference)."""
    try:
        model = onnx.load_model_from_string(data)
    except Exception as exc:  # protobuf's DecodeError and friends
        raise InputError(f"{what}: not a valid ONNX model ({exc})") from None
    for tensor in model.graph.initializer:
        if tensor.data_location == onnx.TensorProto.EXTERNAL or len(tensor.external_data):
            raise InputError(f"{what}: initializer {tensor.name!r} uses external data; "
                             "bundle graphs must embed their weights")
    try:
        onnx.checker.check_model(model, full_check=True)
    except onnx.checker.ValidationError as exc:
        raise InputError(f"{what}: fails onnx.checker: {exc}") from None
    return model


def load_checked_onnx(path: Path) -> onnx.ModelProto:
    """Open a bundle graph without ever following external-data references."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such ONNX file")
    return check_onnx_bytes(path.read_bytes(), str(path))


def load_bundle_onnx(bundle: Path, manifest: dict, name: str) -> onnx.ModelProto:
    """A bundle's graph: its size and sha256 checked against the manifest, then the
    external-data refusal and onnx's full checker."""
    from onboard.bundle import read_verified

    return check_onnx_bytes(read_verified(Path(bundle), manifest, name), str(Path(bundle) / name))


def ort_session(model: onnx.ModelProto, threads: int = 1):
    """An ONNX Runtime CPU session built from the checked bytes (never from a path,
    so the runtime cannot pull in files beside it)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    return ort.InferenceSession(model.SerializeToString(), sess_options=opts, providers=["CPUExecutionProvider"])


def reference_eval(model: onnx.ModelProto, obs: np.ndarray) -> np.ndarray:
    """onnx's own pure-Python ReferenceEvaluator: an independent reading of the graph."""
    from onnx.reference import ReferenceEvaluator

    return ReferenceEvaluator(model).run(None, {INPUT: np.asarray(obs, np.float32)})[0]
