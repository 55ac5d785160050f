"""The companion process: the eigenaxis flight controller behind a MAVLink link.

``eigenquad companion`` talks to a vehicle (the SITL plant, or any simulator PX4 SITL could use)
over MAVLink only: it never imports the plant.  Everything it knows about the vehicle comes from the
airframe file and the link, as on a real vehicle.  It is system 1, component 191
(MAV_COMP_ID_ONBOARD_COMPUTER) on both protocols; the vehicle is system 1, component 1.

``mavlink`` (default; UDP ``udpout:127.0.0.1:14560``)
    HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) at 1 Hz of simulated time while
    sensors flow, of wall time otherwise (20 Hz until the vehicle is heard, and after a link loss,
    so that a plant starting or restarting starts streaming at once).  At the first HIL_SENSOR the
    scenario starts: MAV_CMD_SET_MESSAGE_INTERVAL turns off the telemetry nobody reads (unless a
    ground station is attached; HIL_STATE_QUATERNION at the control rate for ``--estimator
    truth``), then MAV_CMD_COMPONENT_ARM_DISARM p1=1 to (1, 1), retried every 0.5 s (wall) until
    its COMMAND_ACK.  Lockstep: at each control tick (HIL_SENSOR ``time_usec`` a multiple of the
    control period) the plant waits for the HIL_ACTUATOR_CONTROLS carrying that ``time_usec``
    (mode SAFETY_ARMED|CUSTOM_MODE while armed, flags LOCKSTEP), or a SET_ACTUATOR_CONTROL_TARGET
    (group 0) with ``--actuator-message``; the companion answers exactly those sensor messages, one
    command each, even when the controller failed (a *safe command*, counted: zeros unless armed
    and flying, else the last good command).  At the scenario's end (its duration after the first
    sensor time) or once the mission has landed: zeros, disarm (p1=0), exit 0 at its ACK.

``px4-sim`` (TCP client, ``tcp:127.0.0.1:4560``)
    The flight-stack side of PX4's simulator protocol: HEARTBEAT as PX4 sends it
    (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, SAFETY_ARMED in base_mode while armed: that is how it
    arms and disarms), one HIL_ACTUATOR_CONTROLS with the lockstep flag answering *every*
    HIL_SENSOR; the controller runs at ``--control-rate`` and the last command is repeated in
    between.  After the disarm it answers 0.1 s of simulated time with zeros, then exits 0.

A scenario that starts on the ground (motors "stopped") waits for the first HIL_GPS with a 3D fix
(fix_type ≥ 3; earlier ones are ignored): it says "waiting for a 3D position fix" once, answers
every tick with zeros and does not arm; the scenario's time starts at the first HIL_SENSOR after
the fix.  A fix is taken as measured ``EQ_POS_DELAY`` s before its ``time_usec`` (see
companion.estimator).

Per HIL_SENSOR: predict the estimator with it, apply the position fixes (HIL_GPS) up to its time,
then (on a control tick) run mission, controller and mixer: the order of ``eigenquad.sim``.
The estimator starts like the in-process loop's: at rest from the first samples when the scenario's
motors are "stopped", otherwise from the scenario's initial state realized with
``np.random.default_rng([seed, 1])``.  Positions are HIL_GPS (or, for ``--estimator truth``,
HIL_STATE_QUATERNION) lat/lon/alt relative to the flight's first one, which is placed at the
scenario's initial position.  Each HIL_GPS fix also gives the estimator the world magnetic model's
declination there (:class:`eigenquad.environment.DeclinationCache`): heading refers to true north.
Truth mode takes attitude, position and velocity from HIL_STATE_QUATERNION but body rates from the
HIL_SENSOR gyro, and says once (a line, a STATUSTEXT) when the state message's rates disagree
with it (:mod:`companion.truth`).

Parameters: the controller's gains and limits (:data:`PARAMS`, ``EQ_*``) answer PARAM_REQUEST_LIST /
READ / SET with PARAM_VALUE; a valid PARAM_SET re-designs the gains (FlightController.configure)
before the next tick when the design is in the gain cache (:mod:`companion.gain_cache`), else in a
background thread while the present gains fly on, applied when it is done; an invalid one is refused
(STATUSTEXT, PARAM_VALUE with the unchanged value). COMMAND_LONG to component 191 is answered with
COMMAND_ACK (UNSUPPORTED but for MAV_CMD_REQUEST_MESSAGE of HEARTBEAT). With ``--gcs URL`` the
companion is also a router: vehicle messages go to the ground station, the ground station's to the
vehicle (its own answered here).

Robustness: every message of every read is handled and no exception escapes one; a UDP datagram is
parsed on its own (a broken packet never swallows the next datagram); vehicle data is taken only
from the vehicle's address.  Bad packets (CRC, framing, unknown ids) and bad values (non-finite
fields, refused parameters) are counted, stale samples too, and all reported in a summary line on
exit.  Link loss (no sensor data for 0.2 s, no vehicle heartbeat for 3 s, wall clock) is reported
once and the companion keeps waiting; when data returns it says so and goes on (references reset
if simulated time went on meanwhile).  Sensor time going back after a silence (or for 25 samples
in a row) means the plant restarted: the flight starts again.
"""

from __future__ import annotations

import dataclasses
import math
import os
import select
import signal
import sys
import threading
import time
import traceback

from companion.truth import RateCheck
from eigenquad import link
from eigenquad import quaternion as quat
from eigenquad.config import UsageError
from eigenquad.environment import DeclinationCache
from eigenquad.samples import ImuSample, PositionSample
from eigenquad.transport import Link, open_link, param_name, reset_parser

START = time.monotonic()  # this module is imported at the companion process's start


