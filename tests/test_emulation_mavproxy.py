"""MAVProxy (a real ground station, ``pip install mavproxy``) changes the flight mode of the
emulated autopilots: it recognises each as the autopilot it emulates (its prompt is the mode name
pymavlink decodes from HEARTBEAT.custom_mode), and every mode change is acknowledged and shows in
the prompt.  Every step waits for a line MAVProxy prints, never for a fixed time.

MAVProxy 1.8.75 with pymavlink 2.4.50 cannot change a PX4 vehicle's mode by name (``mode
POSCTL`` passes pymavlink's (base, main, sub) tuple where a number is expected: "required argument
is not a float", against a real PX4 as well), so on PX4 the test sends the standard command with
MAVProxy's ``long DO_SET_MODE base main sub``.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time

import MAVProxy  # noqa: E402, F401  (a test extra: its absence is a failure, not a skip)
import pytest
from test_plant_server import PlantProcess


class MavProxy:
    """mavproxy.py on a UDP link to the plant; its output read line by line."""

    def __init__(self, port: int, tmp_path):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpout:127.0.0.1:{port}",
             "--nodtr", "--no-state", f"--state-basedir={tmp_path}",
             "--default-modules", "param,mode,cmdlong,arm,misc"],  # no FTP: the plant has none
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, cwd=tmp_path)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_line(self, *parts: str, timeout: float = 60.0, earlier: bool = False) -> str:
        """The next line holding every one of ``parts`` (``earlier``: or one already read)."""
        for line in self.seen if earlier else ():
            if all(p in line for p in parts):
                return line
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"MAVProxy never printed {parts}; it printed: {self.seen}")
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                continue
            self.seen.append(line)
            if all(p in line for p in parts):
                return line

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def plant_and_station(tmp_path, request):
    plant = PlantProcess(tmp_path, "--emulate", request.param, "--scenario", "hover",
                         "--realtime", "--noise", "0")
    plant.wait_ready()
    station = MavProxy(plant.port, tmp_path)
    yield plant, station
    station.stop()
    assert plant.stop() == 0


@pytest.mark.parametrize("plant_and_station", ["ardupilot"], indirect=True)
def test_mavproxy_changes_ardupilot_modes(plant_and_station):
    plant, mp = plant_and_station
    mp.wait_line("Mode STABILIZE")  # ArduCopter's mode 0, decoded by MAVProxy
    mp.send("mode GUIDED")
    mp.wait_line("DO_SET_MODE: ACCEPTED")
    mp.wait_line("Mode GUIDED")
    mp.send("mode LOITER")
    mp.wait_line("DO_SET_MODE: ACCEPTED")
    mp.wait_line("Mode LOITER")
    mp.send("mode CIRCLE")  # a Copter mode the emulation does not fly: FAILED, as ArduPilot says
    mp.wait_line("DO_SET_MODE: FAILED")
    mp.wait_line("Received", "parameters", earlier=True)  # MAVProxy's parameter download
    mp.send("param show GUID_TIMEOUT")
    mp.wait_line("GUID_TIMEOUT", "3.0")
    assert "mode LOITER" in plant.stderr


@pytest.mark.parametrize("plant_and_station", ["px4"], indirect=True)
def test_mavproxy_changes_px4_modes(plant_and_station):
    plant, mp = plant_and_station
    mp.wait_line("Mode POSCTL")  # PX4's main mode 3, decoded by MAVProxy
    mp.send("long DO_SET_MODE 1 6 0")  # OFFBOARD, with no set-point stream: refused
    mp.wait_line("DO_SET_MODE: TEMPORARILY_REJECTED")
    mp.send("long DO_SET_MODE 1 4 3")  # AUTO.LOITER
    mp.wait_line("DO_SET_MODE: ACCEPTED")
    mp.wait_line("Mode LOITER")
    mp.send("long DO_SET_MODE 1 3 0")  # back to POSCTL
    mp.wait_line("DO_SET_MODE: ACCEPTED")
    mp.wait_line("Mode POSCTL")
    mp.wait_line("Received", "parameters", earlier=True)
    mp.send("param show MPC_THR_HOVER")
    mp.wait_line("MPC_THR_HOVER", "0.52")
    assert "Switching to Offboard is currently not possible" in plant.stderr
