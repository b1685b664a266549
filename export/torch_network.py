"""A bundle's networks as the trainer's torch module again, verified the way the onboard
runtime loads them: the torch row of `modn bench` (bench/ does not import trainer/,
docs/architecture.md) and any check of a bundle against torch."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from onboard.bundle import load_drone_arrays, read_manifest


def torch_network(bundle, drones: tuple[int, ...] | None = None):
    """A ``trainer.qnet.StackedQNet`` holding the given drones' networks (default: all), in eval mode."""
    from trainer.qnet import StackedQNet

    bundle = Path(bundle)
    manifest = read_manifest(bundle)
    net = manifest["network"]
    drones = tuple(range(net["n_drones"])) if drones is None else tuple(drones)
    arrays = load_drone_arrays(bundle, manifest, drones)
    qnet = StackedQNet(len(drones), net["obs_size"], tuple(net["hidden"]), net["n_actions"])
    qnet.load_numpy_weights({key: np.stack([a[key] for a in arrays]) for key in arrays[0]})
    return qnet.eval()
