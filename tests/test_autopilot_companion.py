"""The companion against an autopilot that is not a simulator (tests/fake_autopilot.py: a real
UDP socket, no physics, no SIM_* anywhere), the companion a real process: the handshake finds a
real PX4 / ArduPilot, never switches its mode without --engage nor arms it without --arm, sends
nothing but neutral set-points until the pilot has selected the mode and armed, flies then, hands
the vehicle back to a hold mode when it stops, and stops at once, for good, when the mode is taken
over.
"""

from __future__ import annotations

import math
import os
import time

import pytest
from fake_autopilot import PX4_OFFBOARD, PX4_POSCTL, FakeAutopilot
from pymavlink.dialects.v20 import common as mavlink
from test_companion_node import Proc

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE


@pytest.fixture
def fake():
    made = []

    def make(*args, **kwargs):
        f = FakeAutopilot(*args, **kwargs)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()


def companion(port: int, *extra: str) -> Proc:
    return Proc("companion", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "hover",
                *extra)


def commands_of(ap: FakeAutopilot, command: int) -> list:
    return [m for _, m in ap.messages("COMMAND_LONG") if m.command == command]


def wait_until(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def neutral(m) -> bool:
    return m.thrust == 0.0 and m.body_roll_rate == m.body_pitch_rate == m.body_yaw_rate == 0.0


@pytest.mark.parametrize("kind,mode_name,wanted", [("px4", "OFFBOARD", 6), ("ardupilot",
                                                                            "GUIDED", 4)])
def test_real_autopilot_is_never_armed_without_arm(fake, kind, mode_name, wanted):
    """Without --arm, a vehicle that does not say it is a simulator: handshake says real,
    DO_SET_MODE with the autopilot's own number after > 2 Hz of neutral set-points, no arm command
    ever, and every set-point sent while disarmed is neutral; SIGTERM says how it was left."""
    ap = fake(kind)
    comp = companion(ap.port, "--engage")
    try:
        comp.wait_for(rf"vehicle: {kind} .*real vehicle", 60)
        comp.wait_for(rf"in {mode_name}", 60)
        comp.wait_for(r"not arming a real vehicle .* without --arm", 60)
        n = len(ap.messages("SET_ATTITUDE_TARGET"))
        wait_until(lambda: len(ap.messages("SET_ATTITUDE_TARGET")) > n + 50, 60,
                   "more set-points")
    finally:
        code = comp.terminate(30)
    assert code == 128 + 15, comp.text
    assert commands_of(ap, ARM) == [], "an arm command was sent"
    modes = commands_of(ap, SET_MODE)
    assert modes and all(m.param2 == wanted and m.param1 == 1 for m in modes)
    setpoints = ap.messages("SET_ATTITUDE_TARGET")
    first_mode = min(t for t, m in ap.messages("COMMAND_LONG") if m.command == SET_MODE)
    before = [t for t, _ in setpoints if t < first_mode]
    assert len(before) >= 10 and (before[-1] - before[0]) / (len(before) - 1) < 0.5  # > 2 Hz
    assert all(neutral(m) and m.type_mask & 128 for _, m in setpoints)
    assert "vehicle left disarmed" in comp.text, comp.text
    assert "link quality:" in comp.text


def test_take_over_stops_commanding_for_good(fake):
    """A PX4 the pilot has armed (no --arm needed to fly it, none sent): the companion flies
    (non-neutral, finite, in-range set-points); the pilot switches to POSCTL: no set-point after
    the companion saw the switch, it says so, and it never asks for OFFBOARD again."""
    ap = fake("px4", armed=True)
    comp = companion(ap.port, "--engage", "--output", "rates")
    try:
        comp.wait_for(r"flying: first set-point", 60)
        n = len(ap.messages("SET_ATTITUDE_TARGET"))
        wait_until(lambda: len(ap.messages("SET_ATTITUDE_TARGET")) > n + 25, 60, "flying")
        asks = len(commands_of(ap, SET_MODE))
        ap.set_mode(PX4_POSCTL)
        comp.wait_for(r"take-over: mode changed to POSCTL", 30)
        seen = time.monotonic()
        # Keep the vehicle talking for a while (heartbeats in POSCTL, 50 Hz estimate).
        count_then = len(ap.messages("SET_ATTITUDE_TARGET"))
        wait_until(lambda: time.monotonic() - seen > 2.0, 10, "2 s")
    finally:
        code = comp.terminate(30)
    assert code == 128 + 15, comp.text
    setpoints = ap.messages("SET_ATTITUDE_TARGET")
    switched = ap.mode_log[-1][0]
    after_seen = [t for t, _ in setpoints if t > seen]
    assert after_seen == [], f"{len(after_seen)} set-points after the take-over was reported"
    # At most what was already on its way when the switch was made (one tick at 50 Hz).
    assert len(setpoints) - count_then == 0
    assert sum(1 for t, _ in setpoints if t > switched) <= 2
    assert len(commands_of(ap, SET_MODE)) == asks, "asked for OFFBOARD again"
    assert commands_of(ap, ARM) == []
    flying = [m for _, m in setpoints if not neutral(m)]
    assert flying, "never flew"
    for m in flying:
        rates = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
        assert all(math.isfinite(r) and abs(r) <= 12.0 for r in rates)
        assert 0.0 <= m.thrust <= 1.0 and m.type_mask == 128
    # Hover thrust from MPC_THR_HOVER: the vehicle hangs level at its height, so the thrust the
    # companion asks is near 0.42 of full.
    assert abs(sorted(m.thrust for m in flying)[len(flying) // 2] - 0.42) < 0.1
    assert "vehicle left armed, mode POSCTL" in comp.text, comp.text
    assert ap.custom_mode == PX4_POSCTL and PX4_OFFBOARD != PX4_POSCTL


def test_arm_flag_arms_a_real_vehicle(fake):
    """With --arm the companion may arm a real PX4: one arm command, after OFFBOARD."""
    ap = fake("px4")
    comp = companion(ap.port, "--arm", "--engage")
    try:
        comp.wait_for(r"flying: first set-point", 60)
    finally:
        comp.terminate(30)
    arms = commands_of(ap, ARM)
    assert len(arms) >= 1 and all(m.param1 == 1.0 for m in arms)
    first_arm = min(t for t, m in ap.messages("COMMAND_LONG") if m.command == ARM)
    in_offboard = ap.mode_log[0][0]
    assert first_arm > in_offboard


@pytest.mark.parametrize("kind,offboard,hold,hold_params", [
    ("px4", PX4_OFFBOARD, 4 << 16 | 3 << 24, (4.0, 3.0)),
    ("ardupilot", 4, 17, (17.0, 0.0)),
])
def test_pilot_engages_and_sigterm_hands_back(fake, kind, offboard, hold, hold_params):
    """Without --engage and --arm: no DO_SET_MODE and no arm ever; the pilot selects the mode and
    arms (the fake's own switch): the companion flies; SIGTERM: DO_SET_MODE for the hold mode
    (PX4 AUTO.LOITER, ArduPilot BRAKE: the pilot's POSCTL / LOITER does not hold without sticks),
    confirmed by the ACK and the heartbeat before the companion stops, and said."""
    ap = fake(kind)
    comp = companion(ap.port)
    try:
        comp.wait_for(r"waiting for the pilot to select", 60)
        n = len(ap.messages("SET_ATTITUDE_TARGET"))
        wait_until(lambda: len(ap.messages("SET_ATTITUDE_TARGET")) > n + 50, 60,
                   "neutral set-points")
        assert commands_of(ap, SET_MODE) == [] and commands_of(ap, ARM) == []
        engaged = time.monotonic()
        ap.set_mode(offboard)
        ap.armed = True
        comp.wait_for(r"flying: first set-point", 60)
    finally:
        code = comp.terminate(30)
    assert code == 128 + 15, comp.text
    assert commands_of(ap, ARM) == []
    modes = commands_of(ap, SET_MODE)
    assert modes and all((m.param2, m.param3) == hold_params for m in modes), modes
    assert ap.custom_mode == hold and ap.armed
    name = "AUTO.LOITER" if kind == "px4" else "BRAKE"
    last = comp.text.splitlines()[-1]
    assert f"handed back to {name}" in last and f"mode {name}" in last, comp.text
    before = [m for t, m in ap.messages("SET_ATTITUDE_TARGET") if t < engaged]
    assert before and all(neutral(m) for m in before)


os.environ.setdefault("MAVLINK20", "1")
