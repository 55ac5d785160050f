"""The companion flying through an autopilot: the handshake's outcome, the autopilot's estimate,
the mode, arming rules, and one set-point per control tick (body rates and thrust, or PX4's
normalized actuator controls).

After the handshake (:mod:`companion.handshake`) the companion knows the vehicle
(:mod:`companion.autopilot`) and settles what it was not told:

* ``--estimator``: ``autopilot`` on PX4 and ArduPilot (which send no HIL_SENSOR), ``onboard`` on a
  generic vehicle such as ``eigenquad plant``;
* ``--output``: ``rates`` on PX4 and ArduPilot, ``motors`` on a generic vehicle.  ``motors`` is
  HIL_ACTUATOR_CONTROLS on a generic vehicle and SET_ACTUATOR_CONTROL_TARGET group 0 (normalized
  roll, pitch, yaw moments −1..1 and thrust 0..1, :func:`mixer.allocation.normalized_wrench`) on
  PX4, as PX4 ≤ 1.13 reads it; ArduPilot takes neither, and is refused.

Streams: MAV_CMD_SET_MESSAGE_INTERVAL for exactly the messages flown, ATTITUDE_QUATERNION at the
control rate, LOCAL_POSITION_NED and HIGHRES_IMU at 50 Hz, one command at a time (each ACK names
only its command).  Only where that is refused (COMMAND_ACK not ACCEPTED, or no answer) is
ArduPilot asked by REQUEST_DATA_STREAM for the stream group that carries it
(:data:`companion.autopilot.DATA_STREAM_FALLBACK`: EXTRA1, whose ATTITUDE serves as attitude, and
POSITION), said once; a group brings other messages too (EXTRA1: SIMSTATE, AHRS2, PID_TUNING),
which is why it is not asked for first.  ArduPilot accepts SET_MESSAGE_INTERVAL for every message
id it can send (GCS_Common.cpp, ``set_message_interval``: FAILED only for an id it has no
message for, or no free bucket).

On PX4 and ArduPilot a control tick is an ATTITUDE_QUATERNION (or ATTITUDE) at least a control
period after the last tick's, by the autopilot's clock.  The set-point answers it, stamped with its
time.  Safety: a vehicle that is not a SITL plant is armed only with ``--arm`` (else the companion
waits, saying so, for the pilot to arm it); non-neutral set-points go only while the vehicle is
armed and in the companion's mode (:mod:`companion.offboard`); every value is finite and clipped
to its message's range; one set-point per control tick at most.  ArduPilot reads SET_ATTITUDE_TARGET
thrust as thrust only with GUID_OPTIONS bit 3: the companion sets it on a SITL vehicle (and says so)
and refuses to fly a real one without it (exit 2, naming the parameter).
"""

from __future__ import annotations

import math

from companion import autopilot as ap
from companion.offboard import ACTIVE, REFUSED, TAKEN, OffboardMode
from companion.rate_output import IGNORE_ATTITUDE, RateOutput
from companion.vehicle_link import _ARM, VEHICLE_COMPONENT, VEHICLE_SYSTEM
from eigenquad_core import commands, link
from mixer.allocation import normalized_wrench

mavlink = link.mavlink

SLOW_STREAM_US = 20_000  # µs: LOCAL_POSITION_NED and HIGHRES_IMU at 50 Hz
TICK_SLACK_US = 500  # µs: a tick comes at least a control period less this after the last
_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
_SET_MODE_MSG = mavlink.MAVLINK_MSG_ID_SET_MODE  # ArduPilot acknowledges SET_MODE with its id