def process_age() -> float:
    """Seconds since this process started (Linux: from /proc, 10 ms steps; elsewhere since
    this module was imported)."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22: start time, in ticks
        return time.clock_gettime(time.CLOCK_BOOTTIME) - started
    except (OSError, ValueError, IndexError, AttributeError):
        return time.monotonic() - START
mavlink = link.mavlink

COMPANION_SYSTEM = 1
COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
VEHICLE_SYSTEM = 1
VEHICLE_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1

DEFAULT_CONNECT = {"mavlink": "udpout:127.0.0.1:14560", "px4-sim": "tcp:127.0.0.1:4560"}
SENSOR_TIMEOUT = 0.2  # s wall: no sensor data for this long is a lost link
HEARTBEAT_TIMEOUT = 3.0  # s wall: no vehicle heartbeat for this long is a lost link
DISCOVERY_HEARTBEAT = 0.05  # s wall between heartbeats until the vehicle answers (or after a
# link loss): a plant that starts listening a moment after us starts streaming at once
COMMAND_RETRY = 0.5  # s wall between COMMAND_LONG retries
COMMAND_TRIES = 10
BACKWARD_RESTART = 25  # consecutive sensor samples behind our time, link healthy: a restart
PX4_END_GRACE = 0.1  # s of simulated time answered with zeros after a px4-sim disarm
PX4_END_WALL = 1.0
SPIN = float(os.environ.get("EQ_SPIN", "0"))  # s wall, at most, for that grace

_ID_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
_ID_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS
_ID_HIL_STATE = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_ID_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_ID_COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
_ID_COMMAND_INT = mavlink.MAVLINK_MSG_ID_COMMAND_INT
_ID_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
_ID_PARAM_REQUEST_LIST = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST
_ID_PARAM_REQUEST_READ = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ
_ID_PARAM_SET = mavlink.MAVLINK_MSG_ID_PARAM_SET
_BAD_IDS = (mavlink.MAVLINK_MSG_ID_BAD_DATA, mavlink.MAVLINK_MSG_ID_UNKNOWN)
_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
_ARMED_BASE_MODE = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


# --- parameters --------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Param:
    """A controller setting as a MAVLink parameter: ``config.<section>.<field> * scale``."""

    name: str  # ≤ 16 characters
    section: str  # "axis", "slew" or "position" (ControllerConfig fields), or "estimator"
    field: str
    low: float  # allowed range, in parameter units (after scale)
    high: float
    scale: float = 1.0


PARAMS = (
    Param("EQ_ATT_ANGLE", "axis", "angle", 1e-4, 3.0),
    Param("EQ_ATT_RATE", "axis", "rate", 1e-3, 50.0),
    Param("EQ_ATT_INT", "axis", "integral", 1e-4, 100.0),
    Param("EQ_ATT_ACCEL", "axis", "accel", 1e-2, 1e4),
    Param("EQ_SLEW_RATE", "slew", "max_rate", 0.1, 50.0),
    Param("EQ_SLEW_ACC", "slew", "accel_fraction", 0.01, 1.0),
    Param("EQ_SLEW_BW", "slew", "bandwidth", 0.1, 200.0),
    Param("EQ_SLEW_TAU", "slew", "rate_time", 1e-4, 1.0),
    Param("EQ_SLEW_ILIM", "slew", "integral_limit", 0.0, 10.0),
    Param("EQ_SLEW_IWIN", "slew", "integral_window", 0.0, math.pi),
    Param("EQ_POS_P", "position", "position_scale", 1e-3, 100.0),
    Param("EQ_POS_V", "position", "velocity_scale", 1e-3, 100.0),
    Param("EQ_POS_I", "position", "integral_scale", 1e-3, 1e4),
    Param("EQ_POS_ACC", "position", "accel_scale", 1e-3, 100.0),
    Param("EQ_TILT_MAX", "position", "max_tilt", 1.0, 89.0, 180.0 / math.pi),
    Param("EQ_POS_HACC", "position", "max_horizontal_accel", 0.1, 50.0),
    Param("EQ_POS_UPACC", "position", "max_up_accel", 0.1, 50.0),
    Param("EQ_POS_DNACC", "position", "max_down_accel", 0.1, 9.0),
    Param("EQ_POS_ERR", "position", "max_error", 0.01, 100.0),
    Param("EQ_POS_ILIM", "position", "integral_limit", 0.0, 100.0),
    # The estimator's, not the controller's: the assumed age of a position fix on arrival, s
    # (default: the airframe's [position_sensor] delay).  Held by the node, not ControllerConfig.
    Param("EQ_POS_DELAY", "estimator", "position_delay", 0.0, 1.0),
)
PARAM_INDEX = {p.name: i for i, p in enumerate(PARAMS)}


def param_value(config, p: Param) -> float:
    """The value parameter p has in a controller configuration, in its MAVLink units."""
    return getattr(getattr(config, p.section), p.field) * p.scale


def with_param(config, p: Param, value: float):
    """``config`` with one parameter changed (value in parameter units)."""
    section = dataclasses.replace(getattr(config, p.section), **{p.field: value / p.scale})
    return dataclasses.replace(config, **{p.section: section})


# --- one flight --------------------------------------------------------------------------------

class Flight:
    """What restarts when the plant restarts: clock, estimator, mission, arming."""

    def __init__(self, node: Node):
        from companion.controller import FlightController
        from companion.estimator import Estimator
        from companion.mission import Mission

        self.t0_us: int | None = None  # first HIL_SENSOR of this flight
        self.estimator = Estimator(node.airframe.gravity, position_delay=node.position_delay)
        self.started = False
        self.mission = Mission(node.scenario)
        self.fc = FlightController(node.airframe, node.period_us * 1e-6, node.config)
        self.origin = None  # (lat, lon, alt) of the first position fix
        # Position fixes newer than the last sensor, as (time_usec, sample).
        self.pending: list[tuple[int, PositionSample]] = []
        self.last_fix_us: int | None = None
        self.truth = None  # latest Estimate from HIL_STATE_QUATERNION (--estimator truth)
        self.gyro = None  # latest HIL_SENSOR gyro, rad/s: truth mode's body rates
        self.armed = False  # what we ask for (HIL_ACTUATOR_CONTROLS mode, PX4 heartbeat)
        self.finished = False  # disarm asked for: the flight is over
        self.finish_us: int | None = None
        self.finish_wall: float | None = None
        self.last_good = [0.0] * node.n
        self.last_sent = [0.0] * node.n
        self.last_compute_us: int | None = None
        self.next_heartbeat = 0.0  # s of flight time
        self.reset_refs = False
        self.announced = False  # the "flying" line printed
        self.wall_start = time.monotonic()
        self.sim_end = 0.0


class Node:
    """The companion: link, estimator, mission, controller, parameters."""

    def __init__(self, args, scenario, airframe, config, report=None):
        self.args, self.scenario, self.airframe, self.config = args, scenario, airframe, config
        self.position_delay = airframe.position_sensor.delay  # s, EQ_POS_DELAY
        self.first_sensor_us: int | None = None  # of a flight waiting for its first 3D fix
        self.wait_hb_us = 0
        self.report = report or (lambda text: print(f"companion: {text}", file=sys.stderr,
                                                    flush=True))
        self.protocol = args.protocol
        self.px4 = self.protocol == "px4-sim"
        self.truth_mode = args.estimator == "truth"
        self.use_sact = args.actuator_message == "set_actuator_control_target"
        self.n = len(airframe.rotors)
        self.period_us = round(1e6 / args.control_rate)
        self.imu_period_us = round(1e6 / airframe.imu.rate)
        # Component 191 on both protocols (PX4 itself sends from component 1, which a simulator
        # sharing system id 1 and component 1 could take for its own echo).
        self.mav = link.make_mav(COMPANION_SYSTEM, COMPANION_COMPONENT)
        self.vehicle = open_link(args.connect, baud=args.baud, peers="last", report=self.report)
        self.vehicle.parser = link.make_mav(255, 0)
        self.gcs = None
        if args.gcs:
            self.gcs = open_link(args.gcs, baud=args.baud, peers="last", report=self.report,
                                 option="--gcs")
            self.gcs.parser = link.make_mav(255, 0)
        self.tlog = link.TlogWriter(args.log, self.mav) if args.log else None
        self.log_time = 0.0  # s, time_usec of the latest HIL_SENSOR: the tlog's clock
        # counters
        self.ticks = self.safe = self.bad_packets = self.bad_values = self.stale = 0
        self.ignored = self.errors = self.restarts = self.losses = 0
        self.sensors = 0
        # link state
        self.now = time.monotonic()
        self.sensor_wall: float | None = None
        self.vehicle_hb_wall: float | None = None
        self.sensor_lost = self.hb_lost = False
        self.last_hb_sent = -math.inf
        self.last_sensor_us: int | None = None
        self.backward_run = 0
        self.backward_last: int | None = None
        # Position fixes older than the flight's (a restarted plant), as (time_usec, sample) with
        # the sample's position still (lat, lon, alt).
        self.orphans: list[tuple[int, PositionSample]] = []
        self.vehicle_armed: bool | None = None
        self.command: dict | None = None  # the COMMAND_LONG waiting for its ACK
        self.exit_code: int | None = None
        self.stop_signal: int | None = None
        self.reported: set[str] = set()
        # The magnetic model at the fixes (HIL_GPS), or the scenario's declination if it sets one.
        self.declination = DeclinationCache(scenario.declination)
        self.rate_check = RateCheck()  # truth mode: state message rates against the gyro
        self.designing: dict | None = None  # a gain design running in the background
        self.flight = Flight(self)
        self.sim_total = 0.0
        self.wall_first = None

    # -- sending --------------------------------------------------------------------------------

    def _send(self, msg, to=None) -> None:
        buf = link.pack(self.mav, msg)
        (to or self.vehicle).send(buf)
        if self.tlog is not None:
            self.tlog.write_bytes(self.log_time, buf)

    def _send_gcs_too(self, msg) -> None:
        buf = link.pack(self.mav, msg)
        self.vehicle.send(buf)
        if self.gcs is not None:
            self.gcs.send(buf)
        if self.tlog is not None:
            self.tlog.write_bytes(self.log_time, buf)

    def _heartbeat(self) -> None:
        self.last_hb_sent = self.now
        if self.px4:
            armed = self.flight.armed
            msg = link.heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                 _ARMED_BASE_MODE if armed else 0,
                                 mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY)
        else:
            msg = link.heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                 0, mavlink.MAV_STATE_ACTIVE)
        self._send_gcs_too(msg)

    def _statustext(self, severity: int, text: str) -> None:
        self._send_gcs_too(mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))

    def _command_long(self, command: int, p1: float) -> None:
        self.command = {"command": command, "p1": p1, "tries": 1, "sent": self.now}
        self._send(mavlink.MAVLink_command_long_message(
            VEHICLE_SYSTEM, VEHICLE_COMPONENT, command, 0, p1, 0, 0, 0, 0, 0, 0))

    def _actuators(self, t_us: int, commands, armed: bool) -> None:
        if self.use_sact:
            msg = link.set_actuator_control_target(0.0, commands, VEHICLE_SYSTEM,
                                                   VEHICLE_COMPONENT, group=0)
        else:
            msg = link.hil_actuator_controls(0.0, commands, armed, lockstep=True)
        msg.time_usec = t_us
        self._send(msg)
        self.flight.last_sent = commands

    def once(self, key: str, text: str) -> None:
        if key not in self.reported:
            self.reported.add(key)
            self.report(text)

    # -- the loop -------------------------------------------------------------------------------

    def run(self) -> int:
        self.report(f"link {self.vehicle.url} (local {self.vehicle.local}), protocol "
                    f"{self.protocol}, control {self.args.control_rate:g} Hz, scenario "
                    f"{self.scenario.name}, estimator {self.args.estimator}")
        try:
            while self.exit_code is None and self.stop_signal is None:
                self.now = time.monotonic()
                self._wall_duties()
                links = [t for t in (self.vehicle, self.gcs) if t is not None]
                fds, owner = [], {}
                for t in links:
                    fd = t.fileno()
                    if fd is not None:
                        fds.append(fd)
                        owner[fd if isinstance(fd, int) else fd.fileno()] = t
                if not fds:
                    time.sleep(0.05)
                    continue
                try:
                    ready, _, _ = select.select(fds, [], [], 0.05)
                except (OSError, ValueError):
                    time.sleep(0.01)
                    continue
                if not ready:
                    continue
                self.now = time.monotonic()
                for fd in ready:
                    t = owner[fd if isinstance(fd, int) else fd.fileno()]
                    for data, addr in t.read():
                        if self.exit_code is not None:
                            break  # done: what comes after the disarm's ACK is not ours to log
                        self._chunk(t, data, addr)
                    if getattr(t, "lost", False):  # a new connection starts a new byte stream
                        t.lost = False
                        reset_parser(t.parser)
        except KeyboardInterrupt:
            self.exit_code = 130
        finally:
            self._close()
        if self.stop_signal is not None and self.exit_code is None:
            return 128 + self.stop_signal
        return self.exit_code if self.exit_code is not None else 1

    def _close(self) -> None:
        f = self.flight
        sim = self.sim_total + f.sim_end
        wall = (time.monotonic() - self.wall_first) if self.wall_first is not None else 0.0
        rtf = f"{sim / wall:.1f}x" if wall > 0 else "-"
        self.report(f"summary: {self.ticks} ticks, {self.safe} safe commands, {self.bad_packets} "
                    f"bad packets, {self.bad_values} bad values, {self.stale} stale samples, "
                    f"{self.errors} handler errors, {self.ignored} ignored, {self.losses} link "
                    f"losses, {self.restarts} restarts; sim {sim:.2f} s in {wall:.2f} s wall "
                    f"({rtf} real time)")
        if self.tlog is not None:
            try:
                self.tlog.close()
            except OSError as exc:
                self.report(f"cannot write the log: {exc}")
        for t in (self.vehicle, self.gcs):
            if t is not None:
                t.close()

    def _wall_duties(self) -> None:
        now = self.now
        self._design_done()
        self.vehicle.poll(now)
        if self.gcs is not None:
            self.gcs.poll(now)
        if (self.sensor_wall is not None and not self.sensor_lost
                and now - self.sensor_wall > SENSOR_TIMEOUT):
            self.sensor_lost = True
            self.losses += 1
            self.report(f"link lost: no sensor data for {SENSOR_TIMEOUT:g} s")
        if (self.vehicle_hb_wall is not None and not self.hb_lost
                and now - self.vehicle_hb_wall > HEARTBEAT_TIMEOUT):
            self.hb_lost = True
            self.losses += 1
            self.report(f"link lost: no vehicle heartbeat for {HEARTBEAT_TIMEOUT:g} s")
        # Heartbeats: simulated 1 Hz while sensors flow (in _sensor), wall clock otherwise.
        flowing = self.sensor_wall is not None and now - self.sensor_wall < 0.5
        if not flowing:
            contact = self.sensor_wall is not None or self.vehicle_hb_wall is not None
            interval = 1.0 if contact and not self.sensor_lost else DISCOVERY_HEARTBEAT
            if now - self.last_hb_sent >= interval:
                self._heartbeat()
        c = self.command
        if c is not None and now - c["sent"] >= COMMAND_RETRY:
            if c["tries"] >= COMMAND_TRIES:
                self.command = None
                what = "arm" if c["p1"] else "disarm"
                self.report(f"no COMMAND_ACK for {what} after {COMMAND_TRIES} tries")
                if not c["p1"]:
                    self.exit_code = 0
            elif not self.sensor_lost:
                c["tries"] += 1
                c["sent"] = now
                self._send(mavlink.MAVLink_command_long_message(
                    VEHICLE_SYSTEM, VEHICLE_COMPONENT, c["command"], c["tries"] - 1, c["p1"],
                    0, 0, 0, 0, 0, 0))
        f = self.flight
        if (self.px4 and f.finished and f.finish_wall is not None
                and now - f.finish_wall > PX4_END_WALL):
            self.exit_code = 0

    def _chunk(self, t: Link, data: bytes, addr) -> None:
        parser = t.parser
        if t.datagram:
            n = len(data)
            if n > 11 and data[0] == 0xFD and data[1] + 12 == n and data[2] == 0:
                # One unsigned MAVLink 2 packet, the whole datagram (what a vehicle sends):
                # decode it without the byte-wise framing.
                try:
                    m = parser.decode(bytearray(data))
                except Exception:
                    self.bad_packets += 1
                    return
                try:
                    if t is self.vehicle:
                        self._vehicle_message(m, addr)
                    else:
                        self._gcs_message(m, addr)
                except Exception as exc:
                    self.errors += 1
                    self.once(f"error:{type(exc).__name__}",
                              f"error handling {m.get_type()}: {exc!r}\n{traceback.format_exc()}")
                return
            reset_parser(parser)
        try:
            m = parser.parse_char(data)
        except Exception:
            self.bad_packets += 1
            reset_parser(parser)
            return
        while m is not None:
            try:
                if t is self.vehicle:
                    self._vehicle_message(m, addr)
                else:
                    self._gcs_message(m, addr)
            except Exception as exc:  # no exception escapes a message
                self.errors += 1
                self.once(f"error:{type(exc).__name__}",
                          f"error handling {m.get_type()}: {exc!r}\n{traceback.format_exc()}")
            if self.exit_code is not None:
                return
            try:
                m = parser.parse_char(b"")
            except Exception:
                self.bad_packets += 1
                reset_parser(parser)
                return

    # -- messages from the vehicle link ----------------------------------------------------------

    def _intake(self, m) -> bool:
        """Count a bad packet, or log a good one; True for a message to handle."""
        if m.get_msgId() in _BAD_IDS:
            self.bad_packets += 1
            return False
        if self.tlog is not None:
            self.tlog.write_bytes(self.log_time, m.get_msgbuf())
        return True

    def _vehicle_message(self, m, addr) -> None:
        if not self._intake(m):
            return
        mid = m.get_msgId()
        from_vehicle = self.px4 or (m.get_srcSystem() == VEHICLE_SYSTEM
                                    and m.get_srcComponent() == VEHICLE_COMPONENT)
        v = self.vehicle
        if from_vehicle and v.datagram and addr != v.peer:
            # Vehicle data only from the vehicle's address (udpout: the one we send to; udpin:
            # the first sender of vehicle messages, or a new one after a link loss).
            if v.kind == "udpin" and (v.peer is None or self._silent()):
                v.peer = addr
            else:
                from_vehicle = False
        if self.gcs is not None and from_vehicle:
            self.gcs.send(m.get_msgbuf())
        if mid == _ID_HIL_SENSOR:
            if from_vehicle and m.id == 0:  # the primary IMU (PX4 keys lockstep on it too)
                self._sensor(m)
            else:
                self.ignored += 1
        elif mid == _ID_HIL_GPS:
            if from_vehicle:
                self._gps(m)
            else:
                self.ignored += 1
        elif mid == _ID_HIL_STATE:
            if from_vehicle:
                self._state(m)
            else:
                self.ignored += 1
        elif mid == _ID_HEARTBEAT:
            if from_vehicle:
                self._vehicle_heartbeat(m)
        elif mid == _ID_COMMAND_ACK:
            self._command_ack(m)
        else:
            self._addressed(m, self.vehicle)

    def _gcs_message(self, m, addr) -> None:
        if not self._intake(m):
            return
        if self.gcs.kind == "udpin" and addr is not None:
            self.gcs.peer = addr
        target = (getattr(m, "target_system", None), getattr(m, "target_component", None))
        mine = target == (COMPANION_SYSTEM, COMPANION_COMPONENT)
        if not mine:
            self.vehicle.send(m.get_msgbuf())  # for the vehicle (or everybody)
        if target[0] in (0, COMPANION_SYSTEM) or mine:
            self._addressed(m, self.gcs)

    def _addressed(self, m, reply_to: Link) -> None:
        """Parameter and command messages addressed to the companion."""
        mid = m.get_msgId()
        if mid not in (_ID_PARAM_REQUEST_LIST, _ID_PARAM_REQUEST_READ, _ID_PARAM_SET,
                       _ID_COMMAND_LONG, _ID_COMMAND_INT):
            return
        system, component = m.target_system, m.target_component
        me = COMPANION_COMPONENT
        if system not in (0, COMPANION_SYSTEM):
            self.ignored += 1
            return
        if mid in (_ID_COMMAND_LONG, _ID_COMMAND_INT):
            if component == me:
                self._command(m, reply_to)
            return
        if component not in (0, me):
            self.ignored += 1
            return
        if mid == _ID_PARAM_REQUEST_LIST:
            for i in range(len(PARAMS)):
                self._param_value(i, reply_to)
        elif mid == _ID_PARAM_REQUEST_READ:
            index = m.param_index
            if index < 0:
                index = PARAM_INDEX.get(param_name(m.param_id), -1)
            if 0 <= index < len(PARAMS):
                self._param_value(index, reply_to)
            elif component == me:
                self._statustext(mavlink.MAV_SEVERITY_WARNING,
                                 f"no parameter {param_name(m.param_id)!r}")
        else:
            self._param_set(m, reply_to)

    # -- parameters -----------------------------------------------------------------------------

    def _param_value(self, index: int, to: Link) -> None:
        p = PARAMS[index]
        value = self.position_delay if p.section == "estimator" else param_value(self.config, p)
        self._send(mavlink.MAVLink_param_value_message(
            p.name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, len(PARAMS), index), to)

    def _param_set(self, m, to: Link) -> None:
        name = param_name(m.param_id)
        index = PARAM_INDEX.get(name)
        if index is None:
            if m.target_component != 0:
                self._statustext(mavlink.MAV_SEVERITY_WARNING, f"no parameter {name!r}")
            return
        p = PARAMS[index]
        value = float(m.param_value)
        if not (math.isfinite(value) and p.low <= value <= p.high):
            self.bad_values += 1
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"{p.name} {value:g} refused: {p.low:g}..{p.high:g}")
            self._param_value(index, to)
            return
        if p.section == "estimator":  # EQ_POS_DELAY: the estimator takes it from its next fix
            self.position_delay = self.flight.estimator.position_delay = value
            self.report(f"parameter {p.name} = {value:g}")
            self._param_value(index, to)
            return
        config = with_param(self.config, p, value)
        from companion import gain_cache

        fc = self.flight.fc
        flying = fc.config  # designed (held in memory): what to fall back on
        try:
            # Re-designs the gains; the single-threaded loop applies it from the next tick on.
            # Only from the gain cache here: a design python-control must make is made in a
            # background thread while the present gains fly on (_design_done applies it).
            with gain_cache.only_cached():
                fc.configure(config)
        except gain_cache.NotCached:
            fc.configure(flying)
            self.config = config
            self.report(f"parameter {p.name} = {value:g} (designing its gains)")
            self._design_in_background()
        except Exception as exc:
            fc.configure(flying)
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"{p.name} {value:g} refused")
            self.once(f"param:{p.name}", f"{p.name} = {value:g} refused: {exc}")
        else:
            self.config = config
            self.report(f"parameter {p.name} = {value:g}")
        self._param_value(index, to)

    def _design_in_background(self) -> None:
        """Design the gains of self.config in a thread (one at a time)."""
        if self.designing is not None:
            return  # _design_done starts the next one for the newest configuration
        from companion.lqr_axis import design_attitude
        from companion.position import design_position

        config, job = self.config, {}

        def work():
            try:
                design_attitude(self.airframe, self.period_us * 1e-6, config.axis)
                design_position(config.position)
            except Exception as exc:
                job["error"] = exc

        job["config"], job["thread"] = config, threading.Thread(target=work, daemon=True)
        self.designing = job
        job["thread"].start()

    def _design_done(self) -> None:
        """Apply a background design once it is ready (from _wall_duties)."""
        job = self.designing
        if job is None or job["thread"].is_alive():
            return
        self.designing = None
        fc = self.flight.fc
        if "error" in job:
            self.config = fc.config
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "parameter refused")
            self.report(f"parameters refused: {job['error']}")
            return
        if job["config"] is self.config:
            fc.configure(self.config)  # from the cache now
            self.report("new gains designed and applied")
        else:
            self._design_in_background()  # set again meanwhile: design the newest

    # -- commands -------------------------------------------------------------------------------

    def _command(self, m, to: Link) -> None:
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if (m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and m.get_msgId() == _ID_COMMAND_LONG
                and m.param1 == _ID_HEARTBEAT):
            result = mavlink.MAV_RESULT_ACCEPTED
        self._send(mavlink.MAVLink_command_ack_message(
            m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()), to)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self._heartbeat()

    def _command_ack(self, m) -> None:
        c = self.command
        if c is None or m.command != c["command"]:
            return
        if getattr(m, "target_system", 0) not in (0, COMPANION_SYSTEM) or getattr(
                m, "target_component", 0) not in (0, COMPANION_COMPONENT):
            return  # somebody else's command (a ground station's)
        self.command = None
        what = "arm" if c["p1"] else "disarm"
        if m.result != mavlink.MAV_RESULT_ACCEPTED:
            self.report(f"{what} refused by the vehicle (MAV_RESULT {m.result})")
        if not c["p1"] and self.flight.finished:
            self.exit_code = 0

    def _vehicle_heartbeat(self, m) -> None:
        self.vehicle_hb_wall = self.now
        self.vehicle_armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if self.hb_lost:
            self.hb_lost = False
            self.report("link restored: vehicle heartbeat")

    # -- sensors --------------------------------------------------------------------------------

    def _sensor(self, m) -> None:
        t_us = m.time_usec
        px4 = self.px4
        tick = px4 or t_us % self.period_us == 0
        last = self.last_sensor_us
        if last is not None and t_us <= last:
            if not self._backwards(t_us, last):
                self.stale += 1
                if tick and t_us != last:
                    self._answer(t_us, self._safe_commands(), safe=True)
                return
        self.backward_run = 0
        try:
            _, gyro, accel, mag, pressure_alt = link.decode_hil_sensor(m)
        except link.LinkError:
            self.bad_values += 1
            if tick:
                self._answer(t_us, self._safe_commands(), safe=True)
            return
        self.last_sensor_us = t_us
        self.log_time = t_us * 1e-6
        self.sensors += 1
        self.sensor_wall = self.now
        if self.wall_first is None:
            self.wall_first = self.now
        f = self.flight
        if self.sensor_lost:
            self.sensor_lost = False
            self.report("link restored")
            # Simulated time went on while the link was down (real time): start the references
            # from where the vehicle is now.  A lockstep pause (no time lost) changes nothing.
            f.reset_refs = last is not None and t_us - last > self.imu_period_us
        if f.t0_us is None:
            if self._waiting_for_fix(t_us):
                if tick:
                    self._answer(t_us, [0.0] * self.n, safe=False)
                return
            self._begin(t_us)
        t = (t_us - f.t0_us) * 1e-6
        f.sim_end = t
        if not self.truth_mode:
            est = f.estimator
            imu = ImuSample(t, gyro, accel, mag, pressure_alt)
            pending = f.pending
            if not f.started:
                fix = None
                for usec, s in pending:
                    if usec <= t_us:
                        fix = s
                if fix is not None:  # a restarted companion may hear a sensor before a fix
                    self._start_estimator(imu, fix)
            if f.started:
                est.predict(imu)
                while pending and pending[0][0] <= t_us:
                    usec, s = pending.pop(0)
                    s.time = (usec - f.t0_us) * 1e-6
                    est.correct_position(s)
        else:
            self._truth_gyro(t_us, gyro)
        if t >= f.next_heartbeat:
            f.next_heartbeat += 1.0
            self._heartbeat()
        if tick:
            if px4 and f.last_compute_us is not None and \
                    t_us - f.last_compute_us < self.period_us - self.imu_period_us // 2:
                self._answer(t_us, f.last_sent, safe=False)
            else:
                f.last_compute_us = t_us
                self._tick(t_us, t)

    def _silent(self) -> bool:
        """No sensor data for SENSOR_TIMEOUT (or never)."""
        return self.sensor_wall is None or self.now - self.sensor_wall > SENSOR_TIMEOUT

    def _backwards(self, t_us: int, last: int) -> bool:
        """A sensor time at or before the last one: True when it means a restarted plant (the
        flight then starts again from this sample), False for a stale or replayed sample."""
        if t_us == last:
            return False
        if not self._silent():
            if self.backward_last is not None and self.backward_last < t_us:
                self.backward_run += 1
            else:
                self.backward_run = 1
            self.backward_last = t_us
            if self.backward_run < BACKWARD_RESTART:
                return False
        self.report(f"vehicle time went back from {last * 1e-6:.3f} s to {t_us * 1e-6:.3f} s: "
                    "the plant restarted, flying the scenario again")
        self.restarts += 1
        self.sim_total += self.flight.sim_end
        self.flight = Flight(self)
        # Fixes that arrived before this restart was recognised belong to the new flight; they
        # were kept geodetic (no origin yet), and become NED relative to the new flight's origin.
        self.flight.pending = [
            (usec, PositionSample(0.0, self._fix_position(*geo.position), geo.velocity))
            for usec, geo in sorted(self.orphans, key=lambda fix: fix[0]) if usec <= t_us]
        self.orphans = []
        self.command = None
        self.last_sensor_us = None
        self.backward_run = 0
        self.backward_last = None
        if self.sensor_lost:
            self.sensor_lost = False
            self.report("link restored")
        return True

    def _waiting_for_fix(self, t_us: int) -> bool:
        """A ground start without a 3D fix yet: say so once, and do not arm (heartbeats go on at
        1 Hz of simulated time).  The flight, and the scenario's time, start with the fix."""
        if self.truth_mode or self.scenario.initial.motors != "stopped":
            return False
        if self.first_sensor_us is None or t_us < self.first_sensor_us:
            self.first_sensor_us = self.wait_hb_us = t_us
        if any(usec <= t_us for usec, _ in self.flight.pending):
            if t_us > self.first_sensor_us:
                self.report(f"3D position fix after {(t_us - self.first_sensor_us) * 1e-6:.2f} s "
                            "of vehicle time: starting the flight")
            self.first_sensor_us = None
            return False
        self.once("no-fix", "waiting for a 3D position fix before arming")
        if t_us >= self.wait_hb_us:
            self.wait_hb_us = t_us + 1_000_000
            self._heartbeat()
        return True

    def _begin(self, t_us: int) -> None:
        """The scenario starts at the first sensor sample: arm."""
        f = self.flight
        f.t0_us = t_us
        f.wall_start = self.now
        f.armed = True
        if self.px4:
            self._heartbeat()  # PX4 arms by its heartbeat
            return
        self._request_streams()
        self._command_long(_ARM, 1.0)

    def _request_streams(self) -> None:
        """Ask for the streams the companion needs and, with no ground station attached, stop
        the telemetry nobody reads (less to pack, send and parse in the lockstep loop).  Sent
        before the first tick's answer, so every lockstep run sees the same streams."""
        interval = {mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                    self.period_us if self.truth_mode else -1}
        if self.gcs is None:
            for mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                        mavlink.MAVLINK_MSG_ID_HIGHRES_IMU):
                interval[mid] = -1
        elif not self.truth_mode:
            interval = {}  # a ground station may want the true state too
        for mid, us in interval.items():
            self._send(mavlink.MAVLink_command_long_message(
                VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                mid, us, 0, 0, 0, 0, 0))

    def _start_estimator(self, imu, fix) -> None:
        f = self.flight
        if self.declination.value is not None:  # fixes held over a plant restart
            f.estimator.set_declination(self.declination.value)
        f.estimator.start_for(self.scenario, self.args.seed, imu, fix.position)
        f.started = True
        f.fc.reset(f.estimator.estimate())

    def _fix_position(self, lat, lon, alt):
        """NED position of a fix: relative to the flight's first fix, which is the scenario's
        initial position."""
        f = self.flight
        if f.origin is None:
            f.origin = (lat, lon, alt)
        n, e, d = link.geodetic_to_ned(lat, lon, alt, *f.origin)
        p0 = self.scenario.initial.position
        return (p0[0] + n, p0[1] + e, p0[2] + d)

    def _gps(self, m) -> None:
        f = self.flight
        t_us = m.time_usec
        try:
            _, lat, lon, alt, vel = link.decode_hil_gps(m)
        except link.LinkError:
            self.bad_values += 1
            return
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.bad_values += 1
            return
        if self.truth_mode or m.fix_type < 3:  # 0-1 no fix, 2 a 2D fix: no 3D position
            return
        f.estimator.set_declination(self.declination.at(lat, lon, alt))  # heading: true north
        if f.last_fix_us is not None and t_us <= f.last_fix_us:
            self.stale += 1
            self.orphans = (self.orphans + [(t_us, PositionSample(0.0, (lat, lon, alt), vel))])[-8:]
            return
        f.last_fix_us = t_us
        sample = PositionSample(0.0, self._fix_position(lat, lon, alt), vel)
        if f.t0_us is not None and self.last_sensor_us is not None and \
                t_us <= self.last_sensor_us and f.started:
            sample.time = (t_us - f.t0_us) * 1e-6
            f.estimator.correct_position(sample)  # late: correct now
        else:
            f.pending.append((t_us, sample))
            if len(f.pending) > 64:
                del f.pending[0]

    def _state(self, m) -> None:
        if not self.truth_mode:
            return
        from companion.estimator import Estimate

        try:
            t, q, rates, lat, lon, alt, vel = link.decode_hil_state_quaternion(m)
        except link.LinkError:
            self.bad_values += 1
            return
        if not 0.5 < quat.norm(q) < 1.5 or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.bad_values += 1
            return
        q = quat.normalize(q)
        f = self.flight
        if f.truth is not None and m.time_usec < f.truth[0]:
            self.stale += 1
            return
        f.truth = (m.time_usec, Estimate(t, q, rates, self._fix_position(lat, lon, alt), vel))

    def _estimate(self):
        f = self.flight
        if self.truth_mode:
            if f.truth is None or f.gyro is None:
                return None
            from companion.estimator import Estimate

            e = f.truth[1]  # attitude, position, velocity; the rates are the gyro's
            return Estimate(e.time, e.attitude, f.gyro, e.position, e.velocity)
        return f.estimator.estimate() if f.started else None

    def _truth_gyro(self, t_us: int, gyro) -> None:
        """Truth mode: keep the gyro, and say once when the state message's rates disagree."""
        f = self.flight
        f.gyro = gyro
        truth = f.truth
        if truth is not None and 0 <= t_us - truth[0] <= self.period_us and \
                self.rate_check.update(truth[1].rates, gyro):
            self.report("truth mode: HIL_STATE_QUATERNION body rates disagree with the "
                        "HIL_SENSOR gyro (another body convention?): flying on the gyro's rates")
            self._statustext(mavlink.MAV_SEVERITY_WARNING, "state msg rates disagree with gyro")

    # -- control ticks --------------------------------------------------------------------------

    def _safe_commands(self):
        f = self.flight
        if f.armed and not f.finished:
            return f.last_good
        return [0.0] * self.n

    def _answer(self, t_us: int, commands, safe: bool) -> None:
        if safe:
            self.safe += 1
        try:
            self._actuators(t_us, commands, self.flight.armed and not self.flight.finished)
        except Exception as exc:
            self.errors += 1
            self.once("send", f"cannot send the motor command: {exc!r}")

    def _tick(self, t_us: int, t: float) -> None:
        self.ticks += 1
        f = self.flight
        try:
            commands = self._control(t_us, t)
            safe = False
        except Exception as exc:
            commands = self._safe_commands()
            safe = True
            self.once(f"tick:{type(exc).__name__}",
                      f"control tick at {t:.3f} s failed, sending a safe command: {exc!r}\n"
                      f"{traceback.format_exc()}")
        self._answer(t_us, commands, safe)
        if not f.announced and any(commands):
            f.announced = True  # the event a supervisor (or a test) waits for
            self.report(f"flying: first motor command at vehicle time {t_us * 1e-6:.3f} s, "
                        f"{process_age():.2f} s after the process started")
        if f.finished and self.px4 and f.finish_us is not None and \
                (t_us - f.finish_us) * 1e-6 >= PX4_END_GRACE:
            self.exit_code = 0

    def _control(self, t_us: int, t: float):
        f = self.flight
        zeros = [0.0] * self.n
        if f.finished or not f.armed:
            return zeros
        est = self._estimate()
        if self.truth_mode and est is not None and not f.started:
            f.started = True
            f.fc.reset(est)
        if est is None:
            return zeros  # no position yet: the estimator waits for its first fix
        if f.reset_refs:
            f.reset_refs = False
            f.fc.reset(est)
        target = f.mission.target(t, est)
        if target is None:
            self._finish(t_us, "landed")
            return zeros
        commands = f.fc.update(est, target)
        if len(commands) != self.n or not math.isfinite(sum(commands)):
            raise ValueError(f"controller returned {commands!r}")
        commands = [min(max(c, 0.0), 1.0) for c in commands]
        f.last_good = commands
        if t >= self.scenario.duration - 1e-9:
            self._finish(t_us, "end of the scenario")
            return zeros
        return commands

    def _finish(self, t_us: int, why: str) -> None:
        f = self.flight
        if f.finished:
            return
        f.finished = True
        f.armed = False
        f.finish_us = t_us
        f.finish_wall = self.now
        self.report(f"{why} at {(t_us - f.t0_us) * 1e-6:.2f} s: disarming")
        if self.px4:
            self._heartbeat()
        else:
            self._command_long(_ARM, 0.0)


