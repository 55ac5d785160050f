"""`eigenquad plant --emulate px4|ardupilot` as a real process on real UDP sockets, driven by
pymavlink clients: the autopilot's identity and mode numbers, the off-board rules (no OFFBOARD
without a > 2 Hz set-point stream), a hover flown by SET_ATTITUDE_TARGET from a simple test loop
through the emulated rate loop and mixer, the failsafes timed in simulated time, and a mode change
by a second client (a "ground station") seen in the HEARTBEAT.

Lockstep throughout: the test loop answers each control tick with a SET_ATTITUDE_TARGET carrying
the tick's time in time_boot_ms (or, while it sends no set-points, with a HIL_ACTUATOR_CONTROLS,
which only keeps the clock: the emulated autopilot does not take motor commands), so every
figure is in simulated time and the same in every run.
"""

from __future__ import annotations

import math
import re
import time

import pytest
from test_plant_server import (
    TICK_US,
    Client,
    PlantProcess,
    ack_for,
    armed_heartbeat,
    of_type,
    statustext,
)

from eigenquad_core import link
from eigenquad_core import quaternion as quat
from mixer.airframe import load_airframe

M = link.mavlink
PX4_POSCTL, PX4_OFFBOARD = 3 << 16, 6 << 16
AP_STABILIZE, AP_GUIDED, AP_LOITER = 0, 4, 5
ALTITUDE = 10.0  # m, the hover scenario's height


def hover_thrust(airframe: str = "default") -> float:
    """m g over the collective at full thrust (every rotor at kT w_max^2)."""
    af = load_airframe(airframe)
    full = sum(r.motor.thrust_coefficient * r.motor.max_speed ** 2 for r in af.rotors)
    return af.mass * af.gravity / full


class Pilot(Client):
    """A client that flies the emulated autopilot with SET_ATTITUDE_TARGET: a level-attitude P
    and a height PD around the hover thrust (the companion's job, at its simplest)."""

    def __init__(self, port: int, hover: float):
        super().__init__(port)
        self.hover = hover
        self.flying = False  # send set-points (else only keep lockstep)
        self.state = None  # latest HIL_STATE_QUATERNION
        self.last_setpoint_us = None
        self.target_altitude = ALTITUDE

    def batch(self, timeout: float) -> list:
        msgs = super().batch(timeout)
        for m in msgs:
            if m.get_type() == "HIL_STATE_QUATERNION":
                self.state = m
        return msgs

    def _sensor(self, t_us: int) -> None:
        self.sensor_times.append(t_us)
        if t_us % TICK_US:
            return
        if t_us % 1_000_000 == 0:
            self.heartbeat()  # 1 Hz, as a companion does: a silent peer is forgotten
        if not self.flying:
            self.send(link.hil_actuator_controls(t_us * 1e-6, [0.0] * 4, True, True))
            return
        rates, thrust = self.law()
        self.send(M.MAVLink_set_attitude_target_message(
            t_us // 1000, 1, 1, M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1.0, 0.0, 0.0, 0.0],
            rates[0], rates[1], rates[2], thrust))
        self.last_setpoint_us = t_us

    def law(self):
        s = self.state
        if s is None:
            return (0.0, 0.0, 0.0), self.hover
        q = tuple(s.attitude_quaternion)
        w, x, y, z = quat.mul(quat.conj(q), quat.IDENTITY)
        sign = 2.0 if w >= 0 else -2.0
        rates = (6.0 * sign * x, 6.0 * sign * y, 3.0 * sign * z)
        altitude = s.alt * 1e-3 - 488.0  # above home (the NED origin at 488 m MSL)
        climb = -s.vz * 0.01
        accel = 3.0 * (self.target_altitude - altitude) - 3.0 * climb  # m/s^2, up
        return rates, self.hover * (1.0 + accel / 9.80665)

    def sim_time(self) -> float:
        """s: the latest HIL_SENSOR time (lockstep: the plant's clock)."""
        deadline = time.monotonic() + 30.0
        while not self.sensor_times:
            assert time.monotonic() < deadline, "the plant sends no HIL_SENSOR"
            self.batch(1.0)
        return self.sensor_times[-1] * 1e-6

    def fly_for(self, seconds: float) -> list:
        """Pump until ``seconds`` more of simulated time have passed; what arrived meanwhile."""
        end = self.sim_time() + seconds
        deadline = time.monotonic() + 60.0 + 30.0 * seconds  # wall: a stalled plant fails
        seen = []
        while self.sim_time() < end:
            assert time.monotonic() < deadline, f"simulated time stalls at {self.sim_time()} s"
            seen += self.batch(1.0)
        return seen

    def altitude(self) -> float:
        return self.state.alt * 1e-3 - 488.0

    def heartbeat_mode(self, custom_mode: int, timeout: float = 20.0):
        return self.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                             and m.custom_mode == custom_mode, timeout)

    def set_mode(self, *params: float):
        self.command(M.MAV_CMD_DO_SET_MODE, *params)
        return self.wait_for(ack_for(M.MAV_CMD_DO_SET_MODE)).result

    def param(self, name: str) -> float:
        self.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        return self.wait_for(lambda m: m.get_type() == "PARAM_VALUE"
                             and m.param_id == name).param_value


