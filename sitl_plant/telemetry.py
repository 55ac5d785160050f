"""The plant's output: the telemetry it streams (one encoder per message, scheduled by
:class:`eigenquad_core.streams.Streams`), its sensors (HIL_GPS, then HIL_SENSOR, the last message
of a step) and the record of the true state kept for the result file.

Ground-station telemetry streams by default at the rates of PX4's ``normal`` MAVLink mode
(``streams_mode_normal`` in PX4-Autopilot src/modules/mavlink/mavlink_main.cpp): ATTITUDE 15 Hz,
GLOBAL_POSITION_INT 5 Hz, GPS_RAW_INT 5 Hz, SYS_STATUS 1 Hz, EXTENDED_SYS_STATE 1 Hz; HOME_POSITION
on request.  A companion without a ground station turns them off (SET_MESSAGE_INTERVAL -1).

The simulator's own messages (HIL_SENSOR, HIL_GPS) go out only once a flight controller (a peer
whose HEARTBEAT is not MAV_TYPE_GCS) has been heard: a ground station alone is sent telemetry at
station rates, not the 1 kHz sensor stream it could not keep up with.
"""

from __future__ import annotations

import math
import time

from eigenquad_core import link
from eigenquad_core import quaternion as quat
from sitl_plant import copter
from sitl_plant.emulation import autopilot_version

M = link.mavlink

RECORD_RATE = 100.0  # Hz, true-state rows in the result file
COUNTER_REPORT_US = 10_000_000  # simulated µs between error-counter STATUSTEXTs
TEMPERATURE = 20.0  # °C, HIL_SENSOR / HIGHRES_IMU temperature
NO_FIX = 1  # HIL_GPS fix_type before the first fix (0-1: no fix; 3: 3D fix)

_ARMED_BIT = M.MAV_MODE_FLAG_SAFETY_ARMED
# SYS_STATUS: what the plant has (present), uses (enabled) and how it is (health: 1 is "no
# error").  There is no fence: not present, not enabled, and healthy, for a fence that is not
# there cannot be breached (ground stations such as MAVProxy read a clear health bit as a breach).
_IMU = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
_GPS = M.MAV_SYS_STATUS_SENSOR_GPS
_MOTORS = M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
_PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
_SENSORS = _IMU | _GPS | _MOTORS | _PREARM

# Telemetry streams: message id -> default interval (µs, 0 = off) per protocol.
STREAMS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: (1_000_000, 0),
    M.MAVLINK_MSG_ID_SYS_STATUS: (1_000_000, 0),
    M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: (20_000, 20_000),
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (20_000, 0),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (33_333, 0),
    M.MAVLINK_MSG_ID_HIGHRES_IMU: (20_000, 0),
    M.MAVLINK_MSG_ID_ATTITUDE: (66_667, 0),  # 15 Hz: PX4 normal mode, as the rest of this block
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (200_000, 0),
    M.MAVLINK_MSG_ID_GPS_RAW_INT: (200_000, 0),
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: (1_000_000, 0),
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: (0, 0),
    M.MAVLINK_MSG_ID_HOME_POSITION: (0, 0),
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: (0, 0),
    M.MAVLINK_MSG_ID_RC_CHANNELS: (0, 0),  # the emulated ArduPilot only, on request
    copter.EKF_STATUS_REPORT: (0, 0),  # the emulated ArduPilot only, on request
}
# Sent by schedule of the airframe's sensors, not changeable by SET_MESSAGE_INTERVAL.
FIXED = (M.MAVLINK_MSG_ID_HIL_SENSOR, M.MAVLINK_MSG_ID_HIL_GPS)


