"""The companion's flight: sensor messages feed the estimator, and each control tick runs
mission, controller and mixer and answers with one motor command (the order of ``eigenquad.sim``).
"""

from __future__ import annotations

import math
import os
import time
import traceback
from typing import TYPE_CHECKING

from companion.commands import LOG_STATE_US
from companion.vehicle_link import _ARM, VEHICLE_COMPONENT, VEHICLE_SYSTEM
from eigenquad_core import link
from eigenquad_core import quaternion as quat
from eigenquad_core.samples import ImuSample, PositionSample

if TYPE_CHECKING:
    from companion.node import Node

mavlink = link.mavlink

START = time.monotonic()  # this module is imported at the companion process's start
BACKWARD_RESTART = 25  # consecutive sensor samples behind our time, link healthy: a restart
PX4_END_GRACE = 0.1  # s of simulated time answered with zeros after a px4-sim disarm
SPIN = float(os.environ.get("EQ_SPIN", "0"))  # s wall, at most, for that grace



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
        self.est = None  # the estimate and target of the last tick (for the log)
        self.target = None
        self.next_log_us = 0  # µs: the next estimate and set-point record
        # Through an autopilot (companion.autopilot_flight):
        self.arm_asked = False
        self.armed_seen = False  # the vehicle's heartbeat showed it armed in this flight
        self.fly_t0: float | None = None  # s of flight time when flying began (armed, in mode)
        self.takeoff_since: float | None = None  # climbing to an airborne start (inf: not there)
        self.takeoff_t0 = 0.0  # s of flight time the climb began
        self.last_learn: float | None = None


