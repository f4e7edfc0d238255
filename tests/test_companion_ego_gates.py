"""Plausibility gates on the autopilot's ego state (docs/companion.md "Ego plausibility").

Seen on tier 3: positions at lat ±90°/lon ±214° for 3 s mid-avoidance gave a 335° course
at full lateral acceleration; a position spoofed 150 m west cut the avoidance short; an
out-of-range HOME_POSITION logged a traceback per message.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.core import CompanionCore
from companion.link.ego import EgoTracker
from tests.companion_helpers import (
    CFG,
    LAT0,
    LON0,
    M_PER_DEG_LAT,
    ArduPilotLike,
    engaging,
    fly,
    items,
    msg,
)


def _gpi(ms: int, lat: int, lon: int, vn_cm: int = 1200, ve_cm: int = 0):
    return msg(mav.MAVLink_global_position_int_message(ms, lat, lon, 50_000, 50_000,
                                                       vn_cm, ve_cm, 0, 0))


def _home(lat: int = LAT0, lon: int = LON0):
    return msg(mav.MAVLink_home_position_message(lat, lon, 0, 0, 0, 0, [1, 0, 0, 0],
                                                 0, 0, 0, 0))


def _tracker() -> EgoTracker:
    ego = EgoTracker(1.0, max_speed_mps=36.0)
    ego.on_message(_home(), 0.0)
    return ego


def test_out_of_range_home_and_position_are_counted_not_raised():
    ego = EgoTracker(1.0, max_speed_mps=36.0)
    ego.on_message(_home(lat=950_000_000), 0.0)
    ego.on_message(_home(lon=2_140_000_000), 0.0)
    assert ego.frame is None and ego.rejected == {"lat_lon_range": 2}
    ego.on_message(_home(), 0.1)
    ego.on_message(_gpi(100, LAT0, 2_140_000_000), 0.1)
    assert ego.rejected == {"lat_lon_range": 3} and ego.ego(0.1) is None


def test_a_spoofed_home_before_the_real_one_is_dropped_not_latched():
    """Found by benchmarks/fuzz_mavlink.py: a random HOME_POSITION from the autopilot's ids
    arrived first, became the origin, and every real fix was then "far from home"."""
    ego = EgoTracker(1.0, max_speed_mps=36.0)
    ego.on_message(_home(lat=-230_093_496, lon=1_201_916_917), 0.0)  # the fuzz's example
    ego.on_message(_gpi(100, LAT0, LON0), 0.1)
    assert ego.frame is None and ego.rejected == {"home_far_from_position": 1}
    ego.on_message(_home(), 0.2)  # the real one, at the next HOME request
    assert ego.frame is not None and ego.frame.lat0_deg == LAT0 / 1e7
    assert ego.ego(0.2) is not None  # the pending fix is used at once


def test_a_home_waits_for_a_position_that_agrees_with_it():
    ego = EgoTracker(1.0, max_speed_mps=36.0)
    ego.on_message(_home(), 0.0)
    assert ego.frame is None  # no position yet to check it against
    ego.on_message(_gpi(100, LAT0 + 1000, LON0), 0.1)  # 11 m north of home
    assert ego.frame is not None and ego.rejected == {} and ego.ego(0.1) is not None


def test_a_single_150_m_jump_is_rejected():
    ego = _tracker()
    for i in range(10):
        lat = LAT0 + round(1.2 * i / M_PER_DEG_LAT * 1e7)
        ego.on_message(_gpi(100 * i, lat, LON0), 0.1 * i)
    west = LON0 - round(150.0 / (M_PER_DEG_LAT * np.cos(np.radians(LAT0 * 1e-7))) * 1e7)
    ego.on_message(_gpi(1000, LAT0 + round(12.0 / M_PER_DEG_LAT * 1e7), west), 1.0)
    assert ego.rejected == {"jump": 1}
    assert abs(float(ego.ego(1.0).pos[0, 0])) < 1.0  # still on the line x = 0


def test_an_implausible_speed_is_rejected():
    ego = _tracker()
    ego.on_message(_gpi(0, LAT0, LON0, vn_cm=10_000), 0.0)  # 100 m/s > 36 m/s
    assert ego.rejected == {"speed": 1} and ego.ego(0.0) is None


def test_time_boot_ms_backwards_is_a_reboot_and_a_small_step_back_is_dropped():
    ego = _tracker()
    ego.on_message(_gpi(60_000, LAT0, LON0), 0.0)
    ego.on_message(_gpi(60_000, LAT0, LON0), 0.05)  # the same fix time again: kept
    ego.on_message(_gpi(59_950, LAT0, LON0), 0.1)  # reordered by 50 ms: stale
    assert ego.rejected == {"out_of_order": 1} and ego.reboots == 0
    ego.on_message(_gpi(200, LAT0, LON0), 0.2)  # the clock restarted
    assert ego.reboots == 1 and ego.ego(0.2) is not None


def test_garbage_positions_mid_avoidance_never_steer_and_raise_the_failsafe(monkeypatch):
    threat, ap, core, t = engaging(monkeypatch)
    t = fly(ap, core, t, 5.0)
    assert core.phase.value == "engaged"
    n_egos = len(threat.egos)
    real = ap.position
    flip = [0]

    def garbage(t):
        flip[0] += 1
        return ((900_000_000, 2_140_000_000) if flip[0] % 2 else (-900_000_000, -2_140_000_000))

    ap.position = garbage
    t_spoof = t
    t = fly(ap, core, t, t + 3.0)
    for pos in threat.egos[n_egos:]:  # every position the guidance was given stays sane
        assert np.hypot(*pos) < 200.0
    health = core.health(t)
    assert health["ego_rejected"]["lat_lon_range"] >= 25
    assert core.counts["failsafe_hand_backs"] == 1
    assert core.phase.value in ("handing_back", "monitor")
    assert any(m == mav.PLANE_MODE_AUTO and tm > t_spoof for tm, m in ap.set_modes)
    ap.position = real
    fly(ap, core, t, t + 10.0)
    assert "ego implausible" not in core.health(t + 10.0)["failsafe"]


def test_a_gate_that_keeps_rejecting_is_the_ego_implausible_failsafe():
    ap = ArduPilotLike(items((300.0, 600.0)))
    core = CompanionCore(CFG)
    t = fly(ap, core, 0.0, 3.0)
    ap.position = lambda t: (900_000_000, 2_140_000_000)
    t = fly(ap, core, t, t + 2.0)
    assert "ego implausible" in core.health(t)["failsafe"]


@given(st.lists(st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1),
                          st.integers(-2**15, 2**15 - 1), st.integers(-2**15, 2**15 - 1),
                          st.integers(0, 2**32 - 1)), max_size=30))
def test_no_message_raises_and_the_ego_is_always_sane(fixes):
    """Whatever GLOBAL_POSITION_INT arrives, the ego is None or finite, near home, in bounds."""
    ego = _tracker()
    for i, (lat, lon, vn, ve, ms) in enumerate(fixes):
        t = 0.1 * i
        ego.on_message(_gpi(ms, lat, lon, vn, ve), t)
        e = ego.ego(t)
        if e is not None:
            assert np.isfinite(e.pos).all() and np.isfinite(e.heading).all()
            assert float(e.speed[0]) <= 36.0
            assert np.hypot(*e.pos[0]) <= 100_000.0 + 36.0 * 1.0
