"""The Lua 5.3 target: the policy module against numpy + the shield, and the ArduPilot glue
run under lua5.3 against fake ArduPilot bindings fed real MAVLink 2 frames."""
from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from export.bundle_writer import export_untrained
from export.targets.build import export_target
from export.targets.lua_budget import VM_BUDGET
from export.targets.states import WorldStates, onboard_decisions
from mission import presets
from mission.geo import cell_to_ned
from onboard.runtime import load_bundle

LUA = shutil.which("lua5.3")
pytestmark = pytest.mark.skipif(LUA is None, reason="lua5.3 not installed: apt-get install -y lua5.3")


@pytest.fixture(scope="module")
def applet(tmp_path_factory):
    root = tmp_path_factory.mktemp("lua")
    export_untrained(presets.get("paper-fixed"), root / "b", parity_states=300)
    m = export_target(root / "b", root / "lua", "lua", drone=0, parity_states=200)
    return root / "lua", m


def test_lua_gate_passed_and_every_call_fits_the_budget(applet):
    _, m = applet
    par = m["targets"]["lua"]["parity"]
    assert par["passed"] and par["encoder_max_abs_diff"] == 0.0 and par["max_abs_dq"] <= 1e-5
    assert par["decide_mismatch"] == 0 and par["states"] == 200
    vm = par["vm_instructions"]
    assert vm["decision_median"] > VM_BUDGET  # a whole decision would not fit one call ...
    assert vm["max_per_step_call"] < VM_BUDGET  # ... its steps do
    assert "modn_policy.lua" in m["files"]


def _lua_bytes(b: bytes) -> str:
    return '"' + "".join(f"\\{c}" for c in b) + '"'


HARNESS = r"""
local now, queue, targets, acts, texts = 0, {}, {}, {}, {}
function millis() return {toint = function() return now end} end
function Vector3f()
  local v = {c = {0, 0, 0}}
  function v:x(a) if a then self.c[1] = a else return self.c[1] end end
  function v:y(a) if a then self.c[2] = a else return self.c[2] end end
  function v:z(a) if a then self.c[3] = a else return self.c[3] end end
  return v
end
ahrs = {get_relative_position_NED_home = function() local v = Vector3f(); v:x(OWN_N); v:y(OWN_E); return v end}
battery = {consumed_wh = function() return OWN_WH end}
vehicle = {get_mode = function() return 4 end,
           set_target_pos_NED = function(_, t) targets[#targets + 1] = {t:x(), t:y(), t:z()}; return true end}
arming = {is_armed = function() return true end}
camera = {take_picture = function() end}
gcs = {send_text = function(_, _, s) texts[#texts + 1] = s end, send_named_float = function(_, _, v) acts[#acts + 1] = v end}
mavlink = {init = function() end, register_rx_msgid = function() end,
           receive_chan = function() return table.remove(queue, 1) end}
@@SETUP@@
local update, interval = dofile(arg[1])
local count, worst = 0, 0
local function hook() count = count + 1 end
for _ = 1, 200 do
  now = now + interval
  count = 0
  debug.sethook(hook, "", 1)
  update, interval = update()
  debug.sethook()
  if count > worst then worst = count end
  if #targets > 0 then break end
end
local t = targets[1] or {0 / 0, 0 / 0, 0 / 0}
print(string.format("%.6f %.6f %.6f %d %d %s", t[1], t[2], t[3], acts[1] or -1, worst, texts[#texts] or ""))
"""


def test_glue_rebuilds_the_state_from_mavlink_and_flies_the_decision(applet, tmp_path):
    from pymavlink.dialects.v20 import common as mavlink2

    out, _ = applet
    rt = load_bundle(out)
    s = rt.scenario
    K, N = s.n_drones, s.grid_size
    cells = np.array([[0, 4], [2, 2], [4, 1], [4, 4]])
    hj = np.array([40, 950, 300, 10])  # energy consumed, hectojoules
    task_cells = [c[0] * N + c[1] for c in zip(*np.divmod(np.array(s.task_cells), N))]
    remaining = np.array([3, 0, 5, 1])
    frames = []
    for k in range(1, K):  # the peers, as their autopilots broadcast
        mav = mavlink2.MAVLink(None, srcSystem=k + 1, srcComponent=1)
        north, east = cell_to_ned(s, cells[k, 0], cells[k, 1])
        frames.append(mav.local_position_ned_encode(1000, float(north), float(east), -s.altitude_m, 0, 0, 0).pack(mav))
        frames.append(mav.battery_status_encode(0, 0, 0, 2500, [15000] + [65535] * 9, 100, 0, int(hj[k]), 80).pack(mav))
    board = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    frames.append(board.named_value_int_encode(1000, b"TASKS", s.n_tasks).pack(board))
    for j in range(s.n_tasks):
        frames.append(board.named_value_int_encode(1000, f"T{j}_CELL".encode(), task_cells[j]).pack(board))
        frames.append(board.named_value_int_encode(1000, f"T{j}_REM".encode(), int(remaining[j])).pack(board))
    own_n, own_e = cell_to_ned(s, cells[0, 0], cells[0, 1])
    own_wh = float(hj[0] * 100 / 3600.0)
    setup = (f"OWN_N, OWN_E, OWN_WH = {float(own_n)!r}, {float(own_e)!r}, {own_wh!r}\n" +
             "\n".join(f"queue[#queue + 1] = {_lua_bytes(f)}" for f in frames))
    (tmp_path / "h.lua").write_text(HARNESS.replace("@@SETUP@@", setup))
    p = subprocess.run([LUA, str(tmp_path / "h.lua"), str(out / "modn_policy.lua")], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    north, east, down, act, worst, _ = p.stdout.split(maxsplit=5)

    tx, ty = np.divmod(np.array(task_cells), N)
    battery = s.battery - hj * 100.0 / s.joules_per_unit
    states = WorldStates(np.stack([tx, ty], -1)[None], remaining[None], cells[None], np.full((1, K), 8), battery[None])
    _, executed, alternative = onboard_decisions(s, rt, states, (0,))
    assert int(act) in (executed[0, 0], alternative[0, 0])
    from mission.grid import DISPLACEMENT

    nxt = np.clip(cells[0] + DISPLACEMENT[int(act)], 0, N - 1)
    want_n, want_e = cell_to_ned(s, nxt[0], nxt[1])
    assert (float(north), float(east), float(down)) == pytest.approx((want_n, want_e, -s.altitude_m))
    assert int(worst) < VM_BUDGET


def test_glue_holds_while_the_fleet_is_unheard(applet, tmp_path):
    out, _ = applet
    (tmp_path / "h.lua").write_text(HARNESS.replace("@@SETUP@@", "OWN_N, OWN_E, OWN_WH = 0.0, 0.0, 0.0"))
    p = subprocess.run([LUA, str(tmp_path / "h.lua"), str(out / "modn_policy.lua")], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[0].lstrip("-") == "nan" and "hold: task board incomplete" in p.stdout
