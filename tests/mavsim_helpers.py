"""Shared helpers for the mavsim tests: a fast-time vehicle and a pymavlink client on it."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mav

from sitl.mavsim.harness import MemoryClient, Sitl, SitlConfig

SYSID, COMPID = 1, 1


def make(config: SitlConfig | None = None) -> tuple[Sitl, MemoryClient]:
    sitl = Sitl(config or SitlConfig())
    client = sitl.connect()
    sitl.advance(1.0)
    return sitl, client


def ack(sitl: Sitl, client: MemoryClient, command: int) -> int | None:
    msg = client.wait(sitl, "COMMAND_ACK", 1.0, lambda m: m.command == command)
    return None if msg is None else msg.result


def command_int(sitl: Sitl, client: MemoryClient, command: int, p1: float = 0, p2: float = 0,
                p3: float = 0, p4: float = 0, x: int = 0, y: int = 0, z: float = 0,
                frame: int = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> int | None:
    client.mav.command_int_send(SYSID, COMPID, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
    return ack(sitl, client, command)


def command_long(sitl: Sitl, client: MemoryClient, command: int, *params: float) -> int | None:
    p = [*params, *([0.0] * (7 - len(params)))]
    client.mav.command_long_send(SYSID, COMPID, command, 0, *p)
    return ack(sitl, client, command)


def set_mode(sitl: Sitl, client: MemoryClient, mode: int) -> int | None:
    return command_long(sitl, client, mav.MAV_CMD_DO_SET_MODE,
                        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)


def heartbeat_mode(sitl: Sitl, client: MemoryClient) -> int:
    """custom_mode of the next HEARTBEAT (what a ground station would display)."""
    client.poll()  # drop what is already queued: only a heartbeat sent from now counts
    client.latest.pop("HEARTBEAT", None)
    msg = client.wait(sitl, "HEARTBEAT", 1.5)
    assert msg is not None
    return msg.custom_mode


def fresh(sitl: Sitl, client: MemoryClient, kind: str, timeout_s: float = 1.5,
          cond=None) -> mav.MAVLink_message | None:
    """The next ``kind`` message sent from now on (what is already queued is dropped)."""
    client.poll()
    return client.wait(sitl, kind, timeout_s, cond)


def course_error_deg(sitl: Sitl, target_deg: float) -> float:
    err = math.degrees(sitl.state.course_rad) - target_deg
    return abs((err + 180.0) % 360.0 - 180.0)


def distance_to(sitl: Sitl, lat_deg: float, lon_deg: float) -> float:
    n, e = sitl.vehicle.frame.to_ne(lat_deg, lon_deg)
    return math.hypot(n - sitl.state.north_m, e - sitl.state.east_m)
