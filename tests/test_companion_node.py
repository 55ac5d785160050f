"""The companion process against the real plant process, over real loopback sockets.

Each test starts ``eigenquad plant`` and ``eigenquad companion`` as separate processes (no mocked
links) and plays the rest of the world itself: the one who kills and restarts the plant, a
ground station (pymavlink), a source of garbage datagrams.
"""

from __future__ import annotations

import math
import os
import random
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from eigenquad_core import link  # noqa: E402

mavlink = link.mavlink
ROOT = Path(__file__).resolve().parent.parent


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process (``python -m eigenquad.cli ...``) with its stderr collected by a thread."""

    def __init__(self, *args: str):
        env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1", PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "eigenquad.cli", *args], env=env,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.out_lines: list[str] = []
        self._threads = [threading.Thread(target=self._pump, args=(f, k), daemon=True)
                         for f, k in ((self.proc.stderr, self.lines),
                                      (self.proc.stdout, self.out_lines))]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(f, lines):
        for line in f:
            lines.append(line.rstrip("\n"))

    @property
    def out(self) -> str:
        return "\n".join(self.out_lines)

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if rx.search(line):
                    return line
            if self.proc.poll() is not None:
                time.sleep(0.1)
                for line in list(self.lines):
                    if rx.search(line):
                        return line
                break
            time.sleep(0.02)
        raise AssertionError(f"no {pattern!r} in:\n{self.text}")

    def wait(self, timeout: float = 60.0) -> int:
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"timed out; stderr:\n{self.text}") from None
        for t in self._threads:
            t.join(5)
        return self.proc.returncode

    def terminate(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        return self.wait(timeout)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


@pytest.fixture
def procs():
    started: list[Proc] = []

    def start(*args):
        p = Proc(*args)
        started.append(p)
        return p

    yield start
    for p in started:
        p.kill()


def scenario_file(tmp_path, name="hover", duration=4.0) -> str:
    """A shipped scenario with a shorter duration."""
    src = (ROOT / "eigenquad_core" / "scenarios" / f"{name}.toml").read_text()
    text = re.sub(r"(?m)^duration = [0-9.]+", f"duration = {duration}", src)
    path = tmp_path / f"{name}-{duration:g}.toml"
    path.write_text(text)
    return str(path)


def plant_args(port, scenario, result, *extra):
    return ("plant", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", scenario,
            "--result", str(result), *extra)


def companion_args(port, scenario, *extra):
    return ("companion", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", scenario, *extra)


def summary(p: Proc) -> dict:
    line = p.wait_for(r"companion: summary:", 5)
    counts = {k.replace(" ", "_"): int(v) for v, k in re.findall(
        r"(\d+) (ticks|safe commands|bad packets|bad values|stale samples|handler errors|"
        r"ignored|link losses|restarts)", line)}
    return counts


def sent_commands(tlog) -> np.ndarray:
    """Every motor command the companion sent (its HIL_ACTUATOR_CONTROLS, from its --log), as
    rows of 4."""
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    rows = []
    while (m := log.recv_match(type="HIL_ACTUATOR_CONTROLS")) is not None:
        if m.get_srcComponent() == 191:
            rows.append(list(m.controls[:4]))
    log.close()
    return np.array(rows, dtype=float).reshape(-1, 4)


def load_result(path) -> dict:
    with np.load(path) as r:
        return {k: r[k] for k in r.files}


def no_crash_in_flight(plant: Proc, duration: float) -> None:
    """No crash while the scenario ran: a real-time plant runs on after the companion's disarm at
    the scenario's end, and the vehicle it then drops may reach the ground before the test
    stops the plant (sooner or later, with the machine's speed)."""
    for line in plant.lines:
        m = re.search(r"t=([0-9.]+) s: crash", line)
        assert m is None or float(m.group(1)) > duration, plant.text


def height_error(r: dict, duration: float) -> float:
    """Largest distance from the 10 m hover height while the scenario ran (the disarm at its
    end drops the vehicle, and a real-time plant runs on until it is stopped)."""
    during = r["time"] < duration - 0.01
    return float(np.max(np.abs(r["position"][during, 2] + 10.0)))


# --- flights -------------------------------------------------------------------------------------


def test_truth_estimator_and_set_actuator_control_target_fly_hover(tmp_path, procs):
    """--estimator truth (HIL_STATE_QUATERNION) and SET_ACTUATOR_CONTROL_TARGET, lockstep."""
    sc = scenario_file(tmp_path, "hover", 3.0)
    for extra in (("--estimator", "truth"),
                  ("--estimator", "autopilot")):
        port = free_port()
        result = tmp_path / f"r{port}.npz"
        plant = procs(*plant_args(port, sc, result))
        comp = procs(*companion_args(port, sc, *extra))
        assert comp.wait(90) == 0, comp.text
        assert plant.terminate() == 0, plant.text
        r = load_result(result)
        no_crash_in_flight(plant, 3.0)
        assert height_error(r, 3.0) < 0.3, extra
        counts = summary(comp)
        assert counts["ticks"] >= 749 and counts["safe_commands"] == 0, comp.text


def test_plant_killed_and_restarted(tmp_path, procs):
    """Kill the plant mid-flight: link lost reported once, the companion keeps running; a new
    plant on the same port: the flight starts again and completes."""
    sc = scenario_file(tmp_path, "hover", 4.0)
    port = free_port()
    result = tmp_path / "r.npz"
    plant = procs(*plant_args(port, sc, result, "--realtime"))
    comp = procs(*companion_args(port, sc))
    comp.wait_for(r"companion: flying", 120)
    plant.kill()
    comp.wait_for(r"companion: link lost: no sensor data for 0.2 s", 60)
    comp.wait_for(r"link lost: no vehicle heartbeat", 60)  # after its 3 s timeout
    assert comp.proc.poll() is None, comp.text  # still waiting
    assert sum("link lost: no sensor data" in line for line in comp.lines) == 1
    plant2 = procs(*plant_args(port, sc, result, "--realtime"))
    back = comp.wait_for(r"the plant restarted", 120)
    assert "fields_updated bit 31" in back, back  # the new plant's first HIL_SENSOR says so
    assert comp.wait(120) == 0, comp.text
    assert plant2.terminate() == 0, plant2.text
    r = load_result(result)
    no_crash_in_flight(plant2, 4.0)
    assert r["time"][-1] >= 3.9
    assert height_error(r, 4.0) < 0.3
    counts = summary(comp)
    assert counts["restarts"] == 1 and counts["link_losses"] >= 1, comp.text


def test_px4_simulator_protocol_over_tcp(tmp_path, procs):
    """Companion as PX4's flight-stack side, plant as the simulator, TCP, hover."""
    sc = scenario_file(tmp_path, "hover", 3.0)
    port = free_port(socket.SOCK_STREAM)
    result = tmp_path / "r.npz"
    plant = procs("plant", "--protocol", "px4-sim", "--connect", f"tcpin:127.0.0.1:{port}",
                  "--scenario", sc, "--result", str(result))
    comp = procs("companion", "--protocol", "px4-sim", "--connect", f"tcp:127.0.0.1:{port}",
                 "--scenario", sc)
    assert comp.wait(90) == 0, comp.text
    assert plant.terminate() == 0, plant.text
    r = load_result(result)
    no_crash_in_flight(plant, 3.0)
    assert r["time"][-1] >= 2.9
    assert height_error(r, 3.0) < 0.3
    counts = summary(comp)
    assert counts["ticks"] >= 749 and counts["safe_commands"] == 0, comp.text


# --- a ground station ----------------------------------------------------------------------------


def _recv(gcs, types, timeout=30.0, cond=lambda m: True):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = gcs.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {types} within {timeout} s")


def test_ground_station_params_and_arming(tmp_path, procs):
    sc = scenario_file(tmp_path, "hover", 120.0)  # stopped by the test when it has seen all
    port, gport = free_port(), free_port()
    result = tmp_path / "r.npz"
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255,
                                     source_component=190, dialect="common")
    try:
        procs(*plant_args(port, sc, result, "--realtime"))
        comp = procs(*companion_args(port, sc, "--gcs", f"udpout:127.0.0.1:{gport}"))
        hb = _recv(gcs, "HEARTBEAT", 120, lambda m: m.get_srcComponent() == 1
                   and m.type == mavlink.MAV_TYPE_QUADROTOR)
        assert hb.get_srcSystem() == 1
        # list
        gcs.mav.param_request_list_send(1, 191)
        names, count = {}, 1
        while len(names) < count:
            m = _recv(gcs, "PARAM_VALUE", 30, lambda m: m.get_srcComponent() == 191)
            names[m.param_id] = m.param_value
            count = m.param_count
        assert {"EQ_ATT_ANGLE", "EQ_ATT_RATE", "EQ_POS_P", "EQ_TILT_MAX",
                "EQ_SLEW_RATE"} <= set(names)
        assert names["EQ_TILT_MAX"] == pytest.approx(35.0, rel=1e-5)
        # set (echo with the new value), refuse a bad one (echo with the unchanged value)
        gcs.mav.param_set_send(1, 191, b"EQ_POS_V", 0.8, mavlink.MAV_PARAM_TYPE_REAL32)
        m = _recv(gcs, "PARAM_VALUE", 30, lambda m: m.param_id == "EQ_POS_V")
        assert m.param_value == pytest.approx(0.8, rel=1e-6)
        gcs.mav.param_set_send(1, 191, b"EQ_TILT_MAX", math.nan, mavlink.MAV_PARAM_TYPE_REAL32)
        m = _recv(gcs, "PARAM_VALUE", 30, lambda m: m.param_id == "EQ_TILT_MAX")
        assert m.param_value == pytest.approx(35.0, rel=1e-5)
        gcs.mav.param_request_read_send(1, 191, b"EQ_POS_V", -1)
        m = _recv(gcs, "PARAM_VALUE", 30, lambda m: m.param_id == "EQ_POS_V")
        assert m.param_value == pytest.approx(0.8, rel=1e-6)
        # a command the companion does not handle: UNSUPPORTED, from the companion
        gcs.mav.command_long_send(1, 191, mavlink.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0)
        ack = _recv(gcs, "COMMAND_ACK", 30, lambda m: m.command == mavlink.MAV_CMD_DO_SET_SERVO)
        assert ack.get_srcComponent() == 191
        assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
        # arm and disarm the vehicle: answered by the plant (component 1)
        for p1 in (1, 0, 1):
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, p1,
                                      0, 0, 0, 0, 0, 0)
            ack = _recv(gcs, "COMMAND_ACK", 30, lambda m: m.command == 400
                        and m.get_srcComponent() == 1 and m.target_system == 255)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            armed = bool(p1)
            _recv(gcs, "HEARTBEAT", 30, lambda m, armed=armed: m.get_srcComponent() == 1 and bool(
                m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == armed)
        # The new position weights are not in this session's gain cache: designed in a
        # background thread (importing python-control) while the vehicle flew on, then applied.
        comp.wait_for(r"new gains designed and applied", 120)
        assert "parameter EQ_POS_V = 0.8" in comp.text
        assert comp.terminate(30) == 128 + 15, comp.text  # SIGTERM: a clean stop
    finally:
        gcs.close()


SLOW_STEP = """
name = "slow-step"
duration = 5.0
ground = 0.0
[initial]
position = [0.0, 0.0, -10.0]
attitude = [0.0, 0.0, 0.0]
velocity = [0.0, 0.0, 0.0]
body_rates = [0.0, 0.0, 0.0]
motors = "hover"
[[setpoint]]
t = 0.0
position = [0.0, 0.0, -10.0]
yaw = 0.0
[[setpoint]]
t = 2.0
position = [3.0, 0.0, -10.0]
yaw = 0.0
"""


def _max_tilt_deg(attitude) -> float:
    x, y = attitude[:, 1], attitude[:, 2]
    return float(np.degrees(np.max(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1)))))


