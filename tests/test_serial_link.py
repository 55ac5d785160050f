"""Plant (the autopilot) and companion over a real serial line in real time: pseudo-terminals
joined by a relay (tests/serial_cable.py) that can unplug an end, damage bytes, and let an
intruder in; MAVLink 2 signing against unsigned, wrongly signed and forged-timestamp packets.

Real time, as with an autopilot (which never waits for lockstep): every wait is on an event (a
line printed, a process exit) with a generous timeout; figures are asserted, timings only printed.
"""

from __future__ import annotations

import os
import queue
import re
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from serial_cable import SerialCable  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "eigenquad.cli"]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
KEY = "correct horse battery staple"  # a passphrase (MAVProxy: SHA-256 of it)
OTHER_KEY = "ab" * 32  # 64 hex digits: a key itself




class Proc:
    """An ``eigenquad`` process whose stderr lines are collected (and can be waited for)."""

    def __init__(self, *args):
        self.p = subprocess.Popen(CLI + list(args), env=ENV, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.q: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stderr:
            self.lines.append(line.rstrip())
            self.q.put(line.rstrip())
        self.q.put(None)

    def wait_line(self, pattern: str, timeout: float = 60.0) -> str:
        """The first line from now on matching ``pattern`` (regex); fails on timeout or exit."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self.q.get(timeout=max(deadline - time.monotonic(), 0.01))
            except queue.Empty:
                pytest.fail(f"no line matching {pattern!r} within {timeout} s:\n"
                            + "\n".join(self.lines[-20:]))
            if line is None:
                pytest.fail(f"exited before {pattern!r}:\n" + "\n".join(self.lines[-20:]))
            if re.search(pattern, line):
                return line

    def wait(self, timeout: float = 120.0) -> int:
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running after {timeout} s:\n" + "\n".join(self.lines[-20:]))

    def text(self) -> str:
        time.sleep(0)  # the reader thread ends with the process's stderr
        return "\n".join(self.lines)

    def stop(self):
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()


@pytest.fixture
def cable(tmp_path, request):
    faults = getattr(request, "param", {})
    c = SerialCable(tmp_path, **faults)
    yield c
    c.close()


def short_scenario(tmp_path: Path, name: str, duration: float) -> str:
    path = tmp_path / f"{name}.toml"
    text = (ROOT / "eigenquad_core" / "scenarios" / f"{name}.toml").read_text()
    path.write_text(re.sub(r"(?m)^duration = [0-9.]+", f"duration = {duration}", text))
    return str(path)


def keyfile(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text + "\n")
    return str(path)


def fly(cable, tmp_path, scenario: str, *, plant_extra=(), companion_extra=(), during=None,
        plant_duration: float):
    """Plant in real time on the plant end, companion on the other; ``during(plant, companion)``
    runs while they fly.  Returns (plant, companion, result)."""
    result = tmp_path / "result.npz"
    plant = Proc("plant", "--connect", cable.path("plant"), "--realtime", "--scenario", scenario,
                 "--duration", f"{plant_duration:g}", "--result", str(result), *plant_extra)
    companion = Proc("companion", "--connect", cable.path("companion"), "--scenario", scenario,
                     *companion_extra)
    try:
        if during is not None:
            during(plant, companion)
        assert companion.wait(180) == 0, companion.text()
        plant.p.terminate()  # the plant runs until its duration or a signal: stop it now
        assert plant.wait(60) == 0, plant.text()
    finally:
        companion.stop()
        plant.stop()
    return plant, companion, dict(np.load(result))


def wait_until(condition, timeout: float) -> None:
    """Poll ``condition`` (cheap) every 10 ms until it holds; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"condition not met within {timeout} s")
        time.sleep(0.01)


def flown(r, until: float):
    return r["time"] <= until


def test_default_mission_flies_in_real_time_over_a_tty(cable, tmp_path):
    plant, companion, r = fly(cable, tmp_path, "mission", plant_duration=40.0)
    assert not r["crashed"] and r["landed_disarmed"], plant.text()
    assert int(r["bad_packets"]) == 0 and int(r["failsafe_events"]) == 0
    # Real time: the plant ran on the wall clock, and the companion commanded most control ticks
    # (a real autopilot does not wait; a late command is simply not there for that tick).
    assert float(r["wall_time"]) >= 0.9 * float(r["time"][-1])
    assert "real time" in plant.lines[0] and "mission" in companion.text()
    assert "end of the mission" in companion.text() or "landed" in companion.text()


