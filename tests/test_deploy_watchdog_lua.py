"""The shipped applet deploy/plane_companion_watchdog.lua, run in Lua 5.3 (lupa, dev extra).

ArduPilot's scripting runs Lua 5.3 (libraries/AP_Scripting/lua/src/lua.h: 5.3.6). The
applet runs here against fakes of the scripting API it uses (``param``, ``Parameter``,
``mavlink``, ``millis`` as a wrapping uint32, ``vehicle``, ``arming``, ``gcs``,
``FWVersion`` and the MAVLink module's ``get_msgid``/``decode_header``), driven by its own
``return loop, 100`` schedule. The differential test holds it to the rule the SITL flies
(sitl/mavsim/companion_watchdog.py): the same events, the same mode changes and texts.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lupa import lua53

from sitl.flight.params import ArduPlaneParams
from sitl.mavsim.companion_watchdog import CompanionWatchdog
from sitl.mavsim.plane import AUTO, DENIED, GUIDED, LOITER, RTL, Home, PlaneVehicle

APPLET = Path(__file__).resolve().parents[1] / "deploy" / "plane_companion_watchdog.lua"
PLANE, COPTER = 3, 2
HEARTBEAT_ID = 0

FAKES = """
now_ms, mode, armed, fw_type = 0, 15, true, 3
texts, queue, refused, store, tables = {}, {}, {}, {}, {}
mavlink_init = nil
local U = {}
U.__index = U
U.__sub = function(a, b) return setmetatable({v = (a.v - b.v) % 4294967296}, U) end
function U:toint() return self.v end
function millis() return setmetatable({v = now_ms % 4294967296}, U) end
param = {}
function param:add_table(key, prefix, n) tables[key] = {prefix, n}; return true end
function param:add_param(key, index, name, default)
  local full = tables[key][1] .. name
  if store[full] == nil then store[full] = default end
  return index >= 1 and index <= tables[key][2]
end
function Parameter(name)
  assert(store[name] ~= nil, "no parameter " .. name)
  return {get = function(self) return store[name] end}
end
mavlink = {}
function mavlink:init(depth, ids) mavlink_init = {depth, ids} end
function mavlink:register_rx_msgid(id) assert(id == 0); return true end
function mavlink:receive_chan()
  if #queue == 0 then return nil end
  return table.remove(queue, 1), 1, millis()
end
vehicle = {}
function vehicle:get_mode() return mode end
function vehicle:set_mode(m)
  if refused[m] then return false end
  mode = m
  return true