class TelemetryMixin:
    """The PlantServer's output: telemetry encoders and schedule, sensors, the record."""

    def _geodetic(self):
        return link.ned_to_geodetic(self.plant.position, *self.home)

    def _heartbeat(self, t_us):
        self.link.expire()
        if self.emulation is not None:
            return self.emulation.heartbeat(self.armed)
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (_ARMED_BIT if self.armed else 0)
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return link.heartbeat(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, base, status)

    def prearm_ok(self) -> bool:
        """The pre-arm check: a 3D position fix has been sent (what a vehicle needs to hold
        position), or ARMING_CHECK 0.  ``COMPONENT_ARM_DISARM`` with param2 21196 arms without
        it."""
        return self.fix_sent or not self.arming_check

    def _sys_status(self, t_us):
        errors = min(self.bad_packets + self.bad_values, 65535)
        enabled = _IMU | _GPS | _PREARM | (_MOTORS if self.armed else 0)
        health = _IMU | _MOTORS | M.MAV_SYS_STATUS_GEOFENCE
        if self.fix_sent:
            health |= _GPS
        if self.armed or self.prearm_ok():  # the spec: "always healthy when armed"
            health |= _PREARM
        return M.MAVLink_sys_status_message(_SENSORS, enabled, health, 0, 65535, -1, -1, 0,
                                            errors, 0, 0, 0, 0)

    def _extended_sys_state(self, t_us):
        if self.emulation is not None and not self.emulation.px4:
            landed = self.emulation.landed_state()  # the emulated land detector's
        else:
            landed = (M.MAV_LANDED_STATE_ON_GROUND if self.plant.on_ground
                      else M.MAV_LANDED_STATE_IN_AIR)
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, landed)

    def _rc_channels(self, t_us):
        return self.emulation.rc.message(t_us * 1e-6)  # ArduPilot emulation

    def _ekf_status(self, t_us):
        return copter.ekf_status(self.last_fix.fix_type >= 3)  # ArduPilot emulation

    def _gps_raw_int(self, t_us):
        return link.gps_raw_int(self.last_fix)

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
        return autopilot_version(self.emulate, self.sysid)  # with the simulator's marks

    def _streams(self, t_us: int) -> None:
        """Send the telemetry due at ``t_us``, and the error counters every 10 s."""
        due, nxt = self.streams.due(t_us)
        for mid in due:
            self._send(self._encoders[mid](t_us))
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
        hil = self.hil_peer
        if p.position_due:
            s = p.sample_position()
            if s is None:  # before the first fix: what a receiver sends without one
                fix = link.hil_gps(t, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0), None, None,
                                   fix_type=NO_FIX, satellites=0)
            else:
                lat, lon, alt = link.ned_to_geodetic(s.position, *self.home)
                fix = link.hil_gps(t, lat, lon, alt, s.velocity)
                self.fix_sent = True
                if self._events_at_fix is not None:
                    self._start_events()
            self.last_fix = fix
            if hil:
                self._send(fix)
        if p.imu_due:
            s = p.sample_imu()
            self.imu = s
            if not hil:  # sampled all the same: the noise streams stay those of every run
                return
            alt = self.home[2] + s.pressure_alt
            self.imu_count += 1
            if self.imu_count % self.mag_every == 0:
                mag, fields = s.mag, link.ALL_SENSOR_FIELDS
            else:  # not measured in this sample (SIM_MAG_RATE): its bits clear, its fields zero
                mag, fields = (0.0, 0.0, 0.0), link.ALL_SENSOR_FIELDS & ~link.MAG_FIELDS
            if self.imu_count == 1:  # the first since the plant (re)started: a state reset
                fields |= link.RESET_FIELD
            self._send(link.hil_sensor(t, s.gyro, s.accel, mag,
                                       link.pressure_from_altitude(alt), alt, TEMPERATURE,
                                       fields_updated=fields))
            if self._queue is None:  # sent now (real time): when it left
                now = time.perf_counter()
                self.imu_sent.append(now)
                if p.steps % self.control_every == 0:
                    if len(self._tick_sent) > 1000:  # unanswered ticks (a dead companion)
                        self._tick_sent.clear()
                    self._tick_sent[p.steps] = now

    def _start_events(self) -> None:
        """A ground start's first fix went out: the scenario's clock, and its events, start."""
        p = self.plant
        p.set_events(self._events_at_fix, self.seed)
        self._events_at_fix = None
        if self.shaper is not None:
            self.shaper.faults = p.events.link
        for text in p.take_event_messages():
            self._say(M.MAV_SEVERITY_WARNING, text)

    def _record(self) -> None:
        p, r = self.plant, self.rec
        r["time"].append(p.time)
        r["position"].append(p.position)
        r["velocity"].append(p.velocity)
        r["attitude"].append(p.attitude)
        r["rates"].append(p.body_rates)
        r["commands"].append(tuple(p.commands))