# --- command line ------------------------------------------------------------------------------


def add_parser(subparsers) -> None:
    """Add the ``companion`` subcommand."""
    from eigenquad.options import add_flight_options

    p = subparsers.add_parser(
        "companion", help="run the controller against a MAVLink vehicle (plant or PX4 simulator)",
        description="Fly a scenario with the eigenaxis controller over a MAVLink link: "
                    "estimator on HIL_SENSOR/HIL_GPS, one motor command per control tick.")
    p.add_argument("--connect", metavar="URL",
                   help="link: udpout:H:P, udpin:H:P, tcp:H:P, tcpin:H:P or a serial device "
                        "(default udpout:127.0.0.1:14560; px4-sim: tcp:127.0.0.1:4560)")
    p.add_argument("--protocol", choices=("mavlink", "px4-sim"), default="mavlink",
                   help="mavlink (companion of the eigenquad plant) or px4-sim (flight-stack "
                        "side of PX4's simulator protocol)")
    p.add_argument("--estimator", choices=("onboard", "truth"), default="onboard",
                   help="onboard (HIL_SENSOR + HIL_GPS) or truth (HIL_STATE_QUATERNION's attitude, "
                        "position, velocity; the HIL_SENSOR gyro's rates)")
    add_flight_options(p, scenario_default="mission")
    p.add_argument("--control-rate", type=float, default=250.0, metavar="HZ",
                   help="control ticks per second (default 250, up to the IMU rate)")
    p.add_argument("--actuator-message", default="hil_actuator_controls",
                   choices=("hil_actuator_controls", "set_actuator_control_target"),
                   help="motor command message (default hil_actuator_controls)")
    p.add_argument("--log", metavar="FILE.tlog", help="write every message received and sent")
    p.add_argument("--gcs", metavar="URL",
                   help="ground-station link: vehicle messages forwarded there, its messages "
                        "forwarded to the vehicle (the companion's own handled here)")
    p.add_argument("--baud", type=int, default=57600, help="serial baud rate (default 57600)")
    p.set_defaults(func=run_companion)


