"""The MAVLink plant process: ``eigenquad plant``, a simulated quadrotor on a MAVLink link.

The process owns one :class:`~sitl_plant.plant.Plant` (physics and IMU at 1 kHz) and one MAVLink 2
connection (pymavlink connection strings: ``udpin:``, ``udpout:``, ``udp:``, ``tcpin:``, ``tcp:``,
serial device paths).  It is a vehicle (system ``--sysid``, component 1) that streams its sensors
and telemetry and takes motor commands, or, with ``--protocol px4-sim``, the simulator side of PX4's
simulator MAVLink protocol.

Lockstep protocol (the default; simulated time is the only clock)
-----------------------------------------------------------------
* Nothing is streamed before the first HEARTBEAT from a peer arrives (``udpout:``, ``tcp:`` and
  serial links send a 1 Hz HEARTBEAT meanwhile, so that the peer learns the address).  Simulated
  time starts at 0 with that heartbeat.
* At every physics step of 1/rate s the plant sends what is due, in this order: HEARTBEAT, the
  telemetry streams, HIL_GPS, and last the step's HIL_SENSOR (at the IMU rate, so each step).
  Between ticks nothing waits for them: they are held and sent in order, one datagram each, just
  before the tick's wait (one wake-up of the peer per tick instead of one per message).
* A *control tick* is every 1/control_rate s of simulated time (default 250 Hz, every 4 ms): the
  tick's HIL_SENSOR is the one whose ``time_usec`` is a multiple of the control period (4000 µs).
  After sending it the plant blocks until a HIL_ACTUATOR_CONTROLS with the same ``time_usec``
  arrives (or any SET_ACTUATOR_CONTROL_TARGET, which carries no matching time), applies it and
  integrates the next period.  Commands answering other times are counted as stale, not applied.
  Messages sent before a tick's answer (ARM, SET_MESSAGE_INTERVAL, PARAM_SET ...) are handled
  before that answer, so they take effect at that tick in every run.
* No answer within ``--actuator-timeout`` (wall clock) is reported once (stderr and STATUSTEXT),
  the failsafe applies (motors at SIM_FS_CMD while armed), and the plant runs in real time until a
  valid motor command arrives; lockstep then resumes at the next tick.
* With ``--protocol px4-sim`` every HIL_SENSOR is a tick and any HIL_ACTUATOR_CONTROLS received
  after it answers it (as PX4's simulators do).

Position fixes (HIL_GPS) follow the airframe's ``[position_sensor]``: ``rate`` Hz, each one
measured ``delay`` s before its ``time_usec`` (a receiver's latency, which the message does not
carry), and before ``first_fix`` s of simulated time fix_type 1 (no fix) with zero position and
eph/epv unknown (65535), as a receiver without a fix reports.  The parameters SIM_GPS_RATE (Hz),
SIM_GPS_DELAY (s) and SIM_GPS_FIRSTFIX (s) override them at run time.

Real time (``--realtime``): physics follows ``time.perf_counter`` (catching up when late), the
latest command applies, and with no motor command for ``--actuator-timeout`` s while armed the
failsafe applies until commands return.

Motors turn only while the vehicle is armed: by COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (mavlink
protocol; a scenario that starts in the air starts armed) or by the flight stack's HEARTBEAT and
HIL_ACTUATOR_CONTROLS mode (px4-sim).  A HIL_ACTUATOR_CONTROLS without the SAFETY_ARMED mode bit
commands zero.  Every message of every read is handled; no exception escapes per message: bad
packets, non-finite values and unknown messages are counted, reported every 10 s of simulated time
in a STATUSTEXT when nonzero, and in a summary line on stderr at exit.
"""

from __future__ import annotations

import dataclasses
import math
import os
import select
import signal
import sys
import time

import numpy as np

from eigenquad import link
from eigenquad import quaternion as quat
from eigenquad.config import UsageError
from eigenquad.environment import DEFAULT_HOME
from eigenquad.transport import open_link, param_name, reset_parser

M = link.mavlink

DEFAULT_CONNECT = {"mavlink": "udpin:127.0.0.1:14560", "px4-sim": "tcpin:0.0.0.0:4560"}
DEFAULT_CONTROL_RATE = 250.0  # Hz
RECORD_RATE = 100.0  # Hz, true-state rows in the result file
COUNTER_REPORT_US = 10_000_000  # simulated µs between error-counter STATUSTEXTs
MAX_LAG = 0.2  # s: real time more than this late re-anchors the clock instead of bursting
LANDED_AFTER = 0.5  # s airborne before a touchdown counts as a landing (not a bounce)
TEMPERATURE = 20.0  # °C, HIL_SENSOR / HIGHRES_IMU temperature
NO_FIX = 1  # HIL_GPS fix_type before the first fix (0-1: no fix; 3: 3D fix)

_ACCEPTED = M.MAV_RESULT_ACCEPTED
_DENIED = M.MAV_RESULT_DENIED
_UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
_ARMED_BIT = M.MAV_MODE_FLAG_SAFETY_ARMED
_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | M.MAV_SYS_STATUS_SENSOR_GPS)

