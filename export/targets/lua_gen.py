"""Bundle -> one Lua 5.3 file: the policy module plus ArduPilot glue (docs/embedded.md, "Lua").

The weights are packed float32 strings, one per output neuron, unpacked a row at a time
(``string.unpack``), so Lua holds exactly the bundle's numbers in a quarter of the heap a
table of Lua numbers would take; it multiplies in double precision, which is why Q-values
agree with numpy's float32 to ~1e-6, not bit for bit. The encoder rounds every value to
float32 (string.pack "<f") exactly as mission.encoder does.
"""
from __future__ import annotations

from importlib import resources

import numpy as np

from mission import N_ACTIONS, Scenario
from mission.encoder import obs_size

from .lua_budget import rows_per_tick

LUA = "modn_policy.lua"
def _num(v) -> str:
    return repr(float(v))


def _bytes(data: bytes) -> str:
    """A Lua string literal of raw bytes, every byte as a 3-digit decimal escape (unambiguous)."""
    return '"' + "".join(f"\\{c:03d}" for c in data) + '"'


def _table(values, per_line: int = 8) -> str:
    vals = [_num(v) for v in np.ravel(values)]
    return "{" + ",\n    ".join(", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line)) + "}"


def data_chunk(s: Scenario, nets: dict[int, list], margin: float) -> str:
    lines = [f"M.N_DRONES, M.N_TASKS, M.GRID, M.OBS_SIZE, M.N_ACTIONS = {s.n_drones}, {s.n_tasks}, "
             f"{s.grid_size}, {obs_size(s)}, {N_ACTIONS}",
             f"local ONEHOT, REACH, CLIP_FLOWN = {str(s.action_encoding == 'onehot').lower()}, "
             f"{str(bool(s.reach_features)).lower()}, {str(s.clip_energy == 'flown').lower()}",
             f"local INV_SPAN, INV_ACTION = {_num(1.0 / (s.grid_size - 1))}, {_num(1.0 / (N_ACTIONS - 1))}",
             f"local INV_TASK_LENGTH, INV_BATTERY = {_num(1.0 / s.max_task_length)}, {_num(1.0 / s.battery)}",
             f"local P_HOVER, STRAIGHT_COST, DIAGONAL_COST, EXECUTE_COST = {_num(s.p_hover)}, "
             f"{_num(s.straight_cost)}, {_num(s.diagonal_cost)}, {_num(s.execute_cost)}",
             f"local SHIELD_MARGIN = {_num(margin)}",
             "-- return energy B_R per cell and the first move home per cell, index x * GRID + y + 1",
             f"local RETURN_ENERGY = {_table(s.return_energy_table, 4)}",
             "local HOME_ACTION = {" + ", ".join(str(int(a)) for a in s.home_actions) + "}",
             "-- per drone (0-based key), per layer: w[o] = output neuron o's n_in weights as packed little-endian",
             "-- float32 (4 bytes each instead of a 16-byte Lua number: the heap ArduPilot gives scripts is small)",
             "local NETS = {}"]
    for d, layers in nets.items():
        rows = []
        for w, b in layers:
            n_in, n_out = w.shape
            packed = ",\n    ".join(_bytes(np.ascontiguousarray(w[:, o], dtype="<f4").tobytes()) for o in range(n_out))
            rows.append(f"  {{n_in = {n_in}, n_out = {n_out}, fmt = \"<{'f' * n_in}\",\n   w = {{{packed}}},\n"
                        f"   b = {_table(b)}}}")
        lines.append(f"NETS[{d}] = {{\n" + ",\n".join(rows) + "\n}")
    return "\n".join(lines)


def source(s: Scenario, nets: dict[int, list], margin: float, note: str) -> str:
    pkg = resources.files("export.targets")
    body = pkg.joinpath("templates/modn_policy.lua").read_text(encoding="utf-8")
    glue = pkg.joinpath("templates/ardupilot_glue.lua").read_text(encoding="utf-8")
    shapes = [w.shape for w, _ in next(iter(nets.values()))]
    subs = {"@@DRONE@@": str(min(nets)), "@@CELL_M@@": _num(s.cell_size_m), "@@ALT_M@@": _num(s.altitude_m),
            "@@STEP_MS@@": str(int(round(s.step_seconds * 1000))), "@@UNITS_PER_J@@": _num(1.0 / s.joules_per_unit),
            "@@B_UNITS@@": _num(s.battery), "@@ROWS_PER_TICK@@": str(rows_per_tick(shapes)),
            "@@STALE_MS@@": str(int(round(3 * s.step_seconds * 1000)))}
    for k, v in subs.items():
        glue = glue.replace(k, v)
    return (body.replace("@@FILE@@", LUA).replace("@@NOTE@@", note)
            .replace("@@DATA@@", data_chunk(s, nets, margin)).replace("@@GLUE@@", glue))


#: the encoder segments templates/modn_policy.lua's M.encode implements (mission.encoder.SEGMENTS, by
#: name and action encoding): a scenario with any other is refused rather than encoded wrongly
LUA_SEGMENTS = ("task_cells", "drone_cells", "last_actions/scaled", "last_actions/onehot", "remaining", "battery", "reach")


def check_segments(s: Scenario) -> None:
    from mission.encoder import layout
    from mission.errors import InputError

    from .c_gen import segment_key

    for seg in layout(s):
        if segment_key(s, seg["name"]) not in LUA_SEGMENTS:
            raise InputError(f"the Lua target has no encoder for segment {segment_key(s, seg['name'])!r} of "
                             "mission/encoder.py; add it to templates/modn_policy.lua and lua_gen.LUA_SEGMENTS")


def generate_lua(s: Scenario, rt, drones, margin: float, note: str, stage, seed: int, n_states: int) -> dict:
    from mission.errors import InputError

    from .lua_parity import lua_parity
    from .states import sample_world_states

    check_segments(s)
    nets = {d: rt.layers(d) for d in drones}
    (stage / LUA).write_text(source(s, nets, margin, note), encoding="utf-8")
    parity = lua_parity(s, rt, stage / LUA, drones, sample_world_states(s, n_states, seed), margin)
    if not parity["passed"]:
        failed = [k for k, ok in parity["checks"].items() if not ok]
        raise InputError(f"the Lua target fails its parity gate ({'; '.join(failed)}); nothing written")
    return {"files": [LUA], "drones": list(drones), "shield_margin": margin, "seed": seed,
            "rows_per_tick": rows_per_tick([w.shape for w, _ in next(iter(nets.values()))]),
            "parity": parity}