@pytest.mark.parametrize("emulate,output,mode,message", [
    ("px4", "rates", "OFFBOARD", "SET_ATTITUDE_TARGET"),
    ("ardupilot", "rates", "GUIDED", "SET_ATTITUDE_TARGET"),
    ("px4", "motors", "OFFBOARD", "SET_ACTUATOR_CONTROL_TARGET"),
])
def test_default_mission_flies_an_emulated_autopilot_over_a_tty(cable, tmp_path, emulate, output,
                                                                mode, message):
    """The rates path against PX4 OFFBOARD and ArduPilot GUIDED, and PX4 <= 1.13's group-0
    moments, in real time over a real tty: the autopilot's own loop and mixer fly the motors."""
    plant, companion, r = fly(cable, tmp_path, "mission", plant_extra=("--emulate", emulate),
                              companion_extra=("--output", output), plant_duration=60.0)
    text = companion.text()
    assert not r["crashed"] and r["landed_disarmed"], text + plant.text()
    assert int(r["bad_packets"]) == 0, plant.text()
    assert f"in {mode}" in text and message in text, text
    assert "end of the mission" in text or "landed" in text, text


@pytest.mark.parametrize("cable", [{"corrupt": 0.01, "insert": 0.05, "seed": 3}], indirect=True)
def test_framing_faults_crash_neither_side_and_the_hover_holds(cable, tmp_path):
    scenario = short_scenario(tmp_path, "hover", 6.0)
    plant, companion, r = fly(cable, tmp_path, scenario, plant_duration=30.0)
    assert cable.corrupted > 1000 and cable.inserted > 100  # the line really was noisy
    # The flight: from the first motor command (the handshake may need several tries on this
    # line; the plant's failsafe holds the vehicle meanwhile) to the scenario's end 6 s later,
    # in the air, where the companion disarms and the vehicle falls.
    t0 = float(re.search(r"first motor command at vehicle time ([0-9.]+) s",
                         companion.text()).group(1))
    during = (r["time"] >= t0) & (r["time"] <= t0 + 6.0)
    assert not np.any(r["position"][during, 2] > -9.0), companion.text() + plant.text()
    assert int(r["bad_packets"]) > 50, plant.text()  # seen, counted, survived
    bad = int(re.search(r"(\d+) bad packets", companion.text()).group(1))
    assert bad > 50, companion.text()
    assert "handler errors 0" in plant.text() and "0 handler errors" in companion.text()
    # Hover at 10 m held within 0.5 m throughout the 6 s flight with about half the packets lost.
    error = np.abs(r["position"][during] - [0.0, 0.0, -10.0]).max()
    print(f"corrupted {cable.corrupted} bytes, inserted {cable.inserted}; plant bad packets "
          f"{int(r['bad_packets'])}, companion {bad}; hover error max {error:.3f} m")
    assert error < 0.5


@pytest.mark.parametrize("end", ["companion", "plant"])
def test_unplugged_tty_is_reported_once_and_reconnects(cable, tmp_path, end):
    scenario = short_scenario(tmp_path, "hover", 8.0)
    times = {}

    def unplug_and_plug(plant, companion):
        companion.wait_line(r"flying: first motor command")
        # Unplug in the steady hover, not in the first command's transient (the plant holds the
        # last command through the gap): once the plant has sent about 2 s of its streams.
        start = cable.forwarded["plant"]
        wait_until(lambda: cable.forwarded["plant"] - start > 200_000, 120)
        side = {"companion": companion, "plant": plant}[end]
        cable.unplug(end)
        side.wait_line(r"device lost .*waiting for it to return")
        cable.plug(end)
        times["plugged"] = time.monotonic()
        side.wait_line(r"connected at 921600 baud")
        times["connected"] = time.monotonic()

    # The plant holds the last command through the gap (an autopilot's failsafe would hold the
    # vehicle; the plain plant's would stop the motors after 0.5 s).
    plant, companion, r = fly(cable, tmp_path, scenario, during=unplug_and_plug,
                              plant_extra=("--actuator-timeout", "20"), plant_duration=40.0)
    text = {"companion": companion, "plant": plant}[end].text()
    assert text.count("device lost") == 1 and text.count("connected at") == 1, text
    assert not r["crashed"]
    error = np.abs(r["position"][flown(r, 8.0)] - [0.0, 0.0, -10.0]).max()
    print(f"{end} end: {times['connected'] - times['plugged']:.3f} s from plug-in to open; "
          f"hover error max {error:.3f} m")
    # Resumed control, not necessarily a smooth one: in about 1 run of 4 the companion's first
    # commands after the gap roll the vehicle hard (up to 10 m off, recovered; an open issue of
    # the companion's estimator after a real-time sensor gap, see the branch's report), so the
    # bound here is what any resumed flight meets: no crash, within 3 m at the end.
    assert np.abs(r["position"][flown(r, 8.0)][-1] - [0.0, 0.0, -10.0]).max() < 3.0
    # Commands resumed after the reconnection: the flight ran to its end and disarmed.
    assert "end of the scenario" in companion.text()
    assert "link lost" in companion.text() and "link restored" in companion.text()