# Telemetry streams: message id -> default interval (µs, 0 = off) per protocol.
_STREAMS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: (1_000_000, 0),
    M.MAVLINK_MSG_ID_SYS_STATUS: (1_000_000, 0),
    M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: (20_000, 20_000),
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (20_000, 0),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (33_333, 0),
    M.MAVLINK_MSG_ID_HIGHRES_IMU: (20_000, 0),
    M.MAVLINK_MSG_ID_ATTITUDE: (0, 0),
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (0, 0),
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: (0, 0),
    M.MAVLINK_MSG_ID_HOME_POSITION: (0, 0),
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: (0, 0),
}
# Sent by schedule of the airframe's sensors, not changeable by SET_MESSAGE_INTERVAL.
_FIXED = (M.MAVLINK_MSG_ID_HIL_SENSOR, M.MAVLINK_MSG_ID_HIL_GPS)


# --- parameters ---------------------------------------------------------------------------------


@dataclasses.dataclass
class _Param:
    name: str
    get: object  # () -> float
    set: object | None = None  # (float) -> None; None: read-only
    lo: float = -math.inf
    hi: float = math.inf


# --- the server -------------------------------------------------------------------------------


class PlantServer:
    """One plant on one MAVLink connection; :meth:`run` until signalled or ``duration``."""

    def __init__(self, plant, transport, *, sysid: int = 1, protocol: str = "mavlink",
                 lockstep: bool = True, control_rate: float | None = None,
                 actuator_timeout: float = 0.5, home=None, duration: float | None = None,
                 armed: bool = False, noise_scale: float = 1.0, seed: int = 0,
                 state_rates: str = "frd", out=sys.stderr):
        self.plant, self.link = plant, transport
        self.mav = link.make_mav(sysid, 1)
        self.sysid, self.protocol, self.lockstep = sysid, protocol, lockstep
        self.px4 = protocol == "px4-sim"
        self.home = tuple(home or plant.home)  # lat deg, lon deg, alt m MSL of the NED origin
        # HIL_STATE_QUATERNION's body rates in FRD (ours, PX4's) or FLU (a test aid: a simulator
        # with another body convention, for the companion's truth mode to notice).
        self.flu_rates = state_rates == "flu"
        self.duration = duration
        self.out = out
        self.seed = seed
        self.n = plant.n
        rate = plant.rate
        if self.px4:
            control_every = plant.imu_every
        else:
            control_rate = control_rate or DEFAULT_CONTROL_RATE
            control_every = rate / control_rate
            if abs(control_every - round(control_every)) > 1e-9 or round(control_every) < 1:
                raise UsageError(f"--control-rate {control_rate:g}: must divide the physics rate "
                                 f"{rate:g} Hz")
            control_every = round(control_every)
            if control_every % plant.imu_every:
                raise UsageError(f"--control-rate {control_rate:g}: every control tick must fall "
                                 f"on an IMU sample ({rate / plant.imu_every:g} Hz)")
        self.control_every = control_every
        self.control_rate = rate / control_every
        self.record_every = max(1, round(rate / RECORD_RATE))
        self.actuator_timeout = actuator_timeout
        self.fs_command = 0.0
        self.noise_scale = 1.0
        self._imu_base = plant.imu.params
        self._pos_base = plant.position_sensor.params
        if noise_scale != 1.0:
            self._set_noise(noise_scale, startup=True)
        # state
        self.armed = armed
        self.cmd = list(plant.commands) if armed else [0.0] * self.n
        self.fs_active = False
        self.pending = None  # a SET_ACTUATOR_CONTROL_TARGET waiting for the next tick
        self.awaiting = None  # time_usec of the tick being waited for
        self.answered = False
        self.last_cmd_time = 0.0  # simulated s of the last accepted motor command (or arming)
        self.peer_seen = False
        self.stop = False
        self.imu = None  # latest IMU sample
        self._touchdowns = len(plant.touchdowns)
        self._airborne_since = None if plant.on_ground else 0.0  # s, the last lift-off
        # counters
        self.bad_packets = 0
        self.bad_values = 0
        self.unknown = 0
        self.stale = 0
        # Wall-clock timing, for the benchmark (never in a payload): when each HIL_SENSOR left,
        # and how long each control tick's sensor waited for its motor command.
        self.imu_sent: list[float] = []
        self.latency: list[float] = []
        self._tick_sent: dict[int, float] = {}
        self.other_targets = 0
        self.handler_errors = 0  # exceptions in a handler other than LinkError (bugs): reported
        self.failsafe_events = 0
        self.commands_in = 0
        self.ticks = 0
        self.sent = 0
        # streams
        column = 1 if self.px4 else 0
        self.intervals = {mid: d[column] for mid, d in _STREAMS.items()}
        self.defaults = dict(self.intervals)
        self.next_due = {mid: 0 for mid in _STREAMS}
        self._next_any = 0
        self._next_counters = COUNTER_REPORT_US
        self._encoders = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: self._hil_state,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self._servo_output,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }
        self._handlers = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS: self._on_actuators,
            M.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: self._on_actuators,
            M.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command,
            M.MAVLINK_MSG_ID_COMMAND_INT: self._on_command,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_list,
            M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_read,
            M.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            M.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            M.MAVLINK_MSG_ID_BAD_DATA: self._on_bad_data,
            M.MAVLINK_MSG_ID_UNKNOWN: self._on_unknown,
        }
        self.params = [
            _Param("SIM_ACT_TIMEOUT", lambda: self.actuator_timeout, self._set_timeout, 0.01, 60),
            _Param("SIM_FS_CMD", lambda: self.fs_command, self._set_fs_command, 0.0, 1.0),
            _Param("SIM_NOISE", lambda: self.noise_scale, self._set_noise, 0.0, 100.0),
            _Param("SIM_IMU_RATE", lambda: plant.rate / plant.imu_every),
            _Param("SIM_GPS_RATE", lambda: plant.rate / plant.position_every,
                   lambda v: self._set_fix_timing(rate=v), 0.1, plant.rate),
            _Param("SIM_GPS_DELAY", lambda: plant.position_delay,
                   lambda v: self._set_fix_timing(delay=v), 0.0, 1.0),
            _Param("SIM_GPS_FIRSTFIX", lambda: plant.first_fix,
                   lambda v: self._set_fix_timing(first_fix=v), 0.0, 600.0),
            _Param("SIM_PHYS_RATE", lambda: plant.rate),
            _Param("SIM_CTRL_RATE", lambda: self.control_rate),
            _Param("SIM_LOCKSTEP", lambda: 1.0 if self.lockstep else 0.0),
            _Param("SIM_MASS", lambda: plant.airframe.mass),
            _Param("SIM_MOTORS", lambda: float(self.n)),
            _Param("SIM_GRAVITY", lambda: plant.dynamics.gravity),
        ]
        self._param_index = {p.name: i for i, p in enumerate(self.params)}
        # recording
        self.rec = {k: [] for k in ("time", "position", "velocity", "attitude", "rates",
                                    "commands")}
        self.wall_start = self.wall_end = self.cpu_start = self.cpu_end = None
        self._queue = None  # lockstep: packets held until the next control tick
        self._wake_r = None

    # -- sending ---------------------------------------------------------------------------------

    def _send(self, msg) -> None:
        buf = link.pack(self.mav, msg)
        self.sent += 1
        if self._queue is not None:
            self._queue.append(buf)
        else:
            self.link.send(buf)

    def _flush(self) -> None:
        """Send what lockstep queued since the last tick (one datagram per message, in order).

        Between control ticks nobody waits for the messages, so they go out in one burst before
        the tick's wait: the peer wakes up once a tick instead of once a message.
        """
        q = self._queue
        if q:
            if self.link.datagram:
                send = self.link.send
                for buf in q:
                    send(buf)
            else:  # a byte stream has no message boundaries to keep: one write
                self.link.send(b"".join(q))
            q.clear()

    def _reply(self, msg, addr) -> None:
        self._flush()
        self.link.reply(link.pack(self.mav, msg), addr)
        self.sent += 1

    def _usec(self) -> int:
        return round(self.plant.time * 1e6)

    def _say(self, severity: int, text: str) -> None:
        """An event: one line on stderr and a STATUSTEXT (mavlink protocol)."""
        print(f"eigenquad plant: t={self.plant.time:.3f} s: {text}", file=self.out, flush=True)
        if not self.px4 and self.peer_seen:
            self._send(M.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50]))

    # -- telemetry encoders ------------------------------------------------------------------------

    def _geodetic(self):
        return link.ned_to_geodetic(self.plant.position, *self.home)

    def _heartbeat(self, t_us):
        self.link.expire()
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (_ARMED_BIT if self.armed else 0)
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return link.heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, base, status)

    def _sys_status(self, t_us):
        errors = min(self.bad_packets + self.bad_values, 65535)
        return M.MAVLink_sys_status_message(_SENSORS, _SENSORS, _SENSORS, 0, 65535, -1, -1, 0,
                                            errors, 0, 0, 0, 0)

    def _hil_state(self, t_us):
        p = self.plant
        lat, lon, alt = self._geodetic()
        a = p.acceleration()
        q = p.attitude
        specific = quat.rotate_inverse(q, (a[0], a[1], a[2] - p.dynamics.gravity))
        w = p.body_rates
        if self.flu_rates:
            w = (w[0], -w[1], -w[2])
        return link.hil_state_quaternion(t_us * 1e-6, q, w, lat, lon, alt, p.velocity, specific)

    def _attitude_quaternion(self, t_us):
        return link.attitude_quaternion(t_us * 1e-6, self.plant.attitude, self.plant.body_rates)

    def _attitude(self, t_us):
        return link.attitude(t_us * 1e-6, self.plant.attitude, self.plant.body_rates)

    def _local_position(self, t_us):
        return link.local_position_ned(t_us * 1e-6, self.plant.position, self.plant.velocity)

    def _highres_imu(self, t_us):
        s = self.imu or self.plant.sample_imu()
        alt = self.home[2] + s.pressure_alt
        return link.highres_imu(t_us * 1e-6, s.gyro, s.accel, s.mag,
                                link.pressure_from_altitude(alt), alt, TEMPERATURE)

    def _global_position(self, t_us):
        lat, lon, alt = self._geodetic()
        v = self.plant.velocity
        yaw = quat.as_euler(self.plant.attitude)[2]
        rel = -(self.plant.position[2])
        clip = lambda x: max(-32767, min(32767, round(x)))  # noqa: E731
        return M.MAVLink_global_position_int_message(
            (t_us // 1000) & 0xFFFFFFFF, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3),
            round(rel * 1e3), clip(v[0] * 100), clip(v[1] * 100), clip(v[2] * 100),
            round(math.degrees(yaw) * 100) % 36000)

    def _servo_output(self, t_us):
        pwm = [round(1000 + 1000 * c) for c in self.plant.commands[:16]]
        pwm += [0] * (16 - len(pwm))
        return M.MAVLink_servo_output_raw_message(t_us & 0xFFFFFFFF, 0, *pwm)

    def _home_position(self, t_us):
        lat, lon, alt = self.home
        return M.MAVLink_home_position_message(round(lat * 1e7), round(lon * 1e7),
                                               round(alt * 1e3), 0.0, 0.0, 0.0,
                                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)

    def _autopilot_version(self, t_us):
        caps = M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        return M.MAVLink_autopilot_version_message(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                   0, 0, self.sysid)

    # -- one step's output -------------------------------------------------------------------------

    def _streams(self, t_us: int) -> None:
        """Send the telemetry due at ``t_us``, and the error counters every 10 s."""
        nxt = math.inf
        for mid, interval in self.intervals.items():
            if interval <= 0:
                continue
            due = self.next_due[mid]
            if t_us >= due:
                self._send(self._encoders[mid](t_us))
                due += interval
                if due <= t_us:
                    due = t_us + interval
                self.next_due[mid] = due
            nxt = min(nxt, due)
        if t_us >= self._next_counters:
            self._next_counters += COUNTER_REPORT_US
            if self.bad_packets or self.bad_values:  # STATUSTEXT holds 50 characters
                self._say(M.MAV_SEVERITY_WARNING, f"link errors: {self.bad_packets} bad packets, "
                          f"{self.bad_values} bad values")
            if self.unknown:
                self._say(M.MAV_SEVERITY_NOTICE, f"link: {self.unknown} unknown messages")
        self._next_any = min(nxt, self._next_counters)

    def _sensors(self) -> None:
        """HIL_GPS when due, then HIL_SENSOR when due (the last message of a step)."""
        p = self.plant
        t = p.time
        if p.position_due:
            s = p.sample_position()
            if s is None:  # before the first fix: what a receiver sends without one
                self._send(link.hil_gps(t, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), None, None,
                                        fix_type=NO_FIX, satellites=0))
            else:
                lat, lon, alt = link.ned_to_geodetic(s.position, *self.home)
                self._send(link.hil_gps(t, lat, lon, alt, s.velocity))
        if p.imu_due:
            s = p.sample_imu()
            self.imu = s
            alt = self.home[2] + s.pressure_alt
            self._send(link.hil_sensor(t, s.gyro, s.accel, s.mag,
                                       link.pressure_from_altitude(alt), alt, TEMPERATURE))
            if self._queue is None:  # sent now (real time): when it left
                now = time.perf_counter()
                self.imu_sent.append(now)
                if p.steps % self.control_every == 0:
                    if len(self._tick_sent) > 1000:  # unanswered ticks (a dead companion)
                        self._tick_sent.clear()
                    self._tick_sent[p.steps] = now

    def _record(self) -> None:
        p, r = self.plant, self.rec
        r["time"].append(p.time)
        r["position"].append(p.position)
        r["velocity"].append(p.velocity)
        r["attitude"].append(p.attitude)
        r["rates"].append(p.body_rates)
        r["commands"].append(tuple(p.commands))

    # -- receiving -------------------------------------------------------------------------------

    def _receive(self) -> None:
        """Read what is there (non-blocking) and handle every message of it, in order."""
        chunks = self.link.read()
        mav = self.mav
        for data, addr in chunks:
            try:
                msgs = mav.parse_buffer(data)
            except Exception:  # pymavlink should not raise with robust parsing; count if it does
                self.bad_packets += 1
                reset_parser(mav)
                continue
            if self.link.datagram and mav.buf_len():
                # A datagram ends with a packet cut short: drop it, the next datagram starts afresh.
                self.bad_packets += 1
                reset_parser(mav)
            if msgs:
                for m in msgs:
                    self._dispatch(m, addr)
        if not self.link.datagram and self.link.lost:  # a new connection starts a new stream
            self.link.lost = False
            reset_parser(mav)

    def _dispatch(self, m, addr) -> None:
        handler = self._handlers.get(m.get_msgId())
        if handler is None:
            return
        try:
            handler(m, addr)
        except link.LinkError:
            self.bad_values += 1
        except Exception as exc:  # never let one message stop the plant
            self.handler_errors += 1
            print(f"eigenquad plant: t={self.plant.time:.3f} s: {m.get_type()} not handled: "
                  f"{type(exc).__name__}: {exc}", file=self.out, flush=True)

    def _for_us(self, m) -> bool:
        ok = m.target_system in (0, self.sysid) and m.target_component in (0, 1)
        if not ok:
            self.other_targets += 1
        return ok

    def _on_bad_data(self, m, addr) -> None:
        self.bad_packets += 1

    def _on_unknown(self, m, addr) -> None:
        self.unknown += 1

    def _on_heartbeat(self, m, addr) -> None:
        if not self.px4 and m.get_srcSystem() == self.sysid and m.get_srcComponent() == 1:
            return  # our own, echoed (in px4-sim the flight stack is system 1 component 1)
        self.link.heard(addr)
        self.peer_seen = True
        if self.px4 and m.type != M.MAV_TYPE_GCS:
            self._set_armed(bool(m.base_mode & _ARMED_BIT))

    def _on_actuators(self, m, addr) -> None:
        sact = m.get_msgId() == M.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
        if sact and (not self._for_us(m) or m.group_mlx != 0):
            return
        _, commands, armed_flag = link.decode_actuator_commands(m, self.n)  # LinkError: counted
        commands = [float(c) for c in commands]
        if self.lockstep and not self.fs_active:
            if self.awaiting is None or self.answered:
                if sact:
                    self.pending = (commands, armed_flag)
                else:
                    self.stale += 1
                return
            if not (sact or self.px4 or m.time_usec == self.awaiting):
                self.stale += 1
                return
            self.answered = True
        elif not sact and self._tick_sent:
            sent = self._tick_sent.pop(round(m.time_usec * 1e-6 * self.plant.rate), None)
            if sent is not None:
                self.latency.append(time.perf_counter() - sent)
        self._accept(commands, armed_flag)

    def _accept(self, commands, armed_flag) -> None:
        self.commands_in += 1
        if self.px4 and armed_flag is not None:
            self._set_armed(armed_flag)
        self.cmd = commands if armed_flag is not False else [0.0] * self.n
        self.last_cmd_time = self.plant.time
        if self.fs_active:
            self.fs_active = False
            self._say(M.MAV_SEVERITY_INFO, "failsafe off: motor commands back")
        self._motors()

    def _motors(self) -> None:
        if not self.armed:
            out = [0.0] * self.n
        elif self.fs_active:
            out = [self.fs_command] * self.n
        else:
            out = self.cmd
        self.plant.set_commands(out)

    def _set_armed(self, armed: bool) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        self.last_cmd_time = self.plant.time
        if not armed and self.fs_active and not self.lockstep:
            self.fs_active = False
        self._say(M.MAV_SEVERITY_INFO, "armed" if armed else "disarmed")
        self._motors()

    def _failsafe(self, why: str) -> None:
        self.fs_active = True
        self.failsafe_events += 1
        self._say(M.MAV_SEVERITY_CRITICAL, f"failsafe on: {why}")
        self._motors()

    def _on_command(self, m, addr) -> None:
        if not self._for_us(m):
            return
        cmd = m.command
        src = (m.get_srcSystem(), m.get_srcComponent())
        p1, p2 = m.param1, m.param2
        result = _UNSUPPORTED
        after = None
        if cmd in (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                   M.MAV_CMD_REQUEST_MESSAGE):
            if not (math.isfinite(p1) and math.isfinite(p2)):
                self.bad_values += 1
                result = _DENIED
            elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
                if p1 in (0.0, 1.0):
                    result = _ACCEPTED
                    after = lambda: self._set_armed(p1 == 1.0)  # noqa: E731
                else:
                    result = _DENIED
            elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                result = self._set_interval(int(p1), p2)
            else:
                mid = int(p1)
                if mid in self._encoders:
                    result = _ACCEPTED
                    after = lambda: self._reply(self._encoders[mid](self._usec()), addr)  # noqa: E731
                else:
                    result = _DENIED
        self._reply(M.MAVLink_command_ack_message(cmd, result, 0, 0, src[0], src[1]), addr)
        if after is not None:
            after()

    def _set_interval(self, mid: int, interval_us: float) -> int:
        if mid not in self._encoders or mid in _FIXED:
            return _DENIED
        if interval_us == -1:
            self.intervals[mid] = 0
        elif interval_us == 0:
            self.intervals[mid] = self.defaults[mid]
        elif interval_us > 0:
            self.intervals[mid] = max(1, round(interval_us))
        else:
            return _DENIED
        self.next_due[mid] = self._usec()
        self._next_any = 0
        return _ACCEPTED

    # -- parameters --------------------------------------------------------------------------------

    def _param_value(self, i: int):
        p = self.params[i]
        return M.MAVLink_param_value_message(p.name.encode(), float(p.get()),
                                             M.MAV_PARAM_TYPE_REAL32, len(self.params), i)

    def _on_param_list(self, m, addr) -> None:
        if self._for_us(m):
            for i in range(len(self.params)):
                self._reply(self._param_value(i), addr)

    def _on_param_read(self, m, addr) -> None:
        if not self._for_us(m):
            return
        i = m.param_index if m.param_index >= 0 else self._param_index.get(param_name(m.param_id))
        if i is not None and 0 <= i < len(self.params):
            self._reply(self._param_value(i), addr)

    def _on_param_set(self, m, addr) -> None:
        if not self._for_us(m):
            return
        i = self._param_index.get(param_name(m.param_id))
        if i is None:
            return
        value = m.param_value
        if not math.isfinite(value):
            raise link.LinkError(f"PARAM_SET {param_name(m.param_id)} = {value!r}")
        p = self.params[i]
        if p.set is not None and p.lo <= value <= p.hi:
            p.set(value)
        self._reply(self._param_value(i), addr)

    def _set_timeout(self, value: float) -> None:
        self.actuator_timeout = value

    def _set_fs_command(self, value: float) -> None:
        self.fs_command = value
        if self.fs_active:
            self._motors()

    def _set_fix_timing(self, rate=None, delay=None, first_fix=None) -> None:
        """SIM_GPS_RATE (Hz), SIM_GPS_DELAY (s) and SIM_GPS_FIRSTFIX (s of simulated time):
        override the airframe's [position_sensor] rate, delay and first_fix from now on."""
        p = self.plant
        p.set_position_timing(p.rate / p.position_every if rate is None else rate,
                              p.position_delay if delay is None else delay,
                              p.first_fix if first_fix is None else first_fix)

    def _set_noise(self, scale: float, startup: bool = False) -> None:
        """Scale every sensor noise (and, at start-up, the turn-on biases) by ``scale``."""
        from sitl_plant.sensors import GaussianStream, Imu, PositionSensor

        p = self.plant
        b, pb = self._imu_base, self._pos_base
        keep = ("rate",) if startup else ("rate", "gyro_turn_on_bias", "accel_turn_on_bias")
        scaled = {f.name: getattr(b, f.name) * scale
                  for f in dataclasses.fields(b) if f.name not in keep}
        imu_params = dataclasses.replace(b, **scaled)
        pos_params = dataclasses.replace(pb, position_noise=pb.position_noise * scale,
                                         velocity_noise=pb.velocity_noise * scale,
                                         position_drift=pb.position_drift * scale)
        stream = p.imu.noise
        if stream is None:
            stream = GaussianStream(np.random.default_rng([self.seed, 2]))
        old = p.imu
        p.imu = Imu(imu_params, stream)
        if not startup:
            p.imu.gyro_bias, p.imu.accel_bias = old.gyro_bias, old.accel_bias
        old_drift, old_scale = p.position_sensor.drift, self.noise_scale
        p.position_sensor = PositionSensor(pos_params, stream)
        if not startup and old_scale > 0.0:  # the wander goes on, at the new scale
            p.position_sensor.drift = tuple(d * scale / old_scale for d in old_drift)
        self.noise_scale = scale

    def _on_timesync(self, m, addr) -> None:
        if m.tc1 == 0:
            self._reply(M.MAVLink_timesync_message(self._usec() * 1000, m.ts1), addr)

    # -- waiting -----------------------------------------------------------------------------------

    def _wait_io(self, timeout: float) -> None:
        """Block until input, a signal or ``timeout`` s; handle whatever arrived."""
        fd = self.link.fileno()  # None: a TCP client link that lost its connection
        try:
            if fd is None:
                raise ValueError("not connected")
            ready, _, _ = select.select([fd, self._wake_r], [], [], max(timeout, 0.0))
        except (OSError, ValueError):
            ready = []
            time.sleep(min(max(timeout, 0.0), 0.01))
        if self._wake_r in ready:
            try:
                os.read(self._wake_r, 512)
            except OSError:
                pass
        self._receive()

    def _wait_for_peer(self) -> None:
        """Until the first HEARTBEAT from a peer (sending ours at 1 Hz if the link allows)."""
        next_hb = time.perf_counter()
        while not self.peer_seen and not self.stop:
            now = time.perf_counter()
            if self.link.talks_first and now >= next_hb and not self.px4:
                self._send(self._heartbeat(0))  # so that the peer learns our address
                next_hb = now + 1.0
            self._wait_io(min(1.0, next_hb - now) if self.link.talks_first else 1.0)

    def _wait_answer(self) -> None:
        """Lockstep: block until the tick's motor command arrives, or fail safe after a timeout."""
        self.answered = False
        if self.pending is not None:
            commands, armed_flag = self.pending
            self.pending = None
            self.answered = True
            self._accept(commands, armed_flag)
            return
        self.awaiting = self._usec()
        deadline = time.perf_counter() + self.actuator_timeout
        while not self.answered and not self.stop:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                self._failsafe(f"no motor command for tick {self.awaiting} us within "
                               f"{self.actuator_timeout:g} s (wall); running in real time")
                break
            self._wait_io(remaining)
        self.awaiting = None

    # -- the loop ----------------------------------------------------------------------------------

    def run(self) -> None:
        p = self.plant
        self._wait_for_peer()
        self.wall_start = time.perf_counter()
        self.cpu_start = time.process_time()
        self.last_cmd_time = 0.0
        self._motors()
        total = None if self.duration is None else round(self.duration * p.rate)
        dt = p.dt
        control_every, record_every = self.control_every, self.record_every
        lockstep = self.lockstep
        anchor_wall, anchor_step = self.wall_start, 0
        paced = not lockstep
        self._queue = [] if lockstep else None
        while not self.stop:
            k = p.steps
            t_us = round(p.time * 1e6)
            if t_us >= self._next_any:
                self._streams(t_us)
            self._sensors()
            if k % record_every == 0:
                self._record()
            if total is not None and k >= total:
                break
            tick = k % control_every == 0
            if tick:
                self.ticks += 1
            if lockstep and not self.fs_active:
                if paced:  # lockstep is back: the clock no longer paces
                    paced = False
                    self._queue = []
                if tick:
                    self._flush()
                    self._wait_answer()
                    if self.fs_active:
                        paced = True
                        anchor_wall, anchor_step = time.perf_counter(), k
                        self._flush()
                        self._queue = None
            else:
                if not paced:
                    paced = True
                    anchor_wall, anchor_step = time.perf_counter(), k
                    self._flush()
                    self._queue = None
                target = anchor_wall + (k + 1 - anchor_step) * dt
                now = time.perf_counter()
                if now - target > MAX_LAG:  # hopelessly late (stopped, overloaded): re-anchor
                    anchor_wall, anchor_step = now, k + 1
                    target = now
                while True:
                    remaining = target - time.perf_counter()
                    if remaining <= 0 or self.stop:
                        self._receive()
                        break
                    self._wait_io(remaining)
                if (not lockstep and self.armed and not self.fs_active
                        and p.time - self.last_cmd_time > self.actuator_timeout):
                    self._failsafe(f"no motor command for {self.actuator_timeout:g} s")
            if self.stop:
                break
            p.step()
            if len(p.touchdowns) != self._touchdowns:
                self._touchdown()
            elif self._airborne_since is None and not p.on_ground:
                self._airborne_since = p.time
        self._flush()
        self._queue = None
        self.wall_end = time.perf_counter()
        self.cpu_end = time.process_time()

    def _touchdown(self) -> None:
        p = self.plant
        self._touchdowns = len(p.touchdowns)
        td = p.touchdowns[-1]
        airborne = p.time - (p.time if self._airborne_since is None else self._airborne_since)
        self._airborne_since = None
        if td.crash:
            self._say(M.MAV_SEVERITY_CRITICAL, f"crash: touchdown at {td.speed:.2f} m/s")
        elif airborne >= LANDED_AFTER:  # not a bounce or a hop
            self._say(M.MAV_SEVERITY_INFO, f"landed at {td.speed:.2f} m/s")

    # -- the end ---------------------------------------------------------------------------------

    def result(self) -> dict:
        r = self.rec
        n = self.n

        def arr(key, width):
            a = np.array(r[key], dtype=float)
            return a.reshape(-1, width) if width else a

        return {
            "time": arr("time", 0), "position": arr("position", 3),
            "velocity": arr("velocity", 3), "attitude": arr("attitude", 4),
            "rates": arr("rates", 3), "commands": arr("commands", n),
            "crashed": np.bool_(self.plant.crashed),
            "landed_disarmed": np.bool_(self.plant.on_ground and not self.armed),
            "bad_packets": np.int64(self.bad_packets), "bad_values": np.int64(self.bad_values),
            "failsafe_events": np.int64(self.failsafe_events),
            "unknown_messages": np.int64(self.unknown), "stale_commands": np.int64(self.stale),
            "bad_commands": np.int64(self.plant.bad_commands),
            "ticks": np.int64(self.ticks), "steps": np.int64(self.plant.steps),
            "latency": np.array(self.latency), "imu_sent": np.array(self.imu_sent),
            "wall_time": np.float64((self.wall_end or time.perf_counter()) - self.wall_start
                                    if self.wall_start is not None else 0.0),
        }

    def summary(self) -> str:
        sim = self.plant.time
        wall = ((self.wall_end or time.perf_counter()) - self.wall_start
                if self.wall_start else 0.0)
        rtf = f"{sim / wall:.1f}x" if wall > 0 else "-"
        cpu = ((self.cpu_end or time.process_time()) - self.cpu_start
               if self.cpu_start is not None else 0.0)
        per_step = cpu / self.plant.steps * 1e6 if self.plant.steps else 0.0
        return (f"eigenquad plant: {sim:.3f} s simulated in {wall:.3f} s wall ({rtf} real time, "
                f"cpu {per_step:.0f} us/step), "
                f"{self.plant.steps} steps, {self.ticks} ticks, {self.commands_in} commands, "
                f"{self.sent} sent; bad packets {self.bad_packets}, bad values {self.bad_values}, "
                f"unknown {self.unknown}, stale {self.stale}, other targets {self.other_targets}, "
                f"failsafe events {self.failsafe_events}, send errors {self.link.send_errors}, "
                f"handler errors {self.handler_errors}; "
                f"{'crashed' if self.plant.crashed else 'no crash'}, "
                f"{'armed' if self.armed else 'disarmed'}, "
                f"{'on the ground' if self.plant.on_ground else 'in the air'}")