def test_a_parameter_set_in_flight_changes_the_flight(tmp_path, procs):
    """EQ_TILT_MAX set to 5° from a ground station while hovering, before a 3 m step: the step
    is flown within 5° of tilt (the same step in-process, default limit: well over 15°)."""
    from eigenquad.sim import fly
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe

    sc = tmp_path / "slow-step.toml"
    sc.write_text(SLOW_STEP)
    reference = fly(load_scenario(str(sc)), load_airframe("default"), seed=0)
    assert _max_tilt_deg(reference.data["attitude"]) > 15.0
    port, gport = free_port(), free_port()
    result = tmp_path / "r.npz"
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255,
                                     source_component=190, dialect="common")
    try:
        plant = procs(*plant_args(port, str(sc), result, "--realtime"))
        comp = procs(*companion_args(port, str(sc), "--gcs", f"udpout:127.0.0.1:{gport}"))
        comp.wait_for(r"companion: flying", 120)
        _recv(gcs, "HEARTBEAT", 120, lambda m: m.get_srcComponent() == 191)  # gcs address known
        gcs.mav.param_set_send(1, 191, b"EQ_TILT_MAX", 5.0, mavlink.MAV_PARAM_TYPE_REAL32)
        m = _recv(gcs, "PARAM_VALUE", 30, lambda m: m.param_id == "EQ_TILT_MAX")
        assert m.param_value == pytest.approx(5.0)
        comp.wait_for(r"parameter EQ_TILT_MAX = 5", 30)
        assert comp.wait(120) == 0, comp.text
        assert plant.terminate() == 0, plant.text
    finally:
        gcs.close()
    r = load_result(result)
    no_crash_in_flight(plant, 5.0)
    t, pos = r["time"], r["position"]
    # In force from the step on (it came within 2 s of real time after the flight started:
    # a round trip of milliseconds), and held over the whole move.
    during = (t >= 2.0) & (t < 5.0)
    tilt = _max_tilt_deg(r["attitude"][during])
    assert tilt < 6.5, tilt
    assert pos[during][-1, 0] > 1.0  # and the step is still flown, slower