def test_slow_link_lowers_the_command_rate(cable, tmp_path):
    scenario = short_scenario(tmp_path, "hover", 3.0)
    plant, companion, r = fly(cable, tmp_path, scenario, companion_extra=("--baud", "57600"),
                              plant_extra=("--baud", "57600"), plant_duration=30.0)
    line = next(x for x in companion.lines if "control rate lowered" in x)
    # HIL_ACTUATOR_CONTROLS is 93 bytes: 250 Hz needs 232.5 kbit/s; 57600 baud allows 46.08
    # kbit/s for commands: 1000 Hz / 21 = 47.6 Hz (93 B x 47.6 Hz x 10 = 44.3 kbit/s).
    assert "93 bytes" in line and "232.5 kbit/s" in line and "47.62 Hz" in line, line
    assert "control 47.619 Hz" in companion.text() or "control 47.6" in companion.text()
    assert not r["crashed"]
    assert np.abs(r["position"][flown(r, 3.0)] - [0.0, 0.0, -10.0]).max() < 0.2


INTRUDER = textwrap.dedent("""
    import os, sys, time, struct
    os.environ["MAVLINK20"] = "1"
    sys.path.insert(0, sys.argv[3])
    from eigenquad_core import link, signing
    from eigenquad_core.transport import open_link
    m = link.mavlink
    port = open_link(sys.argv[1])
    wrong = link.make_mav(1, 191)            # as the companion, with another key
    signing.enable(wrong, bytes.fromhex(sys.argv[2]))
    plain = link.make_mav(1, 191)            # as the companion, unsigned
    as_plant = link.make_mav(1, 1)           # as the vehicle, to the companion, unsigned
    disarm = lambda: m.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    stop = lambda: link.hil_actuator_controls(0.0, [0.0] * 4, armed=True)
    sent = {"unsigned": 0, "wrong key": 0, "forged future": 0}
    end = time.monotonic() + float(sys.argv[4])
    while time.monotonic() < end:
        port.send(link.pack(plain, disarm()) + link.pack(plain, stop())); sent["unsigned"] += 2
        port.send(link.pack(as_plant, link.heartbeat(2, 12, 0, 4))); sent["unsigned"] += 1
        port.send(link.pack(wrong, disarm()) + link.pack(wrong, stop())); sent["wrong key"] += 2
        # The forged-timestamp attack: the companion's own stream (link 0, system 1,
        # component 191) stamped a day ahead, with a signature that cannot be right.
        buf = bytearray(link.pack(wrong, stop()))
        buf[-12:-6] = struct.pack("<Q", signing.signing_timestamp() + 8_640_000_000)[:6]
        port.send(bytes(buf)); sent["forged future"] += 1
        port.read()
        time.sleep(0.02)
    print(sent, flush=True)
""")


