"""K per-drone Q-networks as one stacked ensemble.

Each drone keeps its own weights, but all K networks live in [K, ...] parameter
tensors and run in one batched matmul (``torch.baddbmm``) instead of K small calls.

Weight layout of :meth:`numpy_weights`: for layer i = 0, 1, 2, ``w{i}`` shaped
(K, in, out) and ``b{i}`` shaped (K, out); y = relu(x @ w0 + b0) ..., the last layer
linear with out = N_ACTIONS (10) Q-values. (The bundle's ``weights.npz`` splits these per drone,
``d{k}/w{i}``, so a drone can load only its own network: docs/export.md.)
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from mission import N_ACTIONS


class StackedQNet(nn.Module):
    def __init__(self, n_drones: int, obs_size: int, hidden: tuple[int, ...] = (64, 64), n_actions: int = N_ACTIONS):
        super().__init__()
        self.n_drones, self.obs_size, self.hidden, self.n_actions = n_drones, obs_size, tuple(hidden), n_actions
        sizes = (obs_size, *hidden, n_actions)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            bound = 1 / math.sqrt(fan_in)  # nn.Linear's default init, per drone
            w = torch.empty(n_drones, fan_in, fan_out).uniform_(-bound, bound)
            if i == 0:
                # the first layer's (K, in, out) weights live in (in, K, out) memory: a state shared by
                # all drones then meets all K networks in one (B, in) x (in, K * out) matmul, 2.4x the
                # arithmetic rate of K small batched ones at K = 26 (docs/trainer.md, "Throughput")
                dense = w.permute(1, 0, 2).contiguous()
                w = dense.permute(1, 0, 2)
                # the same memory seen dense, for the optimiser: fused Adam is 2x slower on a strided tensor
                # (set through __dict__: a registered second parameter would be trained and saved twice)
                self.__dict__["_first_dense"] = nn.Parameter(dense)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.empty(n_drones, 1, fan_out).uniform_(-bound, bound)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (K, B, obs) or (B, obs) shared by all drones -> Q (K, B, n_actions)."""
        layers = list(zip(self.weights, self.biases))
        w0, b0 = layers[0]
        if x.dim() == 2:  # one state for every drone: the first layer of all K networks in one matmul
            K, fan_in, fan_out = w0.shape
            x = (x @ w0.transpose(0, 1).reshape(fan_in, K * fan_out)).view(-1, K, fan_out).transpose(0, 1) + b0
        else:
            x = torch.baddbmm(b0, x, w0)
        for w, b in layers[1:]:
            x = torch.baddbmm(b, torch.relu_(x), w)  # in place: the first layer's and baddbmm's backward need inputs only
        return x

    def optimizer_parameters(self) -> list[nn.Parameter]:
        """The parameters as one optimiser should see them: the first layer's weights as their dense
        (in, K, out) alias (same memory; not in ``parameters()`` or the state dict). Call
        :meth:`share_first_grad` after ``backward`` and before the optimiser's step."""
        return [self._first_dense if p is self.weights[0] else p for p in self.parameters()]

    def share_first_grad(self) -> None:
        """Move the first layer's gradient to its dense alias (so the next backward starts afresh)."""
        g = self.weights[0].grad
        self._first_dense.grad = None if g is None else g.permute(1, 0, 2)
        self.weights[0].grad = None

    def numpy_weights(self) -> dict[str, np.ndarray]:
        """Plain float32 arrays in the bundle layout: w{i} (K, in, out), b{i} (K, out)."""
        out = {}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            out[f"w{i}"] = w.detach().cpu().numpy().astype(np.float32)
            out[f"b{i}"] = b.detach().cpu().numpy()[:, 0, :].astype(np.float32)
        return out

    def load_numpy_weights(self, arrays: dict[str, np.ndarray]) -> None:
        with torch.no_grad():
            for i, (w, b) in enumerate(zip(self.weights, self.biases)):
                w.copy_(torch.from_numpy(np.asarray(arrays[f"w{i}"])))
                b.copy_(torch.from_numpy(np.asarray(arrays[f"b{i}"]))[:, None, :])
