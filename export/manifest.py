"""The bundle manifest: everything a drone needs to know about the networks it flies.

Built from mission's own definitions (encoder layout, action table, scenario), so the
manifest cannot drift from the code that the trainer used; the runtime compares them
again when it loads.
"""
from __future__ import annotations

import datetime as _dt
from typing import Any

from mission import Scenario, action_table
from mission.encoder import ENCODER_VERSION, layout, obs_size
from mission.geo import home_latlon
from mission.loopguard import stall_limit
from onboard.bundle import BUNDLE_FORMAT, SCHEMA_VERSION, WEIGHTS

ENCODER_NOTES = ("float32 vector from mission.encoder.encode; every drone sees the same global state; "
                 "segments in order with offset/size/scale; positions / (N-1), last actions scaled or one-hot, "
                 "remaining / task_length, battery / B clipped to [-1, 1]")


def network_section(n_drones: int, obs: int, hidden: tuple[int, ...], n_actions: int) -> dict[str, Any]:
    sizes = [obs, *hidden, n_actions]
    return {
        "kind": "mlp-q",
        "n_drones": n_drones,
        "obs_size": obs,
        "hidden": list(hidden),
        "n_actions": n_actions,
        "activation": "relu",
        "dtype": "float32",
        "forward": "h = relu(x @ w0 + b0); ...; q = h @ wL + bL (linear output, one Q-value per action)",
        "layers": [{"w": [a, b], "b": [b]} for a, b in zip(sizes[:-1], sizes[1:])],
        "weights_file": WEIGHTS,
        "weights_keys": "d{k}/w{i} (in, out) and d{k}/b{i} (out,), float32, one set per drone k",
    }


def geo_section(s: Scenario) -> dict[str, Any]:
    lat, lon = home_latlon(s)
    return {
        "cell_size_m": s.cell_size_m,
        "altitude_m": s.altitude_m,
        "origin_lat_deg": s.origin_lat_deg,
        "origin_lon_deg": s.origin_lon_deg,
        "origin_is": "centre of cell (0, 0)",
        "home_lat_deg": float(lat),
        "home_lon_deg": float(lon),
        "local_frame": "NED, origin = home = centre of the base cell (N-1, N-1); grid +x = east, +y = south",
        "step_seconds": s.step_seconds,
    }


def build_manifest(s: Scenario, network: dict[str, Any], files: dict[str, dict], arrays: dict[str, dict],
                   onnx: dict[str, Any], provenance: dict[str, Any], calibration: dict | None = None) -> dict[str, Any]:
    return {
        "format": BUNDLE_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "scenario": s.to_dict(),
        # the energy model the shield trusts: null = the preset's; else mission.calibration.manifest_section
        "calibration": calibration,
        "encoder": {
            "version": ENCODER_VERSION,
            "function": "mission.encoder.encode",
            "obs_size": obs_size(s),
            "dtype": "float32",
            "action_encoding": s.action_encoding,
            "layout": layout(s),
            "notes": ENCODER_NOTES,
        },
        "actions": action_table(),
        "network": network,
        # the rule the policy was evaluated with, applied by the companion (mission.loopguard)
        "loop_guard": {"stall_limit": stall_limit(s),
                       "rule": "after stall_limit decisions without a task unit done, the planner flies the mission"},
        "geo": geo_section(s),
        "onnx": onnx,
        "files": files,
        "arrays": arrays,
        "provenance": provenance,
    }