def start(tmp_path, kind: str, *extra: str):
    plant = PlantProcess(tmp_path, "--emulate", kind, "--scenario", "hover", "--noise", "0",
                         "--actuator-timeout", "20", *extra)
    plant.wait_ready()
    pilot = Pilot(plant.port, hover_thrust())
    pilot.start()
    return plant, pilot


def station(port: int) -> Client:
    """A ground station's client (system 255, component 190) on its own socket."""
    gcs = Client(port, sysid=255, compid=190)
    gcs.answering = False
    gcs.send(link.heartbeat(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, M.MAV_STATE_ACTIVE))
    return gcs


def check_version(pilot: Pilot, version: tuple[int, int, int]) -> None:
    """AUTOPILOT_VERSION both ways it is asked for: the version and the simulator's marks."""
    for ask in ((M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
                (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)):
        pilot.command(*ask)
        assert pilot.wait_for(ack_for(ask[0])).result == M.MAV_RESULT_ACCEPTED
        v = pilot.wait_for(of_type("AUTOPILOT_VERSION"))
        major, minor, patch = version
        assert v.flight_sw_version == major << 24 | minor << 16 | patch << 8 | 255
        assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        assert (v.vendor_id, v.product_id) == (0x4551, 0x5349)
        assert bytes(v.os_custom_version).rstrip(b"\0") == b"eqsim"


def test_px4_identity_offboard_rules_hover_takeover_and_loss(tmp_path):
    plant, pilot = start(tmp_path, "px4")
    try:
        hb = pilot.heartbeat_mode(PX4_POSCTL)
        assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # the hover scenario starts armed
        check_version(pilot, (1, 13, 3))
        assert pilot.param("MPC_THR_HOVER") == pytest.approx(hover_thrust(), rel=1e-6)
        assert pilot.param("COM_OF_LOSS_T") == 1.0
        assert pilot.param("SIM_EMULATE") == 1.0

        # POSCTL holds the hover by itself (the scenario's 10 m), no set-points.
        pilot.fly_for(2.0)
        assert abs(pilot.altitude() - ALTITUDE) < 0.05

        custom = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        # OFFBOARD without a set-point stream: refused, with a reason; unknown modes: denied.
        assert pilot.set_mode(custom, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert any(map(statustext("Offboard is currently not possible"), pilot.log))
        assert pilot.set_mode(custom, 9, 0) == M.MAV_RESULT_DENIED
        assert pilot.set_mode(custom, 4, 9) == M.MAV_RESULT_DENIED
        # NaN where DO_SET_MODE uses the value is refused, in the reserved parameters it is not.
        nan = math.nan
        assert pilot.set_mode(custom, nan) == M.MAV_RESULT_DENIED
        assert pilot.set_mode(custom, 4, nan) == M.MAV_RESULT_DENIED  # AUTO uses the sub mode
        assert pilot.set_mode(custom, 3, nan, nan, nan, nan, nan) == M.MAV_RESULT_ACCEPTED

        # A 1 Hz trickle of set-points is no stream either.
        pilot.flying = True
        pilot.fly_for(0.004)
        pilot.flying = False
        pilot.fly_for(1.0)
        pilot.flying = True
        pilot.fly_for(0.004)
        pilot.flying = False
        assert pilot.set_mode(custom, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED

        # With the stream (250 Hz, every tick): accepted, and the HEARTBEAT says OFFBOARD.
        pilot.flying = True
        pilot.fly_for(0.2)
        assert pilot.set_mode(custom, 6, 0) == M.MAV_RESULT_ACCEPTED
        pilot.heartbeat_mode(PX4_OFFBOARD)

        # The test loop's set-points hold a climb to 12 m and the hover there.
        pilot.target_altitude = 12.0
        pilot.fly_for(6.0)
        heights = []
        for _ in range(100):
            pilot.fly_for(0.04)
            heights.append(pilot.altitude())
        assert max(abs(h - 12.0) for h in heights) < 0.1, heights
        s = pilot.state
        assert max(abs(s.rollspeed), abs(s.pitchspeed), abs(s.yawspeed)) < 0.05

        # A ground station switches to POSCTL: accepted, seen in the HEARTBEAT; the vehicle holds.
        gcs = station(plant.port)
        gcs.command(M.MAV_CMD_DO_SET_MODE, custom, 3, 0)
        pilot.fly_for(0.1)
        assert gcs.wait_for(ack_for(M.MAV_CMD_DO_SET_MODE)).result == M.MAV_RESULT_ACCEPTED
        pilot.heartbeat_mode(PX4_POSCTL)
        assert gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT"
                            and m.custom_mode == PX4_POSCTL).autopilot == M.MAV_AUTOPILOT_PX4

        # Back to OFFBOARD (the stream is live), then the set-points stop: after COM_OF_LOSS_T
        # (1 s of simulated time) the failsafe switches to Position mode and says so.
        assert pilot.set_mode(custom, 6, 0) == M.MAV_RESULT_ACCEPTED
        pilot.fly_for(0.5)
        pilot.flying = False
        stopped = pilot.last_setpoint_us * 1e-6
        pilot.unseen.clear()
        while True:
            msgs = pilot.batch(1.0)
            hit = [m for m in msgs if m.get_type() == "STATUSTEXT" and "offboard lost" in m.text]
            if hit:
                break
            assert pilot.sim_time() < stopped + 5.0, "no offboard-loss failsafe"
        # The STATUSTEXT leaves with the first HIL_SENSOR after the step that raised it.
        assert 1.0 <= pilot.sim_time() - stopped <= 1.0 + 0.006
        assert "POSCTL" in hit[0].text and hit[0].severity == M.MAV_SEVERITY_CRITICAL
        pilot.heartbeat_mode(PX4_POSCTL)
        pilot.fly_for(3.0)
        assert abs(pilot.altitude() - 12.0) < 0.2
    finally:
        assert plant.stop() == 0
    assert "mode OFFBOARD" in plant.stderr and "handler errors 0" in plant.stderr


def test_ardupilot_identity_guided_thrust_and_timeout(tmp_path):
    plant, pilot = start(tmp_path, "ardupilot")
    try:
        hb = pilot.heartbeat_mode(AP_STABILIZE)
        assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        check_version(pilot, (4, 5, 7))
        assert pilot.param("MOT_THST_HOVER") == pytest.approx(hover_thrust(), rel=1e-6)
        assert pilot.param("GUID_OPTIONS") == 0.0
        assert pilot.param("GUID_TIMEOUT") == 3.0
        assert pilot.param("SIM_EMULATE") == 2.0

        # REQUEST_DATA_STREAM, as older ArduPilot takes it: EXTRA1 (ATTITUDE) at 10 Hz, then off.
        pilot.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 10, 1))
        pilot.fly_for(0.1)
        got = [m for m in pilot.fly_for(2.0) if m.get_type() == "ATTITUDE"]
        assert 19 <= len(got) <= 21
        pilot.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 10, 0))
        pilot.fly_for(0.1)
        assert not [m for m in pilot.fly_for(1.0) if m.get_type() == "ATTITUDE"]

        custom = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        assert pilot.set_mode(custom, 99) == M.MAV_RESULT_FAILED  # no such mode
        assert any(map(statustext("No such mode 99"), pilot.log))
        # GUIDED needs no stream before it (it holds the position until the first set-point).
        assert pilot.set_mode(custom, AP_GUIDED) == M.MAV_RESULT_ACCEPTED
        hb = pilot.heartbeat_mode(AP_GUIDED)
        assert hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED

        # Without GUID_OPTIONS bit 3 the thrust is a climb rate: the hover thrust (0.52 > 0.5)
        # climbs at (0.52 - 0.5) * 2 * 2.5 m/s.  The test loop's height law is off here.
        pilot.law = lambda: ((0.0, 0.0, 0.0), pilot.hover)
        pilot.flying = True
        pilot.fly_for(1.0)
        h0 = pilot.altitude()
        pilot.fly_for(2.0)
        climb = (pilot.altitude() - h0) / 2.0
        assert climb == pytest.approx((pilot.hover - 0.5) * 2 * 2.5, rel=0.1)

        # With bit 3 the thrust is thrust: the test loop holds 10 m.
        pilot.send(M.MAVLink_param_set_message(1, 1, b"GUID_OPTIONS", 8.0,
                                               M.MAV_PARAM_TYPE_REAL32))
        assert pilot.wait_for(lambda m: m.get_type() == "PARAM_VALUE"
                              and m.param_id == "GUID_OPTIONS").param_value == 8.0
        del pilot.law
        pilot.fly_for(6.0)
        heights = []
        for _ in range(50):
            pilot.fly_for(0.04)
            heights.append(pilot.altitude())
        assert max(abs(h - ALTITUDE) for h in heights) < 0.1, heights

        # The set-points stop with the vehicle rolling at 0.1 rad/s: ArduPilot flies the last
        # set-point on, and after GUID_TIMEOUT (3 s) it levels, still GUIDED, and says so.
        def rolling():  # no 1/cos(roll): the emulated ArduPilot's angle boost adds it
            return (0.1, 0.0, 0.0), Pilot.law(pilot)[1]

        pilot.law = rolling
        pilot.fly_for(0.5)
        pilot.flying = False
        stopped = pilot.last_setpoint_us * 1e-6
        pilot.unseen.clear()
        while True:
            msgs = pilot.batch(1.0)
            hit = [m for m in msgs if m.get_type() == "STATUSTEXT" and "timeout" in m.text]
            if hit:
                break
            assert pilot.sim_time() < stopped + 8.0, "no GUID_TIMEOUT failsafe"
        assert 3.0 <= pilot.sim_time() - stopped <= 3.0 + 0.006
        pilot.fly_for(3.0)
        roll, pitch, _ = quat.as_euler(tuple(pilot.state.attitude_quaternion))
        assert abs(roll) < math.radians(2) and abs(pitch) < math.radians(2)
        pilot.heartbeat_mode(AP_GUIDED)

        # A ground station's SET_MODE (the message, as pymavlink's set_mode_apm sends it) to
        # LOITER: acknowledged with command 11, as ArduPilot does, and seen in the HEARTBEAT.
        gcs = station(plant.port)
        gcs.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AP_LOITER))
        pilot.fly_for(0.1)
        ack = gcs.wait_for(ack_for(M.MAVLINK_MSG_ID_SET_MODE))
        assert ack.result == M.MAV_RESULT_ACCEPTED
        pilot.heartbeat_mode(AP_LOITER)
    finally:
        assert plant.stop() == 0
    assert "handler errors 0" in plant.stderr


