"""The numpy policy runtime: a verified bundle in, Q-values and actions out.

numpy only (no torch, no onnx): this is what a drone's companion computer runs. The
observation comes from ``mission.encoder.encode`` — the one encoder — and the bundle
must prove that its encoder layout is that encoder's for the scenario it carries.

    rt = load_bundle("bundle/", drone=2)      # drone 2's network only
    a = rt.act(obs)                          # obs (obs_size,) -> int

    fleet = load_bundle("bundle/")           # all K networks
    q = fleet.q_fleet(obs)                   # (K, B, 10), one batched matmul per layer
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mission import Scenario, action_table
from mission.encoder import ENCODER_VERSION, layout, obs_size
from mission.errors import InputError

from .bundle import BundleError, load_drone_arrays, read_manifest


def check_encoder(manifest: dict[str, Any], scenario: Scenario) -> None:
    """Raise BundleError unless the manifest's encoder is mission's encoder for ``scenario``."""
    enc = manifest["encoder"]
    if enc.get("version") != ENCODER_VERSION:
        raise BundleError(f"bundle encoder version {enc.get('version')!r} != this modn's {ENCODER_VERSION}")
    if enc.get("layout") != layout(scenario):
        raise BundleError("bundle encoder layout differs from mission.encoder.layout(scenario): "
                          "the network would read its inputs wrongly")
    if enc.get("obs_size") != obs_size(scenario) or manifest["network"].get("obs_size") != obs_size(scenario):
        raise BundleError(f"bundle obs_size {enc.get('obs_size')!r} != {obs_size(scenario)} for this scenario")
    if enc.get("dtype") != "float32":
        raise BundleError(f"bundle encoder dtype {enc.get('dtype')!r} is not float32")
    if manifest["actions"] != action_table():
        raise BundleError("bundle action table differs from mission's 10 actions")


def _scenario_diff(a: Scenario, b: Scenario) -> list[str]:
    da, db = a.to_dict(), b.to_dict()
    return sorted(k for k in da if da[k] != db.get(k))


class PolicyRuntime:
    """The loaded networks of ``drones`` (a tuple of drone indices), evaluated with numpy."""

    def __init__(self, manifest: dict[str, Any], scenario: Scenario, drones: tuple[int, ...],
                 arrays: list[dict[str, np.ndarray]]):
        self.manifest, self.scenario, self.drones = manifest, scenario, drones
        # the loop guard the policy was judged with (mission.loopguard); None: a bundle without one
        self.stall_limit: int | None = (manifest.get("loop_guard") or {}).get("stall_limit")
        self.obs_size = obs_size(scenario)
        self._one_shape = (self.obs_size,)
        self.n_layers = len(arrays[0]) // 2
        # stacked (K', in, out) and (K', 1, out) for the fleet call
        self._w = [np.stack([a[f"w{i}"] for a in arrays]) for i in range(self.n_layers)]
        self._b = [np.stack([a[f"b{i}"] for a in arrays])[:, None, :] for i in range(self.n_layers)]
        # per-drone views (in, out), (out,) for the batch-1 hot path: no reshapes per call
        self._single = [[(a[f"w{i}"], a[f"b{i}"]) for i in range(self.n_layers)] for a in arrays]
        for arr in (*self._w, *self._b):
            arr.setflags(write=False)

    def __repr__(self) -> str:
        return f"PolicyRuntime(scenario={self.scenario.name!r}, drones={self.drones})"

    # ---------------------------------------------------------------- one drone
    def layers(self, drone: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Drone ``drone``'s network as [(w (in, out), b (out,)) float32] per layer: what the
        generated targets (export/targets/) are built and checked from."""
        return list(self._single[self._slot(drone)])

    def _slot(self, drone: int | None) -> int:
        if drone is None:
            if len(self.drones) != 1:
                raise ValueError(f"this runtime holds drones {self.drones}; pass drone=k or use q_fleet/act_fleet")
            return 0
        try:
            return self.drones.index(drone)
        except ValueError:
            raise ValueError(f"drone {drone} is not loaded (loaded: {self.drones})") from None

    def _check(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_size:
            raise ValueError(f"obs must be shaped ({self.obs_size},) or (B, {self.obs_size}), got {x.shape}")
        return x

    def q(self, obs: np.ndarray, drone: int | None = None) -> np.ndarray:
        """Q-values of one drone: obs (obs_size,) -> (10,), or (B, obs_size) -> (B, 10)."""
        if type(obs) is np.ndarray and obs.dtype == np.float32 and obs.shape == self._one_shape:
            x = obs  # what _check returns for it (np.asarray of a float32 array is the array)
        else:
            x = self._check(obs)
        layers = self._single[self._slot(drone)]
        last = self.n_layers - 1
        for i, (w, b) in enumerate(layers):
            x = np.dot(x, w)  # np.dot, not @: ~1 µs less call overhead at batch 1 (same BLAS kernel)
            x += b
            if i < last:
                np.maximum(x, 0.0, out=x)
        return x

    def act(self, obs: np.ndarray, drone: int | None = None):
        """Greedy action of one drone: an int for one observation, (B,) int64 for a batch."""
        q = self.q(obs, drone)
        return int(q.argmax()) if q.ndim == 1 else q.argmax(axis=-1)

    # ---------------------------------------------------------------- the fleet
    def q_fleet(self, obs: np.ndarray) -> np.ndarray:
        """Q-values of every loaded drone in one batched matmul per layer.

        obs (obs_size,) or (B, obs_size) seen by all drones, or (K', B, obs_size) one batch
        per drone -> (K', B, 10).
        """
        x = np.asarray(obs, dtype=np.float32)
        if x.shape[-1:] != (self.obs_size,) or x.ndim > 3 or (x.ndim == 3 and x.shape[0] != len(self.drones)):
            raise ValueError(f"obs must be shaped ({self.obs_size},), (B, {self.obs_size}) or "
                             f"({len(self.drones)}, B, {self.obs_size}), got {x.shape}")
        x = x.reshape((1, 1, -1)) if x.ndim == 1 else (x[None] if x.ndim == 2 else x)
        last = self.n_layers - 1
        for i in range(self.n_layers):
            x = np.matmul(x, self._w[i])
            x += self._b[i]
            if i < last:
                np.maximum(x, 0.0, out=x)
        return x

    def act_fleet(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions of every loaded drone: (K', B) int64."""
        return self.q_fleet(obs).argmax(axis=-1)


def load_bundle(path, drone: int | None = None, scenario: Scenario | None = None) -> PolicyRuntime:
    """Load a bundle after checking its schema, encoder, hashes, shapes and dtypes.

    ``drone=None`` loads every drone's network; ``drone=k`` reads and verifies only drone
    k's arrays. A ``scenario`` given must equal the bundle's (else a ValueError naming the
    fields that differ).
    """
    bundle = Path(path)
    manifest = read_manifest(bundle)
    try:
        own = Scenario.from_dict(manifest["scenario"])
    except (TypeError, ValueError) as exc:
        raise BundleError(f"bundle {bundle}: its scenario is not valid: {exc}") from None
    if scenario is not None and scenario.to_dict() != own.to_dict():
        raise BundleError(f"bundle {bundle} is for scenario {own.name!r}, not the requested {scenario.name!r}; "
                          f"fields that differ: {', '.join(_scenario_diff(own, scenario))}")
    try:
        check_encoder(manifest, own)
    except BundleError as exc:  # name the bundle once
        raise BundleError(f"bundle {bundle}: {exc}") from None
    n = manifest["network"].get("n_drones")
    if n != own.n_drones:
        raise BundleError(f"bundle {bundle}: network has {n!r} drones, the scenario {own.n_drones}")
    if drone is None:
        drones = tuple(range(own.n_drones))
    else:
        if isinstance(drone, bool) or not isinstance(drone, (int, np.integer)) or not 0 <= drone < own.n_drones:
            raise InputError(f"drone must be an index in [0, {own.n_drones - 1}], got {drone!r}")
        drones = (int(drone),)
    arrays = load_drone_arrays(bundle, manifest, drones)
    return PolicyRuntime(manifest, own, drones, arrays)