class FlightMixin:
    """The Node's flight: sensors in, one motor command out per control tick."""

    def _actuators(self, t_us: int, commands, armed: bool) -> None:
        if self.use_sact:
            msg = link.set_actuator_control_target(0.0, commands, VEHICLE_SYSTEM,
                                                   VEHICLE_COMPONENT, group=0)
        else:
            msg = link.hil_actuator_controls(0.0, commands, armed, lockstep=True)
        msg.time_usec = t_us
        self._send(msg)
        self.flight.last_sent = commands

    def _sensor(self, m) -> None:
        t_us = m.time_usec
        px4 = self.px4
        tick = px4 or t_us % self.period_us == 0
        if self.handshake is not None and not self.handshake.done:
            self.held_sensor = m  # answered when the vehicle is known (lockstep waits for it)
            return
        if self.offboard is not None:
            # An autopilot SITL that also streams HIL_SENSOR keys its lockstep on it: tick there
            # (on the autopilot's own estimate) rather than on its attitude messages.
            self.hil_ticks = True
            if tick:
                self._ap_clock(t_us)
            return
        last = self.last_sensor_us
        if last is not None and t_us <= last:
            if not self._backwards(t_us, last, bool(m.fields_updated & link.RESET_FIELD)):
                self.stale += 1
                if tick and t_us != last:
                    self._answer(t_us, self._safe_commands(), safe=True)
                return
        self.backward_run = 0
        try:
            _, gyro, accel, mag, pressure_alt = link.decode_hil_sensor(m)
            if m.fields_updated & link.RESET_FIELD:
                self._simulator_reset(t_us)
            if m.fields_updated & link.MAG_FIELDS != link.MAG_FIELDS:
                mag = None  # not measured in this sample: what the fields hold is not a field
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
                # A restarted companion may hear a sensor before a fix; a start at rest takes
                # its heading from the first sample with a field.
                if fix is not None and (imu.mag is not None
                                        or self.scenario.initial.motors != "stopped"):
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

    def _simulator_reset(self, t_us: int) -> None:
        """HIL_SENSOR's fields_updated bit 31: the simulator reset its state (attitude, position,
        velocity).  A sample that starts a flight says nothing new; later, the estimate and the
        references are of a vehicle that is no longer there: the estimator starts again at the
        next fix (as at a flight's start) and the references from its estimate."""
        f = self.flight
        if not f.started:
            return
        self.report(f"HIL_SENSOR at {t_us * 1e-6:.3f} s says the simulator reset its state "
                    "(fields_updated bit 31): the estimator starts again at the next fix")
        f.started = False
        f.pending = [(usec, s) for usec, s in f.pending if usec >= t_us]

    def _backwards(self, t_us: int, last: int, reset: bool = False) -> bool:
        """A sensor time at or before the last one: True when it means a restarted plant (the
        flight then starts again from this sample), False for a stale or replayed sample.  A
        sample flagged as a reset (fields_updated bit 31, a plant's first) is a restart at once;
        otherwise a run of them, or one after a silence, is."""
        if t_us == last:
            return False
        if not (reset or self._silent()):
            if self.backward_last is not None and self.backward_last < t_us:
                self.backward_run += 1
            else:
                self.backward_run = 1
            self.backward_last = t_us
            if self.backward_run < BACKWARD_RESTART:
                return False
        said = " (its HIL_SENSOR says so: fields_updated bit 31)" if reset else ""
        self.report(f"vehicle time went back from {last * 1e-6:.3f} s to {t_us * 1e-6:.3f} s: "
                    f"the plant restarted{said}, flying the scenario again")
        self.restarts += 1
        self.sim_total += self.flight.sim_end
        self.flight = Flight(self)
        # Fixes that arrived before this restart was recognised belong to the new flight; they
        # were kept geodetic (no origin yet), and become NED relative to the new flight's origin.
        self.flight.pending = [
            (usec, PositionSample(0.0, self._fix_position(*geo.position), geo.velocity))
            for usec, geo in sorted(self.orphans, key=lambda fix: fix[0]) if usec <= t_us]
        self.orphans = []
        self._drop_commands()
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
        if self.estimator_kind != "onboard" or self.scenario.initial.motors != "stopped":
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
        if self.px4:
            f.armed = True
            self._request_truth()
            self._heartbeat()  # PX4 arms by its heartbeat
            return
        self._request_streams()
        if self._may_arm():
            f.armed = True
            self._command_long(_ARM, 1.0)
        else:
            self._no_arm_notice()  # motors only once the pilot has armed it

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
        if self.estimator_kind == "autopilot":
            return self.ap_est.estimate((self.last_sensor_us - f.t0_us) * 1e-6)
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

    def _armed_by_pilot(self) -> None:
        """A vehicle the companion may not arm: fly once its heartbeat shows it armed."""
        f = self.flight
        if not f.armed and not f.finished and self.vehicle_armed and f.t0_us is not None:
            f.armed = True
            self.report("the vehicle was armed: flying")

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
        self._armed_by_pilot()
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
        if (self.tlog is not None or self.gcs is not None) and t_us >= f.next_log_us:
            f.next_log_us = t_us + LOG_STATE_US
            self._log_state(t_us)
        if not f.announced and any(commands):
            f.announced = True  # the event a supervisor (or a test) waits for
            self.report(f"flying: first motor command at vehicle time {t_us * 1e-6:.3f} s, "
                        f"{process_age():.2f} s after the process started")
        if f.finished and self.px4 and f.finish_us is not None and \
                (t_us - f.finish_us) * 1e-6 >= PX4_END_GRACE:
            self.exit_code = 0

    def _log_state(self, t_us: int) -> None:
        """The estimate (ATTITUDE_QUATERNION, LOCAL_POSITION_NED) and set-points (ATTITUDE_TARGET,
        POSITION_TARGET_LOCAL_NED) of this tick, from component 191: into the log, and to the
        ground station when one is attached (never to the vehicle)."""
        f = self.flight
        est, target = f.est, f.target
        if est is None or target is None:
            return
        fc, s = f.fc, t_us * 1e-6
        ref = fc.attitude.reference or est.attitude
        msgs = (link.attitude_quaternion(s, est.attitude, est.rates),
                link.local_position_ned(s, est.position, est.velocity),
                link.attitude_target(s, ref, fc.attitude.reference_rate,
                                     fc.collective / self.full_thrust),
                link.position_target_local_ned(s, target.position, target.velocity, target.yaw))
        tlog, gcs = self.tlog, self.gcs
        for msg in msgs:
            if tlog is not None:
                tlog.write_bytes(self.log_time, link.pack(self.mav, msg))
            if gcs is not None:  # at station rates, with the station link's sequence
                buf = self.station.own(msg, t_us)
                if buf is not None:
                    gcs.send(buf)

    def _control(self, t_us: int, t: float):
        f = self.flight
        zeros = [0.0] * self.n
        if f.finished or not f.armed:
            return zeros
        est = self._estimate()
        if self.estimator_kind == "autopilot" and est is not None and not f.started:
            f.started = True
            f.fc.reset(est)
        if self.truth_mode and est is not None and not f.started:
            f.started = True
            f.fc.reset(est)
        if est is None:
            return zeros  # no position yet: the estimator waits for its first fix
        if f.reset_refs:
            f.reset_refs = False
            f.fc.resume(est)
        target = f.mission.target(t, est)
        f.est, f.target = est, target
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
