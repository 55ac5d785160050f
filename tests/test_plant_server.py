"""`eigenquad plant` as a real process on real loopback sockets, driven by a pymavlink client.

No mocks: each test starts ``python -m eigenquad.cli plant`` on a free port and talks MAVLink 2 to
it over UDP (TCP for the PX4 simulator protocol).
"""

from __future__ import annotations

import math
import os
import random
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from eigenquad_core import link

M = link.mavlink
ROOT = Path(__file__).resolve().parents[1]
TICK_US = 4000  # default control period, 250 Hz


def hover_commands() -> list[float]:
    """The default airframe's hover commands (the plant's own motor model)."""
    from mixer.airframe import load_airframe
    from sitl_plant.plant import Plant

    motors = Plant(load_airframe("default")).dynamics.motors
    return [m.command_for_speed(m.hover_speed) for m in motors]


HOVER = hover_commands()[0]


def free_port(kind=socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class PlantProcess:
    """``eigenquad plant`` in a subprocess; stderr goes to a file (read with :attr:`stderr`)."""

    def __init__(self, tmp_path: Path, *args: str, port: int | None = None, tcp: bool = False):
        self.port = port or free_port(socket.SOCK_STREAM if tcp else socket.SOCK_DGRAM)
        scheme = "tcpin" if tcp else "udpin"
        self.err_path = tmp_path / f"plant-{self.port}.err"
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "eigenquad.cli", "plant", "--connect",
             f"{scheme}:127.0.0.1:{self.port}", *args],
            stdout=subprocess.DEVNULL, stderr=open(self.err_path, "w"), env=env, cwd=ROOT)

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()

    def wait_ready(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while "waiting for a heartbeat" not in self.stderr:
            assert self.proc.poll() is None, f"plant exited: {self.stderr}"
            assert time.monotonic() < deadline, f"plant not ready: {self.stderr}"
            time.sleep(0.05)

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"plant did not stop on SIGTERM: {self.stderr}") from None