end
arming = {}
function arming:is_armed() return armed end
gcs = {}
function gcs:send_text(severity, text) texts[#texts + 1] = {severity, text} end
FWVersion = {}
function FWVersion:type() return fw_type end
package.preload["MAVLink/mavlink_msgs"] = function()
  return {
    get_msgid = function(name) assert(name == "HEARTBEAT"); return 0 end,
    decode_header = function(raw) return {msgid = raw[1], sysid = raw[2], compid = raw[3]} end,
  }
end
function beat(msgid, sysid, compid) queue[#queue + 1] = {msgid, sysid, compid} end
"""


class Applet:
    """The applet in a fresh Lua 5.3 state; ``run_until(ms)`` follows its own schedule."""

    def __init__(self, fw_type: int = PLANE, start_ms: int = 0, **params: float) -> None:
        self.lua = lua53.LuaRuntime(unpack_returned_tuples=True)
        self.lua.execute(FAKES)
        self.g = self.lua.globals()
        self.g.fw_type, self.g.now_ms = fw_type, start_ms
        for name, value in params.items():
            self.g.store[name] = value
        ret = self.lua.execute(APPLET.read_text(encoding="utf-8"))
        self.fn, self.delay = ret if isinstance(ret, tuple) else (None, None)

    def run_until(self, ms: int) -> None:
        while self.fn is not None and self.g.now_ms + self.delay <= ms:
            self.g.now_ms += self.delay
            self.fn, self.delay = self.fn()

    def texts(self) -> list[str]:
        return [t[2] for t in self.g.texts.values()]

    def beat(self, sysid: int = 1, compid: int = 191, msgid: int = HEARTBEAT_ID) -> None:
        self.g.beat(msgid, sysid, compid)


def test_the_applet_compiles_as_lua_5_3_and_5_4():
    source = APPLET.read_text(encoding="utf-8")
    assert callable(lua53.LuaRuntime().compile(source))
    from lupa import lua54
    assert callable(lua54.LuaRuntime().compile(source))
    with pytest.raises(lua53.LuaSyntaxError):
        lua53.LuaRuntime().compile(source.replace("end", "", 1))


def test_it_declares_the_five_cwd_parameters_with_the_plane_defaults():
    applet = Applet()
    store = dict(applet.g.store.items())
    assert store == {"CWD_ENABLE": 1, "CWD_TIMEOUT": 3, "CWD_SYSID": 0, "CWD_COMPID": 191,
                     "CWD_MODE": AUTO}
    assert list(applet.g.tables[109].values()) == ["CWD_", 5]
    assert list(applet.g.mavlink_init.values()) == [10, 1]
    assert applet.delay == 100 and applet.texts() == ["CWD: Plane companion watchdog loaded"]


def test_on_a_copter_it_says_so_and_does_not_run():
    applet = Applet(fw_type=COPTER)
    assert applet.fn is None and applet.texts() == ["CWD: this port is for Plane"]


@pytest.mark.parametrize("start_ms", [0, 2**32 - 1500])  # millis() wraps at 2^32 ms (49.7 days)
def test_silence_in_guided_leaves_for_auto_after_the_timeout(start_ms):
    applet = Applet(start_ms=start_ms, CWD_SYSID=1)
    for k in range(3):
        applet.beat()
        applet.run_until(start_ms + 1000 * (k + 1))
    applet.run_until(start_ms + 4900)  # last heard at +2100 ms: present until +5100
    assert applet.g.mode == GUIDED
    applet.run_until(start_ms + 5100)
    assert applet.g.mode == AUTO
    assert applet.texts()[1:] == ["CWD: companion heartbeat detected",
                                  f"CWD: companion heartbeat lost, mode {AUTO}"]


def test_a_script_error_is_reported_and_the_watchdog_retries_a_second_later():
    applet = Applet()
    applet.g.queue[1] = 42  # not a message: decode_header indexes a number, a Lua error
    applet.run_until(100)
    assert applet.delay == 1000 and "CWD: internal error" in applet.texts()[-1]
    applet.run_until(1100)
    assert applet.delay == 100


# ---------------------------------------------------------------- the applet == the SITL rule

# Sparse enough that silences of a second or more, and so mode changes, are common (about a
# third of the sequences trigger the watchdog at least once).
BEATS = [[]] * 40 + [[(1, 191)], [(1, 191)], [(255, 190)], [(2, 191)], [(1, 1)],
                     [(1, 191), (255, 190)]]
EVENT = st.tuples(
    st.sampled_from(BEATS),  # the HEARTBEATs arriving before this update
    st.sampled_from([None] * 60 + [GUIDED, GUIDED, AUTO, LOITER]),  # a pilot's mode change
    st.sampled_from([None] * 100 + ["arm", "disarm"]),
    st.sampled_from([None] * 100 + ["enable", "disable"]),
    st.sampled_from([None] * 60 + ["refuse", "accept"]),  # CWD_MODE refused or not
)


@settings(max_examples=60, deadline=None)
@given(events=st.lists(EVENT, min_size=20, max_size=250),
       timeout=st.sampled_from([1.0, 1.5, 2.0, 3.0]),
       sysid=st.sampled_from([0, 1]), cwd_mode=st.sampled_from([AUTO, RTL]))
def test_the_applet_and_the_sitl_rule_agree_event_for_event(events, timeout, sysid, cwd_mode):
    params = {"CWD_ENABLE": 1, "CWD_TIMEOUT": timeout, "CWD_SYSID": sysid,
              "CWD_COMPID": 191, "CWD_MODE": cwd_mode}
    applet = Applet(**params)
    vehicle = PlaneVehicle(home=Home(38.7, -9.1, 0.0), params=ArduPlaneParams(params),
                           mode=GUIDED)
    dog = CompanionWatchdog(vehicle)
    dog.update(0.0)  # the applet's first update runs as it loads, at 0 ms
    for k, (beats, pilot, arm, enable, refuse) in enumerate(events, start=1):
        for sysid_, compid in beats:
            applet.beat(sysid_, compid)
            dog.heard(sysid_, compid)
        if pilot is not None:  # a pilot's change is never refused (only the watchdog's is)
            refused, vehicle.refused_modes = vehicle.refused_modes, {}
            vehicle.set_mode(pilot)
            vehicle.refused_modes = refused
            applet.g.mode = pilot
        if arm is not None:
            vehicle.armed = applet.g.armed = arm == "arm"
        if enable is not None:
            value = 1.0 if enable == "enable" else 0.0
            vehicle.params.set("CWD_ENABLE", value)
            applet.g.store["CWD_ENABLE"] = value
        if refuse is not None:
            vehicle.refused_modes = {cwd_mode: DENIED} if refuse == "refuse" else {}
            applet.g.refused[cwd_mode] = refuse == "refuse"
        applet.run_until(100 * k)
        dog.update(0.1 * k)
        assert applet.g.mode == vehicle.mode, k
    assert applet.texts()[1:] == [text for _, text in dog.log]
