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
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1 / math.sqrt(fan_in)  # nn.Linear's default init, per drone
            self.weights.append(nn.Parameter(torch.empty(n_drones, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(n_drones, 1, fan_out).uniform_(-bound, bound)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (K, B, obs) or (B, obs) shared by all drones -> Q (K, B, n_actions)."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n_drones, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu_(x)  # in place: baddbmm's backward needs its inputs, not its output
        return x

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
