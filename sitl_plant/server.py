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

Scenario events (``[[event]]`` of ``--scenario``) act from the plant's t = 0 (the first
heartbeat), or, for a ground start that waits for a late first fix, from the first fix delivered
(where the companion's scenario clock starts, as in ``eigenquad sim``); each is said at its time
(stderr and STATUSTEXT).  Link events shape this server's
own packets: :mod:`sitl_plant.link_faults`.

Serial links and signing: a serial device that is absent or vanishes is waited for and opened
again (:mod:`eigenquad_core.transport`); with ``--signing-key FILE`` every packet sent is signed and
every one received that is not signed with the key is refused, counted (``rejected_unsigned``,
``rejected_bad_signature`` in the result and the summary) and said once.

Real time (``--realtime``): physics follows ``time.perf_counter`` (catching up when late), the
latest command applies, and with no motor command for ``--actuator-timeout`` s while armed the
failsafe applies until commands return.

Motors turn only while the vehicle is armed: by COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (mavlink
protocol; a scenario that starts in the air starts armed) or by the flight stack's HEARTBEAT and
HIL_ACTUATOR_CONTROLS mode (px4-sim).  A HIL_ACTUATOR_CONTROLS without the SAFETY_ARMED mode bit
commands zero.  Every message of every read is handled; no exception escapes per message: bad
packets, non-finite values and unknown messages are counted, reported every 10 s of simulated time
in a STATUSTEXT when nonzero, and in a summary line on stderr at exit.

Where each part lives (the :class:`PlantServer` here holds the state, sends and dispatches):

* :mod:`sitl_plant.clock` -- the step loop, lockstep waits, real-time pacing, failsafe timing;
* :mod:`sitl_plant.telemetry` -- the telemetry encoders and their schedule, the sensors, the record;
* :mod:`sitl_plant.actuators` -- motor commands in, arming, the failsafe;
* :mod:`sitl_plant.settings` -- the ``SIM_*`` parameters;
* :mod:`sitl_plant.commands` -- COMMAND_LONG / COMMAND_INT handlers;
* :mod:`sitl_plant.emulation` -- ``--emulate px4|ardupilot``: the autopilot's identity, modes,
  set-points (SET_ATTITUDE_TARGET, SET_ACTUATOR_CONTROL_TARGET) and failsafes, flown by
  :mod:`sitl_plant.rate_loop` and :mod:`sitl_plant.hold` through the airframe's mixer;
* :mod:`sitl_plant.command_line` -- ``eigenquad plant``'s options, checks and run;
* shared with the companion: :mod:`eigenquad_core.params`, :mod:`eigenquad_core.commands`,
  :mod:`eigenquad_core.streams`.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from eigenquad_core import link, signing
from eigenquad_core.config import UsageError
from eigenquad_core.streams import Streams
from eigenquad_core.transport import reset_parser
from sitl_plant import copter
from sitl_plant.actuators import _ARMED_BIT, ActuatorsMixin
from sitl_plant.clock import DEFAULT_CONTROL_RATE, ClockMixin
from sitl_plant.command_line import add_parser, run_plant  # noqa: F401 (the subcommand)
from sitl_plant.commands import CommandsMixin
from sitl_plant.emulation import Emulation
from sitl_plant.link_faults import LinkShaper
from sitl_plant.settings import SettingsMixin
from sitl_plant.telemetry import COUNTER_REPORT_US, FIXED, RECORD_RATE, STREAMS, TelemetryMixin

M = link.mavlink


class PlantServer(TelemetryMixin, ActuatorsMixin, ClockMixin, SettingsMixin, CommandsMixin):
    """One plant on one MAVLink connection; :meth:`run` until signalled or ``duration``."""

    def __init__(self, plant, transport, *, sysid: int = 1, protocol: str = "mavlink",
                 lockstep: bool = True, control_rate: float | None = None,
                 actuator_timeout: float = 0.5, home=None, duration: float | None = None,
                 armed: bool = False, noise_scale: float = 1.0, mag_rate: float | None = None,
                 seed: int = 0,
                 state_rates: str = "frd", emulate: str = "none",
                 signing_key: bytes | None = None, out=sys.stderr, events_at_fix=None):
        self.plant, self.link = plant, transport
        self.mav = link.make_mav(sysid, 1)
        if signing_key is not None:  # sign what we send, refuse what is not signed with it
            signing.enable(self.mav, signing_key)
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
        self.hil_peer = False  # a flight controller heard (not only ground stations): HIL flows
        self.fix_sent = False  # a 3D fix has been sent (the pre-arm check)
        self.arming_check = True  # ARMING_CHECK: arming needs the pre-arm check
        self.gps_disabled = False  # SIM_GPS_DISABLE: no position fix delivered
        # SIM_MAG_RATE: the magnetometer is measured every mag_every-th IMU sample; HIL_SENSOR
        # says so in fields_updated (its MAG bits) and carries zeros in between
        self.mag_every = 1
        self.imu_count = 0
        if mag_rate is not None:
            self._set_mag_rate(mag_rate)
        self.last_fix = link.hil_gps(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), None, None, fix_type=0,
                                     satellites=0)  # the latest HIL_GPS, sent or not
        self._refusals: dict[str, float] = {}  # refusal text -> simulated s it was last said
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
        self.refusal_reported = False  # the first message signing refused was said
        self.handler_errors = 0  # exceptions in a handler other than LinkError (bugs): reported
        self.failsafe_events = 0
        self.commands_in = 0
        self.ticks = 0
        self.sent = 0
        # streams
        column = 1 if self.px4 else 0
        self.streams = Streams({mid: d[column] for mid, d in STREAMS.items()}, fixed=FIXED)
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
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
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
        # --emulate px4|ardupilot: the autopilot's identity, modes, set-points and loops
        self.emulate = emulate
        self.emulation = None
        if emulate != "none":
            if self.px4:
                raise UsageError("--emulate: needs --protocol mavlink (an autopilot's link)")
            self.emulation = Emulation(self, emulate)
            self._handlers[M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET] = self._on_attitude_target
            self._handlers[M.MAVLINK_MSG_ID_SET_MODE] = self._on_set_mode
            if emulate == "ardupilot":
                self._handlers[M.MAVLINK_MSG_ID_REQUEST_DATA_STREAM] = self._on_data_stream
                self._handlers[M.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE] = self._on_rc_override
                self._encoders[M.MAVLINK_MSG_ID_RC_CHANNELS] = self._rc_channels
                self._encoders[copter.EKF_STATUS_REPORT] = self._ekf_status
        self.param_table = self._make_param_table()
        self.dispatcher = self._make_dispatcher()
        # recording
        self.rec = {k: [] for k in ("time", "position", "velocity", "attitude", "rates",
                                    "commands")}
        self.wall_start = self.wall_end = self.cpu_start = self.cpu_end = None
        self._queue = None  # lockstep: packets held until the next control tick
        self._wake_r = None
        # Link events of the scenario (loss, latency, jitter, cuts): None without any.
        # events_at_fix: a ground start's scenario events, started with the first fix delivered.
        self._events_at_fix = events_at_fix
        events = plant.events.events if plant.events is not None else (events_at_fix or ())
        self.shaper = None
        if any(e.kind == "link" for e in events):
            self.shaper = LinkShaper(plant.events.link if plant.events else None, seed, self._put)

    def _put(self, buf, addr) -> None:
        """Put a packet on the link now (the shaper's way out)."""
        if addr is None:
            self.link.send(buf)
        else:
            self.link.reply(buf, addr)


    def _send(self, msg) -> None:
        buf = link.pack(self.mav, msg)
        self.sent += 1
        if self.shaper is not None and self.shaper.active:
            self._flush()
            self.shaper.down(buf)
        elif self._queue is not None:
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
        buf = link.pack(self.mav, msg)
        self.sent += 1
        if self.shaper is not None and self.shaper.active:
            self.shaper.down(buf, addr)
        else:
            self.link.reply(buf, addr)

    def _usec(self) -> int:
        return round(self.plant.time * 1e6)

    def _say(self, severity: int, text: str) -> None:
        """An event: one line on stderr and a STATUSTEXT (mavlink protocol)."""
        print(f"eigenquad plant: t={self.plant.time:.3f} s: {text}", file=self.out, flush=True)
        if not self.px4 and self.peer_seen:
            self._send(M.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50]))


    def _receive(self) -> None:
        """Read what is there (non-blocking) and handle every message of it, in order."""
        chunks = self.link.read()
        if self.shaper is not None:
            if self.shaper.active:
                chunks = self.shaper.up(chunks)
            self.shaper.pump()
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
        if not signing.is_rejection(m.reason):
            self.bad_packets += 1
        elif not self.refusal_reported:  # refusals are signing's count; said once
            self.refusal_reported = True
            unsigned, bad = signing.rejected(self.mav)
            why = "signed with another key" if bad else "unsigned"
            print(f"eigenquad plant: t={self.plant.time:.3f} s: refusing messages {why} "
                  "(--signing-key); counted in the summary", file=self.out, flush=True)

    def _on_unknown(self, m, addr) -> None:
        self.unknown += 1

    def _on_heartbeat(self, m, addr) -> None:
        if not self.px4 and m.get_srcSystem() == self.sysid and m.get_srcComponent() == 1:
            return  # our own, echoed (in px4-sim the flight stack is system 1 component 1)
        self.link.heard(addr)
        self.peer_seen = True
        if m.type != M.MAV_TYPE_GCS:
            self.hil_peer = True
        if self.px4 and m.type != M.MAV_TYPE_GCS:
            self._set_armed(bool(m.base_mode & _ARMED_BIT))


    def _on_rc_override(self, m, addr) -> None:
        """RC_CHANNELS_OVERRIDE (70, ArduPilot emulation): the ground station's sticks."""
        if m.target_system in (0, self.sysid):
            self.emulation.rc.on_override(m, self.plant.time)

    def _on_timesync(self, m, addr) -> None:
        if m.tc1 == 0:
            self._reply(M.MAVLink_timesync_message(self._usec() * 1000, m.ts1), addr)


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
            "rejected_unsigned": np.int64(signing.rejected(self.mav)[0]),
            "rejected_bad_signature": np.int64(signing.rejected(self.mav)[1]),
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
                f"handler errors {self.handler_errors}"
                + (", rejected {} unsigned, {} bad signature".format(*signing.rejected(self.mav))
                   if self.mav.signing.secret_key is not None else "") + "; "
                + (f"link events: dropped {self.shaper.dropped['down']} down, "
                   f"{self.shaper.dropped['up']} up, delayed {self.shaper.delayed['down']} down, "
                   f"{self.shaper.delayed['up']} up; " if self.shaper is not None else "")
                + f"{'crashed' if self.plant.crashed else 'no crash'}, "
                f"{'armed' if self.armed else 'disarmed'}, "
                f"{'on the ground' if self.plant.on_ground else 'in the air'}")