# --- bad input -----------------------------------------------------------------------------------


def _garbage(rng: random.Random, templates: list[bytes], mav) -> bytes:
    kind = rng.randrange(8)
    if kind == 0:  # random bytes
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
    if kind == 1:  # random bytes behind a MAVLink 2 marker
        return b"\xfd" + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 280)))
    t = bytearray(rng.choice(templates))
    if kind == 2:  # bit flips (bad CRC)
        for _ in range(rng.randrange(1, 4)):
            t[rng.randrange(len(t))] ^= 1 << rng.randrange(8)
        return bytes(t)
    if kind == 3:  # truncated
        return bytes(t[: rng.randrange(1, len(t))])
    if kind == 4:  # wrong length byte
        t[1] = rng.randrange(256)
        return bytes(t)
    if kind == 5:  # non-finite fields, valid CRC, from the vehicle's ids
        bad = rng.choice([math.nan, math.inf, -math.inf])
        msg = rng.choice([
            mavlink.MAVLink_hil_sensor_message(rng.randrange(1 << 40), bad, 0, -9.8, 0, 0, 0,
                                               0.2, 0, 0.4, 1000, 0, 0, 20, 0x1FFF, 0),
            mavlink.MAVLink_hil_state_quaternion_message(
                rng.randrange(1 << 40), [bad, 0, 0, 0], 0, 0, bad, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                0),
            mavlink.MAVLink_param_set_message(1, 191, b"EQ_ATT_RATE", bad, 9),
        ])
        return link.pack(mav, msg)
    if kind == 6:  # valid messages for other systems / components
        msg = rng.choice([
            mavlink.MAVLink_param_set_message(7, 191, b"EQ_ATT_RATE", 1.0, 9),
            mavlink.MAVLink_param_set_message(1, 42, b"EQ_ATT_RATE", 1.0, 9),
            mavlink.MAVLink_command_long_message(9, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_param_request_list_message(3, 191),
        ])
        return link.pack(mav, msg)
    # several packets glued together, one of them broken
    parts = [rng.choice(templates) for _ in range(rng.randrange(2, 5))]
    k = rng.randrange(len(parts))
    parts[k] = parts[k][: rng.randrange(1, len(parts[k]))]
    return b"".join(parts)


def test_garbage_datagrams_while_flying(tmp_path, procs):
    """Random and mutated datagrams (some 15,000) at the companion's port all through a flight:
    it keeps flying, exits 0, counts the bad packets and values, and never sends a non-finite
    motor command."""
    duration = 14.0
    sc = scenario_file(tmp_path, "hover", duration)
    port = free_port()
    result, tlog = tmp_path / "r.npz", tmp_path / "companion.tlog"
    plant = procs(*plant_args(port, sc, result, "--realtime"))
    comp = procs(*companion_args(port, sc, "--log", str(tlog)))
    line = comp.wait_for(r"\(local 127\.0\.0\.1:(\d+)\)", 120)
    cport = int(re.search(r"local 127\.0\.0\.1:(\d+)", line).group(1))
    comp.wait_for(r"companion: flying", 120)
    rng = random.Random(3)
    fake = link.make_mav(1, 1)
    t0 = 1_000_000
    templates = [
        link.pack(fake, link.hil_sensor(t0 * 1e-6, (0, 0, 0), (0, 0, -9.8), (0.2, 0, 0.4),
                                        1000.0, 10.0, 20.0)),
        link.pack(fake, link.hil_gps(1.0, 47.0, 8.0, 500.0, (0, 0, 0))),
        link.pack(fake, link.heartbeat(2, 12, 128, 4)),
        link.pack(fake, mavlink.MAVLink_param_request_list_message(1, 191)),
        link.pack(fake, mavlink.MAVLink_command_long_message(1, 191, 511, 0, 0, 0, 0, 0, 0, 0,
                                                             0)),
    ]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    burst = time.perf_counter()
    try:
        while comp.proc.poll() is None:  # while it flies
            sock.sendto(_garbage(rng, templates, fake), ("127.0.0.1", cport))
            sent += 1
            if sent % 100 == 0:
                # Bursts of 100, each followed by a pause 40x as long as it took to make: the
                # companion spends a few times our effort on each datagram (byte-wise framing of
                # broken packets), so this is a like share of its time (some 20 %) on a slow
                # machine as on a fast one, and no burst holds up its control for long.
                time.sleep(min(40.0 * (time.perf_counter() - burst), 0.3))  # (0.3: a hiccup)
                burst = time.perf_counter()
    finally:
        sock.close()
    assert sent >= 3_000
    assert comp.wait(120) == 0, comp.text
    assert plant.terminate() == 0, plant.text
    r = load_result(result)
    no_crash_in_flight(plant, duration)
    # What the companion sent (its own log), not what the plant kept of it.
    commands = sent_commands(tlog)
    counts = summary(comp)
    assert len(commands) >= counts["ticks"] and np.all(np.isfinite(commands))
    assert np.all((commands >= 0.0) & (commands <= 1.0))
    # The garbage went to the companion: nothing bad reached the plant.
    assert int(r["bad_values"]) == 0 and int(r["bad_commands"]) == 0
    assert int(r["bad_packets"]) == 0
    during = r["time"] < duration - 0.01
    worst = int(np.argmax(np.abs(r["position"][during, 2] + 10.0)))
    assert height_error(r, duration) < 0.3, (  # the whole flight
        f"worst at t={r['time'][worst]:.2f} s, position {r['position'][worst]}\n{comp.text}\n"
        f"{plant.text}")
    assert counts["bad_packets"] > 1000, comp.text
    # Every datagram came from our address, not the vehicle's: whatever it carried (NaN
    # parameters, commands, sensor data with the vehicle's ids) was ignored as not from the
    # autopilot, counted on the vehicle link, and never looked at.
    from_others = int(re.search(r"vehicle link: (\d+) from others", comp.text).group(1))
    assert from_others > 1000 and counts["ignored"] >= from_others, comp.text
    assert counts["bad_values"] == 0, comp.text
    assert counts["handler_errors"] == 0, comp.text
    # Real time: a sensor datagram may be lost in a burst, but nearly every tick is answered.
    assert counts["ticks"] >= 0.97 * duration * 250, counts
    assert counts["link_losses"] == 0, comp.text


def test_command_line_errors_are_one_line(procs):
    p = procs("companion", "--control-rate", "300")
    assert p.wait(30) == 2
    assert len(p.lines) == 1 and "whole number of IMU periods" in p.lines[0], p.text
    p = procs("companion", "--connect", "udpout:127.0.0.1:notaport")
    assert p.wait(30) == 2
    assert len(p.lines) == 1 and "expected udpout:HOST:PORT" in p.lines[0], p.text


def test_companion_killed_then_failsafe_then_restarted(tmp_path, procs):
    """Real time: kill the companion mid-flight and the plant's failsafe engages after its 0.5 s
    actuator timeout; start a new companion and control resumes (failsafe off, the fall
    arrested, the hover set-point held again)."""
    src = (ROOT / "eigenquad_core" / "scenarios" / "hover.toml").read_text()
    high = tmp_path / "high.toml"  # high enough to fall through a failsafe and a restart
    # 30 s: the second companion may take over after a fall of 50 m on a loaded machine, and the
    # last 2 s must still find it settled (with 20 s it was still braking 0.37 m/s there once).
    high.write_text(src.replace("-10.0", "-300.0").replace("duration = 10.0", "duration = 30.0"))
    port = free_port()
    result = tmp_path / "r.npz"
    plant = procs(*plant_args(port, str(high), result, "--realtime"))
    first = procs(*companion_args(port, str(high)))
    first.wait_for(r"companion: flying", 120)
    first.proc.kill()
    line = plant.wait_for(r"failsafe on", 60)
    second = procs(*companion_args(port, str(high)))
    back = plant.wait_for(r"failsafe off", 120)
    assert second.wait(120) == 0, second.text
    assert plant.terminate() == 0, plant.text
    r = load_result(result)
    assert not r["crashed"] and int(r["failsafe_events"]) == 1
    t, z = r["time"], r["position"][:, 2]
    commands = r["commands"]
    # The failsafe (motors to SIM_FS_CMD = 0) engaged 0.5 s after the last command, on the
    # plant's own clock: the last change of the (noisy, every tick different) commands before it.
    t_fs = float(re.search(r"t=([0-9.]+) s: failsafe on", line).group(1))
    before = np.nonzero(t < t_fs - 1e-9)[0]
    changed = before[1:][np.any(commands[before[1:]] != commands[before[:-1]], axis=1)]
    assert 0.45 <= t_fs - t[changed[-1]] <= 0.6, (t_fs, t[changed[-1]])
    # Under control again: the fall arrested as physics allows, and over the last 2 s the
    # vehicle hovers still (the new companion holds the point where it took over, which it takes
    # for the scenario's start).  The gap is the new process's start-up, wall time (longer on a
    # slower machine): at most free fall through it, ½ g gap², then the arrest from g·gap at no
    # less than half of g upward (the default frame has 0.9 g of margin), g gap², and 3 m of
    # rotor lag and slack.  Before the arrest the new companion must learn that it falls: its
    # estimate starts at rest at the scenario's point and the fixes (5 Hz) correct the velocity
    # with a 0.25 s time constant, so for up to `learn` s it holds hover at g·gap (measured under
    # load: 45-54 m against the 35 m without it).
    gap = float(re.search(r"t=([0-9.]+) s: failsafe off", back).group(1)) - t_fs
    g, learn = 9.81, 2.0
    bound = 0.5 * g * gap ** 2 + g * gap * learn + g * gap ** 2 + 3.0
    assert 300.0 - np.min(-z) < bound, (gap, 300.0 - np.min(-z), bound)
    flying = np.nonzero(commands.max(axis=1) > 0.1)[0]
    end = t[flying[-1]]  # the second companion's disarm at its scenario's end
    last = (t > end - 2.0) & (t < end - 0.05)
    assert last.sum() > 100
    assert np.max(np.abs(r["velocity"][last])) < 0.1
    spread = np.ptp(r["position"][last], axis=0)
    assert np.all(spread < 0.1), spread


def test_station_link_own_sequence_station_rates_and_filtering(tmp_path, procs):
    """``--gcs`` in lockstep (ten times real time: the hardest case for a station): the station
    gets no HIL stream, every sender's sequence on its link without a gap (the companion's own and
    the vehicle's forwarded messages), the vehicle's ATTITUDE at 15 Hz and the companion's estimate
    at 10 Hz of vehicle time (PX4's normal mode); messages from other systems on the station link
    and commands for other systems are ignored and counted, and change nothing."""
    sc = scenario_file(tmp_path, "hover", 8.0)
    port = free_port()
    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    station.bind(("127.0.0.1", 0))
    station.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    station.settimeout(0.2)
    gport = station.getsockname()[1]
    me, intruder, vehicle = (link.make_mav(s, c) for s, c in ((255, 190), (7, 190), (1, 1)))
    parser = link.make_mav(255, 190)
    got: list = []
    procs(*plant_args(port, sc, tmp_path / "r.npz"))
    comp = procs(*companion_args(port, sc, "--gcs", f"udpout:127.0.0.1:{gport}"))

    def receive(until, timeout=120.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data, addr = station.recvfrom(65535)
            except TimeoutError:
                if comp.proc.poll() is not None:
                    return None, None
                continue
            for m in parser.parse_buffer(data) or []:
                got.append(m)
                if until(m):
                    return m, addr
        raise AssertionError(f"station: nothing awaited within {timeout} s\n{comp.text}")

    def param(name):
        return lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name

    try:
        _, addr = receive(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1)
        send = lambda mav, msg: station.sendto(link.pack(mav, msg), addr)  # noqa: E731
        send(me, link.heartbeat(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 4))
        send(me, mavlink.MAVLink_param_request_read_message(1, 191, b"EQ_POS_V", -1))
        before = receive(param("EQ_POS_V"))[0].param_value
        # The companion's own command protocol: NaN reserved parameters accepted, a NaN in
        # param1 DENIED with the reason, both answered from component 191.
        nan = math.nan
        ack = lambda m: m.get_type() == "COMMAND_ACK" and m.get_srcComponent() == 191  # noqa
        send(me, mavlink.MAVLink_command_long_message(1, 191, 512, 0, 0, nan, nan, nan, nan,
                                                      nan, nan))
        assert receive(ack)[0].result == mavlink.MAV_RESULT_ACCEPTED
        send(me, mavlink.MAVLink_command_long_message(1, 191, 512, 0, nan, 0, 0, 0, 0, 0, 0))
        assert receive(ack)[0].result == mavlink.MAV_RESULT_DENIED
        receive(lambda m: m.get_type() == "STATUSTEXT" and "REQUEST_MESSAGE: param1 is nan"
                in m.text)
        send(intruder, mavlink.MAVLink_param_set_message(1, 191, b"EQ_POS_V", 0.1, 9))
        send(vehicle, mavlink.MAVLink_param_set_message(1, 191, b"EQ_POS_V", 0.2, 9))
        send(me, mavlink.MAVLink_command_long_message(9, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
        send(me, mavlink.MAVLink_param_request_read_message(1, 191, b"EQ_POS_V", -1))
        assert receive(param("EQ_POS_V"))[0].param_value == before
        receive(lambda m: False)  # the rest of the flight, until the companion exits
    finally:
        station.close()
    assert comp.wait(60) == 0, comp.text
    stats = re.search(r"station link: (\d+) from others, (\d+) for others", comp.text)
    assert stats and (int(stats.group(1)), int(stats.group(2))) == (2, 1), comp.text
    types = {m.get_type() for m in got}
    assert not types & {"HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION",
                        "HIL_ACTUATOR_CONTROLS", "HIGHRES_IMU"}, types
    last, gaps, counted = {}, 0, 0
    for m in got:
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src in last:
            gaps += (m.get_seq() - last[src] - 1) % 256
            counted += 1
        last[src] = m.get_seq()
    assert counted > 300 and gaps == 0, (counted, gaps)
    assert set(last) == {(1, 1), (1, 191)}

    def period(name, component):
        t = [m.time_boot_ms for m in got if m.get_type() == name
             and m.get_srcComponent() == component]
        assert len(t) > 10, (name, component, len(t))
        return (t[-1] - t[0]) / (len(t) - 1) * 1e-3

    assert period("ATTITUDE", 1) == pytest.approx(1 / 15, rel=0.05)
    assert period("ATTITUDE_QUATERNION", 191) == pytest.approx(0.1, rel=0.05)
    assert period("GLOBAL_POSITION_INT", 1) == pytest.approx(0.2, rel=0.05)


HIL_SENSOR_ID = 107


class UdpRelay:
    """A UDP man-in-the-middle between a companion (``udpout`` to :attr:`port`) and a plant
    (``udpin`` on ``target``), owned by the test: datagrams pass unchanged both ways, except
    during :meth:`cut`, when both directions are discarded.  It reads one field itself, the
    ``time_usec`` of each HIL_SENSOR (MAVLink 2, the first payload field): :attr:`sensor_us`, the
    newest forwarded, gives the plant's time at a cut and at the return."""

    def __init__(self, target: int):
        self.target = ("127.0.0.1", target)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.settimeout(0.05)
        self.companion = None
        self.sensor_us = None
        self.reset_flagged_us = None  # the time_usec of the HIL_SENSOR flag_reset() rewrote
        self._flag_reset = False
        self.bad_left = self.bad_sent = 0  # non-finite HIL_SENSOR copies to send, and sent
        self._cut_until = -math.inf
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._pump, args=(s,), daemon=True)
                         for s in (self.sock, self.up)]

    def __enter__(self):
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        for t in self._threads:
            t.join(2)
        self.sock.close()
        self.up.close()

    def cut(self, seconds: float) -> int:
        """Discard everything for ``seconds`` (wall time) from now; the plant's time (µs) at
        the cut."""
        at = self.sensor_us
        self._cut_until = time.monotonic() + seconds
        return at

    def flag_reset(self) -> None:
        """Set fields_updated bit 31 (the simulator reset its state) in the next HIL_SENSOR
        forwarded, re-framed with its own sequence number and ids (a new CRC)."""
        self._flag_reset = True

    @staticmethod
    def _reframed(data: bytes, change) -> tuple[bytes, object]:
        """A HIL_SENSOR frame decoded, changed by ``change(msg)`` and framed again with its own
        sequence number and ids (a new CRC); the changed frame and the message."""
        msg = link.make_mav(255, 0).parse_char(data)
        change(msg)
        out = link.make_mav(msg.get_srcSystem(), msg.get_srcComponent())
        out.seq = msg.get_seq()
        return msg.pack(out), msg

    def _reset_flagged(self, data: bytes) -> bytes:
        def flag(msg):
            msg.fields_updated |= link.RESET_FIELD

        data, msg = self._reframed(data, flag)
        self.reset_flagged_us = msg.time_usec
        self._flag_reset = False
        return data

    def send_bad_sensors(self, n: int) -> None:
        """After each of the next ``n`` HIL_SENSOR forwarded, send the companion a copy from the
        vehicle's address (the relay's own: the one the companion talks to) with a NaN gyro and a
        time 1 µs later: well-framed (its own CRC), newer than the last sample, not finite."""
        self.bad_left = n

    def _bad_copy(self, data: bytes) -> bytes:
        def spoil(msg):
            msg.time_usec += 1
            msg.xgyro = math.nan

        return self._reframed(data, spoil)[0]

    def _pump(self, sock) -> None:
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            if time.monotonic() < self._cut_until:
                continue
            if sock is self.sock:
                self.companion = addr
                self.up.sendto(data, self.target)
            elif self.companion is not None:
                if len(data) >= 18 and data[0] == 0xFD and \
                        int.from_bytes(data[7:10], "little") == HIL_SENSOR_ID:
                    self.sensor_us = int.from_bytes(data[10:18], "little")
                    if self._flag_reset:
                        data = self._reset_flagged(data)
                    if self.bad_left > 0:
                        self.sock.sendto(data, self.companion)
                        data = self._bad_copy(data)
                        self.bad_left -= 1
                        self.bad_sent += 1
                self.sock.sendto(data, self.companion)


def tilt_deg(attitude: np.ndarray) -> np.ndarray:
    """Tilt (deg) of (w, x, y, z) rows, body FRD to NED."""
    x, y = attitude[:, 1], attitude[:, 2]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))


