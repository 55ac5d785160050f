"""A real ArduPilot Copter SITL for the tests: the autopilot process, a judge that watches it, a
relay the test owns between it and the companion, a serial cable, and the companion as a process.

* :class:`ArduPilotSITL` runs ``arducopter`` (read-only, in place, with cwd = a scratch folder of
  the test's) on a free instance number, boots it at a high speed-up until its EKF3 uses GPS and
  its pre-arm checks pass, then sets ``SIM_SPEEDUP`` to 1 (vehicle time = wall time) so the
  companion flies in real time.
* :class:`Judge` is a MAVLink connection of the test's own on SERIAL2 (TCP 5763+10N) that never
  sends HEARTBEAT: it records the simulator's truth (SIM_STATE / SIMSTATE) and the autopilot's
  telemetry with the vehicle's clock, and can set parameters, change mode and arm like a pilot.
* :class:`Relay` is a TCP man-in-the-middle between the companion and SERIAL0 or SERIAL1 that
  drops chosen frames from the autopilot or cuts the link for a while.
* :func:`serial_ends` gives a pty pair (:class:`tests.serial_cable.SerialCable`) for
  ``--serial1 uart:PATH:921600`` and the companion's ``--connect PATH --baud 921600``.
* :func:`run_companion` starts ``eigenquad companion`` as a real process whose stderr lines a test
  can wait for.

Times: "vehicle" times are the autopilot's ``time_boot_ms`` in s; "wall" times are this machine's
monotonic clock in s.  Every wait is on an event with a generous wall-clock timeout; none is a
sleep sized on this machine.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from harness import ROOT  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402

ARDUPILOT_DIR = Path(os.environ.get("EIGENQUAD_ARDUPILOT")
                     or ROOT.parent / "shared" / "autopilots" / "ardupilot")
ARDUCOPTER = ARDUPILOT_DIR / "arducopter"
DEFAULTS = ARDUPILOT_DIR / "copter.parm"

needs_ardupilot = pytest.mark.skipif(not ARDUCOPTER.exists(), reason="ArduPilot SITL not present: ../shared/autopilots/ardupilot/arducopter is missing")  # noqa: E501

VEHICLE = (1, 1)  # (system, component) of the autopilot
JUDGE_SYSTEM, JUDGE_COMPONENT = 250, 190  # the judge's ids (it never sends HEARTBEAT)
LOCK_DIR = Path("/tmp")
MAX_INSTANCE = 60
BOOT_TIMEOUT = 120.0  # s wall
EARTH_RADIUS = 6_378_137.0  # m (WGS-84 equatorial), for the flat-earth truth

# EKF_STATUS_REPORT flags that mean "flying on GPS": attitude, velocities, absolute horizontal and
# vertical position; EKF_CONST_POS_MODE (128, no position aiding yet) must be clear.
EKF_USING_GPS = (apm.EKF_ATTITUDE | apm.EKF_VELOCITY_HORIZ | apm.EKF_VELOCITY_VERT
                 | apm.EKF_POS_HORIZ_ABS | apm.EKF_POS_VERT_ABS)
EKF_CONST_POS_MODE = apm.EKF_CONST_POS_MODE
PREARM = apm.MAV_SYS_STATUS_PREARM_CHECK

# Message rates the judge asks for (Hz of vehicle time): a few while booting at a high speed-up,
# the full set once SIM_SPEEDUP is 1.
BOOT_RATES = {"HEARTBEAT": 1.0, "SYS_STATUS": 2.0, "EKF_STATUS_REPORT": 2.0, "SYSTEM_TIME": 1.0,
              "EXTENDED_SYS_STATE": 2.0, "SIM_STATE": 1.0}
FLIGHT_RATES = {"HEARTBEAT": 1.0, "SIMSTATE": 50.0, "SIM_STATE": 50.0, "ATTITUDE": 50.0,
                "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 10.0,
                "EXTENDED_SYS_STATE": 5.0, "EKF_STATUS_REPORT": 5.0, "SYS_STATUS": 2.0,
                "SYSTEM_TIME": 2.0}
MODES = {name: number for number, name in mavutil.mode_mapping_acm.items()}


# --- ports and instances -------------------------------------------------------------------------

def _port_free(port: int, kind: int) -> bool:
    """True when ``port`` can be bound on every address (so also on 127.0.0.1) for ``kind``
    (SOCK_STREAM or SOCK_DGRAM), as ArduPilot binds it (SO_REUSEADDR, INADDR_ANY)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def instance_ports(n: int) -> tuple[list[int], list[int]]:
    """The ports SITL instance ``n`` uses.

    Returns
    -------
    tcp : list of int
        5760+10n..5763+10n: SERIAL0, (5761 unused), SERIAL1, SERIAL2.
    udp : list of int
        5501+10n (RC input), 5503+10n (FlightGear view), 9002+10n / 9003+10n (external
        simulator), 9005+10n (IRLock).
    """
    tcp = [5760 + 10 * n + k for k in range(4)]
    udp = [5501 + 10 * n, 5503 + 10 * n, 9002 + 10 * n, 9003 + 10 * n, 9005 + 10 * n]
    return tcp, udp


