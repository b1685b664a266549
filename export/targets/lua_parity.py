"""The Lua target's parity gate, run with Debian's ``lua5.3`` (docs/embedded.md, "Lua").

On the same raw world states as the C gate: the Lua encoder's vector equals
mission.encoder.encode's exactly, Q-values on numpy's vectors are within 1e-5 of the numpy
runtime with the same argmax where the top-two gap exceeds 1e-4, and ``decide`` equals the
onboard shielded action (either side of a near-tie). It also counts Lua VM instructions
with a count hook (what ArduPilot's SCR_VM_I_COUNT limits): per whole decision, and the
most in any one ``step(job, rows_per_tick)`` call, and the heap the loaded module holds.
"""
from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from export.parity import MAX_ABS_DQ, compare
from mission import Scenario
from mission.errors import InputError

from .lua_budget import VM_BUDGET, rows_per_tick
from .states import WorldStates, onboard_decisions

LUA_BIN = "lua5.3"

DRIVER = r"""
local M = dofile(arg[1])
local rows = tonumber(arg[3])
collectgarbage("collect")
local heap_kb = collectgarbage("count")
local K, T, S = M.N_DRONES, M.N_TASKS, M.OBS_SIZE
local out = io.open(arg[4], "w")
local function nums(line)
  local t = {}
  for v in line:gmatch("%S+") do t[#t + 1] = tonumber(v) end
  return t
end
local count = 0
local function hook() count = count + 1 end
local max_step, decide_insns, i = 0, {}, 0
for line in io.lines(arg[2]) do
  i = i + 1
  local v, p = nums(line), 0
  local function take() p = p + 1; return v[p] end
  local s = {task_xy = {}, remaining = {}, drone_xy = {}, last_action = {}, battery = {}}
  for j = 1, T do s.task_xy[j] = {take(), take()} end
  for j = 1, T do s.remaining[j] = take() end
  for k = 1, K do s.drone_xy[k] = {take(), take()} end
  for k = 1, K do s.last_action[k] = take() end
  for k = 1, K do s.battery[k] = take() end
  local obs = {}
  for j = 1, S do obs[j] = take() end
  local enc = M.encode(s)
  out:write("E")
  for j = 1, S do out:write(string.format(" %.17g", enc[j])) end
  out:write("\n")
  for d = 0, K - 1 do
    if M.loaded(d) then
      local q = M.q(d, obs)
      local a
      if i <= 20 then
        count = 0
        debug.sethook(hook, "", 1)
        a = M.decide(d, s)
        debug.sethook()
        decide_insns[#decide_insns + 1] = count
        local job = M.start(d, s)
        repeat
          count = 0
          debug.sethook(hook, "", 1)
          local r = M.step(job, rows)
          debug.sethook()
          if count > max_step then max_step = count end
        until r ~= nil
      else
        a = M.decide(d, s)
      end
      out:write(string.format("Q %d %d", d, a))
      for j = 1, 10 do out:write(string.format(" %.17g", q[j])) end
      out:write("\n")
    end
  end
end
table.sort(decide_insns)
out:write(string.format("I %d %d %d %.1f\n", decide_insns[(#decide_insns + 1) // 2], decide_insns[#decide_insns],
                        max_step, heap_kb))
out:close()
"""


def find_lua() -> str:
    path = shutil.which(LUA_BIN)
    if path is None:
        raise InputError(f"{LUA_BIN} not found: the Lua target's parity gate runs the applet with Debian's lua5.3 "
                         "(apt-get install -y lua5.3)")
    return path


def run_lua(lua_file: Path, s: Scenario, states: WorldStates, obs: np.ndarray, rows: int, timeout_s: float = 600) -> dict:
    with tempfile.TemporaryDirectory(prefix="modn-lua-") as tmp:
        tmp = Path(tmp)
        lines = []
        for i in range(len(states)):
            t, p, la, r, b = states.one(i)
            parts = [*map(str, np.ravel(t)), *map(str, r), *map(str, np.ravel(p)), *map(str, la),
                     *(repr(float(v)) for v in b), *(repr(float(v)) for v in obs[i])]
            lines.append(" ".join(parts))
        (tmp / "states.txt").write_text("\n".join(lines) + "\n")
        (tmp / "driver.lua").write_text(DRIVER)
        p = subprocess.run([find_lua(), str(tmp / "driver.lua"), str(lua_file), str(tmp / "states.txt"), str(rows),
                            str(tmp / "out.txt")], capture_output=True, text=True, timeout=timeout_s)
        if p.returncode != 0:
            raise RuntimeError(f"lua5.3 failed on {lua_file.name}: {p.stderr.strip()[-1000:]}")
        text = (tmp / "out.txt").read_text().splitlines()
    enc, q, act, insns = [], [], [], None
    for line in text:
        f = line.split()
        if f[0] == "E":
            enc.append([float(v) for v in f[1:]])
        elif f[0] == "Q":
            act.append(int(f[2]))
            q.append([float(v) for v in f[3:]])
        elif f[0] == "I":
            insns = {"decision_median": int(f[1]), "decision_max": int(f[2]), "max_per_step_call": int(f[3]),
                     "module_heap_kb": float(f[4])}
    n = len(states)
    return {"obs": np.array(enc), "q": np.array(q).reshape(n, -1, 10), "decide": np.array(act).reshape(n, -1),
            "vm_instructions": insns}


def lua_parity(s: Scenario, rt, lua_file: Path, drones, states: WorldStates, margin: float) -> dict:

    obs = states.obs(s)
    rows = rows_per_tick([w.shape for w, _ in rt.layers(drones[0])])
    got = run_lua(Path(lua_file), s, states, obs, rows)
    q_ref, executed, alternative = onboard_decisions(s, rt, states, drones, margin)
    cmp = compare(q_ref, got["q"])  # the same comparison as every other artifact's (export/parity.py)
    decide_ok = (got["decide"] == executed) | (got["decide"] == alternative)
    vm = got["vm_instructions"]
    report = {"states": len(states), "drones": list(drones),
              "encoder_max_abs_diff": float(np.abs(got["obs"] - obs.astype(np.float64)).max()),
              "max_abs_dq": cmp["max_abs_dq"], "argmax_checked": cmp["argmax_checked"],
              "argmax_mismatch": cmp["argmax_mismatch"],
              "whole_decision_in_one_call": rows >= sum(w.shape[1] for w, _ in rt.layers(drones[0])),
              "decide_equal_onboard": int((got["decide"] == executed).sum()),
              "decide_mismatch": int((~decide_ok).sum()),
              "vm_instructions": vm, "rows_per_tick": rows, "vm_budget": VM_BUDGET}
    report["checks"] = {"encoder exact": report["encoder_max_abs_diff"] == 0.0,
                        f"max |dQ| <= {MAX_ABS_DQ:g} x max(1, |Q|), the same argmax where the top-two gap > 1e-4 x the same": cmp["passed"],
                        "decide = onboard shielded action": report["decide_mismatch"] == 0,
                        f"every step() call under {VM_BUDGET} VM instructions": vm["max_per_step_call"] < VM_BUDGET}
    if report["whole_decision_in_one_call"]:
        report["checks"][f"the whole decision in one call, under {VM_BUDGET} VM instructions"] = \
            vm["decision_max"] < VM_BUDGET
    report["passed"] = all(report["checks"].values())
    return report