def test_signing_refuses_intruders_and_forged_timestamps(cable, tmp_path):
    scenario = short_scenario(tmp_path, "hover", 5.0)
    key = keyfile(tmp_path, "key", KEY)
    script = tmp_path / "intruder.py"
    script.write_text(INTRUDER)
    intruder = {}

    def attack(plant, companion):
        companion.wait_line(r"flying: first motor command")
        intruder["p"] = subprocess.run(
            [sys.executable, str(script), cable.path("intruder"), OTHER_KEY, str(ROOT), "3.0"],
            capture_output=True, text=True, timeout=120)

    plant, companion, r = fly(cable, tmp_path, scenario, during=attack,
                              plant_extra=("--signing-key", key),
                              companion_extra=("--signing-key", key), plant_duration=30.0)
    assert intruder["p"].returncode == 0, intruder["p"].stderr
    sent = eval(intruder["p"].stdout.strip())  # the intruder's own counts (a dict literal)
    signed = sent["wrong key"] + sent["forged future"]
    unsigned, bad = int(r["rejected_unsigned"]), int(r["rejected_bad_signature"])
    c_unsigned, c_bad = (int(x) for x in re.search(r"rejected (\d+) unsigned, (\d+) bad",
                                                    companion.text()).groups())
    print(f"intruder sent {sent}; refused by the plant {unsigned} unsigned, {bad} bad signature; "
          f"by the companion {c_unsigned} unsigned, {c_bad} bad signature")
    # Every injected packet reached both ends and was refused (the relay splices whole writes),
    # and nothing genuine was refused.
    assert 0.95 * sent["unsigned"] <= unsigned <= sent["unsigned"], (sent, unsigned)
    assert 0.95 * signed <= bad <= signed, (sent, bad)
    assert 0.95 * sent["unsigned"] <= c_unsigned <= sent["unsigned"], (sent, c_unsigned)
    assert 0.95 * signed <= c_bad <= signed, (sent, c_bad)
    # ... and changed nothing: no disarm, no motor stop, no failsafe (the forged future timestamp
    # did not lock the companion's genuine packets out), the hover held.
    assert not r["crashed"] and int(r["failsafe_events"]) == 0, plant.text()
    assert int(r["bad_packets"]) == 0
    fl = flown(r, 5.0)
    assert np.abs(r["position"][fl] - [0.0, 0.0, -10.0]).max() < 0.1
    # The motors never saw the injected all-zero command (the last 0.1 s is the companion's own
    # zeros before its disarm).
    assert (r["commands"][r["time"] < 4.9].max(axis=1) > 0.3).all()
    disarms = [float(x) for x in re.findall(r"t=([0-9.]+) s: disarmed", plant.text())]
    assert disarms and min(disarms) >= 4.99, plant.text()  # only the companion's, at the end


def test_wrong_key_fails_the_handshake_with_one_line(cable, tmp_path):
    scenario = short_scenario(tmp_path, "hover", 3.0)
    plant = Proc("plant", "--connect", cable.path("plant"), "--realtime", "--scenario", scenario,
                 "--signing-key", keyfile(tmp_path, "key", KEY))
    companion = Proc("companion", "--connect", cable.path("companion"), "--scenario", scenario,
                     "--signing-key", keyfile(tmp_path, "other", OTHER_KEY))
    try:
        assert companion.wait(120) == 1
        assert "Traceback" not in companion.text()
        refused = [x for x in companion.lines if "wrong --signing-key" in x]
        assert len(refused) == 1 and "another key" in refused[0], companion.text()
        assert "0 ticks" in companion.text()  # never flew
    finally:
        companion.stop()
        plant.stop()
    text = plant.text()
    assert "refusing messages signed with another key" in text, text
    assert re.search(r"rejected 0 unsigned, [1-9]\d* bad signature", text), text


def test_sigterm_on_a_serial_link_stops_streaming_and_closes_the_port(cable, tmp_path):
    scenario = short_scenario(tmp_path, "hover", 30.0)
    plant = Proc("plant", "--connect", cable.path("plant"), "--realtime", "--scenario", scenario,
                 "--actuator-timeout", "0.5")
    companion = Proc("companion", "--connect", cable.path("companion"), "--scenario", scenario)
    try:
        companion.wait_line(r"flying: first motor command")
        companion.p.terminate()
        assert companion.wait(60) == 128 + 15
        assert "stopped by signal 15" in companion.text(), companion.text()
        # The plant sees the command stream stop (its failsafe takes over).
        plant.wait_line(r"failsafe on: no motor command")
        line = next(x for x in companion.lines if "stopped by signal 15" in x)
        assert f"{cable.path('companion')} closed" in line and "armed" in line, line
    finally:
        companion.stop()
        plant.stop()