def claim_instance() -> tuple[int, int]:
    """A free SITL instance number, held by a lock file until released.

    Each candidate ``n`` is locked (``flock`` on ``/tmp/eigenquad-ardupilot-sitl-<n>.lock``, so
    two test processes never pick the same one; the lock dies with its process) and its ports
    (:func:`instance_ports`) checked free.

    Returns
    -------
    n : int
        The instance number.
    fd : int
        The open lock file; close it to release the instance.
    """
    for n in range(MAX_INSTANCE):
        fd = os.open(LOCK_DIR / f"eigenquad-ardupilot-sitl-{n}.lock", os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
                continue
            raise
        tcp, udp = instance_ports(n)
        if all(_port_free(p, socket.SOCK_STREAM) for p in tcp) and \
                all(_port_free(p, socket.SOCK_DGRAM) for p in udp):
            return n, fd
        os.close(fd)
    raise RuntimeError(f"no free ArduPilot SITL instance in 0..{MAX_INSTANCE - 1}")


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing holds now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _connect(port: int, timeout: float, alive: Callable[[], bool] = lambda: True) -> socket.socket:
    """A TCP connection to 127.0.0.1:``port``, retried (on each refusal) until ``timeout`` s wall
    or until ``alive()`` is false."""
    end = time.monotonic() + timeout
    while True:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(None)
            return s
        except OSError:
            if time.monotonic() > end or not alive():
                raise
            time.sleep(0.05)  # a retry interval, not a wait sized on this machine


# --- the judge -----------------------------------------------------------------------------------

class Judge:
    """The test's own MAVLink connection to the autopilot (ardupilotmega dialect, MAVLink 2).

    It reads in a background thread and records every message from the autopilot (system 1,
    component 1) with the vehicle's clock: a message's own ``time_boot_ms`` where it has one;
    SIMSTATE and SIM_STATE, which have none, get the latest vehicle time seen in other messages
    (ATTITUDE at 50 Hz keeps that within about 20 ms of vehicle time).  STATUSTEXT is kept from
    every sender (the companion's own are routed here by the autopilot).  It never sends
    HEARTBEAT (system :data:`JUDGE_SYSTEM`), so the autopilot never takes it for a ground station.

    Parameters
    ----------
    port : int
        TCP port of the autopilot's serial port to use (SERIAL2: 5763+10N).
    timeout : float
        s wall to keep trying to connect.
    alive : callable, optional
        Connection attempts stop when it returns False (the autopilot process died).
    """

    def __init__(self, port: int, timeout: float = 30.0, alive: Callable[[], bool] = lambda: True):
        self.sock = _connect(port, timeout, alive)
        self.mav = apm.MAVLink(None, srcSystem=JUDGE_SYSTEM, srcComponent=JUDGE_COMPONENT)
        self.mav.robust_parsing = True
        self.cond = threading.Condition()
        self.records: dict[str, list] = {}  # type -> [(t, wall, message)]
        self.texts: list[tuple[float, int, str, tuple[int, int]]] = []
        self.last: dict[str, object] = {}  # type -> latest message from the autopilot
        self.t = math.nan  # s, latest vehicle time
        self.t_wall = math.nan  # s wall when it came
        self.received = 0
        self.closed = False
        self.send_lock = threading.Lock()
        self.thread = threading.Thread(target=self._read, name="judge", daemon=True)
        self.thread.start()

    # --- reading ---------------------------------------------------------------------------------

    def _read(self) -> None:
        while not self.closed:
            try:
                data = self.sock.recv(65536)
            except OSError:
                break
            if not data:
                break
            msgs = self.mav.parse_buffer(data) or []
            wall = time.monotonic()
            with self.cond:
                for m in msgs:
                    self._record(m, wall)
                self.cond.notify_all()
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def _record(self, m, wall: float) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        if kind == "STATUSTEXT":
            self.texts.append((self.t, m.severity, m.text, src))
        if src != VEHICLE:
            return
        self.received += 1
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None:
            self.t, self.t_wall = tb * 1e-3, wall
        self.last[kind] = m
        self.records.setdefault(kind, []).append((self.t, wall, m))

    # --- sending ---------------------------------------------------------------------------------

    def send(self, msg) -> None:
        """Send one message (packed with the judge's ids)."""
        with self.send_lock:
            self.sock.sendall(msg.pack(self.mav))

    def request_rates(self, rates: dict[str, float]) -> None:
        """Ask for messages with MAV_CMD_SET_MESSAGE_INTERVAL (acknowledged, one by one).

        Parameters
        ----------
        rates : dict of str to float
            Message name -> Hz of vehicle time.
        """
        for name, hz in rates.items():
            mid = getattr(apm, f"MAVLINK_MSG_ID_{name}")
            result = self.command(apm.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)
            if result != apm.MAV_RESULT_ACCEPTED:
                raise RuntimeError(f"SET_MESSAGE_INTERVAL {name} {hz:g} Hz: MAV_RESULT {result}")

    def command(self, cmd: int, *params: float, timeout: float = 10.0, retry: float = 1.0) -> int:
        """COMMAND_LONG to the autopilot; its final COMMAND_ACK's result.

        Parameters
        ----------
        cmd : int
            MAV_CMD.
        *params : float
            param1.. (up to 7; missing ones are 0).
        timeout : float
            s wall for the answer.
        retry : float
            s wall between repeats (the ``confirmation`` field counts them).

        Returns
        -------
        int
            MAV_RESULT (IN_PROGRESS answers are waited through).
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        end = time.monotonic() + timeout
        for confirmation in range(256):
            with self.cond:
                start = len(self.records.get("COMMAND_ACK", ()))
            self.send(apm.MAVLink_command_long_message(*VEHICLE, cmd, confirmation, *p))
            until = min(end, time.monotonic() + retry)

            def answered(start=start):
                for _, _, m in self.records.get("COMMAND_ACK", ())[start:]:
                    if m.command == cmd and m.target_system == JUDGE_SYSTEM and \
                            m.result != apm.MAV_RESULT_IN_PROGRESS:
                        return m
                return None

            with self.cond:
                self.cond.wait_for(lambda: answered() is not None or self.closed,
                                   max(0.0, until - time.monotonic()))
                ack = answered()
            if ack is not None:
                return ack.result
            if self.closed or time.monotonic() >= end:
                break
        raise TimeoutError(f"no COMMAND_ACK for MAV_CMD {cmd} in {timeout:g} s wall")

    def set_param(self, name: str, value: float, timeout: float = 10.0) -> float:
        """PARAM_SET, repeated until a PARAM_VALUE confirms it.

        Parameters
        ----------
        name : str
            Parameter name (up to 16 characters).
        value : float
            Its new value (in the parameter's own unit).
        timeout : float
            s wall.

        Returns
        -------
        float
            The value the autopilot confirmed (float32, as PARAM_VALUE carries it).
        """
        want = float(np.float32(value))
        end = time.monotonic() + timeout
        while True:
            with self.cond:
                start = len(self.records.get("PARAM_VALUE", ()))
            self.send(apm.MAVLink_param_set_message(*VEHICLE, name.encode(), float(value),
                                                    apm.MAV_PARAM_TYPE_REAL32))

            def confirmed(start=start):
                for _, _, m in self.records.get("PARAM_VALUE", ())[start:]:
                    if m.param_id == name and (m.param_value == want or
                                               math.isclose(m.param_value, want, rel_tol=1e-6)):
                        return m.param_value
                return None

            with self.cond:
                self.cond.wait_for(lambda: confirmed() is not None or self.closed,
                                   max(0.0, min(end, time.monotonic() + 1.0) - time.monotonic()))
                got = confirmed()
            if got is not None:
                return got
            if self.closed or time.monotonic() >= end:
                raise TimeoutError(f"{name} = {value:g} not confirmed in {timeout:g} s wall")

    def set_mode(self, name: str, timeout: float = 10.0) -> int:
        """Change mode as a pilot would (MAV_CMD_DO_SET_MODE with a Copter mode name).

        Parameters
        ----------
        name : str
            Copter mode (``GUIDED``, ``LOITER``, ``LAND``, ``BRAKE``, ...).

        Returns
        -------
        int
            MAV_RESULT.
        """
        return self.command(apm.MAV_CMD_DO_SET_MODE, apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                            MODES[name.upper()], timeout=timeout)

    def arm(self, arm: bool = True, force: bool = False, timeout: float = 10.0) -> int:
        """Arm or disarm (MAV_CMD_COMPONENT_ARM_DISARM; ``force`` adds the magic 21196).

        Returns
        -------
        int
            MAV_RESULT.
        """
        return self.command(apm.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                            21196.0 if force else 0.0, timeout=timeout)

    # --- what was seen ---------------------------------------------------------------------------

    def vehicle_time(self) -> float:
        """s: the latest vehicle time (``time_boot_ms``) seen; NaN before any."""
        return self.t

    def latest(self, msg_type: str):
        """The latest message of a type from the autopilot, or None."""
        with self.cond:
            return self.last.get(msg_type)

    def series(self, msg_type: str) -> dict[str, np.ndarray]:
        """Every message of a type from the autopilot so far, as arrays (like pyulog's data).

        Parameters
        ----------
        msg_type : str
            MAVLink message name, e.g. ``"SIM_STATE"``.

        Returns
        -------
        dict of str to numpy.ndarray
            Field name -> values in MAVLink's units (array fields as 2-D arrays, text as object
            arrays), plus ``"t"``: s of vehicle time (see the class docstring for messages
            without one) and ``"t_wall"``: s of this machine's monotonic clock at receipt.
        """
        with self.cond:
            rows = list(self.records.get(msg_type, ()))
        out = {"t": np.array([r[0] for r in rows], dtype=float),
               "t_wall": np.array([r[1] for r in rows], dtype=float)}
        if not rows:
            cls = getattr(apm, f"MAVLink_{msg_type.lower()}_message", None)
            for f in getattr(cls, "fieldnames", ()):
                out[f] = np.array([], dtype=float)
            return out
        for f in rows[0][2].get_fieldnames():
            values = [getattr(r[2], f) for r in rows]
            out[f] = np.array(values, dtype=object if isinstance(values[0], str) else None)
        return out

    def statustexts(self) -> list[tuple[float, int, str, tuple[int, int]]]:
        """STATUSTEXTs from every sender so far.

        Returns
        -------
        list of (float, int, str, (int, int))
            Vehicle time (s, the latest seen when it came), MAV_SEVERITY, text, (system,
            component) of the sender.
        """
        with self.cond:
            return list(self.texts)

    def mode(self) -> tuple[int | None, str | None]:
        """The autopilot's mode from its latest HEARTBEAT: (custom_mode, Copter mode name)."""
        hb = self.latest("HEARTBEAT")
        if hb is None:
            return None, None
        return hb.custom_mode, mavutil.mode_mapping_acm.get(hb.custom_mode, str(hb.custom_mode))

    def armed(self) -> bool | None:
        """Armed by the latest HEARTBEAT (MAV_MODE_FLAG_SAFETY_ARMED); None before one."""
        hb = self.latest("HEARTBEAT")
        return None if hb is None else bool(hb.base_mode & apm.MAV_MODE_FLAG_SAFETY_ARMED)

    def landed_state(self) -> int | None:
        """MAV_LANDED_STATE of the latest EXTENDED_SYS_STATE (1 on ground, 2 in air, 3 taking
        off, 4 landing); None before one."""
        m = self.latest("EXTENDED_SYS_STATE")
        return None if m is None else m.landed_state

    # --- waiting ---------------------------------------------------------------------------------

    def wait_until(self, until, timeout: float = 120.0, what: str | None = None):
        """Wait for a condition on what the judge has seen.

        Parameters
        ----------
        until : callable or float
            A predicate of no argument (called with the judge's lock held, after each batch of
            messages), or a vehicle time in s to reach.
        timeout : float
            s wall.
        what : str, optional
            Named in the TimeoutError.

        Returns
        -------
        object
            The predicate's (truthy) value, or the vehicle time reached.
        """
        pred = until if callable(until) else (lambda: self.t >= until and self.t)
        with self.cond:
            value = self.cond.wait_for(lambda: pred() or self.closed, timeout)
            value = pred()
        if not value:
            state = "link closed" if self.closed else f"{timeout:g} s wall"
            raise TimeoutError(f"{what or getattr(until, '__name__', until)}: not seen ({state}; "
                               f"vehicle time {self.t:.3f} s)")
        return value

    def wait_vehicle(self, seconds: float, timeout: float | None = None) -> float:
        """Wait until vehicle time has advanced by ``seconds`` (s); the wall timeout defaults to
        twice that plus 30 s.  Returns the vehicle time reached."""
        self.wait_until(lambda: not math.isnan(self.t), 30.0, "a vehicle time")
        start = self.t
        return self.wait_until(start + seconds, 2 * seconds + 30.0 if timeout is None else timeout,
                               f"vehicle time {start + seconds:.3f} s")

    # --- truth -----------------------------------------------------------------------------------

    def truth_ned(self, origin: tuple[float, float, float] | None = None) -> dict[str, np.ndarray]:
        """The simulator's true position as local NED metres, from SIM_STATE.

        SIMSTATE (ardupilotmega) carries lat/lng but no altitude, so this reads SIM_STATE (the
        common message SITL sends with it: degE7 ``lat_int``/``lon_int``, ``alt`` m MSL, velocity
        ``vn``/``ve``/``vd`` m/s, attitude rad).  Flat earth around the origin (equirectangular:
        at the few tens of metres a test flies, the error is well under a millimetre).

        Parameters
        ----------
        origin : (float, float, float), optional
            (lat deg, lon deg, alt m MSL); default the first SIM_STATE recorded.

        Returns
        -------
        dict of str to numpy.ndarray
            ``t`` (s vehicle, see the class docstring), ``n``, ``e``, ``d`` (m), ``vn``, ``ve``,
            ``vd`` (m/s, the simulator's own velocity, not differenced), ``roll``, ``pitch``,
            ``yaw`` (rad), and ``origin`` (the 3 values used).
        """
        s = self.series("SIM_STATE")
        if s["t"].size == 0:
            raise AssertionError("no SIM_STATE recorded")
        lat, lon = s["lat_int"] * 1e-7, s["lon_int"] * 1e-7
        alt = s["alt"].astype(float)
        if origin is None:
            origin = (lat[0], lon[0], alt[0])
        lat0, lon0, alt0 = origin
        k = math.pi / 180.0 * EARTH_RADIUS
        return {"t": s["t"], "n": (lat - lat0) * k, "e": (lon - lon0) * k * math.cos(
            math.radians(lat0)), "d": -(alt - alt0), "vn": s["vn"].astype(float),
            "ve": s["ve"].astype(float), "vd": s["vd"].astype(float), "roll": s["roll"],
            "pitch": s["pitch"], "yaw": s["yaw"], "origin": np.array(origin, dtype=float)}

    def close(self) -> None:
        """Close the connection and stop the reader."""
        self.closed = True
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self.sock.close()
        self.thread.join(timeout=5)


# --- the autopilot -------------------------------------------------------------------------------

class ArduPilotSITL:
    """ArduPilot Copter SITL as a process of the test's (a context manager: boots on enter, stops
    on exit).

    Parameters
    ----------
    folder : Path
        Scratch folder (the test's ``tmp_path``): the process's cwd (``eeprom.bin``, ``logs/``),
        and its output in ``arducopter.log``.  Nothing is copied: the binary runs in place.
    model : str
        SITL frame (``+``, ``quad``, ``x``, ...).
    speedup : float
        Simulation speed-up while booting (``SIM_SPEEDUP`` is set to 1 once it is ready).
    serial1 : str, optional
        ``--serial1`` device string, e.g. ``uart:/dev/pts/3:921600``.
    params : dict of str to float, optional
        Parameters set (and confirmed) by the judge before waiting for the EKF.
    home : str or (lat, lon, alt, yaw), optional
        Start location (deg, deg, m MSL, deg); default ArduPilot's (Canberra model field).
    """

    def __init__(self, folder: Path, model: str = "+", speedup: float = 50.0,
                 serial1: str | None = None, params: dict | None = None, home=None):
        self.folder = Path(folder)
        self.model, self.speedup, self.serial1 = model, speedup, serial1
        self.params = dict(params or {})
        self.home = home if home is None or isinstance(home, str) else \
            ",".join(f"{v:g}" for v in home)
        self.instance, self._lock = claim_instance()
        base = 5760 + 10 * self.instance
        self.serial0_port, self.serial1_port, self.serial2_port = base, base + 2, base + 3
        self.companion_url = f"tcp:127.0.0.1:{self.serial0_port}"
        self.log_path = self.folder / "arducopter.log"
        self.proc: subprocess.Popen | None = None
        self.judge: Judge | None = None
        self.boot_wall = math.nan  # s wall from start to ready (SIM_SPEEDUP 1 confirmed)
        self.ready_vehicle = math.nan  # s vehicle time when ready
        self.gps_vehicle = math.nan  # s vehicle time the EKF was first seen on GPS

    def command_line(self) -> list[str]:
        """The ``arducopter`` command line this instance runs."""
        cmd = [str(ARDUCOPTER), "--model", self.model, "--speedup", f"{self.speedup:g}",
               "--defaults", str(DEFAULTS), "-I", str(self.instance), "--wipe",
               "--serial0", "tcp:0"]  # tcp:0 without ":wait": the simulation starts at once
        if self.serial1 is not None:
            cmd += ["--serial1", self.serial1]
        if self.home is not None:
            cmd += ["--home", self.home]
        return cmd

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc is not None and self.proc.poll() is None

    def log_tail(self, n: int = 3000) -> str:
        """The last ``n`` characters of the process's output."""
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def boot(self, timeout: float = BOOT_TIMEOUT) -> ArduPilotSITL:
        """Start the process and wait until it is ready to fly: EKF3 on GPS, pre-arm checks
        passed, then ``SIM_SPEEDUP`` 1 confirmed and the judge's flight rates requested.

        Parameters
        ----------
        timeout : float
            s wall for the whole boot.
        """
        t0 = time.monotonic()
        self.folder.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(self.command_line(), cwd=self.folder,
                                         stdin=subprocess.DEVNULL, stdout=log,
                                         stderr=subprocess.STDOUT)
        try:
            self.judge = Judge(self.serial2_port, timeout, self.alive)
            j = self.judge
            j.request_rates(BOOT_RATES)
            for name, value in self.params.items():
                j.set_param(name, value)
            left = lambda: max(1.0, timeout - (time.monotonic() - t0))  # noqa: E731
            j.wait_until(lambda: self._on_gps() or not self.alive(), left(), "EKF3 on GPS")
            self.gps_vehicle = j.t
            j.wait_until(lambda: self._prearm_good() or not self.alive(), left(),
                         "pre-arm checks passed")
            if not self.alive():
                raise RuntimeError("arducopter exited")
            j.set_param("SIM_SPEEDUP", 1.0)
            j.request_rates(FLIGHT_RATES)
            self.ready_vehicle = j.t
        except BaseException as exc:
            status = self.proc.poll()
            tail = self.log_tail()
            self.stop()
            if isinstance(exc, Exception):
                why = f"arducopter exited with status {status}" if status is not None else exc
                raise RuntimeError(f"ArduPilot SITL boot failed (instance {self.instance}): {why}"
                                   f"\n--- {self.log_path} tail ---\n{tail}") from exc
            raise
        self.boot_wall = time.monotonic() - t0
        return self

    def _on_gps(self) -> bool:
        m = self.judge.last.get("EKF_STATUS_REPORT")
        return m is not None and (m.flags & EKF_USING_GPS) == EKF_USING_GPS and \
            not m.flags & EKF_CONST_POS_MODE

    def _prearm_good(self) -> bool:
        m = self.judge.last.get("SYS_STATUS")
        if m is None:
            return False
        if not m.onboard_control_sensors_present & PREARM:
            return True  # this autopilot does not report it: nothing to wait for
        return bool(m.onboard_control_sensors_health & PREARM)

    def stop(self) -> int | None:
        """Stop the process (SIGTERM, then SIGKILL after 10 s wall) and the judge; release the
        instance.  Safe to call twice.  Returns the exit status, or None if it never ran."""
        if self.judge is not None:
            self.judge.close()
        rc = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(10)
            rc = self.proc.returncode
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None
        return rc

    def __enter__(self) -> ArduPilotSITL:
        try:
            return self.boot()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, *exc) -> None:
        self.stop()

    def __del__(self):  # a last resort: never leave the process or the lock behind
        with contextlib.suppress(Exception):
            self.stop()


# --- the relay -----------------------------------------------------------------------------------

def split_frames(buf: bytearray) -> tuple[list[tuple[bytes, int | None]], bytearray]:
    """Cut a byte stream into MAVLink frames.

    A frame starts at a v1 (0xFE) or v2 (0xFD) magic byte; its length comes from its header
    (v2: +13 signature bytes when incompat flag 1 is set, no other flag allowed); its message id
    must be one the ardupilotmega dialect knows, its payload no longer than that message's, and
    its CRC (with the id's CRC_EXTRA) must match,
    else the magic byte is taken as noise (passed on, but never counted or dropped as a frame:
    without a CRC to check, noise could swallow the real frames behind it).

    Parameters
    ----------
    buf : bytearray
        Bytes received so far.

    Returns
    -------
    pieces : list of (bytes, int or None)
        In order: whole frames with their message id, and noise bytes with None.
    rest : bytearray
        The start of a frame not complete yet.
    """
    out: list[tuple[bytes, int | None]] = []
    i, n = 0, len(buf)
    noise_from = 0
    while i < n:
        b = buf[i]
        if b not in (0xFD, 0xFE):
            i += 1
            continue
        if b == 0xFD:
            if n - i < 10:
                break
            length = buf[i + 1]
            total = 12 + length + (13 if buf[i + 2] & 0x01 else 0)
            mid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            body_end = i + 10 + length
        else:
            if n - i < 6:
                break
            length = buf[i + 1]
            total = 8 + length
            mid = buf[i + 5]
            body_end = i + 6 + length
        cls = apm.mavlink_map.get(mid)
        if cls is None or length > cls.unpacker.size or (b == 0xFD and buf[i + 2] & ~0x01):
            i += 1  # an id no CRC can check, too long a payload, unknown incompat flags: noise
            continue
        if n - i < total:
            break
        crc = apm.x25crc(bytes(buf[i + 1:body_end]) + bytes([cls.crc_extra])).crc
        if crc != (buf[body_end] | buf[body_end + 1] << 8):
            i += 1
            continue
        if noise_from < i:
            out.append((bytes(buf[noise_from:i]), None))
        out.append((bytes(buf[i:i + total]), mid))
        i += total
        noise_from = i
    if noise_from < i:
        out.append((bytes(buf[noise_from:i]), None))
    return out, bytearray(buf[i:])


class Relay:
    """A TCP man-in-the-middle between the companion and an autopilot port, owned by the test.

    It listens on a free port of 127.0.0.1 (:attr:`url` for the companion's ``--connect``) and,
    for each companion that connects, opens the autopilot's port and forwards bytes both ways.
    The autopilot-to-companion stream is cut into frames (:func:`split_frames`) so whole frames
    can be dropped; frames it forwards pass byte-identically (noise bytes too).  The companion's
    bytes pass unparsed.

    Parameters
    ----------
    port : int
        The autopilot's TCP port (SERIAL0 5760+10N or SERIAL1 5762+10N).

    Attributes
    ----------
    drop_ids : set of int
        Message ids whose frames from the autopilot are all dropped.
    dropped : int
        Frames from the autopilot dropped so far (by ``drop_ids`` and :meth:`drop_next`).
    forwarded : int
        Frames from the autopilot forwarded so far.
    cut_discarded : int
        Bytes (both directions) discarded during cuts.
    """

    def __init__(self, port: int):
        self.target = port
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(1)
        self.port = self.listener.getsockname()[1]
        self.url = f"tcp:127.0.0.1:{self.port}"
        self.drop_ids: set[int] = set()
        self.dropped = self.forwarded = self.cut_discarded = 0
        self.connections = 0
        self._drop_left = 0
        self._cut_until = -math.inf
        self.cond = threading.Condition()
        self.closed = False
        self.thread = threading.Thread(target=self._serve, name="relay", daemon=True)
        self.thread.start()

    def drop_next(self, n: int, timeout: float = 60.0) -> int:
        """Drop the next ``n`` whole frames from the autopilot; return when they are dropped.

        Parameters
        ----------
        n : int
            Frames.
        timeout : float
            s wall.

        Returns
        -------
        int
            :attr:`dropped` after them.
        """
        with self.cond:
            self._drop_left += n
            if not self.cond.wait_for(lambda: self._drop_left == 0 or self.closed, timeout):
                raise TimeoutError(f"{self._drop_left} of {n} frames still to drop after "
                                   f"{timeout:g} s wall")
            return self.dropped

    def cut(self, seconds: float) -> None:
        """Cut the link both ways for ``seconds`` (s wall) from now, without blocking: nothing
        is forwarded meanwhile and what arrives is discarded."""
        with self.cond:
            self._cut_until = max(self._cut_until, time.monotonic() + seconds)

    def cutting(self) -> bool:
        """True during a cut."""
        return time.monotonic() < self._cut_until

    def _serve(self) -> None:
        while not self.closed:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            try:
                upstream = _connect(self.target, 10.0)
            except OSError:
                client.close()
                continue
            self.connections += 1
            self._pump(client, upstream)
            for s in (client, upstream):
                with contextlib.suppress(OSError):
                    s.close()

    def _pump(self, client: socket.socket, upstream: socket.socket) -> None:
        buf = bytearray()
        for s in (client, upstream):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while not self.closed:
            try:
                ready, _, _ = select.select([client, upstream], [], [], 0.1)
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    data = s.recv(65536)
                except OSError:
                    return
                if not data:
                    return
                if self.cutting():
                    self.cut_discarded += len(data)
                    buf.clear()  # a frame begun before the cut is lost with it
                    continue
                try:
                    if s is client:
                        upstream.sendall(data)
                    else:
                        buf += data
                        pieces, buf = split_frames(buf)
                        out = self._filter(pieces)
                        if out:
                            client.sendall(out)
                except OSError:
                    return

    def _filter(self, pieces) -> bytes:
        out = []
        with self.cond:
            for frame, mid in pieces:
                if mid is None:
                    out.append(frame)
                elif mid in self.drop_ids:
                    self.dropped += 1
                elif self._drop_left > 0:
                    self._drop_left -= 1
                    self.dropped += 1
                else:
                    self.forwarded += 1
                    out.append(frame)
            self.cond.notify_all()
        return b"".join(out)

    def close(self) -> None:
        """Stop listening and forwarding."""
        self.closed = True
        with contextlib.suppress(OSError):
            self.listener.shutdown(socket.SHUT_RDWR)
        self.listener.close()
        with self.cond:
            self.cond.notify_all()
        self.thread.join(timeout=5)

    def __enter__(self) -> Relay:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- serial --------------------------------------------------------------------------------------

@contextlib.contextmanager
def serial_ends(folder: Path, **faults) -> Iterator[tuple[str, str, object]]:
    """A pty serial cable (:class:`tests.serial_cable.SerialCable`) between the autopilot and the
    companion.

    Give ArduPilot ``serial1=f"uart:{autopilot_tty}:921600"`` and the companion
    ``--connect <companion_tty> --baud 921600``.  The cable's relay joins the two masters (its
    ``plant`` end is the autopilot's); ``faults`` (``corrupt``, ``insert``, ``seed``) go to it.

    Yields
    ------
    autopilot_tty, companion_tty : str
        Device paths (symlinks to the ptys, in ``folder``).
    cable : SerialCable
        For unplugging an end, or counting bytes.
    """
    from serial_cable import SerialCable

    cable = SerialCable(folder, **faults)
    try:
        yield cable.path("plant"), cable.path("companion"), cable
    finally:
        cable.close()


# --- the companion -------------------------------------------------------------------------------

class Companion:
    """``eigenquad companion`` as a real process of this checkout, its stderr read line by line in
    a thread (stdout too).  A context manager: stopped (SIGTERM, then SIGKILL) on exit.

    Parameters
    ----------
    args : sequence of str
        Arguments after ``companion``.
    log : Path, optional
        Also write its stderr there.
    """

    def __init__(self, args, log: Path | None = None):
        env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
        self.args = list(args)
        self.proc = subprocess.Popen([sys.executable, "-m", "eigenquad.cli", "companion",
                                      *self.args], env=env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     bufsize=1)
        self.lines: list[tuple[float, str]] = []  # (wall s, stderr line without newline)
        self.stdout_lines: list[str] = []
        self.cond = threading.Condition()
        self.log = open(log, "w") if log is not None else None  # noqa: SIM115
        self.eof = False
        self.threads = [threading.Thread(target=self._read_err, daemon=True),
                        threading.Thread(target=self._read_out, daemon=True)]
        for t in self.threads:
            t.start()

    def _read_err(self) -> None:
        for line in self.proc.stderr:
            with self.cond:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                if self.log is not None:
                    self.log.write(line)
                    self.log.flush()
                self.cond.notify_all()
        with self.cond:
            self.eof = True
            self.cond.notify_all()

    def _read_out(self) -> None:
        for line in self.proc.stdout:
            self.stdout_lines.append(line.rstrip("\n"))

    def wait_line(self, pattern: str, timeout: float = 120.0, start: int = 0) -> re.Match:
        """Wait for a stderr line matching ``pattern`` (``re.search``).

        Parameters
        ----------
        pattern : str
            Regular expression.
        timeout : float
            s wall.
        start : int
            Index of the first line to look at (default: all lines so far).

        Returns
        -------
        re.Match
            Of the first matching line.

        Raises
        ------
        AssertionError
            With the output so far, when the process ends or the time passes without it.
        """
        rx = re.compile(pattern)
        found: list[re.Match] = []

        def seen():
            for _, line in self.lines[start:]:
                m = rx.search(line)
                if m:
                    found.append(m)
                    return True
            return self.eof

        with self.cond:
            self.cond.wait_for(seen, timeout)
        if found:
            return found[0]
        why = "the companion exited" if self.eof else f"not within {timeout:g} s wall"
        raise AssertionError(f"no line matching {pattern!r}: {why}\n{self.output()[-3000:]}")

    def send_signal(self, sig: int = signal.SIGINT) -> None:
        """Send a signal (if it still runs)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def wait(self, timeout: float = 60.0) -> int:
        """Wait for it to exit (``timeout`` s wall) and for its output; its exit status."""
        rc = self.proc.wait(timeout)
        for t in self.threads:
            t.join(timeout=5)
        return rc

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20.0) -> int:
        """Signal it (SIGTERM: a clean stop), wait, kill if it is still there; its exit status."""
        self.send_signal(sig)
        try:
            return self.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.wait(10)

    @property
    def returncode(self) -> int | None:
        """Exit status, None while it runs."""
        return self.proc.poll()

    def output(self) -> str:
        """All its stderr so far, one string."""
        with self.cond:
            return "\n".join(line for _, line in self.lines)

    def __enter__(self) -> Companion:
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.stop()
        if self.log is not None:
            self.log.close()


def run_companion(args, log: Path | None = None) -> Companion:
    """Start ``eigenquad companion ARGS`` (see :class:`Companion`)."""
    return Companion(args, log)
