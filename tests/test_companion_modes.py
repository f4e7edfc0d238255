"""The mode-change state machine (docs/companion.md "Mode changes").

Seen on tier 3: a 3.5 s dropout right after the switch to GUIDED, or one spoofed DENIED
ACK, left the companion in MONITOR for good with the autopilot in GUIDED; the GCS
selecting AUTO mid-avoidance was fought 1.08 s later; one spoofed AUTO heartbeat, 0.3 s.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from tests.companion_helpers import (
    AUTO,
    GUIDED,
    engaging,
    fly,
    heartbeat,
    msg,
)


def test_a_lost_guided_ack_with_the_autopilot_in_guided_steers(monkeypatch):
    _threat, ap, core, t = engaging(monkeypatch)
    ap.lose_acks_until = t + 3.5  # the link drops right after the switch
    t = fly(ap, core, t, t + 6.0)
    assert ap.mode == GUIDED
    assert core.phase.value == "engaged" and core.steering.sent > 0


def test_a_spoofed_denied_ack_does_not_strand_the_autopilot_in_guided(monkeypatch):
    threat, ap, core, t = engaging(monkeypatch)

    def spoof(out):
        replies = real(out)
        if any(m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_DO_SET_MODE
               for m in out):  # a DENIED from the autopilot's ids arrives first
            replies.insert(0, msg(mav.MAVLink_command_ack_message(
                mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_DENIED, 0, 0, 1, 191)))
        return replies

    real, ap.answer = ap.answer, spoof
    t = fly(ap, core, t, t + 3.0)
    assert ap.mode == GUIDED and core.phase.value == "engaged"
    threat.on = False
    fly(ap, core, t, t + 8.0)
    assert ap.mode == AUTO and core.phase.value == "monitor"


def test_refused_guided_retries_a_bounded_number_of_times_then_returns_to_auto(monkeypatch):
    _threat, ap, core, t = engaging(monkeypatch)
    ap.deny_modes = 100
    t = fly(ap, core, t, t + 30.0)
    guided_requests = [m for _, m in ap.set_modes if m == GUIDED]
    assert 2 <= len(guided_requests) <= 4
    assert ap.set_modes[-1][1] == AUTO
    assert core.phase.value in ("monitor", "handing_back")
    assert core.health(t)["engage_give_ups"] == 1


def test_the_gcs_selecting_auto_mid_avoidance_ends_the_encounter(monkeypatch):
    threat, ap, core, t = engaging(monkeypatch)
    t = fly(ap, core, t, t + 2.0)
    assert core.phase.value == "engaged"
    ap.mode = AUTO  # the GCS switches the autopilot to AUTO
    t = fly(ap, core, t, t + 10.0)
    assert ap.mode == AUTO and core.phase.value == "monitor"
    assert [m for tm, m in ap.set_modes if m == GUIDED and tm > 5.0] == []
    assert core.counts["overridden"] == 1
    threat.on = False  # the threat goes ...
    t = fly(ap, core, t, t + 5.0)
    threat.on = True  # ... and a new encounter may engage again
    fly(ap, core, t, t + 3.0)
    assert ap.mode == GUIDED


def test_one_spoofed_auto_heartbeat_neither_ends_nor_fights(monkeypatch):
    _threat, ap, core, t = engaging(monkeypatch)
    t = fly(ap, core, t, t + 2.0)
    assert core.phase.value == "engaged"
    spoofed = [False]

    def extra(tt):
        if not spoofed[0] and round(tt * 10) % 10 == 5:
            spoofed[0] = True
            return [heartbeat(AUTO)]
        return []

    t = fly(ap, core, t, t + 5.0, extra=extra)
    assert spoofed[0]
    assert core.phase.value == "engaged" and ap.mode == GUIDED
    assert len([m for _, m in ap.set_modes if m == GUIDED]) == 1


def test_a_pilot_mode_while_engaging_ends_the_encounter(monkeypatch):
    _threat, ap, core, t = engaging(monkeypatch)
    ap.deny_modes = 1  # the switch is refused ...
    t = fly(ap, core, t, t + 0.5)
    ap.mode = mav.PLANE_MODE_FLY_BY_WIRE_A  # ... and the pilot takes FBWA
    t = fly(ap, core, t, t + 10.0)
    assert ap.mode == mav.PLANE_MODE_FLY_BY_WIRE_A and core.phase.value == "monitor"


def test_guided_seen_long_after_our_request_is_the_pilots(monkeypatch):
    threat, ap, core, t = engaging(monkeypatch)
    threat.on = False
    ap.mode = GUIDED  # a GCS "fly to here" without any request from the companion
    fly(ap, core, t, t + 5.0)
    assert core.phase.value == "monitor" and ap.set_modes == []


def test_an_accepted_hand_back_that_did_not_happen_is_sent_again(monkeypatch):
    """COMMAND_ACK names the command, not the mode: an ACCEPTED may not be our AUTO's."""
    threat, ap, core, t = engaging(monkeypatch)
    t = fly(ap, core, t, t + 2.0)
    assert core.phase.value == "engaged"
    real, skipped = ap._set_mode, []

    def lossy(mode):
        replies = real(mode)
        if mode == AUTO and not skipped:  # acknowledged, but the autopilot stays in GUIDED
            skipped.append(1)
            ap.mode = GUIDED
        return replies

    ap._set_mode = lossy
    threat.on = False
    t = fly(ap, core, t, t + 10.0)
    assert skipped and ap.mode == AUTO and core.phase.value == "monitor"
    assert core.counts["hand_back_repeats"] == 1



def test_a_stop_while_engaged_hands_back_to_the_mission_and_says_so(monkeypatch):
    """``systemctl stop`` mid-avoidance: without this the autopilot stayed in GUIDED until
    its companion watchdog fired (CWD_TIMEOUT, 3 s)."""
    _threat, ap, core, t = engaging(monkeypatch)
    t = fly(ap, core, t, t + 2.0)
    assert ap.mode == GUIDED and core.phase.value == "engaged"
    out = core.shutdown(t)
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert len(texts) == 1 and texts[0].endswith("companion stopping: hand-back")
    ap.answer(out)
    assert ap.mode == AUTO
    assert core.counts["hand_backs"] == 1


def test_a_stop_while_monitoring_changes_no_mode(monkeypatch):
    _threat, ap, core, t = engaging(monkeypatch)
    _threat.on = False
    t = fly(ap, core, t, t + 1.0)
    assert core.phase.value == "monitor"
    assert core.shutdown(t) == []
