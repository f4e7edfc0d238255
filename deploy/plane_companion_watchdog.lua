--[[
  Companion computer watchdog for ArduPlane (fixedwing-avoid, deploy/).

  The companion steers the aircraft in GUIDED with MAV_CMD_GUIDED_CHANGE_HEADING (43002),
  which Plane holds for ever, or with SET_ATTITUDE_TARGET, after which Plane loiters in
  GUIDED. Plane's GCS failsafe counts only the ground station's heartbeats, so if the
  companion dies (crash, power, cable) nothing takes the aircraft out of GUIDED. This script
  does: in GUIDED, once the companion's HEARTBEAT has been seen, CWD_TIMEOUT seconds without
  one change the mode to CWD_MODE (AUTO: the mission resumes, as the companion itself hands
  back; or RTL).

  A Plane port of the rule of ArduPilot's libraries/AP_Scripting/applets/companion_watchdog.lua
  (Copter only): the same five CWD_ parameters in the same table (key 109, so an existing
  CWD_ set-up keeps its meaning), Plane's mode numbers (GUIDED 15, AUTO 10, RTL 11) and a
  Plane check of the firmware. Install: docs/deploy.md "The companion watchdog on the
  autopilot". The SITL runs the same rule (sitl/mavsim/companion_watchdog.py).

  Needs the MAVLink module of ArduPilot's scripting library on the SD card:
  APM/scripts/modules/MAVLink/mavlink_msgs.lua and mavlink_msg_HEARTBEAT.lua.
--]]

local mavlink_msgs = require("MAVLink/mavlink_msgs")

local TABLE_KEY = 109
local PREFIX = "CWD_"
local PERIOD_MS = 100
local ERROR_PERIOD_MS = 1000

local PLANE_BUILD = 3          -- FWVersion:type(): APM_BUILD_ArduPlane
local PLANE_GUIDED = 15
local SEVERITY_CRITICAL, SEVERITY_ERROR, SEVERITY_INFO = 2, 3, 6
local HEARTBEAT = mavlink_msgs.get_msgid("HEARTBEAT")

assert(param:add_table(TABLE_KEY, PREFIX, 5), "CWD: could not add the parameter table")

local function new_param(index, name, default)
   assert(param:add_param(TABLE_KEY, index, name, default), "CWD: could not add " .. PREFIX .. name)
   return Parameter(PREFIX .. name)
end

--[[
  // @Param: CWD_ENABLE
  // @DisplayName: Companion watchdog enable
  // @Description: Leave GUIDED when the companion's HEARTBEAT stops
  // @Values: 0:Disabled,1:Enabled
  // @User: Standard
--]]
local CWD_ENABLE = new_param(1, "ENABLE", 1)

--[[
  // @Param: CWD_TIMEOUT
  // @DisplayName: Companion watchdog timeout
  // @Description: Seconds without a companion HEARTBEAT, armed in GUIDED, before the mode change
  // @Range: 1 30
  // @Units: s
  // @User: Standard
--]]
local CWD_TIMEOUT = new_param(2, "TIMEOUT", 3)

--[[
  // @Param: CWD_SYSID
  // @DisplayName: Companion system id
  // @Description: MAVLink system id of the companion; 0 matches any
  // @Range: 0 255
  // @User: Standard
--]]
local CWD_SYSID = new_param(3, "SYSID", 0)

--[[
  // @Param: CWD_COMPID
  // @DisplayName: Companion component id
  // @Description: MAVLink component id of the companion (191 MAV_COMP_ID_ONBOARD_COMPUTER); 0 matches any
  // @Range: 0 255
  // @User: Standard
--]]
local CWD_COMPID = new_param(4, "COMPID", 191)

--[[
  // @Param: CWD_MODE
  // @DisplayName: Companion watchdog mode
  // @Description: Plane mode entered when the companion's HEARTBEAT is lost
  // @Values: 10:Auto,11:RTL,12:Loiter
  // @User: Standard
--]]
local CWD_MODE = new_param(5, "MODE", 10)

mavlink:init(10, 1)  -- a receive queue of 10 messages, one message id
mavlink:register_rx_msgid(HEARTBEAT)

local state = {
   heard_ms = nil,     -- update time of the companion's latest HEARTBEAT
   present = false,    -- heard within the timeout
   in_guided = false,  -- armed and in GUIDED at the previous update
   watching = false,   -- the companion was present during this GUIDED stint
   acted = false,      -- CWD_MODE accepted during this stint
}

local function matches(id, wanted)
   return wanted == 0 or id == wanted
end

-- drain the queue; a HEARTBEAT from the companion stamps the update time
local function drain(now)
   for _ = 1, 10 do
      local raw = mavlink:receive_chan()
      if raw == nil then
         return
      end
      local header = mavlink_msgs.decode_header(raw)
      if header ~= nil and header.msgid == HEARTBEAT
         and matches(header.sysid, CWD_SYSID:get())
         and matches(header.compid, CWD_COMPID:get()) then
         state.heard_ms = now
      end
   end
end

local function step()
   local now = millis()
   drain(now)

   local timeout_ms = math.max(CWD_TIMEOUT:get(), 1) * 1000
   local present = state.heard_ms ~= nil and (now - state.heard_ms):toint() < timeout_ms
   if present and not state.present then
      gcs:send_text(SEVERITY_INFO, "CWD: companion heartbeat detected")
   end
   state.present = present

   if not (arming:is_armed() and vehicle:get_mode() == PLANE_GUIDED) then
      state.in_guided, state.watching, state.acted = false, false, false
      return
   end
   if not state.in_guided then
      -- a GUIDED stint starts: watched only if the companion is there, so GUIDED
      -- flown from a ground station alone is never changed
      state.in_guided, state.watching = true, present
   end
   if CWD_ENABLE:get() < 1 then
      return
   end
   if present then
      state.watching = true
   elseif state.watching and not state.acted then
      local mode = math.floor(CWD_MODE:get())
      state.acted = vehicle:set_mode(mode)
      local verdict = state.acted and "" or " refused"   -- refused: asked again next update
      gcs:send_text(SEVERITY_CRITICAL,
                    string.format("CWD: companion heartbeat lost, mode %d%s", mode, verdict))
   end
end

-- an error must be seen on the ground, and must not stop the watchdog
local function loop()
   local ok, err = pcall(step)
   if not ok then
      gcs:send_text(SEVERITY_ERROR, "CWD: internal error: " .. tostring(err))
      return loop, ERROR_PERIOD_MS
   end
   return loop, PERIOD_MS
end

if FWVersion:type() ~= PLANE_BUILD then
   gcs:send_text(SEVERITY_ERROR, "CWD: this port is for Plane")
   return
end

gcs:send_text(SEVERITY_INFO, "CWD: Plane companion watchdog loaded")
return loop()
