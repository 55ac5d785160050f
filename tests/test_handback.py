"""The hand-back to the autopilot (companion.handback) and the autopilot estimate's health
(companion.autopilot_estimate): which modes are asked for in which order, what confirms one, what
refuses it, when a landing may disarm; when an estimate is stale, unhealthy, or reset."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from companion import autopilot as ap
from companion import handback as hb
from companion.autopilot_estimate import AutopilotEstimate
from eigenquad_core.link import mavlink

ACCEPTED, FAILED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_FAILED
LOITER_AUTO = ap.px4_mode(4, 3)


def test_hold_modes_in_order():
    assert hb.hold_modes(ap.ARDUPILOT) == [17, 9]  # BRAKE, then LAND
    assert hb.hold_modes(ap.PX4) == [LOITER_AUTO, ap.px4_mode(4, 6)]  # AUTO.LOITER, AUTO.LAND
    # LOITER follows the throttle: only when asked for and the stick is centred
    assert hb.hold_modes(ap.ARDUPILOT, loiter=True, throttle_ok=True) == [5, 17, 9]
    assert hb.hold_modes(ap.ARDUPILOT, loiter=True, throttle_ok=False) == [17, 9]
    # engaged from a mode that holds: back to it first; from one that does not: BRAKE
    assert hb.hold_modes(ap.ARDUPILOT, engaged_from=16, throttle_ok=True) == [16, 17, 9]
    assert hb.hold_modes(ap.ARDUPILOT, engaged_from=16, throttle_ok=False) == [17, 9]
    assert hb.hold_modes(ap.ARDUPILOT, engaged_from=0, throttle_ok=True) == [17, 9]  # STABILIZE
    assert hb.hold_modes(ap.ARDUPILOT, engaged_from=17) == [17, 9]  # each mode once
    assert hb.hold_modes(ap.PX4, engaged_from=ap.px4_mode(3)) == [LOITER_AUTO, ap.px4_mode(4, 6)]


@pytest.mark.parametrize("chan3,centred", [(1500, True), (1549, True), (1551, False),
                                           (1000, False), (0, False), (65535, False),
                                           (None, False)])
def test_throttle_centred_within_5_percent_of_travel(chan3, centred):
    assert hb.throttle_centred(chan3, 1000.0, 2000.0) is centred


def test_mode_names_and_set_mode_params():
    assert ap.mode_name(ap.PX4, LOITER_AUTO) == "AUTO.LOITER"
    assert ap.mode_name(ap.ARDUPILOT, 17) == "BRAKE"
    assert ap.set_mode_params(ap.PX4, LOITER_AUTO) == (1.0, 4.0, 3.0)
    assert ap.set_mode_params(ap.ARDUPILOT, 9) == (1.0, 9.0, 0.0)
    assert ap.same_mode(ap.PX4, LOITER_AUTO, LOITER_AUTO)
    assert not ap.same_mode(ap.PX4, LOITER_AUTO, ap.px4_mode(4, 6))
    assert ap.same_mode(ap.PX4, ap.px4_mode(6), ap.px4_mode(6) | 7 << 24)  # OFFBOARD: sub unused


def test_hold_confirmed_by_ack_and_heartbeat():
    back = hb.HandBack(ap.ARDUPILOT, [17, 9], "end")
    assert back.due(0.0) == (1.0, 17.0, 0.0)
    assert back.due(0.5) is None  # retried only after RETRY s
    back.heartbeat(4, True)  # still GUIDED
    back.ack(ACCEPTED, 0.01)
    assert back.state == hb.ASKING  # accepted, not yet shown
    back.heartbeat(4, True)  # a heartbeat sent before the switch
    assert back.state == hb.ASKING
    back.heartbeat(17, True)
    assert back.state == hb.HELD and back.done
    assert back.describe() == "handed back to BRAKE"


def test_refused_hold_goes_to_land_at_once():
    back = hb.HandBack(ap.ARDUPILOT, [17, 9], "end")
    back.due(0.0)
    back.ack(FAILED, 0.01)
    assert back.wanted == 9
    assert back.due(0.02) == (1.0, 9.0, 0.0)  # at once, not after RETRY
    back.ack(ACCEPTED, 0.03)
    back.heartbeat(9, True)
    assert back.state == hb.HELD
    assert "BRAKE refused (MAV_RESULT 4)" in back.describe()


def test_unanswered_mode_tried_then_next_then_failed():
    back = hb.HandBack(ap.ARDUPILOT, [17, 9], "end")
    sent = [p for w in range(0, 20) if (p := back.due(float(w))) is not None]
    assert [p[1] for p in sent] == [17.0] * hb.TRIES + [9.0] * hb.TRIES
    assert back.state == hb.FAILED and back.done
    assert "BRAKE not answered" in back.describe()


def test_accepted_but_never_shown_is_asked_again():
    back = hb.HandBack(ap.ARDUPILOT, [17, 9], "end")
    back.due(0.0)
    back.ack(ACCEPTED, 0.0)
    assert back.due(hb.CONFIRM - 0.1) is None
    assert back.due(hb.CONFIRM + 0.1) == (1.0, 17.0, 0.0)


def test_landing_disarms_only_on_the_ground_and_repeats():
    back = hb.HandBack.landing(ap.ARDUPILOT)
    assert back.modes == [9, 17]
    back.due(0.0)
    back.ack(ACCEPTED, 0.0)
    back.heartbeat(9, True)
    assert back.state == hb.LANDING and not back.done
    back.landed_state(mavlink.MAV_LANDED_STATE_IN_AIR)
    back.landed_state(mavlink.MAV_LANDED_STATE_LANDING)
    assert not back.disarm_due(1.0)  # never a disarm in the air
    back.landed_state(mavlink.MAV_LANDED_STATE_ON_GROUND)
    assert back.disarm_due(2.0)
    back.disarm_ack(FAILED)
    assert not back.disarm_due(2.5) and back.disarm_due(3.0)  # repeated every RETRY s
    back.disarm_ack(ACCEPTED)
    assert back.state == hb.DISARMED and back.disarmed_by == "the companion's disarm"


def test_landing_disarmed_by_the_autopilot_itself():
    back = hb.HandBack.landing(ap.PX4)
    back.due(0.0)
    back.ack(ACCEPTED, 0.0)
    back.heartbeat(ap.px4_mode(4, 6), True)
    back.landed_state(mavlink.MAV_LANDED_STATE_ON_GROUND)
    back.heartbeat(ap.px4_mode(4, 6), False)
    assert back.state == hb.DISARMED and back.disarmed_by == "the autopilot itself"
    assert back.describe() == "landed in AUTO.LAND and disarmed by the autopilot itself"


# --- the autopilot's estimate: ages, health, resets --------------------------------------------

def _att(t):
    return SimpleNamespace(time_boot_ms=round(t * 1e3), q1=1.0, q2=0.0, q3=0.0, q4=0.0,
                           rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0)


def _pos(t, x=0.0, vx=0.0):
    return SimpleNamespace(time_boot_ms=round(t * 1e3), x=x, y=0.0, z=-5.0, vx=vx, vy=0.0, vz=0.0)


def _ekf(flags=63, v=0.1):
    return SimpleNamespace(flags=flags, velocity_variance=v, pos_horiz_variance=v,
                           pos_vert_variance=v, compass_variance=v)


def test_estimate_stale_on_the_autopilots_clock():
    e = AutopilotEstimate()
    assert e.fault(False) == "no attitude and position yet"
    e.attitude_quaternion(_att(10.0))
    e.local_position(_pos(10.0))
    assert e.fault(False) is None
    for k in range(1, 25):  # positions go on, attitudes stop: 0.24 s later it is stale
        e.local_position(_pos(10.0 + 0.01 * k))
    assert e.fault(False).startswith("attitude 0.24 s old")
    e.attitude_quaternion(_att(10.24))
    e.attitude_quaternion(_att(10.60))
    assert e.fault(False).startswith("position 0.36 s old")


def test_ekf_health_flags_variances_and_age():
    e = AutopilotEstimate()
    e.attitude_quaternion(_att(1.0))
    e.local_position(_pos(1.0))
    assert e.fault(True) == "no estimator health report yet"
    e.ekf_status(_ekf())
    assert e.fault(True) is None
    e.ekf_status(_ekf(flags=63 & ~16 | 128))  # lost absolute position: constant-position mode
    assert e.fault(True) == "EKF_STATUS_REPORT: no POS_HORIZ_ABS, CONST_POS_MODE"
    e.ekf_status(_ekf(v=0.9))  # three variances over FS_EKF_THRESH: ArduPilot's failsafe test
    assert "velocity variance 0.90" in e.fault(True)
    one_high = _ekf()
    one_high.compass_variance = 1.5  # one alone does not trip it (ekf_check.cpp: two of them)
    e.ekf_status(one_high)
    assert e.fault(True) is None
    for k in range(1, 12):
        e.attitude_quaternion(_att(1.0 + 0.1 * k))
        e.local_position(_pos(1.0 + 0.1 * k))
    assert e.fault(True) == "estimator health report 1.10 s old"


def test_position_reset_taken_into_the_offset_without_a_jump():
    e = AutopilotEstimate(initial_position=(0.0, 0.0, -5.0))
    e.local_position(_pos(1.0, x=10.0, vx=1.0))
    e.local_position(_pos(1.1, x=10.1, vx=1.0))  # moving as its velocity says: no reset
    assert e.resets == 0 and math.isclose(e.position[1][0], 0.1, abs_tol=1e-12)
    e.local_position(_pos(1.2, x=15.2, vx=1.0))  # a 5 m reset
    assert e.resets == 1
    assert math.isclose(e.position[1][0], 0.2, abs_tol=1e-9)  # continuous: where it would be
    e.local_position(_pos(1.3, x=15.3, vx=1.0))
    assert math.isclose(e.position[1][0], 0.3, abs_tol=1e-9) and e.resets == 1


def test_a_gap_is_nothing_arriving_for_half_a_second():
    e = AutopilotEstimate()
    for k in range(10):  # 50 Hz
        e.attitude_quaternion(_att(1.0 + 0.02 * k))
        e.local_position(_pos(1.0 + 0.02 * k))
    assert e.gap_end is None
    e.local_position(_pos(3.2))  # the link back after 2 s: the position came first
    assert e.gap_end == pytest.approx(3.2)
    assert e.fault(False).startswith("attitude 2.02 s old")  # stale, and the caller waits