class Client:
    """A pymavlink client on its own UDP socket; answers lockstep ticks while it pumps."""

    def __init__(self, port: int, sysid: int = 1, compid: int = 191):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.dst = ("127.0.0.1", port)
        self.mav = link.make_mav(sysid, compid)
        self.rx = link.make_mav(sysid, compid)
        self.commands = [0.0] * 4
        self.armed = False
        self.answering = True
        self.sact = False  # answer with SET_ACTUATOR_CONTROL_TARGET instead
        self.answer_before: int | None = None  # answer only ticks earlier than this (µs)
        self.before_answer = None  # called with the tick time, before the answer is sent
        self.sensor_times: list[int] = []
        self.answered: list[int] = []
        self.log: list = []
        self.unseen: list = []  # received, not yet looked at by wait_for/collect

    def send(self, msg) -> None:
        self.sock.sendto(link.pack(self.mav, msg), self.dst)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.dst)

    def heartbeat(self) -> None:
        self.send(link.heartbeat(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0,
                                 M.MAV_STATE_ACTIVE))

    def command(self, command: int, *params: float, system: int = 1, component: int = 1):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(system, component, command, 0, *p))

    def batch(self, timeout: float) -> list:
        self.sock.settimeout(timeout)
        try:
            data = self.sock.recv(65535)
        except TimeoutError:
            return []
        msgs = self.rx.parse_buffer(data) or []
        for m in msgs:
            self.log.append(m)
            self.unseen.append(m)
            if m.get_type() == "HIL_SENSOR":
                self._sensor(m.time_usec)
        return msgs

    def _sensor(self, t_us: int) -> None:
        self.sensor_times.append(t_us)
        if t_us % TICK_US or not self.answering:
            return
        if self.answer_before is not None and t_us >= self.answer_before:
            return
        if self.before_answer is not None:
            self.before_answer(t_us)
        if self.sact:
            self.send(link.set_actuator_control_target(t_us * 1e-6, self.commands, 1, 1))
        else:
            self.send(link.hil_actuator_controls(t_us * 1e-6, self.commands, self.armed, True))
        self.answered.append(t_us)

    def wait_for(self, pred, timeout: float = 10.0):
        """The first message (not looked at before) that satisfies ``pred``."""
        deadline = time.monotonic() + timeout
        while True:
            while self.unseen:
                m = self.unseen.pop(0)
                if pred(m):
                    return m
            if time.monotonic() > deadline:
                raise AssertionError("expected message did not arrive")
            self.batch(0.05)

    def collect(self, seconds: float) -> list:
        """Everything not looked at before plus what arrives within ``seconds``."""
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            self.batch(min(remaining, 0.05))
        out, self.unseen = self.unseen, []
        return out

    def start(self, timeout: float = 10.0) -> None:
        """Heartbeat until the plant streams."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.heartbeat()
            if self.batch(0.3):
                return
        raise AssertionError("the plant does not answer our heartbeat")


def of_type(name: str):
    return lambda m: m.get_type() == name


def ack_for(command: int):
    return lambda m: m.get_type() == "COMMAND_ACK" and m.command == command


def armed_heartbeat(armed: bool):
    return lambda m: (m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                      and bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed)


def statustext(part: str):
    return lambda m: m.get_type() == "STATUSTEXT" and part in m.text


def summary_counts(stderr: str) -> dict:
    line = [x for x in stderr.splitlines() if " simulated in " in x][-1]
    counts = {}
    for key in ("bad packets", "bad values", "unknown", "failsafe events"):
        counts[key] = int(line.split(key + " ")[1].split(",")[0].split(";")[0])
    return counts


# --- 1: silent until a heartbeat, then a quadrotor with an IMU ----------------------------------


def test_silent_until_heartbeat_then_streams(tmp_path):
    plant = PlantProcess(tmp_path)
    try:
        plant.wait_ready()
        c = Client(plant.port)
        c.send(M.MAVLink_param_request_list_message(9, 1))  # not a heartbeat, not for it
        assert c.collect(0.5) == []
        c.heartbeat()
        hb = c.wait_for(of_type("HEARTBEAT"))
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_GENERIC
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == M.MAV_STATE_STANDBY
        sensors = [c.wait_for(of_type("HIL_SENSOR")) for _ in range(20)]
        # The first sample since the plant started says its state was (re)set (bit 31).
        assert sensors[0].fields_updated == link.ALL_SENSOR_FIELDS | link.RESET_FIELD
        for s in sensors:
            assert s.fields_updated & ~link.RESET_FIELD == link.ALL_SENSOR_FIELDS and s.id == 0
            assert -10.1 < s.zacc < -9.5 and abs(s.xacc) < 0.3 and abs(s.yacc) < 0.3
            assert 950 < s.abs_pressure < 960  # ISA at 488 m
        gps = c.wait_for(of_type("HIL_GPS"))
        assert gps.fix_type == 3 and abs(gps.lat * 1e-7 - 47.397742) < 1e-5
    finally:
        assert plant.stop() == 0
    assert "simulated in" in plant.stderr


# --- 2-4: one lockstep plant ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory):
    plant = PlantProcess(tmp_path_factory.mktemp("lockstep"), "--actuator-timeout", "5")
    plant.wait_ready()
    c = Client(plant.port)
    c.start()
    yield plant, c
    assert plant.stop() == 0


def test_lockstep_advances_one_period_per_answer(lockstep):
    plant, c = lockstep
    c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec >= 100_000)
    start = len(c.sensor_times)
    c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec >= 200_000)
    times = c.sensor_times[start:]
    assert np.all(np.diff(times) == 1000)  # every IMU sample, none skipped or repeated
    ticks = [t for t in times if t % TICK_US == 0]
    assert np.all(np.diff(ticks) == TICK_US)
    # Stop answering: simulated time stops at the unanswered tick.
    hold = (c.sensor_times[-1] // TICK_US + 2) * TICK_US
    c.answer_before = hold
    c.collect(1.0)
    assert max(c.sensor_times) == hold
    assert c.sensor_times.count(hold) == 1
    # Answer it: exactly one period more, then on.
    c.answer_before = None
    c.send(link.hil_actuator_controls(hold * 1e-6, c.commands, c.armed, True))
    c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec >= hold + 3 * TICK_US)
    after = c.sensor_times[c.sensor_times.index(hold):]
    assert np.all(np.diff(after) == 1000)
    # SET_ACTUATOR_CONTROL_TARGET answers a tick as well (it has no time to match).
    c.sact = True
    start = len(c.sensor_times)
    n = len(c.answered)
    c.wait_for(lambda m: len(c.answered) >= n + 100)
    c.sact = False
    assert np.all(np.diff(c.sensor_times[start:]) == 1000)
    assert "failsafe" not in plant.stderr


def test_arm_disarm_and_commands(lockstep):
    plant, c = lockstep
    c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ack = c.wait_for(ack_for(M.MAV_CMD_COMPONENT_ARM_DISARM))
    assert ack.result == M.MAV_RESULT_ACCEPTED and ack.target_system == 1
    assert ack.target_component == 191
    c.wait_for(armed_heartbeat(True))
    assert [m for m in c.log if m.get_type() == "STATUSTEXT" and m.text == "armed"]
    # Unknown command: UNSUPPORTED.
    c.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
    assert c.wait_for(ack_for(M.MAV_CMD_DO_SET_MODE)).result == M.MAV_RESULT_UNSUPPORTED
    # For another system or component: ignored, no ACK, still armed.
    c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, system=42)
    c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, component=99)
    got = c.collect(0.5)
    assert not [m for m in got if m.get_type() == "COMMAND_ACK"]
    c.wait_for(armed_heartbeat(True))
    # Streams: SERVO_OUTPUT_RAW on request, AUTOPILOT_VERSION once.
    c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 20000)
    ack = c.wait_for(ack_for(M.MAV_CMD_SET_MESSAGE_INTERVAL))
    assert ack.result == M.MAV_RESULT_ACCEPTED
    c.wait_for(of_type("SERVO_OUTPUT_RAW"))
    c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, -1)
    c.wait_for(ack_for(M.MAV_CMD_SET_MESSAGE_INTERVAL))
    c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert c.wait_for(ack_for(M.MAV_CMD_REQUEST_MESSAGE)).result == M.MAV_RESULT_ACCEPTED
    assert c.wait_for(of_type("AUTOPILOT_VERSION")).uid == 1
    # Disarm.
    c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert c.wait_for(ack_for(M.MAV_CMD_COMPONENT_ARM_DISARM)).result == M.MAV_RESULT_ACCEPTED
    c.wait_for(armed_heartbeat(False))


def _servos_from(c: Client, t_us: int) -> list[list[float]]:
    """Motor outputs (SERVO_OUTPUT_RAW) the plant reports for the 0.1 s of simulated time after
    t_us (they are sent on simulated time, so a slow machine sees the same ones)."""
    mark = len(c.log)
    c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec >= t_us + 100_000,
               timeout=60.0)
    return [_servo_commands(m) for m in c.log[mark:] if m.get_type() == "SERVO_OUTPUT_RAW"
            and m.time_usec > t_us + 20_000]


def test_motors_turn_only_when_armed_with_safety_armed_and_stale_commands_do_not_advance(
        tmp_path):
    """Lockstep: a command without SAFETY_ARMED in its mode leaves the motors stopped, as does a
    disarmed plant whatever the commands say; a command with an old time_usec does not answer
    the tick the plant waits on."""
    plant = PlantProcess(tmp_path, "--scenario", "hover", "--actuator-timeout", "30")
    try:
        plant.wait_ready()
        c = Client(plant.port)
        c.commands, c.armed = [0.6] * 4, False  # mode without SAFETY_ARMED
        c.start()
        c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 20000)
        c.wait_for(ack_for(M.MAV_CMD_SET_MESSAGE_INTERVAL), timeout=30.0)
        servos = _servos_from(c, max(c.sensor_times))
        assert len(servos) >= 3 and all(x == [0.0] * 4 for x in servos), servos
        c.armed = True  # the same commands, SAFETY_ARMED: the motors run them
        servos = _servos_from(c, max(c.sensor_times) + 20_000)
        assert servos and all(x == pytest.approx([0.6] * 4, abs=1e-3) for x in servos), servos
        c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)  # disarmed: stopped, whatever we send
        c.wait_for(ack_for(M.MAV_CMD_COMPONENT_ARM_DISARM), timeout=30.0)
        servos = _servos_from(c, max(c.sensor_times) + 20_000)
        assert servos and all(x == [0.0] * 4 for x in servos), servos
        # A stale time_usec: the plant keeps waiting for the tick it sent.
        hold = (max(c.sensor_times) // TICK_US + 5) * TICK_US
        c.answer_before = hold
        c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec == hold, timeout=60.0)
        for old in (hold - TICK_US, hold - 2 * TICK_US, 0):
            c.send(link.hil_actuator_controls(old * 1e-6, c.commands, True, True))
        c.collect(0.3)
        assert max(c.sensor_times) == hold
        c.send(link.hil_actuator_controls(hold * 1e-6, c.commands, True, True))
        c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec > hold, timeout=60.0)
    finally:
        assert plant.stop() == 0
    assert "failsafe on" not in plant.stderr and "failsafe events 0" in plant.stderr


def _param(c: Client, name: str, timeout: float = 5.0):
    return c.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, timeout)


def test_params_list_set_read(lockstep):
    plant, c = lockstep
    c.send(M.MAVLink_param_request_list_message(1, 1))
    first = c.wait_for(of_type("PARAM_VALUE"))
    values = {first.param_index: first}
    while len(values) < first.param_count:
        m = c.wait_for(of_type("PARAM_VALUE"))
        values[m.param_index] = m
    assert sorted(values) == list(range(first.param_count))
    names = {m.param_id: m.param_value for m in values.values()}
    assert all(len(n) <= 16 for n in names)
    assert names["SIM_ACT_TIMEOUT"] == pytest.approx(5.0)
    assert names["SIM_FS_CMD"] == 0.0 and names["SIM_IMU_RATE"] == 1000.0
    assert {"SIM_NOISE", "SIM_CTRL_RATE"} <= set(names)
    # Set and read back (by name and by index).
    c.send(M.MAVLink_param_set_message(1, 1, b"SIM_FS_CMD", 0.25, M.MAV_PARAM_TYPE_REAL32))
    assert _param(c, "SIM_FS_CMD").param_value == pytest.approx(0.25)
    c.send(M.MAVLink_param_request_read_message(1, 1, b"SIM_FS_CMD", -1))
    assert _param(c, "SIM_FS_CMD").param_value == pytest.approx(0.25)
    index = next(i for i, m in values.items() if m.param_id == "SIM_FS_CMD")
    c.send(M.MAVLink_param_request_read_message(1, 1, b"", index))
    m = _param(c, "SIM_FS_CMD")
    assert m.param_index == index and m.param_count == first.param_count
    # Read-only: answered with the unchanged value.  Out of range: unchanged.
    c.send(M.MAVLink_param_set_message(1, 1, b"SIM_IMU_RATE", 5.0, M.MAV_PARAM_TYPE_REAL32))
    assert _param(c, "SIM_IMU_RATE").param_value == 1000.0
    c.send(M.MAVLink_param_set_message(1, 1, b"SIM_FS_CMD", 3.0, M.MAV_PARAM_TYPE_REAL32))
    assert _param(c, "SIM_FS_CMD").param_value == pytest.approx(0.25)
    # For another system: ignored.
    c.send(M.MAVLink_param_set_message(7, 1, b"SIM_FS_CMD", 0.5, M.MAV_PARAM_TYPE_REAL32))
    assert not [m for m in c.collect(0.3) if m.get_type() == "PARAM_VALUE"]
    c.send(M.MAVLink_param_set_message(1, 0, b"SIM_FS_CMD", 0.0, M.MAV_PARAM_TYPE_REAL32))
    assert _param(c, "SIM_FS_CMD").param_value == 0.0


def test_timesync_answers_with_simulated_time(lockstep):
    plant, c = lockstep
    c.send(M.MAVLink_timesync_message(0, 123456789))
    m = c.wait_for(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789)
    assert m.tc1 > 0 and m.tc1 % 1_000_000 == 0  # ns of simulated time, whole ms steps


# --- 5: real-time actuator failsafe ---------------------------------------------------------------


def _servo_commands(m) -> list[float]:
    return [(getattr(m, f"servo{i}_raw") - 1000) / 1000 for i in range(1, 5)]


def test_realtime_failsafe_engages_and_recovers(tmp_path):
    result = tmp_path / "rt.npz"
    plant = PlantProcess(tmp_path, "--realtime", "--scenario", "hover", "--actuator-timeout",
                         "0.5", "--result", str(result))
    try:
        plant.wait_ready()
        c = Client(plant.port)
        c.answering = False
        c.start()
        c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 20000)
        c.wait_for(ack_for(M.MAV_CMD_SET_MESSAGE_INTERVAL))
        hover = _servo_commands(c.wait_for(of_type("SERVO_OUTPUT_RAW")))  # starts armed, hovering
        assert min(hover) > 0.3

        def fly(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                c.send(link.hil_actuator_controls(0.0, hover, True))
                c.batch(0.004)

        fly(1.0)
        t_stop = max(c.sensor_times) * 1e-6  # the plant's clock at our last command
        m = c.wait_for(statustext("failsafe on"), timeout=30.0)
        assert m.severity <= M.MAV_SEVERITY_CRITICAL
        # Engaged after the 0.5 s timeout, on the plant's own (real-time) clock.
        t_fs = float(re.search(r"t=([0-9.]+) s: failsafe on", plant.stderr).group(1))
        assert 0.5 <= t_fs - t_stop <= 0.6, (t_fs, t_stop)
        servo = c.wait_for(of_type("SERVO_OUTPUT_RAW"))
        assert _servo_commands(servo) == [0.0] * 4
        # Motors stay stopped while no command comes: every SERVO_OUTPUT_RAW (50 Hz) says so.
        mark = len(c.log)
        c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec * 1e-6 > t_fs + 0.3,
                   timeout=30.0)
        servos = [_servo_commands(m) for m in c.log[mark:] if m.get_type() == "SERVO_OUTPUT_RAW"]
        assert len(servos) >= 10 and all(x == [0.0] * 4 for x in servos), servos
        fly(0.3)
        assert any(statustext("failsafe off")(m) for m in c.log)
        c.log.clear()
        fly(0.2)
        servos = [_servo_commands(m) for m in c.log if m.get_type() == "SERVO_OUTPUT_RAW"]
        assert servos and servos[-1] == pytest.approx(hover, abs=1e-3)
    finally:
        assert plant.stop() == 0
    r = np.load(result)
    assert int(r["failsafe_events"]) == 1
    motors = r["commands"]
    assert motors.shape[1] == 4 and np.isfinite(motors).all()
    off = np.all(motors == 0.0, axis=1)
    assert 10 <= off.sum()  # some 100 Hz rows with the motors stopped
    assert np.all(motors[-5:] > 0.3)  # and running again at the end
    assert "failsafe on" in plant.stderr and "failsafe off" in plant.stderr


def test_lockstep_timeout_runs_real_time_until_a_new_companion_answers(tmp_path):
    result = tmp_path / "ls.npz"
    plant = PlantProcess(tmp_path, "--scenario", "hover", "--actuator-timeout", "0.3",
                         "--result", str(result))
    try:
        plant.wait_ready()
        c = Client(plant.port)
        c.commands, c.armed = hover_commands(), True
        c.start()
        # Fail safe to near hover thrust rather than falling out of the sky: a value none of
        # our commands has, so that the record tells the failsafe from our commands.
        fs = round(0.95 * HOVER, 3)
        c.send(M.MAVLink_param_set_message(1, 1, b"SIM_FS_CMD", fs, M.MAV_PARAM_TYPE_REAL32))
        fs_command = _param(c, "SIM_FS_CMD").param_value
        assert fs_command == pytest.approx(fs, abs=1e-6)
        assert all(abs(x - fs_command) > 1e-3 for x in c.commands)
        c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec >= 200_000,
                   timeout=60.0)
        c.answering = False  # the companion dies
        t_stop = time.monotonic()
        c.wait_for(statustext("failsafe on"), timeout=30.0)
        assert time.monotonic() - t_stop >= 0.25  # not before the 0.3 s timeout
        # Real time while nobody answers: simulated time keeps pace with the wall clock.
        t0, w0 = max(c.sensor_times), time.monotonic()
        c.collect(1.0)
        advanced, wall = (max(c.sensor_times) - t0) * 1e-6, time.monotonic() - w0
        assert 0.5 * wall < advanced < 1.5 * wall, (advanced, wall)
        # A new companion on a new socket: lockstep resumes with it.
        d = Client(plant.port)
        d.commands, d.armed = hover_commands(), True
        d.start()
        d.wait_for(statustext("failsafe off"), timeout=30.0)
        d.send(M.MAVLink_param_set_message(1, 1, b"SIM_ACT_TIMEOUT", 30.0,
                                           M.MAV_PARAM_TYPE_REAL32))
        assert _param(d, "SIM_ACT_TIMEOUT").param_value == pytest.approx(30.0)
        d.collect(0.2)
        ticks = [t for t in d.sensor_times[-200:] if t % TICK_US == 0]
        assert len(ticks) > 10 and np.all(np.diff(ticks) == TICK_US)
        # Lockstep: the plant stops at the first tick we do not answer, and waits.
        hold = (max(d.sensor_times) // TICK_US + 50) * TICK_US
        d.answer_before = hold
        d.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec == hold, timeout=60.0)
        d.collect(0.3)
        assert max(d.sensor_times) == hold
    finally:
        assert plant.stop() == 0
    r = np.load(result)
    assert int(r["failsafe_events"]) == 1 and not bool(r["crashed"])
    applied = np.all(np.abs(r["commands"] - fs_command) < 1e-6, axis=1)
    assert applied.sum() >= 10  # the failsafe command applied, 100 Hz rows for ~1 s
    assert plant.stderr.count("failsafe on") == 1


# --- 6: bad input while flying in lockstep --------------------------------------------------------


def _repack(msgid: int, payload: bytes, crc_extra: int, sysid=1, compid=191, seq=0) -> bytes:
    """A MAVLink 2 packet with a valid CRC around any payload (wrong lengths included)."""
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid,
                         msgid & 0xFFFF, msgid >> 16)
    crc = M.x25crc(header[1:] + payload + bytes([crc_extra])).crc
    return header + payload + struct.pack("<H", crc)


def _fuzz(rng: random.Random, mav, t_us: int, valid: list[bytes], harmless: list[bytes]) -> bytes:
    """One bad datagram.  ``valid`` packets are only ever sent broken; ``harmless`` ones (that
    cannot disarm or stop the motors) also with wrong lengths and valid CRCs, or inside junk."""
    kind = rng.randrange(10)
    nan = rng.choice([math.nan, math.inf, -math.inf])
    if kind == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280)))
    if kind == 1:  # bad CRC: one byte changed
        b = bytearray(rng.choice(valid))
        b[rng.randrange(1, len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    if kind == 2:  # truncated
        b = rng.choice(valid)
        return b[: rng.randrange(1, len(b) - 1)]
    if kind == 3:  # the tick's answer with a NaN/inf motor command (valid CRC)
        cmd = [HOVER] * 4
        cmd[rng.randrange(4)] = nan
        return link.pack(mav, link.hil_actuator_controls(t_us * 1e-6, cmd, True, True))
    if kind == 4:
        cmd = [HOVER] * 4
        cmd[rng.randrange(4)] = nan
        return link.pack(mav, link.set_actuator_control_target(t_us * 1e-6, cmd, 1, 1))
    if kind == 5:  # for other systems / components
        target = rng.choice([(7, 1), (1, 50), (200, 0)])
        if rng.random() < 0.5:
            msg = M.MAVLink_command_long_message(*target, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                 0, 0, 0, 0, 0, 0, 0)
        else:
            msg = M.MAVLink_param_set_message(*target, b"SIM_FS_CMD", 0.9, 9)
        return link.pack(mav, msg)
    if kind == 6:  # wrong length, valid CRC (shorter or longer than the message)
        b = rng.choice(harmless)
        msgid = b[7] | b[8] << 8 | b[9] << 16
        payload = b[10:-2]
        payload = (payload[: rng.randrange(len(payload))] if rng.random() < 0.5
                   else payload + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))))
        return _repack(msgid, payload, M.mavlink_map[msgid].crc_extra)
    if kind == 7:  # non-finite values addressed to the plant
        if rng.random() < 0.5:
            return link.pack(mav, M.MAVLink_param_set_message(1, 1, b"SIM_FS_CMD", nan, 9))
        return link.pack(mav, M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, 0, 0, 0, 0, 0, 0))
    if kind == 8:  # garbage around a packet, and two packets in one datagram
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 30)))
        return junk + rng.choice(harmless) + junk
    # unknown message id with a plausible header
    return _repack(rng.choice([9999, 60000, 42000]), bytes(rng.randrange(256) for _ in range(20)),
                   rng.randrange(256))


FUZZ_DATAGRAMS = 100_000


def test_bad_input_while_flying(tmp_path):
    """100,000 malformed, mutated and foreign datagrams through a lockstep hover: counted, never
    applied, the lockstep and the arming intact.  The actuator timeout is 10 s of wall time, not
    0.5 s: this is about bad input, not the machine's speed (a test client slowed by a loaded
    machine once left a tick unanswered for 0.5 s, and the failsafe counted it)."""
    result = tmp_path / "fuzz.npz"
    plant = PlantProcess(tmp_path, "--scenario", "hover", "--result", str(result),
                         "--actuator-timeout", "10")
    rng = random.Random(3)
    try:
        plant.wait_ready()
        c = Client(plant.port)
        c.commands, c.armed = [HOVER] * 4, True
        c.start()
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a second, foreign sender
        valid = [link.pack(c.mav, m) for m in (
            link.hil_actuator_controls(0.5, [HOVER] * 4, True, True),
            link.set_actuator_control_target(0.5, [HOVER] * 4, 1, 1),
            M.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))]
        harmless = [link.pack(c.mav, m) for m in (
            M.MAVLink_param_set_message(1, 1, b"SIM_NOISE", 1.0, 9),
            M.MAVLink_param_request_list_message(3, 1),
            M.MAVLink_statustext_message(6, b"hello"),
            link.heartbeat(6, 8, 0, 0))]
        valid += harmless
        sent = 0

        def before_answer(t_us):
            nonlocal sent
            for _ in range(30):
                data = _fuzz(rng, c.mav, t_us, valid, harmless)
                if rng.random() < 0.1:
                    other.sendto(data, c.dst)
                else:
                    c.send_raw(data)
                sent += 1

        c.before_answer = before_answer
        c.wait_for(lambda m: sent >= FUZZ_DATAGRAMS, timeout=180.0)
        c.before_answer = None
        text = c.wait_for(statustext("link errors"), timeout=10.0).text
        assert "bad packets" in text and "bad values" in text
        # Still in lockstep and still armed (the disarms were for other systems).
        n = len(c.answered)
        c.wait_for(lambda m: len(c.answered) >= n + 50)
        c.wait_for(armed_heartbeat(True))
        c.send(M.MAVLink_param_request_read_message(1, 1, b"SIM_FS_CMD", -1))
        assert _param(c, "SIM_FS_CMD").param_value == 0.0
        assert np.all(np.diff(c.sensor_times) == 1000)
    finally:
        assert plant.stop() == 0
    assert sent >= FUZZ_DATAGRAMS
    counts = summary_counts(plant.stderr)
    assert counts["bad packets"] > 1000 and counts["bad values"] > 1000
    assert counts["failsafe events"] == 0  # no tick left unanswered for 10 s
    r = np.load(result)
    assert np.isfinite(r["commands"]).all() and int(r["bad_commands"]) == 0
    assert int(r["bad_packets"]) == counts["bad packets"]
    assert int(r["bad_values"]) == counts["bad values"]
    assert not bool(r["crashed"])
    assert np.all(r["commands"][-1] == pytest.approx(HOVER, abs=1e-6))


# --- 7: two lockstep runs, one seed: the same messages ------------------------------------------


def _lockstep_run(tmp_path: Path, seed: int) -> list[tuple[int, bytes]]:
    plant = PlantProcess(tmp_path, "--seed", str(seed), "--duration", "2")
    try:
        plant.wait_ready()
        c = Client(plant.port)

        def script(t_us):  # everything the client does is a function of simulated time
            if t_us == 100_000:
                c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                c.armed, c.commands = True, [0.8] * 4
            if t_us == 400_000:
                c.commands = [0.5, 0.52, 0.5, 0.52]
            if t_us == 1_200_000:
                c.send(M.MAVLink_param_set_message(1, 1, b"SIM_NOISE", 2.0, 9))
                c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 10000)

        c.before_answer = script
        c.start()
        deadline = time.monotonic() + 20
        while plant.proc.poll() is None and time.monotonic() < deadline:
            c.batch(0.05)
        c.collect(0.2)
        assert plant.stop() == 0
    finally:
        plant.stop()
    out = [(m.get_msgId(), bytes(m.get_msgbuf()[10:-2])) for m in c.log
           if m.get_type() != "TIMESYNC"]
    assert max(c.sensor_times) == 2_000_000
    return out


def test_lockstep_runs_repeat_exactly(tmp_path):
    a = _lockstep_run(tmp_path, 5)
    b = _lockstep_run(tmp_path, 5)
    assert len(a) > 2000
    assert a == b
    ids = {i for i, _ in a}
    assert {M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_COMMAND_ACK,
            M.MAVLINK_MSG_ID_PARAM_VALUE, M.MAVLINK_MSG_ID_STATUSTEXT} <= ids


# --- 8: the PX4 simulator protocol over TCP ----------------------------------------------------


def test_px4_sim_protocol_lockstep_over_tcp(tmp_path):
    plant = PlantProcess(tmp_path, "--protocol", "px4-sim", "--actuator-timeout", "5",
                         "--scenario", "takeoff", tcp=True)
    try:
        plant.wait_ready()
        sock = socket.create_connection(("127.0.0.1", plant.port), timeout=5)
        mav, rx = link.make_mav(1, 1), link.make_mav(1, 1)
        armed = M.MAV_MODE_FLAG_SAFETY_ARMED | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        sock.sendall(link.pack(mav, link.heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4,
                                                   armed, M.MAV_STATE_ACTIVE)))
        times, types = [], set()

        def pump(answer: bool, seconds: float, until: int | None = None):
            end = time.monotonic() + seconds
            sock.settimeout(0.05)
            while time.monotonic() < end and (until is None or len(times) < until):
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    continue
                assert data, "plant closed the connection"
                for m in rx.parse_buffer(data) or ():
                    types.add(m.get_type())
                    if m.get_type() == "HIL_SENSOR":
                        times.append(m.time_usec)
                        if answer:
                            sock.sendall(link.pack(mav, link.hil_actuator_controls(
                                m.time_usec * 1e-6, [HOVER] * 4, True, True)))

        pump(True, 60.0, until=500)
        assert len(times) >= 500 and np.all(np.diff(times) == 1000)  # every sensor answered
        assert {"HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION"} <= types
        assert "HEARTBEAT" not in types and "SYS_STATUS" not in types
        n = len(times)
        pump(False, 0.5)  # one more sensor answers our last command; nothing after it
        assert len(times) == n + 1 and times[-1] == times[-2] + 1000
    finally:
        assert plant.stop() == 0
    assert "t=0.000 s: armed" in plant.stderr  # from the flight stack's HEARTBEAT


# --- 9: usage errors -----------------------------------------------------------------------


@pytest.mark.parametrize("args", [["--connect", "nonsense"], ["--control-rate", "300"]])
def test_usage_errors_are_one_line(args):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "eigenquad.cli", "plant", *args], env=env,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "error" in r.stderr


# --- the command protocol and ground-station telemetry (issue 7) --------------------------------

NAN = math.nan


def command_int(c: Client, command: int, *params: float) -> None:
    """COMMAND_INT to (1, 1): param1..4, x, y (int32), z."""
    p = list(params) + [0.0] * (7 - len(params))
    c.send(M.MAVLink_command_int_message(1, 1, 0, command, 0, 0, p[0], p[1], p[2], p[3],
                                         int(p[4]), int(p[5]), p[6]))


def test_command_protocol_nan_in_reserved_parameters(tmp_path):
    """As MAVSDK sends them: NaN in every parameter a command does not use is accepted; a NaN
    where the command uses the value is DENIED with a STATUSTEXT naming the command and the
    parameter, and counted; every COMMAND_LONG and COMMAND_INT addressed to the plant gets one
    COMMAND_ACK."""
    plant = PlantProcess(tmp_path)
    try:
        plant.wait_ready()
        c = Client(plant.port)
        c.start()
        arm = M.MAV_CMD_COMPONENT_ARM_DISARM
        # arm: param1 used, param2 (force) optional, 3-7 reserved: all NaN but param1
        c.command(arm, 1, NAN, NAN, NAN, NAN, NAN, NAN)
        assert c.wait_for(ack_for(arm)).result == M.MAV_RESULT_ACCEPTED
        c.wait_for(armed_heartbeat(True))
        # NaN in param1: refused, with the reason, still armed
        c.command(arm, NAN, 0, 0, 0, 0, 0, 0)
        assert c.wait_for(ack_for(arm)).result == M.MAV_RESULT_DENIED
        c.wait_for(statustext("COMPONENT_ARM_DISARM: param1 is nan"))
        c.wait_for(armed_heartbeat(True))
        # disarm by COMMAND_INT with NaN in param2..4 and z
        command_int(c, arm, 0, NAN, NAN, NAN, 0, 0, NAN)
        assert c.wait_for(ack_for(arm)).result == M.MAV_RESULT_ACCEPTED
        c.wait_for(armed_heartbeat(False))
        # param1 out of its range (not 0 or 1): refused and said
        c.command(arm, 3, NAN)
        assert c.wait_for(ack_for(arm)).result == M.MAV_RESULT_DENIED
        c.wait_for(statustext("COMPONENT_ARM_DISARM: param1 is 3"))
        # SET_MESSAGE_INTERVAL uses param1 and param2; param3-7 may be NaN
        interval = M.MAV_CMD_SET_MESSAGE_INTERVAL
        c.command(interval, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, NAN, NAN, NAN, NAN, NAN, NAN)
        assert c.wait_for(ack_for(interval)).result == M.MAV_RESULT_DENIED
        c.wait_for(statustext("SET_MESSAGE_INTERVAL: param2 is nan"))
        c.command(interval, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 100_000, NAN, NAN, NAN, NAN, NAN)
        assert c.wait_for(ack_for(interval)).result == M.MAV_RESULT_ACCEPTED
        servo = [c.wait_for(of_type("SERVO_OUTPUT_RAW")) for _ in range(3)]
        assert servo[2].time_usec - servo[1].time_usec == 100_000  # 10 Hz of simulated time
        # HOME_POSITION on request, both ways a ground station asks
        c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, NAN, NAN, NAN, NAN,
                  NAN, NAN)
        assert c.wait_for(ack_for(M.MAV_CMD_REQUEST_MESSAGE)).result == M.MAV_RESULT_ACCEPTED
        home = c.wait_for(of_type("HOME_POSITION"))
        assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)
        c.command(M.MAV_CMD_GET_HOME_POSITION, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
        assert c.wait_for(ack_for(M.MAV_CMD_GET_HOME_POSITION)).result == M.MAV_RESULT_ACCEPTED
        assert c.wait_for(of_type("HOME_POSITION")).latitude == 473977420
        command_int(c, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, NAN, NAN, NAN, 0, 0, NAN)
        assert c.wait_for(ack_for(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES)).result == \
            M.MAV_RESULT_ACCEPTED
        assert c.wait_for(of_type("AUTOPILOT_VERSION")).capabilities & \
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        # a command the plant does not handle, by COMMAND_INT and COMMAND_LONG: UNSUPPORTED
        command_int(c, M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, 0, 0, 10.0)
        assert c.wait_for(ack_for(M.MAV_CMD_NAV_TAKEOFF)).result == M.MAV_RESULT_UNSUPPORTED
        c.command(M.MAV_CMD_DO_SET_SERVO, 1, 1500)
        assert c.wait_for(ack_for(M.MAV_CMD_DO_SET_SERVO)).result == M.MAV_RESULT_UNSUPPORTED
    finally:
        assert plant.stop() == 0
    # the three refused commands are the bad values
    assert summary_counts(plant.stderr)["bad values"] == 3, plant.stderr


def _between(log: list, t0_us: int, t1_us: int) -> list:
    """The messages the plant sent between its HIL_SENSOR at t0 and the one at t1 (µs)."""
    times = [(i, m.time_usec) for i, m in enumerate(log) if m.get_type() == "HIL_SENSOR"]
    start = next(i for i, t in times if t >= t0_us)
    end = next(i for i, t in times if t >= t1_us)
    return log[start:end]


def test_ground_station_telemetry_at_px4_rates(tmp_path):
    """A ground station alone gets station telemetry and no HIL stream; once a flight controller
    is heard the HIL stream flows and, per simulated second, ATTITUDE 15, GLOBAL_POSITION_INT 5,
    GPS_RAW_INT 5, SYS_STATUS 1, EXTENDED_SYS_STATE 1 (PX4's normal-mode rates); SYS_STATUS with
    the sensors, motors and pre-arm check, no fence; the landed state on the ground."""
    plant = PlantProcess(tmp_path)
    try:
        plant.wait_ready()
        gcs = Client(plant.port, sysid=255, compid=190)
        gcs.send(link.heartbeat(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, M.MAV_STATE_ACTIVE))
        gcs.wait_for(of_type("ATTITUDE"), 30)
        gcs.wait_for(of_type("SYS_STATUS"), 30)
        assert not [m for m in gcs.log if m.get_type() in ("HIL_SENSOR", "HIL_GPS")]
        c = Client(plant.port)
        c.start()
        c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec >= 3_500_000, 120)
        window = _between(c.log, 1_000_000, 3_000_000)  # two seconds of simulated time
        count = {}
        for m in window:
            count[m.get_type()] = count.get(m.get_type(), 0) + 1
        assert 29 <= count["ATTITUDE"] <= 31, count
        assert count["GLOBAL_POSITION_INT"] == 10 and count["GPS_RAW_INT"] == 10, count
        assert count["SYS_STATUS"] == 2 and count["EXTENDED_SYS_STATE"] == 2, count
        status = next(m for m in window if m.get_type() == "SYS_STATUS")
        for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                    M.MAV_SYS_STATUS_SENSOR_3D_MAG, M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
                    M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_PREARM_CHECK):
            assert status.onboard_control_sensors_present & bit
            assert status.onboard_control_sensors_enabled & bit
            assert status.onboard_control_sensors_health & bit  # a fix: pre-arm check passes
        fence = M.MAV_SYS_STATUS_GEOFENCE
        assert not status.onboard_control_sensors_present & fence
        assert not status.onboard_control_sensors_enabled & fence
        assert status.onboard_control_sensors_health & fence  # no fence: nothing breached
        motors = M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        assert not status.onboard_control_sensors_enabled & motors  # disarmed
        state = next(m for m in window if m.get_type() == "EXTENDED_SYS_STATE")
        assert state.landed_state == M.MAV_LANDED_STATE_ON_GROUND
        gps = next(m for m in window if m.get_type() == "GPS_RAW_INT")
        pos = next(m for m in window if m.get_type() == "GLOBAL_POSITION_INT")
        assert gps.fix_type == 3 and abs(gps.lat - 473977420) < 10 and abs(gps.alt - 488000) < 100
        assert pos.relative_alt == 0 and pos.alt == 488000  # mm: on the ground at home
    finally:
        assert plant.stop() == 0


def test_arming_needs_a_fix_unless_forced(tmp_path):
    """Before the first 3D fix the pre-arm check fails: SYS_STATUS says so, a plain arm is
    DENIED with the reason, and param2 21196 (the spec's force) arms all the same."""
    text = (ROOT / "mixer" / "airframes" / "default.toml").read_text()
    airframe = tmp_path / "slow-fix.toml"
    airframe.write_text(re.sub(r"(?m)^first_fix = [\d.]+", "first_fix = 600.0", text))
    plant = PlantProcess(tmp_path, "--airframe", str(airframe))
    try:
        plant.wait_ready()
        c = Client(plant.port)
        c.start()
        status = c.wait_for(of_type("SYS_STATUS"))
        assert status.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
        assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
        assert not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        arm = M.MAV_CMD_COMPONENT_ARM_DISARM
        c.command(arm, 1, NAN)
        assert c.wait_for(ack_for(arm)).result == M.MAV_RESULT_DENIED
        c.wait_for(statustext("pre-arm: no 3D position fix"))
        c.command(arm, 1, 21196)
        assert c.wait_for(ack_for(arm)).result == M.MAV_RESULT_ACCEPTED
        c.wait_for(armed_heartbeat(True))
        status = c.wait_for(of_type("SYS_STATUS"))  # "always healthy when armed" (the spec)
        assert status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    finally:
        assert plant.stop() == 0