def test_two_second_cut_on_the_hil_path_in_real_time(tmp_path, procs):
    """Real time, the companion's onboard estimator on HIL_SENSOR: a relay cuts the link for 2 s
    mid-hover, shorter than the plant's --actuator-timeout (3 s), so the plant flies the last
    motor command through it.  When the sensors return the companion flies on from the present
    state (references restarted there, the learnt trims kept): the largest tilt in the 3 s after
    the return is within 5° of the largest in the 3 s before the cut; no crash, no failsafe.

    Noise-free sensors, so that the held command is the hover's trim and the vehicle stays in
    its equilibrium through the cut: with the airframe's noise the held command's noise torque
    tips it open loop, 4° to 67° in 2 s (measured, noise scale 0.1 to 1), which no return can
    undo, and the estimate, which cannot integrate samples it never got, is then that far off
    (issue 16's estimator after a gap)."""
    sc = scenario_file(tmp_path, "hover", duration=30.0)
    port, result = free_port(), tmp_path / "r.npz"
    plant = procs(*plant_args(port, sc, result, "--realtime", "--actuator-timeout", "3",
                              "--noise", "0"))
    with UdpRelay(port) as relay:
        companion = procs(*companion_args(relay.port, sc))
        companion.wait_for(r"companion: flying", 120)
        deadline = time.monotonic() + 60
        while (relay.sensor_us or 0) < 10_000_000:  # 10 s of hover on the plant's clock
            assert time.monotonic() < deadline and companion.proc.poll() is None, companion.text
            time.sleep(0.05)
        t_cut = relay.cut(2.0) * 1e-6
        companion.wait_for(r"link restored", 30)
        while relay.sensor_us * 1e-6 < t_cut + 2.0:
            time.sleep(0.02)
        t_back = relay.sensor_us * 1e-6
        assert companion.wait(120) == 0, companion.text
    assert t_back - t_cut >= 1.9, (t_cut, t_back)  # the plant's clock went on through the cut
    assert plant.terminate() == 0, plant.text
    r = load_result(result)
    assert not r["crashed"] and int(r["failsafe_events"]) == 0, plant.text
    t, tilt = r["time"], tilt_deg(r["attitude"])
    before = tilt[(t >= t_cut - 3.0) & (t < t_cut)].max()
    after = tilt[(t >= t_back) & (t < t_back + 3.0)].max()
    print(f"HIL 2 s cut: tilt {before:.2f}° before, {after:.2f}° after the return")
    assert after <= before + 5.0, f"{after:.1f}° after the return, {before:.1f}° before"