def write_result(path: str, data: dict) -> None:
    """numpy savez to ``path`` atomically (a temporary file in the same folder, then rename)."""
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **data)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# --- the command line -------------------------------------------------------------------------


def add_parser(sub) -> None:
    """Add the ``plant`` subcommand."""
    p = sub.add_parser(
        "plant", help="run the SITL plant as a MAVLink vehicle (or PX4 simulator)",
        description="A simulated quadrotor (physics and IMU at 1 kHz) on a MAVLink 2 link: streams "
                    "HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION and telemetry, takes motor commands "
                    "as HIL_ACTUATOR_CONTROLS or SET_ACTUATOR_CONTROL_TARGET. Runs until SIGTERM/"
                    "SIGINT or --duration, then prints a summary on stderr.")
    p.add_argument("--connect", metavar="URL",
                   help="pymavlink connection string (default udpin:127.0.0.1:14560; px4-sim: "
                        "tcpin:0.0.0.0:4560)")
    p.add_argument("--protocol", choices=("mavlink", "px4-sim"), default="mavlink",
                   help="a MAVLink vehicle (default) or the simulator side of PX4's protocol")
    p.add_argument("--airframe", default="default", metavar="NAME|PATH",
                   help="airframe description (default: default)")
    p.add_argument("--scenario", default="mission", metavar="NAME|PATH",
                   help="the scenario's initial state places the vehicle (default: mission)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_const", const=True,
                      help="simulated time advances only with motor commands (default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_const", const=False,
                      help="physics follows the wall clock")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--control-rate", type=float, metavar="HZ",
                   help=f"lockstep control ticks per second (default {DEFAULT_CONTROL_RATE:g}; "
                        "px4-sim: the IMU rate)")
    p.add_argument("--actuator-timeout", type=float, default=0.5, metavar="S",
                   help="failsafe after this long without a motor command (default 0.5 s)")
    p.add_argument("--baud", type=int, default=115200, help="serial baud rate (default 115200)")
    p.add_argument("--home", metavar="LAT,LON,ALT",
                   help="home position, deg, deg, m MSL; the magnetometer measures the world "
                        "magnetic model's field there (default: the scenario's home, else "
                        "{:g},{:g},{:g})".format(*DEFAULT_HOME))
    p.add_argument("--result", metavar="FILE.npz", help="write the true state (100 Hz) at exit")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="stop after S s of simulated time (default: run until signalled)")
    p.add_argument("--noise", type=float, default=1.0, metavar="SCALE",
                   help="sensor noise scale, SIM_NOISE (default 1; 0 for noise-free sensors)")
    p.add_argument("--state-rates", choices=("frd", "flu"), default="frd",
                   help="test aid: body axes of HIL_STATE_QUATERNION's rates (default frd; flu "
                        "emulates a simulator with another body convention)")
    p.set_defaults(func=run_plant)


