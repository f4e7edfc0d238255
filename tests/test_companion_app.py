"""Tier 3 smoke: the asyncio app over real UDP against the real-time MAVLink SITL."""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
import time

import pytest

from companion.app import CompanionApp, MavlinkLink
from companion.config import parse_config
from companion.drivers.base import AsyncClosing
from companion.drivers.health import DriverHealth
from companion.measurement import Return
from sitl.inprocess import north_mission
from sitl.mavsim.harness import Sitl, SitlConfig


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class OpenSky(AsyncClosing):
    """A laser that sees nothing (no return every 20 ms), through the app's driver path."""

    def __init__(self) -> None:
        self.counters = DriverHealth()
        self.closed = False

    @property
    def health(self) -> dict[str, DriverHealth]:
        return {"lw20": self.counters}

    async def measurements(self):
        while True:
            await asyncio.sleep(0.02)
            t = time.monotonic()
            self.counters.mark_frame(t)
            yield Return("lw20", t, None, sigma_range_m=0.07)

    async def aclose(self) -> None:
        self.closed = True


@pytest.mark.slow
def test_app_links_up_downloads_the_mission_and_tracks_ego_over_udp(caplog):
    port = _free_port()
    cfg = parse_config({"mavlink": {"endpoint": f"udpin:127.0.0.1:{port}"},
                        "sensors": [{"id": "lw20", "kind": "laser"}]})
    sitl = Sitl(SitlConfig(mission=north_mission((300.0, 900.0))))
    sitl.add_udp("companion", f"udp:127.0.0.1:{port}")
    stop = threading.Event()
    flyer = threading.Thread(target=sitl.run_realtime, args=(stop.is_set, 2.0), daemon=True)
    sky = OpenSky()
    app = CompanionApp(cfg, drivers={"lw20": sky})
    link = MavlinkLink(cfg.mavlink.endpoint, 1, 191)

    async def main() -> dict:
        task = asyncio.create_task(app.run(link))
        await asyncio.sleep(4.0)
        health = app.health(asyncio.get_running_loop().time())
        app.stop()
        await task
        return health

    flyer.start()
    try:
        with caplog.at_level(logging.INFO, logger="companion"):
            health = asyncio.run(main())
    finally:
        stop.set()
        flyer.join(5.0)
        sitl.close()
    assert health["failsafe"] == []  # heartbeat, home, ego, mission path: all there
    assert health["mission_seq"] == 1 and health["phase"] == "monitor"
    assert health["ego_age_s"] < 0.5
    assert app.core.path is not None and app.core.path.seqs == (1, 2)
    assert link.sent > 5 and link.blocked == 0
    assert health["link"]["state"] == "open" and health["link"]["bad_frames"] == 0
    # our 10 Hz position request reached the autopilot (default is 5 Hz)
    assert health["acks_accepted"] >= 2
    assert health["drivers"]["lw20"]["lw20"]["frames"] > 50  # the contract's health line
    assert sky.closed  # stopping the app closed its driver
    # the heading loop's parameters were read from the autopilot, and logged once
    loop_lines = [r.getMessage() for r in caplog.records if "heading loop" in r.getMessage()]
    assert loop_lines == ["autopilot heading loop: GUIDED_P=5000, ROLL_LIMIT_DEG=45"], loop_lines