def run_companion(args) -> int:
    """Run the companion node from parsed arguments; its exit status."""
    from companion.controller import ControllerConfig
    from eigenquad.scenario import load_scenario
    from mixer.airframe import load_airframe

    scenario = load_scenario(args.scenario)
    airframe = load_airframe(args.airframe)
    args.connect = args.connect or DEFAULT_CONNECT[args.protocol]
    rate, imu_rate = args.control_rate, airframe.imu.rate
    if not (math.isfinite(rate) and 0.0 < rate <= imu_rate * (1 + 1e-9)):
        raise UsageError(f"--control-rate must be in (0, {imu_rate:g}] Hz (the IMU rate), "
                        f"got {rate:g}")
    period_us, imu_us = 1e6 / rate, round(1e6 / imu_rate)
    if abs(period_us - round(period_us)) > 1e-6 or round(period_us) % imu_us:
        raise UsageError(f"--control-rate {rate:g} Hz: the period must be a whole number of IMU "
                        f"periods ({imu_us} µs)")
    if len(airframe.rotors) > (8 if args.actuator_message == "set_actuator_control_target"
                               else 16):
        raise UsageError(f"{args.actuator_message} cannot carry {len(airframe.rotors)} motors")
    try:
        node = Node(args, scenario, airframe, ControllerConfig(kind=args.controller))
    except (ValueError, OSError) as exc:
        raise UsageError(f"{exc}") from None

    def stop(signum, _frame):
        node.stop_signal = signum

    old = signal.signal(signal.SIGTERM, stop)
    try:
        return node.run()
    finally:
        signal.signal(signal.SIGTERM, old)


os.environ.setdefault("MAVLINK20", "1")