def _positive(value, option: str) -> float:
    if value is None or not math.isfinite(value) or value <= 0:
        raise UsageError(f"{option} {value}: must be a positive number")
    return value


def _parse_home(text: str | None, default):
    if text is None:
        return default
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"--home {text}: expected LAT,LON,ALT (degrees, degrees, metres)") \
            from None
    if not (all(map(math.isfinite, (lat, lon, alt))) and -90 < lat < 90 and -180 <= lon <= 180):
        raise UsageError(f"--home {text}: out of range")
    return lat, lon, alt


def run_plant(args) -> int:
    """Run the plant from parsed arguments; its exit status."""
    from eigenquad.scenario import load_scenario
    from mixer.airframe import load_airframe
    from sitl_plant.plant import Plant

    lockstep = True if args.lockstep is None else args.lockstep
    timeout = _positive(args.actuator_timeout, "--actuator-timeout")
    if args.control_rate is not None:
        _positive(args.control_rate, "--control-rate")
    if args.duration is not None:
        _positive(args.duration, "--duration")
    if not 1 <= args.sysid <= 255:
        raise UsageError(f"--sysid {args.sysid}: must be 1..255")
    if not (math.isfinite(args.noise) and 0 <= args.noise <= 100):
        raise UsageError(f"--noise {args.noise}: must be 0..100")
    if args.result:
        folder = os.path.dirname(os.path.abspath(args.result))
        if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
            raise UsageError(f"--result {args.result}: folder {folder} is not writable")
    airframe = load_airframe(args.airframe)
    scenario = load_scenario(args.scenario)
    home = _parse_home(args.home, scenario.home)
    if airframe.imu.rate > 1000.0 or len(airframe.rotors) > 8:
        raise UsageError(f"airframe {args.airframe}: at most 8 rotors and a 1 kHz IMU")
    plant = Plant.from_scenario(scenario, airframe, args.seed, home=home)
    if args.protocol == "px4-sim" and args.control_rate is not None:
        imu_rate = plant.rate / plant.imu_every
        if abs(args.control_rate - imu_rate) > 1e-9:
            raise UsageError(f"--control-rate {args.control_rate:g}: px4-sim answers every "
                             f"HIL_SENSOR ({imu_rate:g} Hz)")
    url = args.connect or DEFAULT_CONNECT[args.protocol]
    transport = open_link(url, baud=args.baud, peers="heartbeat", blocking_send=True,
                          connect_tries=3)
    server = PlantServer(plant, transport, sysid=args.sysid, protocol=args.protocol,
                         lockstep=lockstep, control_rate=args.control_rate,
                         actuator_timeout=timeout, home=home, duration=args.duration,
                         armed=scenario.initial.motors == "hover", noise_scale=args.noise,
                         seed=args.seed, state_rates=args.state_rates)
    return serve(server, url, args.result)


def serve(server: PlantServer, url: str, result: str | None) -> int:
    """Run with SIGTERM/SIGINT as a clean stop; write the result and the summary in any case."""
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    server._wake_r = wake_r
    old_wakeup = signal.set_wakeup_fd(wake_w)

    def stop(signum, frame):
        server.stop = True

    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    mode = "lockstep" if server.lockstep else "real time"
    print(f"eigenquad plant: {server.protocol} on {url}, {mode}, control "
          f"{server.control_rate:g} Hz; waiting for a heartbeat", file=server.out, flush=True)
    try:
        server.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        signal.set_wakeup_fd(old_wakeup)
        os.close(wake_r)
        os.close(wake_w)
        try:
            if result:
                write_result(result, server.result())
        finally:
            print(server.summary(), file=server.out, flush=True)
            server.link.close()
    return 0