def test_px4_actuator_control_target_hover(tmp_path):
    """PX4 1.13's SET_ACTUATOR_CONTROL_TARGET group 0 in OFFBOARD: normalized moments and
    thrust into the mixer (no rate loop): the thrust scale holds the hover at MPC_THR_HOVER."""
    plant, pilot = start(tmp_path, "px4")
    af = load_airframe("default")
    la = 0.25  # m, the default airframe's arm
    tmax = af.rotors[0].motor.thrust_coefficient * af.rotors[0].motor.max_speed ** 2
    max_roll = la * tmax  # Σ max(-y_i, 0) T_max: the left rotor alone (and the front for pitch)
    try:
        def sact(t_us):
            s = pilot.state
            q = tuple(s.attitude_quaternion) if s else quat.IDENTITY
            w, x, y, z = quat.mul(quat.conj(q), quat.IDENTITY)
            sign = 2.0 if w >= 0 else -2.0
            rates = (s.rollspeed, s.pitchspeed, s.yawspeed) if s else (0.0, 0.0, 0.0)
            # PD attitude law in moments (N m), then normalized by the airframe's maximal moment
            inertia = af.inertia
            mx = inertia[0] * (60.0 * sign * x - 15.0 * rates[0]) / max_roll
            my = inertia[1] * (60.0 * sign * y - 15.0 * rates[1]) / max_roll
            mz = 0.0
            altitude = (s.alt * 1e-3 - 488.0) if s else ALTITUDE
            climb = -s.vz * 0.01 if s else 0.0
            thrust = pilot.hover * (1.0 + (3.0 * (ALTITUDE - altitude) - 3.0 * climb) / 9.80665)
            pilot.send(M.MAVLink_set_actuator_control_target_message(
                t_us, 0, 1, 1, [mx, my, mz, thrust, 0, 0, 0, 0]))

        def sensor(t_us):
            pilot.sensor_times.append(t_us)
            if t_us % TICK_US == 0:
                sact(t_us)
            if t_us % 1_000_000 == 0:
                pilot.heartbeat()

        pilot._sensor = sensor
        pilot.fly_for(0.2)
        custom = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        assert pilot.set_mode(custom, 6, 0) == M.MAV_RESULT_ACCEPTED
        pilot.fly_for(5.0)
        heights = []
        for _ in range(50):
            pilot.fly_for(0.04)
            heights.append(pilot.altitude())
        assert max(abs(h - ALTITUDE) for h in heights) < 0.1, heights
        roll, pitch, _ = quat.as_euler(tuple(pilot.state.attitude_quaternion))
        assert abs(roll) < math.radians(1) and abs(pitch) < math.radians(1)
    finally:
        assert plant.stop() == 0


