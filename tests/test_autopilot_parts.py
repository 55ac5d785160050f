"""The companion's autopilot parts on their own, with numbers: the rate form's eigenaxis rates and
thrust map, the hover-thrust learning, PX4's group 0 normalization, link loss from sequence
numbers, and telling a simulator from a real vehicle."""

from __future__ import annotations

import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion import autopilot as ap  # noqa: E402
from companion.controller import FlightController, Target  # noqa: E402
from companion.estimator import Estimate  # noqa: E402
from companion.link_quality import SILENCE_RESET, LinkQuality  # noqa: E402
from companion.rate_output import TARGET_LEAD, RateOutput, lead_reference  # noqa: E402
from eigenquad_core import quaternion as quat  # noqa: E402
from mixer.airframe import load_airframe  # noqa: E402
from mixer.allocation import Allocation, normalized_wrench, wrench_from_normalized  # noqa: E402

G = 9.80665


def test_rate_form_turns_about_the_eigenaxis():
    """From rest, a 60 deg attitude set-point about a mixed axis: from 20 ms on (before, the
    slew reference's own yaw rotor-reaction transient tilts it by up to 18 deg) every commanded
    body rate of the first 0.2 s points along the eigenaxis within 2 deg, and grows."""
    af = load_airframe("default")
    dt = 0.004
    fc = FlightController(af, dt)
    out = RateOutput(af.mass, af.gravity, 0.5, dt)
    axis = (0.6, -0.48, 0.64)
    target = Target(attitude=quat.from_rotation_vector(tuple(a * math.radians(60) for a in axis)))
    est = Estimate(0.0, quat.IDENTITY, (0.0, 0.0, 0.0), (0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    fc.reset(est)
    last = 0.0
    for k in range(50):
        fc.update(est, target)
        rates, thrust = out.update(fc, est)
        size = math.sqrt(sum(r * r for r in rates))
        assert size <= 12.0 * math.sqrt(3)
        if k * dt >= 0.02:
            cosine = sum(r * a for r, a in zip(rates, axis)) / size
            assert cosine > math.cos(math.radians(2.0)), rates
        assert size >= last - 1e-9
        last = size
        assert abs(thrust - 0.5) < 1e-9  # hover collective at hover throttle
    assert last > 1.0


def angle_between(a, b) -> float:
    """Rotation angle (rad) between two unit quaternions."""
    return 2.0 * math.acos(min(1.0, abs(sum(x * y for x, y in zip(a, b)))))


def test_attitude_sent_leads_the_reference_by_at_most_five_degrees():
    """The attitude sent to an autopilot's own attitude loop: the target itself within 5° of the
    slew reference (no second shaper's lag in hover), else 5° ahead of the reference on the
    eigenaxis path toward the target (the angle to the target 5° shorter), continuous at 5°."""
    ref = quat.from_euler(0.02, -0.01, 0.3)
    for angle in (0.0, 1.0, 4.9, 5.1, 30.0, 170.0):
        axis = (0.6, -0.48, 0.64)
        target = quat.mul(ref, quat.from_rotation_vector(
            tuple(a * math.radians(angle) for a in axis)))
        sent = lead_reference(ref, target)
        assert abs(quat.norm(sent) - 1.0) < 1e-12
        lead = angle_between(ref, sent)
        assert lead <= TARGET_LEAD + 1e-9
        assert angle_between(sent, target) == pytest.approx(
            max(math.radians(angle) - TARGET_LEAD, 0.0), abs=1e-6)  # acos near 1
    assert lead_reference(ref, None) == ref


def test_attitude_output_during_a_slew_stays_on_the_eigenaxis_path():
    """A 60° set-point from rest: every attitude sent in the first 0.3 s is within 5° of the slew
    reference, on the shortest path from the start to the target (the angles to start and target
    add up to 60°), and the angle to the target never grows."""
    af = load_airframe("default")
    dt = 0.004
    fc = FlightController(af, dt)
    out = RateOutput(af.mass, af.gravity, 0.5, dt)
    axis = (0.6, -0.48, 0.64)
    goal = quat.from_rotation_vector(tuple(a * math.radians(60) for a in axis))
    est = Estimate(0.0, quat.IDENTITY, (0.0, 0.0, 0.0), (0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    fc.reset(est)
    last = math.pi
    for _ in range(75):
        fc.update(est, Target(attitude=goal))
        out.update(fc, est)
        _, q, _, _ = out.attitude_target(fc, px4=False, hold_time=3.0)
        assert angle_between(q, fc.attitude.reference) <= TARGET_LEAD + 1e-9
        to_goal = angle_between(q, goal)
        assert angle_between(q, quat.IDENTITY) + to_goal == pytest.approx(math.radians(60),
                                                                           abs=math.radians(1))
        assert to_goal <= last + 1e-9
        last = to_goal
    assert last < math.radians(55)


def test_thrust_map_and_clip():
    out = RateOutput(1.5, G, 0.4, 0.004)

    class Fc:  # the controller's outputs the map reads, in recovery (no reference)
        class attitude:
            reference = None

        class recovery:
            active = True

        accel_command = (1000.0, 0.0, float("nan"))
        dt = 0.004

    fc = Fc()
    est = Estimate(0.0, quat.IDENTITY, (0.1, 0.0, 0.0), (0, 0, 0), (0, 0, 0))
    for collective, expected in ((1.5 * G, 0.4), (3.0 * G, 0.8), (5.0 * G, 1.0), (-1.0, 0.0)):
        fc.collective = collective
        rates, thrust = out.update(fc, est)
        assert abs(thrust - expected) < 1e-12
        assert rates[0] == 12.0 and rates[1] == 0.0 and rates[2] == 0.0  # clipped; NaN -> 0


def test_hover_thrust_learning_converges():
    """A vehicle whose real hover throttle is 0.55 while the parameter said 0.45: hovering (the
    controller asks m g), the accelerometer reads the thrust the throttle really gives; after
    8 integrator time constants h is within 2 % of 0.55, and it never overshoots past it."""
    m, dt, true_hover = 1.5, 0.004, 0.55
    out = RateOutput(m, G, 0.45, dt)
    highest = 0.0
    for _ in range(int(8 * out.limits.hover_time / dt)):
        out.thrust = out.hover  # what update() would send for a collective of m g
        measured = G * out.thrust / true_hover  # specific force the rotors give, m/s²
        out.learn(m * G, -measured, quat.IDENTITY, dt)
        highest = max(highest, out.hover)
    assert abs(out.hover - true_hover) / true_hover < 0.02
    assert highest <= true_hover * 1.005
    tilted = RateOutput(m, G, 0.45, dt)
    for _ in range(1000):  # 60 deg of tilt: no learning
        tilted.thrust = 0.45
        tilted.learn(m * G, -G, quat.from_euler(math.radians(60), 0.0, 0.0), dt)
    assert tilted.hover == 0.45


def test_group0_normalization():
    """PX4 group 0: the '+' frame's largest roll moment is one arm at full thrust (la T_max);
    a wrench inside the envelope goes there and back exactly; beyond it is clipped to 1."""
    af = load_airframe("default")
    alloc = Allocation.from_airframe(af)
    mx, my, mz = alloc.max_moments()
    arm = max(abs(r.position[1]) for r in af.rotors)
    tmax = af.rotors[0].motor.max_thrust
    assert abs(mx - arm * tmax) < 1e-9 and abs(my - arm * tmax) < 1e-9 and mz > 0
    wrench = (0.6 * sum(alloc.max_thrust), 0.3 * mx, -0.2 * my, 0.1 * mz)
    controls = normalized_wrench(alloc, wrench[0], wrench[1:])
    assert all(abs(a - b) < 1e-9 for a, b in zip(wrench_from_normalized(alloc, controls), wrench))
    assert normalized_wrench(alloc, 1e6, (2 * mx, float("nan"), -3 * mz)) == (1.0, 0.0, -1.0, 1.0)


def test_loss_from_sequence_numbers():
    """250..255, 0..9 with 3 and 7 missing: 2 lost of 16 sent, across the wrap; a second
    component's own counter is its own; a sender silent for longer than SILENCE_RESET starts
    afresh.  (The crafted frames on a real socket: tests/test_link_quality.py.)"""
    q = LinkQuality()
    now = 0.0
    for seq in [*range(250, 256), *range(0, 10)]:
        if seq in (3, 7):
            continue
        now += 0.01
        q.frame(1, 1, seq, now)
        q.frame(1, 191, 100, now)  # duplicates: nothing lost
    assert q.lost == 2 and abs(q.loss - 2 / 30) < 1e-12  # 14 + 14 arrived, 2 lost
    q.frame(1, 1, 200, now + SILENCE_RESET + 0.1)
    assert q.lost == 2


def test_simulator_or_real():
    sim = mavlink.MAVLink_autopilot_version_message(0, 1 << 24 | 13 << 16 | 3 << 8 | 255, 0, 0, 0,
                                                    [0] * 8, [0] * 8, list(b"eqsim\0\0\0"), 0,
                                                    0, 1)
    real = mavlink.MAVLink_autopilot_version_message(0, 1 << 24 | 13 << 16 | 3 << 8 | 255, 0, 0,
                                                     0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)
    a = ap.identify(mavlink.MAV_AUTOPILOT_PX4, sim, None)
    assert a.kind == ap.PX4 and a.sitl and a.version == "1.13.3"
    assert ap.identify(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, real, "SIM_SPEEDUP").sitl
    r = ap.identify(mavlink.MAV_AUTOPILOT_PX4, real, None)
    assert not r.sitl and "real vehicle" in r.describe()
    assert not ap.identify(mavlink.MAV_AUTOPILOT_GENERIC, None, None).sitl
    assert ap.in_offboard(ap.PX4, 6 << 16) and not ap.in_offboard(ap.PX4, 3 << 16)
    assert ap.mode_name(ap.PX4, 3 << 16) == "POSCTL" and ap.mode_name(ap.ARDUPILOT, 5) == "LOITER"
    assert ap.set_mode_params(ap.ARDUPILOT) == (1.0, 4.0, 0.0)


def test_handshake_settles_a_simulator_without_waiting_for_autopilot_version():
    """On a lossy line AUTOPILOT_VERSION may need many tries: a SIM_* parameter that answers
    settles "simulator" at once, and the hover parameter is still waited for on PX4."""
    from companion.handshake import Handshake
    from eigenquad_core.link import mavlink

    def param(name, value):
        return mavlink.MAVLink_param_value_message(name.encode(), value,
                                                   mavlink.MAV_PARAM_TYPE_REAL32, 1, 0)

    def heartbeat(autopilot):
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 0, 3)

    generic = Handshake()
    sent = generic.heartbeat(heartbeat(mavlink.MAV_AUTOPILOT_GENERIC), now=0.0)
    assert any(m.get_type() == "COMMAND_LONG" for m in sent)  # AUTOPILOT_VERSION asked for
    generic.message(param("SIM_EMULATE", 0.0))
    assert generic.done and generic.autopilot.sitl  # 0 s, not the 3 s timeout

    px4 = Handshake()
    px4.heartbeat(heartbeat(mavlink.MAV_AUTOPILOT_PX4), now=0.0)
    px4.message(param("SIM_EMULATE", 1.0))
    assert not px4.done  # MPC_THR_HOVER still to come
    px4.message(param("MPC_THR_HOVER", 0.52))
    assert not px4.done  # COM_OF_LOSS_T and MC_AIRMODE still to come
    px4.message(param("COM_OF_LOSS_T", 1.0))
    px4.message(param("MC_AIRMODE", 0.0))
    assert px4.done and px4.hover_thrust() == pytest.approx(0.52)
    assert px4.params["COM_OF_LOSS_T"] == 1.0