def yaw_deg(attitude: np.ndarray) -> np.ndarray:
    """Yaw (deg, ZYX) of (w, x, y, z) rows, body FRD to NED."""
    w, x, y, z = attitude.T
    return np.degrees(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def test_magnetometer_in_some_hil_sensors_only_flies_the_same_heading(tmp_path, procs):
    """HIL_SENSOR's fields_updated: the plant measures the field at 50 Hz beside its 1 kHz IMU
    (``--mag-rate 50``: 19 samples in 20 have the MAG bits clear and zeros in the fields).  The
    companion takes the field only where it is flagged, each correcting the heading for the
    time since the last: through the 179° ``yaw`` step the true heading stays within 1° of the
    every-sample flight (same seed, lockstep).  Reading the zeros as a field pulls the heading
    toward north instead (measured before the fix: 12.6°)."""
    sc = scenario_file(tmp_path, "yaw", duration=5.0)
    yaws = []
    for extra in ((), ("--mag-rate", "50")):
        port, result = free_port(), tmp_path / f"r{len(yaws)}.npz"
        plant = procs(*plant_args(port, sc, result, *extra))
        companion = procs(*companion_args(port, sc))
        assert companion.wait(120) == 0, companion.text
        assert plant.terminate() == 0, plant.text
        r = load_result(result)
        assert not r["crashed"]
        flown = r["time"] < 5.0
        yaws.append(yaw_deg(r["attitude"][flown]))
    n = min(y.size for y in yaws)
    apart = np.abs((yaws[1][:n] - yaws[0][:n] + 180.0) % 360.0 - 180.0)
    print(f"50 Hz field: heading within {apart.max():.3f}° of the every-sample flight")
    assert abs(yaws[0][n - 1] - 179.0) < 3.0  # the turn was flown
    assert apart.max() < 1.0, f"{apart.max():.2f}° apart"


def test_a_reset_flagged_mid_hover_restarts_the_estimator_without_a_kick(tmp_path, procs):
    """HIL_SENSOR fields_updated bit 31 (the simulator reset its state) set by a relay in one
    sample mid-hover, real time: the companion says so, starts its estimator again at the next
    fix (as at the flight's start: the hover's initial state, where the vehicle is) and flies on:
    within 0.3 m of the hover height throughout, tilt under 5°, exit 0."""
    sc = scenario_file(tmp_path, "hover", duration=12.0)
    port, result = free_port(), tmp_path / "r.npz"
    plant = procs(*plant_args(port, sc, result, "--realtime"))
    with UdpRelay(port) as relay:
        companion = procs(*companion_args(relay.port, sc))
        companion.wait_for(r"companion: flying", 120)
        deadline = time.monotonic() + 60
        while (relay.sensor_us or 0) < 5_000_000:
            assert time.monotonic() < deadline and companion.proc.poll() is None, companion.text
            time.sleep(0.05)
        relay.flag_reset()
        line = companion.wait_for(r"says the simulator reset its state", 30)
        assert companion.wait(120) == 0, companion.text
    assert plant.terminate() == 0, plant.text
    assert f"HIL_SENSOR at {relay.reset_flagged_us * 1e-6:.3f} s" in line, line
    r = load_result(result)
    no_crash_in_flight(plant, 12.0)
    flown = r["time"] < 12.0 - 0.01
    assert height_error(r, 12.0) < 0.3
    assert tilt_deg(r["attitude"][flown]).max() < 5.0


def test_non_finite_sensor_values_from_the_vehicle_are_counted_and_dropped(tmp_path, procs):
    """200 HIL_SENSOR samples with a NaN gyro, each well framed and sent from the vehicle's own
    address (a relay between the two; the fuzz test's datagrams come from elsewhere and are
    dropped unread), mid-hover in real time: every one counted as a bad value and dropped (no
    tick, no estimate from it), no non-finite motor command, and the hover held within 0.3 m."""
    duration = 10.0
    sc = scenario_file(tmp_path, "hover", duration)
    port, result, tlog = free_port(), tmp_path / "r.npz", tmp_path / "companion.tlog"
    plant = procs(*plant_args(port, sc, result, "--realtime"))
    with UdpRelay(port) as relay:
        companion = procs(*companion_args(relay.port, sc, "--log", str(tlog)))
        companion.wait_for(r"companion: flying", 120)
        deadline = time.monotonic() + 60
        while (relay.sensor_us or 0) < 3_000_000:
            assert time.monotonic() < deadline and companion.proc.poll() is None, companion.text
            time.sleep(0.05)
        relay.send_bad_sensors(200)
        assert companion.wait(120) == 0, companion.text
    assert plant.terminate() == 0, plant.text
    counts = summary(companion)
    assert relay.bad_sent == 200
    assert counts["bad_values"] == 200, companion.text
    assert counts["handler_errors"] == 0, companion.text
    commands = sent_commands(tlog)
    assert np.all(np.isfinite(commands)) and np.all((commands >= 0.0) & (commands <= 1.0))
    r = load_result(result)
    no_crash_in_flight(plant, duration)
    assert height_error(r, duration) < 0.3
    assert int(r["bad_commands"]) == 0
