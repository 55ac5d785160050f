"""The companion flying through an autopilot: the handshake's outcome, the autopilot's estimate,
the mode, arming rules, and one set-point per control tick (body rates and thrust, or PX4's
normalized actuator controls).

After the handshake (:mod:`companion.handshake`) the companion knows the vehicle
(:mod:`companion.autopilot`) and settles what it was not told:

* ``--estimator``: ``autopilot`` on PX4 and ArduPilot (which send no HIL_SENSOR), ``onboard`` on a
  generic vehicle such as ``eigenquad plant``;
* ``--output``: ``attitude`` on PX4 and ArduPilot (SET_ATTITUDE_TARGET with the slew reference's
  attitude; ``rates`` sends its body rates instead), ``motors`` on a generic vehicle.  ``motors`` is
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
from companion import handback as hb
from companion.handback import HandBack
from companion.offboard import ACTIVE, REFUSED, TAKEN, OffboardMode
from companion.rate_output import IGNORE_ATTITUDE, RateOutput
from companion.vehicle_link import _ARM, VEHICLE_COMPONENT, VEHICLE_SYSTEM
from eigenquad_core import commands, link
from eigenquad_core import quaternion as quat
from mixer.allocation import normalized_wrench

mavlink = link.mavlink

SLOW_STREAM_US = 20_000  # µs: LOCAL_POSITION_NED and HIGHRES_IMU at 50 Hz
STATE_STREAM_US = 200_000  # µs: EXTENDED_SYS_STATE, EKF_STATUS_REPORT / ESTIMATOR_STATUS at 5 Hz
RC_STREAM_US = 500_000  # µs: RC_CHANNELS (is the throttle centred for LOITER?) at 2 Hz
FAILING_TICKS = 10  # failed control ticks in a row: hand back
ESTIMATE_WAIT = 20.0  # s wall an estimate may take to become fit before the flight is refused
HOLD_GAIN = 4.0  # 1/s: tilt to body rate of the level set-point flown while handing back
TAKEOFF_REACHED = 0.15  # m from a scenario's start point in the air, and
TAKEOFF_STILL = 0.1  # m/s, for
TAKEOFF_SETTLE = 1.0  # s: there, the scenario's clock starts
TAKEOFF_TIMEOUT = 30.0  # s of climbing without getting there: hand back
GAP_GRACE = 0.5  # s of vehicle time after a link gap for every stream to be fresh again
# The autopilot's own offboard-loss failsafe when its parameter does not answer (s): ArduPilot
# GUID_TIMEOUT 3 (mode_guided.cpp), PX4 COM_OF_LOSS_T 1 (commander_params.c).
FAILSAFE_DEFAULT = {ap.ARDUPILOT: 3.0, ap.PX4: 1.0}
FAILSAFE_PARAM = {ap.ARDUPILOT: "GUID_TIMEOUT", ap.PX4: "COM_OF_LOSS_T"}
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
        # Attitude by default through an autopilot: a target that a lost link can turn by at most
        # 5° (rate_output.RateOutput.attitude_target), where a rate keeps turning it.
        output = args.output or ("attitude" if a.has_modes else "motors")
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
        self.message_kind = (output if output in ("rates", "attitude") else
                             "sact" if a.kind == ap.PX4 else "hil")
        self.use_sact = False
        hover = self.handshake.hover_thrust()
        own = self.airframe.hover_thrust / self.full_thrust
        if self.message_kind in ("rates", "attitude"):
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
        if a.kind == ap.ARDUPILOT and output in ("rates", "attitude"):
            self._guided_thrust_option()
            self._angle_boost_off()
            self._acceleration_limits()
        if a.has_modes:
            self.real_rules = not a.sitl or args.real_vehicle_rules
            name = FAILSAFE_PARAM[a.kind]
            value = self.handshake.params.get(name)
            self.failsafe_s = value if value is not None and value > 0 else \
                FAILSAFE_DEFAULT[a.kind]
            self.report(f"the autopilot's own offboard-loss failsafe: {name} "
                        f"{self.failsafe_s:g} s" + ("" if value is not None else " (default)"))
            if self.real_rules and not a.sitl:
                self.report("real vehicle: the pilot selects the mode and arms "
                            "(--engage, --arm let the companion do either)")
            elif self.real_rules:
                self.report("--real-vehicle-rules: the pilot selects the mode and arms")
            self.offboard = OffboardMode(a.kind)
            self._request_autopilot_streams()
        self.report(f"estimator {self.estimator_kind}, output {output} "
                    f"({ {'rates': 'SET_ATTITUDE_TARGET', 'attitude': 'SET_ATTITUDE_TARGET attitude', 'sact': 'SET_ACTUATOR_CONTROL_TARGET group 0', 'hil': 'HIL_ACTUATOR_CONTROLS'}[self.message_kind]})")  # noqa: E501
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

    def _acceleration_limits(self) -> None:
        """ArduPilot shapes the rates it is sent with ATC_ACCEL_R/P/Y_MAX (centidegrees/s²;
        AC_AttitudeControl ``input_rate_bf_roll_pitch_yaw``): the companion's heading reference
        and its rate form's error term keep within half of them (said), so that a turn does not
        outrun the autopilot and overshoot."""
        names = ("ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX", "ATC_ACCEL_Y_MAX")
        values = [self.handshake.params.get(n) for n in names]
        if any(v is None or not v > 0 for v in values):
            return
        limits = tuple(math.radians(v * 0.01) for v in values)
        self.rate_out.accel_limits = limits
        self.flight.fc.cap_yaw_accel(0.5 * limits[2])
        self.report(f"ATC_ACCEL_R/P/Y_MAX {limits[0]:.1f} / {limits[1]:.1f} / {limits[2]:.1f} "
                    "rad/s²: the heading's acceleration and the rate form's error term kept "
                    "within half of them")

    def _angle_boost_off(self) -> None:
        """ArduPilot's GUIDED divides the thrust by the cosine of the tilt (ATC_ANGLE_BOOST,
        AC_AttitudeControl_Multi::get_throttle_boosted) on top of the companion's own tilt
        compensation (its collective is already the thrust along the body axis): on a SITL set it
        to 0 (said); on a real vehicle refuse, naming the setting."""
        value = self.handshake.params.get("ATC_ANGLE_BOOST")
        if value is None or value == 0:
            return
        if not self.autopilot.sitl:
            return self._refuse_vehicle(
                f"ATC_ANGLE_BOOST is {value:g}: ArduPilot would boost the companion's "
                "tilt-compensated thrust again; set ATC_ANGLE_BOOST to 0 on the autopilot and "
                "try again")
        self.report(f"SITL: setting ATC_ANGLE_BOOST {value:g} -> 0 (the companion compensates "
                    "the tilt itself)")
        self._send(mavlink.MAVLink_param_set_message(VEHICLE_SYSTEM, VEHICLE_COMPONENT,
                                                     b"ATC_ANGLE_BOOST", 0.0,
                                                     mavlink.MAV_PARAM_TYPE_INT8))

    def _request_autopilot_streams(self) -> None:
        """The streams an autopilot flight reads, by SET_MESSAGE_INTERVAL (module docstring)."""
        want = {mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.period_us,
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: SLOW_STREAM_US,
                mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: SLOW_STREAM_US,
                mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: STATE_STREAM_US}
        if self.autopilot.kind == ap.ARDUPILOT:
            want[mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT] = STATE_STREAM_US
            want[mavlink.MAVLINK_MSG_ID_RC_CHANNELS] = RC_STREAM_US
        else:
            want[mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS] = STATE_STREAM_US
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
        """Arm only a SITL plant (without --real-vehicle-rules), or any vehicle with --arm."""
        a = self.autopilot
        return (a is not None and a.sitl and not self.real_rules) or self.args.arm

    def _no_arm_notice(self) -> None:
        self.once("no-arm", f"not arming a real vehicle ({self.autopilot.describe()}) without "
                            "--arm: waiting for the pilot to arm it")

    # --- the autopilot's messages ---------------------------------------------------------------

    def _ap_message(self, m) -> None:
        """A vehicle message the autopilot side reads (estimate, TIMESYNC, handshake answers,
        landed state, estimator health, RC)."""
        t = m.get_type()
        hs = self.handshake
        if hs is not None and not hs.done:
            hs.message(m)
            if hs.done:
                self._handshake_finished()
                return
        est = self.ap_est
        if t == "TIMESYNC":
            answer = self.quality.timesync(m)
            if answer is not None:
                self._send(answer)
        elif t == "ATTITUDE_QUATERNION":
            if est.attitude_quaternion(m):
                self.ap_attitude_seen = True
                self._ap_attitude(m.time_boot_ms)
        elif t == "ATTITUDE":
            if not self.ap_attitude_seen:
                if est.euler(m):
                    self._ap_attitude(m.time_boot_ms)
                else:
                    self.bad_values += 1
        elif t == "LOCAL_POSITION_NED":
            est.local_position(m)
        elif t == "ODOMETRY":
            est.odometry(m)
        elif t == "HIGHRES_IMU":
            est.highres_imu(m)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = m.landed_state
            if self.handback is not None:
                self.handback.landed_state(m.landed_state)
        elif t == "EKF_STATUS_REPORT":
            est.ekf_status(m)
        elif t == "ESTIMATOR_STATUS":
            est.estimator_status(m)
        elif t == "RC_CHANNELS":
            self.throttle_raw = m.chan3_raw
        if t in ("LOCAL_POSITION_NED", "HIGHRES_IMU", "ODOMETRY", "EKF_STATUS_REPORT",
                 "ESTIMATOR_STATUS"):
            self._watch_estimate()

    def _health_reported(self) -> bool:
        """The autopilot reports its estimator's health (ArduPilot always; PX4 once it sent
        ESTIMATOR_STATUS)."""
        return self.autopilot is not None and (self.autopilot.kind == ap.ARDUPILOT
                                               or self.ap_est.ekf is not None)

    def _watch_estimate(self) -> None:
        """While flying: hand back the moment the estimate goes stale or unhealthy (a message
        that did not come is noticed on the clock of those that did)."""
        f = self.flight
        if not f.armed or f.finished or self.handback is not None or self.taken_over:
            return
        fault = self.ap_est.fault(self._health_reported())
        if fault is not None and not self._after_gap_grace():
            self._hand_back(f"estimate unfit: {fault}", level=True)

    def _ap_heartbeat(self, m) -> None:
        """The autopilot's HEARTBEAT: handshake start, mode changes, take-over, hand-back."""
        hs = self.handshake
        if hs is not None and hs.started is None:
            self._handshake_send(hs.heartbeat(m, self.now))
        o = self.offboard
        if o is None:
            return
        armed = bool(self.vehicle_armed)
        back = self.handback
        if back is not None:
            o.custom_mode = m.custom_mode
            back.heartbeat(m.custom_mode, armed)
            self._hand_back_poll()
            return
        if o.state in ("stream", "asking"):
            if not ap.in_offboard(o.kind, m.custom_mode):
                self.engaged_from = m.custom_mode  # the mode the pilot engages us from
        event = o.heartbeat(m.custom_mode)
        if event == ACTIVE:
            self.report(f"in {o.wanted}")
        elif event == TAKEN:
            self._take_over(f"mode changed to {o.left_to}")
        if o.state == ACTIVE and self.flight.armed_seen and not armed \
                and not self.flight.finished:
            self._take_over("vehicle disarmed")
        if armed:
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
            custom = ap.px4_mode(int(main), int(sub)) if o.kind == ap.PX4 else int(main)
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
        last = self.last_sensor_us
        if self.sensor_lost:
            self.sensor_lost = False
            gap = (t_us - last) * 1e-6 if last is not None else 0.0
            self.report(f"link restored after {gap:.2f} s of vehicle time")
            self._after_gap(gap)
        if last is not None and t_us < last - 1_000_000:
            self.report("vehicle time went back: the autopilot restarted; stopping")
            self.exit_code = 1
            return
        if last is not None and t_us < last + self.period_us - TICK_SLACK_US:
            return
        self.last_sensor_us = t_us
        self.log_time = t_us * 1e-6
        self._ap_tick(t_us)

    def _after_gap(self, gap: float) -> None:
        """The link is back after ``gap`` s of vehicle time: longer than the autopilot's own
        failsafe, the autopilot has acted on its own (levelled, or its failsafe mode): hand back;
        shorter, fly on from the present state, the references reset to it (no kick)."""
        f = self.flight
        if not f.armed or f.finished or self.handback is not None or self.taken_over:
            return
        if gap > self.failsafe_s:
            self._hand_back(f"link back after {gap:.2f} s, longer than the autopilot's "
                            f"{FAILSAFE_PARAM[self.autopilot.kind]} {self.failsafe_s:g} s",
                            level=True)
        else:
            f.reset_refs = True
            self.gap_back_s = self.ap_est.clock

    def _after_gap_grace(self) -> bool:
        """True within :data:`GAP_GRACE` of a link's return: the streams come back in their own
        order, so an estimate still stale then is waited for (no set-point), not handed back."""
        ends = [s for s in (self.gap_back_s, self.ap_est.gap_end) if s is not None]
        now = self.ap_est.clock
        return bool(ends) and now is not None and now - max(ends) < GAP_GRACE

    def _ap_tick(self, t_us: int) -> None:
        f, o = self.flight, self.offboard
        if f.t0_us is None:
            if not self._estimate_fit_to_start():
                return
            f.t0_us = t_us
            f.wall_start = self.now
            self._airborne_start_from_the_ground()
            if self.real_rules and not self.args.engage:
                self.report(f"autopilot estimate received at vehicle time {t_us * 1e-6:.3f} s: "
                            f"streaming neutral set-points; waiting for the pilot to select "
                            f"{o.wanted} and arm (--engage lets the companion switch)")
            else:
                self.report(f"autopilot estimate received at vehicle time {t_us * 1e-6:.3f} s: "
                            f"streaming neutral set-points, then asking for {o.wanted}")
        t = (t_us - f.t0_us) * 1e-6
        f.sim_end = t
        if t >= f.next_heartbeat:
            f.next_heartbeat += 1.0
            self._heartbeat()
        if self.handback is not None:
            return self._hold_tick(t_us, t)
        if self.taken_over or o.state == REFUSED or f.finished:
            return  # nothing is commanded any more
        if o.state != ACTIVE:
            self._ap_setpoint(t_us, neutral=True)
            o.streamed_one(t)
            if (not self.real_rules or self.args.engage) and o.should_ask(t, self.now):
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
        if f.fly_t0 is None and f.takeoff_since is None:
            f.armed = True
            f.fc.reset(self.ap_est.estimate(t))
            if self.takeoff_to is not None:
                f.takeoff_since, f.takeoff_t0 = math.inf, t
                self.report(f"armed in {o.wanted} on the ground: climbing to the scenario's "
                            f"start point {-self.takeoff_to[2]:.1f} m up first")
            else:
                f.fly_t0 = t
                self.report(f"armed in {o.wanted}: flying the scenario at vehicle time "
                            f"{t_us * 1e-6:.3f} s")
        fault = self.ap_est.fault(self._health_reported())
        if fault is not None and self._after_gap_grace():
            return  # back from a gap: wait for every stream (the autopilot flies its last)
        if fault is not None:
            self._hand_back(f"estimate unfit: {fault}", level=True)
            return self._hold_tick(t_us, t)
        self.ticks += 1
        try:
            if f.fly_t0 is None:
                self._takeoff_tick(t_us, t)
            else:
                self._ap_fly(t_us, t - f.fly_t0)
            self.failing = 0
        except Exception as exc:  # a failed tick: a level set-point; in a row, hand back
            self.safe += 1
            self.failing += 1
            self.once(f"tick:{type(exc).__name__}", f"control tick failed: {exc!r}")
            self._level_setpoint(t_us)
            if self.failing >= FAILING_TICKS:
                self._hand_back(f"{self.failing} control ticks failed in a row ({exc!r})",
                                level=True)

    def _takeoff_tick(self, t_us: int, t: float) -> None:
        """The climb to an airborne scenario's start point; there and still for
        :data:`TAKEOFF_SETTLE` s, the scenario's clock starts (``fly_t0``)."""
        from companion.controller import Target

        f = self.flight
        est = self.ap_est.estimate(t)
        start = self.takeoff_to
        target = Target(position=start, yaw=self.takeoff_yaw)
        f.est, f.target = est, target
        f.fc.update(est, target)
        self._ap_setpoint(t_us, neutral=False)
        self._announce(t_us)
        off = math.dist(est.position, start)
        if off <= TAKEOFF_REACHED and math.hypot(*est.velocity) <= TAKEOFF_STILL:
            f.takeoff_since = min(f.takeoff_since, t)
            if t - f.takeoff_since >= TAKEOFF_SETTLE:
                f.fly_t0 = t
                f.fc.reset(est)
                self.report(f"at the scenario's start point: flying the scenario at vehicle "
                            f"time {t_us * 1e-6:.3f} s")
        else:
            f.takeoff_since = math.inf
            if t - f.takeoff_t0 > TAKEOFF_TIMEOUT:
                self._hand_back(f"the start point not reached in {TAKEOFF_TIMEOUT:g} s of "
                                f"climbing ({off:.2f} m off)")

    def _airborne_start_from_the_ground(self) -> None:
        """A scenario that starts in the air (motors "hover"), on a vehicle the autopilot says
        is on the ground: the frame is placed so the vehicle stands below the start point, and the
        flight climbs there first (:meth:`_takeoff_tick`)."""
        sc = self.scenario
        if sc.initial.motors != "hover" or self.landed_state != hb.ON_GROUND:
            return
        x, y, z = sc.initial.position
        self.ap_est.place_at((x, y, sc.ground))
        self.takeoff_to = (x, y, z)
        q = sc.initial.attitude
        self.takeoff_yaw = quat.as_euler(q)[2] if q is not None else 0.0

    def _estimate_fit_to_start(self) -> bool:
        """Before the flight starts: the autopilot's estimate must be there, fresh and healthy;
        waited for (said once) up to :data:`ESTIMATE_WAIT` s, then the flight is refused."""
        fault = self.ap_est.fault(self.autopilot.kind == ap.ARDUPILOT)
        if fault is None:
            return True
        if self.estimate_wait_wall is None:
            self.estimate_wait_wall = self.now
            self.report(f"waiting for the autopilot's estimate: {fault}")
        elif self.now - self.estimate_wait_wall > ESTIMATE_WAIT:
            self._refuse_vehicle(f"the autopilot's estimate is not fit to fly on after "
                         f"{ESTIMATE_WAIT:g} s: {fault}")
        return False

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
                    and o.state == ACTIVE and self.handback is None:
                o.custom_mode = station[1]
                o.left_to = o.mode
                self._take_over(f"mode changed to {o.left_to} (a ground station's command)")
            return
        if (m.target_system, m.target_component) not in ((0, 0), (self.mav.srcSystem,
                                                                self.mav.srcComponent)):
            return  # an answer to somebody else
        if self.handback is not None:
            self.handback.ack(m.result, self.now)
            return self._hand_back_poll()
        if o.ack(m.result) == ACTIVE:
            self.report(f"in {o.wanted} (COMMAND_ACK accepted)")
        if o.state == REFUSED:
            self.report(f"{o.wanted} refused by the autopilot (MAV_RESULT {m.result}): not "
                        "flying")
            self.exit_code = 1

    def _ap_fly(self, t_us: int, t: float) -> None:
        f = self.flight
        est = self.ap_est.estimate(t)
        if f.reset_refs:  # back after a short gap: fly on from where the vehicle is
            f.reset_refs = False
            f.fc.resume(est)
            f.last_learn = None  # the hover-thrust integrator does not integrate the gap
        sp = self.scenario.setpoint_at(t)
        if sp.land and sp.attitude is None:
            return self._hand_back("the scenario's landing", land=True)
        if t >= self.scenario.duration - 1e-9:
            return self._ap_finish(t_us, "end of the scenario")
        target = f.mission.target(t, est)
        f.est, f.target = est, target
        f.fc.update(est, target)
        if self.rate_out is not None and self.ap_est.accel is not None:
            dt = t - f.last_learn if f.last_learn is not None else 0.0
            f.last_learn = t
            self.rate_out.learn(f.fc.collective, self.ap_est.accel[1][2], est.attitude, dt)
        self._ap_setpoint(t_us, neutral=False)
        self._announce(t_us)
        if self.tlog is not None and t_us >= f.next_log_us:
            from companion.commands import LOG_STATE_US
            f.next_log_us = t_us + LOG_STATE_US
            self._log_state(t_us)

    def _announce(self, t_us: int) -> None:
        f = self.flight
        if not f.announced:
            f.announced = True
            self.report(f"flying: first set-point at vehicle time {t_us * 1e-6:.3f} s")

    def _ap_finish(self, t_us: int, why: str) -> None:
        """The scenario is over: on the ground (landed state, or disarmed) disarm; in the air hand
        the vehicle back to a mode that holds it."""
        f = self.flight
        on_ground = self.landed_state == hb.ON_GROUND or not self.vehicle_armed
        if not on_ground:
            return self._hand_back(why)
        f.finished = True
        f.finish_us, f.finish_wall = t_us, self.now
        self._ap_setpoint(t_us, neutral=True)
        self.report(f"{why} at {(t_us - f.t0_us) * 1e-6:.2f} s, on the ground: disarming")
        self._command_long(_ARM, 0.0)

    # --- handing back ---------------------------------------------------------------------------

    def _can_hand_back(self) -> bool:
        """True when the companion is flying the vehicle (armed, in its mode): then it must hand
        it back before it stops."""
        o = self.offboard
        return (o is not None and o.state == ACTIVE and bool(self.vehicle_armed)
                and not self.taken_over and self.flight.armed)

    def _hand_back(self, why: str, land: bool = False, level: bool = False) -> bool:
        """Start handing the vehicle back to the autopilot (once); False when there is nothing to
        hand back (not flying it).

        Parameters
        ----------
        why : str
            What ended the flight, for the user.
        land : bool
            A landing through the autopilot's LAND.
        level : bool
            Until the autopilot holds it, fly level set-points (the estimate or the tick cannot
            be trusted), not the controller holding its last target.
        """
        if self.handback is not None:
            return True
        if not self._can_hand_back():
            return False
        kind = self.autopilot.kind
        if land:
            back = HandBack.landing(kind, why)
        else:
            centred = hb.throttle_centred(self.throttle_raw, self.handshake.params.get(
                "RC3_MIN", 1000.0), self.handshake.params.get("RC3_MAX", 2000.0))
            modes = hb.hold_modes(kind, self.engaged_from, self.args.hold == "loiter", centred)
            if self.args.hold == "loiter" and not centred and kind == ap.ARDUPILOT:
                self.report("--hold loiter: RC_CHANNELS does not show the throttle centred "
                            f"(chan3 {self.throttle_raw}): BRAKE instead")
            back = HandBack(kind, modes, why)
        self.handback = back
        self.hold_level = level
        f = self.flight
        tgt = f.target
        if not level and tgt is not None and tgt.position is not None:
            from companion.controller import Target
            self.hold_target = Target(position=tuple(tgt.position), yaw=tgt.yaw)
        else:
            self.hold_level = True
        clock = self.ap_est.clock
        when = f" at vehicle time {clock:.3f} s" if clock is not None else ""
        self.report(f"{why}: handing the vehicle back to {back.wanted_name}{when}")
        self._statustext(mavlink.MAV_SEVERITY_NOTICE, f"companion: to {back.wanted_name}")
        self._hand_back_poll()
        return True

    def _hand_back_poll(self) -> None:
        """Send what the hand-back asks for now (DO_SET_MODE, a disarm), and end when done."""
        back = self.handback
        if back is None or self.exit_code is not None:
            return
        if back.done:
            return self._handed_back()
        params = back.due(self.now)
        if params is not None:
            self._send(commands.command_long(VEHICLE_SYSTEM, VEHICLE_COMPONENT, _SET_MODE,
                                             *params, confirmation=back.tries - 1))
        if back.disarm_due(self.now):
            self._send(commands.command_long(VEHICLE_SYSTEM, VEHICLE_COMPONENT, _ARM, 0.0,
                                             confirmation=min(back.disarm_tries - 1, 255)))
            if back.disarm_tries == 1:
                self.report("on the ground (EXTENDED_SYS_STATE): disarming")
        if back.done:
            self._handed_back()

    def _handed_back(self) -> None:
        back, f = self.handback, self.flight
        f.finished = True
        if f.finish_us is None:
            f.finish_us, f.finish_wall = self.last_sensor_us, self.now
        self.report(back.describe())
        if back.state == hb.FAILED:
            self.report("the autopilot's own failsafe "
                        f"({FAILSAFE_PARAM[self.autopilot.kind]}) is all that is left")
        if self.exit_code is None:
            code = 0 if back.state != hb.FAILED else 1
            self.exit_code = self.stop_code if self.stop_code is not None else code

    def _hold_tick(self, t_us: int, t: float) -> None:
        """A tick while handing back: keep the vehicle where it is until the autopilot holds it
        (the controller on its last target, or level set-points when it cannot be trusted)."""
        back = self.handback
        self._hand_back_poll()
        if back.done or back.state in (hb.LANDING, hb.DISARMING) or self.taken_over:
            return  # the autopilot flies it: no set-point (a LAND is not to be fought)
        if not self.hold_level:
            try:
                est = self.ap_est.estimate(t)
                self.flight.est = est
                self.flight.fc.update(est, self.hold_target)
                self._ap_setpoint(t_us, neutral=False)
                return
            except Exception as exc:
                self.hold_level = True
                self.once("hold-tick", f"holding tick failed ({exc!r}): level set-points")
        self._level_setpoint(t_us)

    def _level_setpoint(self, t_us: int) -> None:
        """Level with the present heading at hover thrust: rates that level the attitude the
        autopilot reports (no yaw rate), or zero rates without one; PX4 group 0 hover."""
        if self.message_kind not in ("rates", "attitude"):
            return self._ap_setpoint(t_us, neutral=True)
        from companion.eigenaxis import shortest_error

        rates = (0.0, 0.0, 0.0)
        if self.ap_est.attitude is not None:
            q = self.ap_est.attitude[1]
            level = quat.from_yaw(quat.as_euler(q)[2])
            e = shortest_error(q, level)
            rates = (HOLD_GAIN * e[0], HOLD_GAIN * e[1], 0.0)
        self._send_rates(t_us, rates, self.rate_out.hover)

    def stop_requested(self, why: str, code: int) -> bool:
        """Ctrl-C, SIGTERM or a fatal error: hand back first when flying (True: the loop goes on
        until the hand-back is done), else stop now (False).

        Parameters
        ----------
        why : str
            For the user.
        code : int
            The exit status once handed back.
        """
        if self.handback is not None:
            return not self.handback.done
        if self.autopilot is None or self.offboard is None or not self._hand_back(why,
                                                                                  level=False):
            return False
        self.stop_code = code
        return True

    # --- set-points -----------------------------------------------------------------------------

    def _send_rates(self, t_us: int, rates, thrust: float, mask: int = IGNORE_ATTITUDE,
                    q=(1.0, 0.0, 0.0, 0.0)) -> None:
        msg = mavlink.MAVLink_set_attitude_target_message(
            (t_us // 1000) & 0xFFFFFFFF, VEHICLE_SYSTEM, VEHICLE_COMPONENT, mask, list(q),
            rates[0], rates[1], rates[2], thrust)
        self._send(msg)
        self.setpoints += 1

    def _ap_setpoint(self, t_us: int, neutral: bool) -> None:
        """One set-point: neutral (zero rates and thrust / zero controls) or this tick's."""
        fc = self.flight.fc
        in_air = self.vehicle_armed and self.landed_state != hb.ON_GROUND
        if self.message_kind in ("rates", "attitude"):
            if neutral:  # nothing to fly; hover thrust for a vehicle armed in the air
                rates = (0.0, 0.0, 0.0)
                thrust = self.rate_out.hover if self.vehicle_armed and (
                    in_air or not self.flight.finished) else 0.0
            else:
                rates, thrust = self.rate_out.update(fc, self.flight.est)
                if self.message_kind == "attitude":
                    target = self.rate_out.attitude_target(fc, self.autopilot.kind == ap.PX4,
                                                           self.failsafe_s)
                    if target is not None:  # (None: the recovery law flies, in rate form)
                        mask, q, rates, thrust = target
                        return self._send_rates(t_us, rates, thrust, mask, q)
            return self._send_rates(t_us, rates, thrust)
        hover = self.airframe.hover_thrust / self.full_thrust
        controls = (0.0, 0.0, 0.0, hover if self.vehicle_armed and (
            in_air or not self.flight.finished) else 0.0) if neutral else normalized_wrench(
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
        back = self.handback
        if back is not None and back.state == hb.HELD:
            after = f" (handed back: {back.why}; the autopilot holds it in {mode})"
        elif back is not None and back.state == hb.DISARMED:
            after = f" (landed in {back.wanted_name}: {back.why})"
        elif self.offboard is not None and self.offboard.state == ACTIVE and self.vehicle_armed:
            after = (" (not handed back: set-points stopped, the autopilot's offboard-loss "
                     "failsafe takes over)")
        return f"vehicle left {armed}, mode {mode}{where}{after}"
