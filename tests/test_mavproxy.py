"""MAVProxy (pip's ``mavproxy``) as a real ground station, a subprocess fed commands on its
stdin, against the plant alone and against the plant routed through the companion (``--gcs``).

What a pilot checks at a ground station: the vehicle is seen, both components' parameters list
and set, arming and disarming are acknowledged and shown, the altitude is the vehicle's, and the
link reports under 2 % packet loss (MAVProxy's ``link`` command counts sequence gaps per sender).
Every wait is for a line MAVProxy prints, with generous timeouts.
"""

from __future__ import annotations

import os
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import MAVProxy  # noqa: E402, F401  (a test extra: its absence is a failure, not a skip)
import pytest
from harness import ROOT, free_udp_port

LOSS_LIMIT = 2.0  # % packet loss MAVProxy may report
LINK_LINE = re.compile(r"link \S+ (?:OK|DOWN) \((\d+) packets.*?(\d+) lost, ([\d.]+)% loss")


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1", PYTHONUNBUFFERED="1")


class Process:
    """A subprocess whose output lines are read by a thread; :meth:`wait_for` a line."""

    def __init__(self, argv, cwd: Path, stdin=False):
        self.proc = subprocess.Popen(argv, env=_env(), cwd=cwd, text=True, bufsize=1,
                                     stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.lines: list[str] = []
        self._new: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        self.mark = 0  # wait_for looks at lines from here on

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._new.put(line.rstrip("\n"))
        self._new.put(None)

    @property
    def text(self) -> str:
        self._drain(0.0)
        return "\n".join(self.lines)

    def _drain(self, timeout: float) -> bool:
        try:
            line = self._new.get(timeout=timeout)
        except queue.Empty:
            return False
        while True:
            if line is not None:
                self.lines.append(line)
            try:
                line = self._new.get_nowait()
            except queue.Empty:
                return True

    def wait_for(self, pattern: str, timeout: float = 120.0) -> re.Match:
        """The first line from :attr:`mark` on that matches ``pattern``; marks past it."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            for i in range(self.mark, len(self.lines)):
                m = rx.search(self.lines[i])
                if m:
                    self.mark = i + 1
                    return m
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"no line matching {pattern!r} within {timeout} s:\n"
                                     + "\n".join(self.lines[-80:]))
            if not self._drain(min(remaining, 0.5)) and self.proc.poll() is not None:
                self._drain(0.0)
                if not any(rx.search(x) for x in self.lines[self.mark:]):
                    raise AssertionError(f"exited ({self.proc.returncode}) before "
                                         f"{pattern!r}:\n" + "\n".join(self.lines[-80:]))

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def eigenquad(tmp_path: Path, *args: str) -> Process:
    return Process([sys.executable, "-m", "eigenquad.cli", *args], tmp_path)


def mavproxy(tmp_path: Path, master: str) -> Process:
    """MAVProxy on ``master``, reading commands from its stdin, no state written."""
    return Process([sys.executable, "-m", "MAVProxy.mavproxy", "--master", master,
                    "--no-state", "--nowait", "--cmd", "set altreadout 1"], tmp_path, stdin=True)


def fetch_params(gcs: Process, target: str, names) -> int:
    """``vehicle TARGET``, ``param fetch``; waits for the whole list (MAVProxy first tries MAVLink
    FTP, which the vehicle does not speak, then PARAM_REQUEST_LIST); the count received."""
    gcs.send(f"vehicle {target}")
    gcs.send("param fetch")
    count = int(gcs.wait_for(r"Received (\d+) parameters", 180).group(1))
    for name in names:
        gcs.send(f"param show {name}")
        gcs.wait_for(rf"^\S*\s*{name}\s+[-\d.]+")
    return count


def set_param(gcs: Process, name: str, value: float, tries: int = 10) -> float:
    """``param set`` (MAVProxy queues it and prints nothing on success), then ``param fetch
    NAME`` until the vehicle's answer (PARAM_VALUE) carries the new value; the last answered."""
    gcs.send(f"param set {name} {value:g}")
    for _ in range(tries):
        gcs.send(f"param fetch {name}")
        got = float(gcs.wait_for(rf"{name} = ([-\d.]+)", 60).group(1))
        if abs(got - value) <= 1e-4 * max(1.0, abs(value)):
            break
    return got


def link_loss(gcs: Process) -> tuple[int, int, float]:
    """MAVProxy's ``link`` figures: packets received, lost, loss %."""
    gcs.send("link")
    m = gcs.wait_for(LINK_LINE.pattern, 60)
    return int(m.group(1)), int(m.group(2)), float(m.group(3))


def test_mavproxy_on_the_plant_alone(tmp_path):
    """MAVProxy straight on the plant (real time, on the ground): parameters, the pre-arm check,
    arm and disarm, a climb on the failsafe command shown as height, no warnings that do not
    apply, and no packet loss worth the name."""
    from test_plant_server import HOVER

    port = free_udp_port()
    plant = eigenquad(tmp_path, "plant", "--connect", f"udpin:127.0.0.1:{port}", "--realtime",
                      "--scenario", "hover-ground")
    gcs = None
    try:
        plant.wait_for(r"waiting for a heartbeat", 60)
        gcs = mavproxy(tmp_path, f"udpout:127.0.0.1:{port}")
        gcs.wait_for(r"Detected vehicle 1:1", 120)
        count = fetch_params(gcs, "1:1", ["SIM_FS_CMD", "SIM_MASS", "ARMING_CHECK"])
        assert count >= 13
        climb = round(HOVER * 1.08, 3)  # open-loop motors a little above hover: it climbs
        assert set_param(gcs, "SIM_FS_CMD", climb) == pytest.approx(climb, abs=1e-3)
        gcs.send("arm throttle")
        gcs.wait_for(r"\bARMED", 60)
        gcs.send("disarm")
        gcs.wait_for(r"DISARMED", 60)
        gcs.send("arm throttle")
        gcs.wait_for(r"\bARMED", 60)
        # No commands come: after SIM_ACT_TIMEOUT the plant fails safe to SIM_FS_CMD and climbs.
        height = int(gcs.wait_for(r"height ([2-9]|\d\d+)\b", 120).group(1))
        assert height >= 2
        gcs.send("status GLOBAL_POSITION_INT")
        m = gcs.wait_for(r"GLOBAL_POSITION_INT \{.*alt : (\d+), relative_alt : (-?\d+)")
        alt, rel = int(m.group(1)), int(m.group(2))
        assert rel >= 2000 and alt == pytest.approx(488_000 + rel, abs=50)  # mm, Zurich's home
        gcs.send("disarm")
        gcs.wait_for(r"DISARMED", 60)
        packets, lost, loss = link_loss(gcs)
        assert packets > 100 and loss < LOSS_LIMIT, gcs.text
        text = gcs.text
        assert "fence breach" not in text and "Arming checks disabled" not in text, text
    finally:
        if gcs is not None:
            gcs.stop()
        plant.stop()
    print(f"plant alone: {packets} packets, {lost} lost, {loss:.1f} % loss")


def slow_fix_airframe(tmp_path: Path) -> Path:
    """The default airframe with its first position fix after 600 s (the station shortens it)."""
    text = (ROOT / "mixer" / "airframes" / "default.toml").read_text()
    text, n = re.subn(r"(?m)^first_fix = [\d.]+", "first_fix = 600.0", text)
    assert n == 1
    path = tmp_path / "slow-fix.toml"
    path.write_text(text)
    return path


def test_mavproxy_routed_through_the_companion(tmp_path):
    """MAVProxy on the companion's ground-station port while the companion flies the plant (real
    time): it sees the vehicle, lists and sets the plant's SIM_* (component 1) and the companion's
    EQ_* (component 191), is refused arming without a fix (the pre-arm check, said by the plant),
    arms by force and disarms through the companion, then lets the first fix come (a parameter),
    and sees the companion take off: height, and under 2 % loss from both senders."""
    airframe = slow_fix_airframe(tmp_path)
    port, gport = free_udp_port(), free_udp_port()
    gcs = mavproxy(tmp_path, f"udpin:127.0.0.1:{gport}")
    plant = eigenquad(tmp_path, "plant", "--connect", f"udpin:127.0.0.1:{port}", "--realtime",
                      "--scenario", "hover-ground", "--airframe", str(airframe))
    comp = None
    try:
        plant.wait_for(r"waiting for a heartbeat", 60)
        comp = eigenquad(tmp_path, "companion", "--connect", f"udpout:127.0.0.1:{port}",
                         "--scenario", "hover-ground", "--airframe", str(airframe),
                         "--gcs", f"udpout:127.0.0.1:{gport}")
        comp.wait_for(r"waiting for a 3D position fix", 120)
        gcs.wait_for(r"Detected vehicle 1:1", 120)
        assert fetch_params(gcs, "1:1", ["SIM_GPS_FIRSTFIX", "SIM_FS_CMD"]) >= 13
        assert set_param(gcs, "SIM_FS_CMD", 0.05) == pytest.approx(0.05, abs=1e-6)
        assert fetch_params(gcs, "1:191", ["EQ_POS_V", "EQ_TILT_MAX"]) >= 5
        assert set_param(gcs, "EQ_TILT_MAX", 30) == pytest.approx(30.0, abs=1e-4)
        comp.wait_for(r"parameter EQ_TILT_MAX = 30", 60)
        gcs.send("vehicle 1:1")
        gcs.send("arm throttle")
        gcs.wait_for(r"arming refused: pre-arm: no 3D position fix", 60)
        gcs.send("arm throttle force")
        gcs.wait_for(r"\bARMED", 60)
        gcs.send("disarm")
        gcs.wait_for(r"DISARMED", 60)
        gcs.send("param set SIM_GPS_FIRSTFIX 0")  # the fix comes: the companion flies
        comp.wait_for(r"flying: first motor command", 120)
        gcs.wait_for(r"\bARMED", 120)
        height = int(gcs.wait_for(r"height ([3-9])\b", 180).group(1))
        assert 3 <= height <= 6  # the scenario holds 5 m
        packets, lost, loss = link_loss(gcs)
        assert packets > 200 and loss < LOSS_LIMIT, gcs.text
        assert comp.stop() == 128 + 15, comp.text  # SIGTERM: a clean stop
        stats = comp.wait_for(r"links: vehicle link: (\d+) from others, (\d+) for others; "
                              r"station link: (\d+) from others, (\d+) for others", 30)
        assert [int(x) for x in stats.groups()] == [0, 0, 0, 0], comp.text
        text = gcs.text
        assert "fence breach" not in text and "Arming checks disabled" not in text, text
    finally:
        gcs.stop()
        if comp is not None:
            comp.stop()
        plant.stop()
    print(f"routed: {packets} packets, {lost} lost, {loss:.1f} % loss")
