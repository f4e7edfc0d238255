"""The MAVLink parameter protocol, vehicle side, as ArduPilot answers it (GCS_Param.cpp).

It serves the one live ``ArduPlaneParams`` (``sitl.flight.params``), so a PARAM_SET from
MAVProxy or QGroundControl changes the flight at the next tick:

- PARAM_REQUEST_LIST: the banner STATUSTEXT first (``send_banner``: the firmware string),
  then every parameter as PARAM_VALUE with ``param_index`` 0.. and ``param_count``, a few per
  tick (``queued_param_send``: at most 5 per call on a link without flow control);
- PARAM_REQUEST_READ: by ``param_index`` unless it is -1, else by ``param_id``; the reply
  carries the request's ``param_index`` (so -1 for a read by name); an unknown name or
  index gets no answer (``param_io_timer`` returns);
- PARAM_SET: an unknown name gets no answer (``handle_param_set`` returns); a known one is
  stored and announced as PARAM_VALUE (index -1) on every channel
  (``GCS::send_parameter_value`` → ``send_to_active_channels``). A non-finite value is
  dropped unanswered and a value outside the emulator's safe range is clamped (emulator
  guards, not ArduPilot's: the answer shows the value really stored).

Values go out as floats in their MAV_PARAM_TYPE (REAL32, INT8, INT16), as ArduPilot casts
them (``cast_to_float``), not byte-wise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.flight.params import BY_NAME, NAMES, ArduPlaneParams, ParamError

if TYPE_CHECKING:
    from sitl.mavsim.links import Channel

PER_TICK = 5
FW_STRING = "ArduPlane V4.5.0 (00000000)"  # AP_FWVersion fw_string form; the SITL has no hash


def _name(raw: str | bytes) -> str:
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else raw
    return text.split("\x00", 1)[0]


class ParamServer:
    """Answers PARAM_* on any number of channels (one list download per channel)."""

    def __init__(self, params: ArduPlaneParams) -> None:
        self.params = params
        self._queued: dict[str, int] = {}  # channel name → next index of its list download

    def value(self, name: str, index: int) -> mav.MAVLink_param_value_message:
        """PARAM_VALUE; ``index`` -1 goes out as 65535 (the field is a uint16, as in C)."""
        return mav.MAVLink_param_value_message(name.encode(), self.params[name],
                                               BY_NAME[name].kind, len(NAMES), index & 0xFFFF)

    def handle(self, ch: Channel, msg: mav.MAVLink_message,
               channels: dict[str, Channel]) -> bool:
        """Process ``msg`` if it belongs to the parameter protocol; True if it did."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            ch.send(mav.MAVLink_statustext_message(mav.MAV_SEVERITY_INFO, FW_STRING.encode()))
            self._queued[ch.name] = 0
        elif kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index)
            if index != -1:
                if 0 <= index < len(NAMES):
                    ch.send(self.value(NAMES[index], index))
            else:
                name = _name(msg.param_id)
                if name in BY_NAME:
                    ch.send(self.value(name, -1))
        elif kind == "PARAM_SET":
            name = _name(msg.param_id)
            try:
                self.params.set(name, msg.param_value)
            except ParamError:
                return True  # unknown or non-finite: no answer
            out = self.value(name, -1)
            for each in channels.values():
                each.send(out)
        else:
            return False
        return True

    def poll(self, channels: dict[str, Channel]) -> None:
        """Stream the next few PARAM_VALUEs of every list download in progress."""
        for name, start in list(self._queued.items()):
            ch = channels[name]
            end = min(start + PER_TICK, len(NAMES))
            for index in range(start, end):
                ch.send(self.value(NAMES[index], index))
            if end >= len(NAMES):
                del self._queued[name]
            else:
                self._queued[name] = end