def test_emulate_needs_the_mavlink_protocol(tmp_path):
    import subprocess
    import sys

    from test_plant_server import ROOT
    r = subprocess.run([sys.executable, "-m", "eigenquad.cli", "plant", "--protocol", "px4-sim",
                        "--emulate", "px4", "--duration", "0.1"], capture_output=True, text=True,
                       cwd=ROOT, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--emulate" in r.stderr


def fly_attitude(tmp_path, name: str):
    """A PX4 OFFBOARD flight on attitude set-points (type_mask keeps the quaternion): level,
    then 10 deg of roll; the plant's true state at exit."""
    result = tmp_path / f"{name}.npz"
    plant = PlantProcess(tmp_path, "--emulate", "px4", "--scenario", "hover", "--seed", "3",
                         "--actuator-timeout", "20", "--duration", "3", "--result", str(result))
    plant.wait_ready()
    pilot = Pilot(plant.port, hover_thrust())
    target = [quat.IDENTITY]

    def send(t_us):
        pilot.send(M.MAVLink_set_attitude_target_message(
            t_us // 1000, 1, 1, 0, list(target[0]), 0.0, 0.0, 0.0, Pilot.law(pilot)[1]))

    def sensor(t_us):
        pilot.sensor_times.append(t_us)
        if t_us % TICK_US == 0:
            send(t_us)

    pilot._sensor = sensor
    try:
        pilot.start()
        pilot.fly_for(0.1)
        assert pilot.set_mode(float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6, 0) == \
            M.MAV_RESULT_ACCEPTED
        pilot.fly_for(0.9)
        target[0] = quat.from_euler(math.radians(10.0), 0.0, 0.0)
        pilot.fly_for(1.5)
        roll = quat.as_euler(tuple(pilot.state.attitude_quaternion))[0]
        pilot.fly_for(0.3)
    finally:
        assert plant.stop(timeout=60) == 0
    import numpy as np

    return roll, np.load(result)


def test_px4_attitude_setpoints_and_one_seed_one_flight(tmp_path):
    roll, first = fly_attitude(tmp_path, "first")
    assert abs(math.degrees(roll) - 10.0) < 0.5
    _, second = fly_attitude(tmp_path, "second")
    assert len(first["time"]) > 250
    for key in ("position", "attitude", "commands"):
        assert (first[key] == second[key]).all(), key


# -- ArduPilot Copter as the real SITL (ArduCopter 4.7.0-dev, 90700977c553) behaves -------------

AP_LAND, AP_BRAKE = 9, 17
FAILED = M.MAV_RESULT_FAILED


def ardupilot(tmp_path, *extra: str):
    """The emulated ArduPilot in the hover scenario (10 m, armed), with a parser that knows the
    ardupilotmega messages (EKF_STATUS_REPORT) and the telemetry the tests read asked for."""
    from pymavlink.dialects.v20 import ardupilotmega

    plant, pilot = start(tmp_path, "ardupilot", *extra)
    pilot.rx = ardupilotmega.MAVLink(None, srcSystem=1, srcComponent=191)
    pilot.rx.robust_parsing = True
    for mid in (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_RC_CHANNELS, 193):
        pilot.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 100_000)
        assert pilot.wait_for(ack_for(M.MAV_CMD_SET_MESSAGE_INTERVAL)).result == 0
    return plant, pilot


def latest(pilot: Pilot, name: str, seconds: float = 0.3):
    """The last message ``name`` within the next ``seconds`` of simulated time."""
    got = [m for m in pilot.fly_for(seconds) if m.get_type() == name]
    assert got, name
    return got[-1]


def custom() -> float:
    return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


def position(pilot: Pilot):
    s = pilot.state
    return s.lat * 1e-7, s.lon * 1e-7, pilot.altitude()


def horizontal_m(a, b) -> float:
    north = (b[0] - a[0]) * 111_320.0
    east = (b[1] - a[1]) * 111_320.0 * math.cos(math.radians(a[0]))
    return math.hypot(north, east)


def disarm(pilot: Pilot, force: float = 0.0) -> int:
    pilot.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, force)
    return pilot.wait_for(ack_for(M.MAV_CMD_COMPONENT_ARM_DISARM)).result


def test_ardupilot_disarm_brake_and_loiter_on_the_throttle_stick(tmp_path):
    """A disarm in the air is refused (FAILED, as the SITL answers); BRAKE holds whatever the
    stick; LOITER follows the throttle stick: centred by RC_CHANNELS_OVERRIDE it holds, at 1300
    µs it descends at 2.5 m/s · 100/400, with no override (RC_CHANNELS chan3 1000, as the SITL
    reports it) at PILOT_SPEED_UP 2.5 m/s, lands and disarms DISARM_DELAY (10 s) later."""
    plant, pilot = ardupilot(tmp_path)
    try:
        assert latest(pilot, "EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
        rc = latest(pilot, "RC_CHANNELS")
        assert (rc.chancount, rc.chan1_raw, rc.chan3_raw, rc.chan5_raw) == (8, 1500, 1000, 1800)
        assert pilot.param("ATC_ANGLE_BOOST") == 1.0 and pilot.param("DISARM_DELAY") == 10.0
        assert disarm(pilot) == FAILED
        assert pilot.heartbeat_mode(AP_STABILIZE).base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

        assert pilot.set_mode(custom(), AP_BRAKE) == M.MAV_RESULT_ACCEPTED
        pilot.fly_for(1.0)
        here = position(pilot)
        pilot.fly_for(3.0)
        there = position(pilot)
        assert abs(there[2] - here[2]) < 0.05 and horizontal_m(here, there) < 0.05

        gcs = station(plant.port)
        centre = M.MAVLink_rc_channels_override_message(1, 1, 0, 0, 1500, 0, 0, 0, 0, 0)
        pilot.send(centre)  # from system 1: not the ground station (MAV_GCS_SYSID 255)
        assert latest(pilot, "RC_CHANNELS").chan3_raw == 1000
        assert pilot.set_mode(custom(), AP_LOITER) == M.MAV_RESULT_ACCEPTED

        def fly_with(override, seconds):
            for _ in range(round(seconds)):
                if override is not None:
                    gcs.send(override)
                pilot.fly_for(1.0)

        gcs.send(centre)
        assert latest(pilot, "RC_CHANNELS").chan3_raw == 1500
        fly_with(centre, 1.0)
        here = position(pilot)
        fly_with(centre, 3.0)
        there = position(pilot)
        assert abs(there[2] - here[2]) < 0.05 and horizontal_m(here, there) < 0.05

        low = M.MAVLink_rc_channels_override_message(1, 1, 0, 0, 1300, 0, 0, 0, 0, 0)
        fly_with(low, 1.0)
        h0 = pilot.altitude()
        fly_with(low, 2.0)
        assert (h0 - pilot.altitude()) / 2.0 == pytest.approx(2.5 * 100 / 400, rel=0.05)

        # No more overrides: 3 s (RC_OVERRIDE_TIME) later the stick is at its minimum again.
        pilot.fly_for(2.9)
        assert latest(pilot, "RC_CHANNELS", 0.2).chan3_raw == 1000
        pilot.fly_for(0.5)
        h0 = pilot.altitude()
        pilot.fly_for(0.5)
        assert (h0 - pilot.altitude()) / 0.5 == pytest.approx(2.5, rel=0.05), h0
        landed = pilot.wait_for(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                                and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 60)
        t_landed = pilot.sim_time()
        assert landed and abs(pilot.altitude()) < 0.1
        pilot.wait_for(armed_heartbeat(False), 60)
        assert pilot.sim_time() - t_landed == pytest.approx(10.0, abs=1.05)  # 1 Hz HEARTBEAT
    finally:
        assert plant.stop() == 0
    assert "auto disarm: landed, throttle low" in plant.stderr
    assert "disarm refused" in plant.stderr


def test_ardupilot_land_speeds_detector_and_disarm(tmp_path):
    """LAND descends at WPNAV_SPEED_DN (LAND_SPEED_HIGH 0) above LAND_ALT_LOW and LAND_SPEED
    below, says LANDING, detects the landing (1 s still with the throttle low) and disarms once
    spooled down; armed on the ground, a disarm is accepted."""
    plant, pilot = ardupilot(tmp_path)
    try:
        pilot.send(M.MAVLink_param_set_message(1, 1, b"LAND_ALT_LOW", 500.0,
                                               M.MAV_PARAM_TYPE_REAL32))
        assert pilot.set_mode(custom(), AP_LAND) == M.MAV_RESULT_ACCEPTED
        assert latest(pilot, "EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_LANDING
        pilot.fly_for(0.7)  # the speed up
        h0 = pilot.altitude()
        pilot.fly_for(1.0)
        assert (h0 - pilot.altitude()) == pytest.approx(1.5, rel=0.05)
        while pilot.altitude() > 3.0:
            pilot.fly_for(0.1)
        h0 = pilot.altitude()
        pilot.fly_for(2.0)
        assert (h0 - pilot.altitude()) / 2.0 == pytest.approx(0.5, rel=0.05)
        pilot.wait_for(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                       and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 60)
        pilot.wait_for(armed_heartbeat(False), 30)
        assert any(map(statustext("LAND: landed, disarming"), pilot.log))
        # Armed on the ground (landed): a disarm is accepted.
        pilot.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert pilot.wait_for(ack_for(M.MAV_CMD_COMPONENT_ARM_DISARM)).result == 0
        pilot.fly_for(0.5)
        assert disarm(pilot) == M.MAV_RESULT_ACCEPTED
        pilot.wait_for(armed_heartbeat(False), 30)
    finally:
        assert plant.stop() == 0
    times = [float(x) for x in re.findall(r"t=([0-9.]+) s: (?:LAND: landed\b|disarmed)",
                                          plant.stderr)]
    assert times[1] - times[0] == pytest.approx(0.5, abs=0.01)  # MOT_SPOOL_TIME


def test_ardupilot_guided_targets_boost_timeout_and_ekf(tmp_path):
    """GUIDED's SET_ATTITUDE_TARGET as ArduPilot takes it: mixed rate-ignore bits or a
    non-unit quaternion stop and hold; an attitude target turns on at its body rate until
    GUID_TIMEOUT, then levels at the target's heading; thrust is boosted by 1/cos(tilt) with
    ATC_ANGLE_BOOST 1; EKF_STATUS_REPORT's flags follow the position fix (SIM_GPS_DISABLE)."""
    plant, pilot = ardupilot(tmp_path)
    try:
        assert latest(pilot, "EKF_STATUS_REPORT").flags == 831  # measured on the SITL
        pilot.send(M.MAVLink_param_set_message(1, 1, b"GUID_OPTIONS", 8.0,
                                               M.MAV_PARAM_TYPE_REAL32))
        assert pilot.set_mode(custom(), AP_GUIDED) == M.MAV_RESULT_ACCEPTED
        tilted = list(quat.from_euler(math.radians(20.0), 0.0, 0.0))

        def target(q, mask, rates=(0.0, 0.0, 0.0), thrust=None):
            t_ms = round(pilot.sim_time() * 1000)
            pilot.send(M.MAVLink_set_attitude_target_message(
                t_ms, 1, 1, mask, q, *rates, pilot.hover if thrust is None else thrust))

        # Refused shapes: the vehicle stays level where it is.
        here = position(pilot)
        for mask, q in ((1 | 2, tilted), (0, [1.005, 0.0, 0.0, 0.0])):
            for _ in range(25):
                target(q, mask)
                pilot.fly_for(0.04)
            roll = quat.as_euler(tuple(pilot.state.attitude_quaternion))[0]
            assert abs(roll) < math.radians(1)
        assert horizontal_m(here, position(pilot)) < 0.05

        # Angle boost: 20 deg of roll at the hover thrust holds the height (without the boost it
        # sinks at g (cos 20 - 1) = -0.59 m/s^2).
        def climb_after(seconds):
            for _ in range(round(seconds / 0.04)):
                target(tilted, 0)
                pilot.fly_for(0.04)
            return -pilot.state.vz * 0.01

        climb_after(0.5)
        v0 = -pilot.state.vz * 0.01
        assert abs(climb_after(1.0) - v0) < 0.1
        pilot.send(M.MAVLink_param_set_message(1, 1, b"ATC_ANGLE_BOOST", 0.0,
                                               M.MAV_PARAM_TYPE_REAL32))
        v0 = climb_after(0.3)
        assert climb_after(1.0) - v0 == pytest.approx(9.80665 * (math.cos(math.radians(20)) - 1),
                                                      rel=0.15)
        pilot.send(M.MAVLink_param_set_message(1, 1, b"ATC_ANGLE_BOOST", 1.0,
                                               M.MAV_PARAM_TYPE_REAL32))

        # One level target turning at 0.2 rad/s: the target turns on by itself until the timeout.
        level = list(quat.IDENTITY)
        for _ in range(25):
            target(level, 0)
            pilot.fly_for(0.04)
        target(level, 0, (0.0, 0.0, 0.2))
        sent = pilot.sim_time()
        pilot.fly_for(2.0)
        yaw = quat.as_euler(tuple(pilot.state.attitude_quaternion))[2]
        assert yaw == pytest.approx(0.2 * (pilot.sim_time() - sent), abs=0.05)
        pilot.wait_for(statustext("timeout"), 30)
        yaw_out = 0.2 * (pilot.sim_time() - sent)
        pilot.fly_for(2.0)
        roll, pitch, yaw = quat.as_euler(tuple(pilot.state.attitude_quaternion))
        assert abs(roll) < math.radians(2) and abs(pitch) < math.radians(2)
        assert yaw == pytest.approx(yaw_out, abs=0.05)  # levelled at the target's heading
        assert abs(pilot.state.vz) < 10  # cm/s: climb rate zero

        # The position fix removed, and back.
        pilot.send(M.MAVLink_param_set_message(1, 1, b"SIM_GPS_DISABLE", 1.0,
                                               M.MAV_PARAM_TYPE_REAL32))
        pilot.fly_for(0.5)
        assert latest(pilot, "EKF_STATUS_REPORT").flags == 167
        pilot.send(M.MAVLink_param_set_message(1, 1, b"SIM_GPS1_ENABLE", 1.0,
                                               M.MAV_PARAM_TYPE_REAL32))
        pilot.fly_for(0.5)
        assert latest(pilot, "EKF_STATUS_REPORT").flags == 831
    finally:
        assert plant.stop() == 0
    assert "handler errors 0" in plant.stderr
