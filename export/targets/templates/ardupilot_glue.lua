-- ---- ArduPilot glue (export/targets/templates/ardupilot_glue.lua; docs/embedded.md, "Lua") ----
-- Rebuilds the state the policy needs as onboard/world.py does, from what the fleet's
-- autopilots broadcast (docs/mavlink.md): every drone's LOCAL_POSITION_NED (the shared
-- frame: home = the base cell), BATTERY_STATUS energy_consumed (hJ) and the task board's
-- NAMED_VALUE_INT T{j}_CELL / T{j}_REM / TASKS. Its own drone's position and battery
-- come from ahrs and battery. Once per grid step, in GUIDED and armed, it decides and flies
-- the action: a move is a guided position target at the neighbour cell's centre; execute
-- holds the cell and triggers the camera. A decision is split over ticks of at most
-- ROWS_PER_TICK neurons so each call stays inside SCR_VM_I_COUNT (default 10000).
local DRONE = @@DRONE@@  -- the first drone in this file, unless the vehicle's system id names another
if param then  -- drone k flies as system id k + 1 (docs/mavlink.md)
  local sysid = param:get("SYSID_THISMAV") or param:get("MAV_SYSID")
  if sysid and M.loaded(math.floor(sysid) - 1) then DRONE = math.floor(sysid) - 1 end
end
local CELL_M, ALT_M, STEP_MS = @@CELL_M@@, @@ALT_M@@, @@STEP_MS@@
local UNITS_PER_J, B_UNITS = @@UNITS_PER_J@@, @@B_UNITS@@
local ROWS_PER_TICK, TICK_MS, STALE_MS = @@ROWS_PER_TICK@@, 20, @@STALE_MS@@
local GUIDED = 4
local N = M.GRID
local seen, board, last_action = {}, {cell = {}, rem = {}}, {}
local prev_xy, prev_rem, job, next_ms, own_last = nil, nil, nil, 0, 8
for k = 1, M.N_DRONES do seen[k] = {}; last_action[k] = 8 end

mavlink:init(16, 3)
mavlink:register_rx_msgid(32)
mavlink:register_rx_msgid(147)
mavlink:register_rx_msgid(252)

local function now_ms() return millis():toint() end

local function cell_of(north, east)  -- mission/geo.py ned_to_cell (nearest centre, clipped)
  local x = clamp(math.floor(east / CELL_M + (N - 1) + 0.5), 0, N - 1)
  local y = clamp(math.floor((N - 1) - north / CELL_M + 0.5), 0, N - 1)
  return x, y
end

-- one MAVLink 2 frame -> system id, message id, payload (zero-padded: MAVLink 2 drops trailing zeros)
local function frame(msg)
  if msg == nil or #msg < 12 or msg:byte(1) ~= 0xFD then return nil end
  return msg:byte(6), msg:byte(8) + msg:byte(9) * 256 + msg:byte(10) * 65536, msg:sub(11, 10 + msg:byte(2)) .. string.rep("\0", 64)
end

local function receive(t)
  for _ = 1, 16 do
    local msg = mavlink:receive_chan()
    if msg == nil then return end
    local sysid, msgid, p = frame(msg)
    local d = sysid and seen[sysid]  -- drone k flies as system id k + 1 = its Lua index
    if d and msgid == 32 then
      local _, north, east = sunpack("<Iff", p)
      d.north, d.east, d.pos_ms = north, east, t
    elseif d and msgid == 147 then
      local _, hj = sunpack("<ii", p)
      d.units, d.bat_ms = B_UNITS - hj * 100 * UNITS_PER_J, t
    elseif sysid and msgid == 252 then
      local _, value, name = sunpack("<Iic10", p)
      name = name:gsub("%z.*$", "")
      local j, field = name:match("^T(%d+)_(%u+)$")
      if j and field == "CELL" then board.cell[tonumber(j) + 1] = value
      elseif j and field == "REM" then board.rem[tonumber(j) + 1] = value
      elseif name == "TASKS" then board.count = value end
    end
  end
end

local function own(t)
  local p, wh = ahrs:get_relative_position_NED_home(), battery:consumed_wh(0)
  local d = seen[DRONE + 1]
  if p then d.north, d.east, d.pos_ms = p:x(), p:y(), t end
  if wh then d.units, d.bat_ms = B_UNITS - wh * 3600 * UNITS_PER_J, t end
end

-- the state, or nil and why not (stale or missing data: hold, never guess)
local function world(t)
  if board.count ~= M.N_TASKS then return nil, "task board incomplete" end
  local s = {task_xy = {}, remaining = {}, drone_xy = {}, last_action = {}, battery = {}}
  for j = 1, M.N_TASKS do
    local c, r = board.cell[j], board.rem[j]
    if c == nil or r == nil then return nil, "task board incomplete" end
    s.task_xy[j], s.remaining[j] = {c // N, c % N}, r
  end
  for k = 1, M.N_DRONES do
    local d = seen[k]
    if d.pos_ms == nil or d.bat_ms == nil or t - d.pos_ms > STALE_MS or t - d.bat_ms > STALE_MS then
      return nil, "drone " .. (k - 1) .. ": no fresh telemetry"
    end
    s.drone_xy[k] = {cell_of(d.north, d.east)}
    s.battery[k] = d.units
  end
  -- last actions as onboard/world.py infers them: the cell change, else execute on a task
  -- cell whose remaining fell, else hover; the own drone's is what it executed
  for k = 1, M.N_DRONES do
    local a = 8
    if prev_xy then
      local dx = clamp(s.drone_xy[k][1] - prev_xy[k][1], -1, 1)
      local dy = clamp(s.drone_xy[k][2] - prev_xy[k][2], -1, 1)
      a = MOVE_FOR[dx][dy]
      if a == 8 then
        for j = 1, M.N_TASKS do
          if s.task_xy[j][1] == s.drone_xy[k][1] and s.task_xy[j][2] == s.drone_xy[k][2] and
             s.remaining[j] < prev_rem[j] then a = 9 end
        end
      end
    end
    s.last_action[k] = a
  end
  s.last_action[DRONE + 1] = own_last
  return s
end

local function fly(s, a)
  local x, y = s.drone_xy[DRONE + 1][1], s.drone_xy[DRONE + 1][2]
  local nx, ny = clamp(x + DX[a], 0, N - 1), clamp(y + DY[a], 0, N - 1)
  local target = Vector3f()
  target:x((N - 1 - ny) * CELL_M)
  target:y((nx - (N - 1)) * CELL_M)
  target:z(-ALT_M)
  vehicle:set_target_pos_NED(target, false, 0, false, 0, false, false)
  if a == 9 and camera then camera:take_picture(0) end
  gcs:send_named_float("MODN_ACT", a)
end

function update()
  local t = now_ms()
  receive(t)
  own(t)
  if vehicle:get_mode() ~= GUIDED or not arming:is_armed() then
    job = nil
    return update, TICK_MS
  end
  if job == nil and t >= next_ms then
    local s, why = world(t)
    if s == nil then
      gcs:send_text(4, "modn: hold: " .. why)
      next_ms = t + STEP_MS
      return update, TICK_MS
    end
    job, next_ms = M.start(DRONE, s), t + STEP_MS
  end
  if job then
    local a = M.step(job, ROWS_PER_TICK)
    if a ~= nil then
      fly(job.state, a)
      prev_xy, prev_rem, own_last = job.state.drone_xy, job.state.remaining, a
      job = nil
    end
  end
  return update, TICK_MS
end

gcs:send_text(6, "modn policy applet: drone " .. DRONE .. ", " .. M.N_DRONES .. " drones")
return update, 1000