class AutopilotMixin:
    """The Node's autopilot side (see the module docstring)."""

    # --- the handshake -------------------------------------------------------------------------

    def _handshake_send(self, msgs) -> None:
        for msg in msgs:
            self._send(msg)

    def _handshake_finished(self) -> None:
        """Settle estimator and output for the vehicle found, and refuse what cannot fly."""
        a = self.handshake.autopilot
        self.autopilot = a
        self.report(f"vehicle: {a.describe()}")
        args = self.args
        self.estimator_kind = args.estimator or ("autopilot" if a.has_modes else "onboard")
        self.truth_mode = self.estimator_kind == "truth"
        if self.estimator_kind == "autopilot":
            self.log_only = frozenset()  # its attitude and position are the estimate: decoded
        output = args.output or ("rates" if a.has_modes else "motors")
        if a.has_modes and self.estimator_kind != "autopilot":
            return self._refuse_vehicle(f"--estimator {self.estimator_kind} needs HIL_SENSOR, "
                                        f"which {a.kind} does not send: use --estimator "
                                        "autopilot")
        takes = ap.OUTPUTS[a.kind]
        if output not in takes:
            why = ("ArduPilot takes no motor commands from a companion" if a.kind == ap.ARDUPILOT
                   else "it needs PX4 OFFBOARD or ArduPilot GUIDED, and this vehicle is generic")
            return self._refuse_vehicle(f"--output {output} refused: {why}; the outputs {a.kind} "
                                        f"takes: {', '.join(takes)}")
        self.output = output
        self.message_kind = ("rates" if output == "rates" else
                             "sact" if a.kind == ap.PX4 else "hil")
        self.use_sact = False
        hover = self.handshake.hover_thrust()
        own = self.airframe.hover_thrust / self.full_thrust
        if self.message_kind == "rates":
            name = ap.HOVER_PARAM[a.kind]
            if hover is None:
                self.report(f"no usable {name}: starting from the airframe's hover thrust "
                            f"{own:.3f}, refined in flight")
            else:
                self.report(f"{name} = {hover:.3f} (the airframe's own: {own:.3f}), refined "
                            "in flight")
            self.rate_out = RateOutput(self.airframe.mass, self.airframe.gravity,
                                       hover if hover is not None else own,
                                       self.period_us * 1e-6)
        if a.kind == ap.ARDUPILOT and output == "rates":
            self._guided_thrust_option()
        if a.has_modes:
            self.offboard = OffboardMode(a.kind)
            self._request_autopilot_streams()
        self.report(f"estimator {self.estimator_kind}, output {output} "
                    f"({ {'rates': 'SET_ATTITUDE_TARGET', 'sact': 'SET_ACTUATOR_CONTROL_TARGET group 0', 'hil': 'HIL_ACTUATOR_CONTROLS'}[self.message_kind]})")  # noqa: E501
        held, self.held_sensor = self.held_sensor, None
        if held is not None and self.exit_code is None:
            self._sensor(held)

    def _refuse_vehicle(self, text: str) -> None:
        """Refuse to fly this vehicle as asked: one line, exit status 2, nothing commanded.

        (Not ``_refuse``: that name is the command dispatcher's, in
        :class:`companion.commands.CommandsMixin`, which comes first in the Node's bases and
        once hid this method, so a refused output waited silently instead of exiting.)
        """
        self.report(text)
        self.refused = True
        self.exit_code = 2

    def _guided_thrust_option(self) -> None:
        value = self.handshake.params.get("GUID_OPTIONS")
        bit = ap.GUID_OPTIONS_THRUST
        if value is not None and int(value) & bit:
            return
        if not self.autopilot.sitl:
            return self._refuse_vehicle(
                "GUID_OPTIONS bit 3 (SetAttitudeTarget thrust as thrust) is not set"
                + ("" if value is not None else " (GUID_OPTIONS not answered)")
                + ": without it ArduPilot reads the thrust as a climb rate; set GUID_OPTIONS to "
                f"{(int(value or 0)) | bit} on the autopilot and try again")
        new = (int(value or 0)) | bit
        self.report(f"SITL: setting GUID_OPTIONS {int(value or 0)} -> {new} (bit 3: thrust as "
                    "thrust)")
        self._send(mavlink.MAVLink_param_set_message(VEHICLE_SYSTEM, VEHICLE_COMPONENT,
                                                     b"GUID_OPTIONS", float(new),
                                                     mavlink.MAV_PARAM_TYPE_INT32))

    def _request_autopilot_streams(self) -> None:
        """The streams an autopilot flight reads, by SET_MESSAGE_INTERVAL (module docstring)."""
        want = {mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.period_us,
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: SLOW_STREAM_US,
                mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: SLOW_STREAM_US}
        for mid, us in want.items():
            self._queue_command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, us),
                                lambda result, mid=mid, us=us: self._interval_answer(mid, us,
                                                                                     result))

    def _interval_answer(self, mid: int, interval_us: int, result: int | None) -> None:
        """SET_MESSAGE_INTERVAL answered: where refused, the stream group that carries the
        message, if the autopilot has one."""
        if result == mavlink.MAV_RESULT_ACCEPTED:
            return
        name = mavlink.mavlink_map[mid].msgname
        why = (f"refused (MAV_RESULT {result})" if result is not None else
               "not answered")
        stream = ap.DATA_STREAM_FALLBACK.get(self.autopilot.kind, {}).get(mid)
        if stream is None:
            return self.report(f"SET_MESSAGE_INTERVAL {name} {why}: flying without it")
        hz = max(1, round(1e6 / interval_us))
        self.report(f"SET_MESSAGE_INTERVAL {name} {why}: asking REQUEST_DATA_STREAM "
                    f"{mavlink.enums['MAV_DATA_STREAM'][stream].name} at {hz} Hz instead")
        self._send(mavlink.MAVLink_request_data_stream_message(
            VEHICLE_SYSTEM, VEHICLE_COMPONENT, stream, hz, 1))

    def _may_arm(self) -> bool:
        """Arm only a SITL plant, or any vehicle with --arm."""
        a = self.autopilot
        return (a is not None and a.sitl) or self.args.arm

    def _no_arm_notice(self) -> None:
        self.once("no-arm", f"not arming a real vehicle ({self.autopilot.describe()}) without "
                            "--arm: waiting for the pilot to arm it")

    # --- the autopilot's messages ---------------------------------------------------------------

    def _ap_message(self, m) -> None:
        """A vehicle message the autopilot side reads (estimate, TIMESYNC, handshake answers)."""
        t = m.get_type()
        hs = self.handshake
        if hs is not None and not hs.done:
            hs.message(m)
            if hs.done:
                self._handshake_finished()
                return
        if t == "TIMESYNC":
            answer = self.quality.timesync(m)
            if answer is not None:
                self._send(answer)
        elif t == "ATTITUDE_QUATERNION":
            if self.ap_est.attitude_quaternion(m):
                self.ap_attitude_seen = True
                self._ap_attitude(m.time_boot_ms)
        elif t == "ATTITUDE":
            if not self.ap_attitude_seen:
                self._ap_euler(m)
        elif t == "LOCAL_POSITION_NED":
            self.ap_est.local_position(m)
        elif t == "ODOMETRY":
            self.ap_est.odometry(m)
        elif t == "HIGHRES_IMU":
            self.ap_est.highres_imu(m)

    def _ap_euler(self, m) -> None:
        """ATTITUDE (ZYX Euler) as an attitude, for autopilots that send no quaternion."""
        from eigenquad_core import quaternion as quat

        values = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
        if not all(math.isfinite(v) for v in values):
            self.bad_values += 1
            return
        q = quat.from_euler(m.roll, m.pitch, m.yaw)
        self.ap_est.attitude = (m.time_boot_ms * 1e-3, q, values[3:])
        self._ap_attitude(m.time_boot_ms)

    def _ap_heartbeat(self, m) -> None:
        """The autopilot's HEARTBEAT: handshake start, mode changes, take-over."""
        hs = self.handshake
        if hs is not None and hs.started is None:
            self._handshake_send(hs.heartbeat(m, self.now))
        o = self.offboard
        if o is None:
            return
        event = o.heartbeat(m.custom_mode)
        if event == ACTIVE:
            self.report(f"in {o.wanted}")
        elif event == TAKEN:
            self._take_over(f"mode changed to {o.left_to}")
        if o.state == ACTIVE and self.flight.armed_seen and not self.vehicle_armed \
                and not self.flight.finished:
            self._take_over("vehicle disarmed")
        if self.vehicle_armed:
            self.flight.armed_seen = True

    def _station_command(self, m) -> None:
        """A ground station's message on its way to the vehicle: remember a mode change (DO_SET_MODE
        or SET_MODE) so that its ACK tells a take-over at once."""
        o = self.offboard
        if o is None:
            return
        t = m.get_type()
        if t in ("COMMAND_LONG", "COMMAND_INT") and m.command == _SET_MODE:
            main, sub = m.param2, m.param3
            if not (math.isfinite(main) and math.isfinite(sub)):
                return
            custom = (int(main) << 16 | int(sub) << 24) if o.kind == ap.PX4 else int(main)
        elif t == "SET_MODE":
            custom = m.custom_mode
        else:
            return
        self.station_mode = ((m.get_srcSystem(), m.get_srcComponent()), custom)

    def _take_over(self, why: str) -> None:
        o = self.offboard
        if self.taken_over:
            return
        self.taken_over = True
        o.state = TAKEN
        self.report(f"take-over: {why} by the pilot or a ground station: the companion "
                    f"stopped commanding and will not ask for {o.wanted} back")
        self._statustext(mavlink.MAV_SEVERITY_WARNING, "companion: take-over, stopped")

    # --- ticks ----------------------------------------------------------------------------------

    def _ap_attitude(self, time_boot_ms: int) -> None:
        """An attitude from the autopilot: a control tick when a period has passed (unless
        HIL_SENSOR ticks: a generic vehicle, or an autopilot SITL keying lockstep on it)."""
        if self.offboard is not None and not self.hil_ticks:
            self._ap_clock(time_boot_ms * 1000)

    def _ap_clock(self, t_us: int) -> None:
        """Vehicle time t_us (µs) from the autopilot: a control tick when a period has passed."""
        self.sensor_wall = self.now
        if self.wall_first is None:
            self.wall_first = self.now
        if self.sensor_lost:
            self.sensor_lost = False
            self.report("link restored")
        last = self.last_sensor_us
        if last is not None and t_us < last - 1_000_000:
            self.report("vehicle time went back: the autopilot restarted; stopping")
            self.exit_code = 1
            return
        if last is not None and t_us < last + self.period_us - TICK_SLACK_US:
            return
        self.last_sensor_us = t_us
        self.log_time = t_us * 1e-6
        self._ap_tick(t_us)

    def _ap_tick(self, t_us: int) -> None:
        f, o = self.flight, self.offboard
        if f.t0_us is None:
            if self.ap_est.estimate(0.0) is None:
                self.once("ap-wait", "waiting for the autopilot's attitude and position")
                return
            f.t0_us = t_us
            f.wall_start = self.now
            self.report(f"autopilot estimate received at vehicle time {t_us * 1e-6:.3f} s: "
                        f"streaming neutral set-points, then asking for {o.wanted}")
        t = (t_us - f.t0_us) * 1e-6
        f.sim_end = t
        if t >= f.next_heartbeat:
            f.next_heartbeat += 1.0
            self._heartbeat()
        if self.taken_over or o.state == REFUSED or f.finished:
            return  # nothing is commanded any more
        if o.state != ACTIVE:
            self._ap_setpoint(t_us, neutral=True)
            o.streamed_one(t)
            if o.should_ask(t, self.now):
                self._ask_mode()
            return
        if not self.vehicle_armed:
            self._ap_setpoint(t_us, neutral=True)  # the keep-alive OFFBOARD needs
            if not f.arm_asked:
                if self._may_arm():
                    f.arm_asked = True
                    self._command_long(_ARM, 1.0)
                else:
                    self._no_arm_notice()
            return
        if f.fly_t0 is None:
            f.fly_t0 = t
            f.armed = True
            f.fc.reset(self.ap_est.estimate(t))
            self.report(f"armed in {o.wanted}: flying the scenario at vehicle time "
                        f"{t_us * 1e-6:.3f} s")
        self.ticks += 1
        try:
            self._ap_fly(t_us, t - f.fly_t0)
        except Exception as exc:  # a failed tick: neutral rates, hover thrust; counted
            self.safe += 1
            self.once(f"tick:{type(exc).__name__}", f"control tick failed: {exc!r}")
            self._ap_setpoint(t_us, neutral=True)

    def _ask_mode(self) -> None:
        o = self.offboard
        if not o.asked(self.now):
            self.report(f"no answer to DO_SET_MODE {o.wanted} after {o.tries} tries: not flying")
            return
        self.mode_command_sent = True
        p1, p2, p3 = ap.set_mode_params(o.kind)
        self._send(commands.command_long(VEHICLE_SYSTEM, VEHICLE_COMPONENT, _SET_MODE, p1, p2,
                                         p3, confirmation=o.tries - 1))
        if o.tries == 1:
            self.report(f"asking for {o.wanted} (MAV_CMD_DO_SET_MODE {p1:g}, {p2:g}, {p3:g}) "
                        f"after {o.streamed} neutral set-points")

    def _mode_ack(self, m) -> None:
        o = self.offboard
        if o is None or m.command not in (_SET_MODE, _SET_MODE_MSG):
            return
        station = self.station_mode
        if station is not None and (m.target_system, m.target_component) == station[0]:
            # A ground station's mode change, routed through us, accepted by the vehicle: a
            # take-over as soon as it is known, not at the vehicle's next 1 Hz heartbeat.
            self.station_mode = None
            if m.result == mavlink.MAV_RESULT_ACCEPTED and not ap.in_offboard(o.kind, station[1]) \
                    and o.state == ACTIVE:
                o.custom_mode = station[1]
                o.left_to = o.mode
                self._take_over(f"mode changed to {o.left_to} (a ground station's command)")
            return
        if (m.target_system, m.target_component) not in ((0, 0), (self.mav.srcSystem,
                                                                self.mav.srcComponent)):
            return  # an answer to somebody else
        if o.ack(m.result) == ACTIVE:
            self.report(f"in {o.wanted} (COMMAND_ACK accepted)")
        if o.state == REFUSED:
            self.report(f"{o.wanted} refused by the autopilot (MAV_RESULT {m.result}): not "
                        "flying")
            self.exit_code = 1

    def _ap_fly(self, t_us: int, t: float) -> None:
        f = self.flight
        est = self.ap_est.estimate(t)
        target = f.mission.target(t, est)
        f.est, f.target = est, target
        if target is None:
            return self._ap_finish(t_us, "landed")
        if t >= self.scenario.duration - 1e-9:
            return self._ap_finish(t_us, "end of the scenario")
        f.fc.update(est, target)
        if self.rate_out is not None and self.ap_est.accel is not None:
            dt = t - f.last_learn if f.last_learn is not None else 0.0
            f.last_learn = t
            self.rate_out.learn(f.fc.collective, self.ap_est.accel[1][2], est.attitude, dt)
        self._ap_setpoint(t_us, neutral=False)
        if not f.announced:
            f.announced = True
            self.report(f"flying: first set-point at vehicle time {t_us * 1e-6:.3f} s")
        if self.tlog is not None and t_us >= f.next_log_us:
            from companion.commands import LOG_STATE_US
            f.next_log_us = t_us + LOG_STATE_US
            self._log_state(t_us)

    def _ap_finish(self, t_us: int, why: str) -> None:
        f = self.flight
        f.finished = True
        f.finish_us, f.finish_wall = t_us, self.now
        self._ap_setpoint(t_us, neutral=True)
        self.report(f"{why} at {(t_us - f.t0_us) * 1e-6:.2f} s: disarming")
        self._command_long(_ARM, 0.0)

    def _ap_setpoint(self, t_us: int, neutral: bool) -> None:
        """One set-point: neutral (zero rates and thrust / zero controls) or this tick's."""
        fc = self.flight.fc
        if self.message_kind == "rates":
            if neutral:  # nothing to fly; hover thrust for a vehicle already armed (in the air)
                rates = (0.0, 0.0, 0.0)
                thrust = self.rate_out.hover if self.vehicle_armed and not self.flight.finished \
                    else 0.0
            else:
                rates, thrust = self.rate_out.update(fc, self.flight.est)
            msg = mavlink.MAVLink_set_attitude_target_message(
                (t_us // 1000) & 0xFFFFFFFF, VEHICLE_SYSTEM, VEHICLE_COMPONENT, IGNORE_ATTITUDE,
                [1.0, 0.0, 0.0, 0.0], rates[0], rates[1], rates[2], thrust)
        else:
            hover = self.airframe.hover_thrust / self.full_thrust
            controls = (0.0, 0.0, 0.0, hover if self.vehicle_armed and not self.flight.finished
                        else 0.0) if neutral else normalized_wrench(
                fc.mixer.allocation, fc.collective, fc.mixer.allocation.forward(fc.thrusts)[1:])
            msg = link.set_actuator_control_target(t_us * 1e-6, list(controls), VEHICLE_SYSTEM,
                                                   VEHICLE_COMPONENT, group=0)
        self._send(msg)
        self.setpoints += 1

    # --- the end --------------------------------------------------------------------------------

    def vehicle_state(self) -> str:
        """In what state the companion leaves the vehicle, for the last line it prints."""
        if self.vehicle_hb_wall is None:
            return "no vehicle was heard"
        armed = "armed" if self.vehicle_armed else "disarmed"
        mode = self.offboard.mode if self.offboard is not None else "-"
        est = self.flight.est
        where = f", {-est.position[2]:.1f} m up (scenario frame)" if est is not None else ""
        after = ""
        if self.offboard is not None and self.offboard.state == ACTIVE and self.vehicle_armed:
            after = " (set-points stopped: the autopilot's offboard-loss failsafe takes over)"
        return f"vehicle left {armed}, mode {mode}{where}{after}"
