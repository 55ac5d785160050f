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
import time

import pytest
from test_plant_server import TICK_US, Client, PlantProcess, ack_for, of_type, statustext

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
        def rolling():
            roll = quat.as_euler(tuple(pilot.state.attitude_quaternion))[0]
            return (0.1, 0.0, 0.0), Pilot.law(pilot)[1] / math.cos(roll)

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
