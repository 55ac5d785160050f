"""The MAVLink link: SI values to MAVLink messages and back, geodesy, and the telemetry log.

This is the one place where MAVLink's scaled integers (cm, mm, 1e-7 deg, mG, µs, ms) meet the SI
floats used everywhere else (DESIGN.md).  Conventions on the SI side:

* body vectors in FRD (x forward, y right, z down), inertial vectors in NED, metres and seconds;
* attitude quaternions scalar first ``(w, x, y, z)``, rotating body vectors into NED;
* altitudes up, metres above mean sea level (MSL); latitude/longitude in degrees;
* times in seconds of simulated time, converted here to ``time_usec`` / ``time_boot_ms``.

Encoders return message objects (not packed): the caller packs them with its own connection
(``mav.send(msg)``) or with :func:`pack`.  Decoders return SI tuples and raise :class:`LinkError`
(a ``ValueError``) when a float field is not finite or the message is of the wrong type.

The encoders run at the sensor rate (1 kHz): plain float math, no numpy, message classes looked up
once.  This module must not import ``sitl_plant`` or ``companion``: both processes use it.
"""

from __future__ import annotations

import math
import os
import struct
from typing import BinaryIO

os.environ.setdefault("MAVLINK20", "1")

# The dialect of both processes and every link: ardupilotmega, which includes common (each common
# message the same id, fields and crc_extra), so one parser decodes what PX4, ArduPilot and the
# plant send, ArduPilot's own messages (SIMSTATE, AHRS2, EKF_STATUS_REPORT, ...) included: with
# common alone those are frames of an unknown id, which cannot be CRC-checked.  The one home of
# the choice (the log readers take it from here too); it costs 10 ms more to import than common.
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from eigenquad_core.quaternion import as_euler  # noqa: E402

__all__ = [
    "ACCEL_FIELDS",
    "ALL_SENSOR_FIELDS",
    "BARO_FIELDS",
    "COG_MIN_SPEED",
    "EARTH_RADIUS",
    "G0",
    "GYRO_FIELDS",
    "LinkError",
    "MAG_FIELDS",
    "TlogWriter",
    "altitude_from_pressure",
    "attitude",
    "attitude_quaternion",
    "decode_actuator_commands",
    "decode_hil_gps",
    "decode_hil_sensor",
    "decode_hil_state_quaternion",
    "frame_header",
    "geodetic_to_ned",
    "geodetic_to_ned_array",
    "heartbeat",
    "servo_output_raw",
    "highres_imu",
    "hil_actuator_controls",
    "hil_gps",
    "hil_sensor",
    "hil_state_quaternion",
    "local_position_ned",
    "make_mav",
    "mavlink",
    "ned_to_geodetic",
    "pack",
    "pressure_from_altitude",
    "set_actuator_control_target",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class LinkError(ValueError):
    """A message that cannot be converted: non-finite field, wrong type, value out of range."""


# --- constants --------------------------------------------------------------------------------

#: HIL_SENSOR / HIGHRES_IMU ``fields_updated`` groups.
ACCEL_FIELDS = 0x7
GYRO_FIELDS = 0x38
MAG_FIELDS = 0x1C0
BARO_FIELDS = 0x1A00  # abs_pressure (bit 9) + pressure_alt (bit 11) + temperature (bit 12)
ALL_SENSOR_FIELDS = ACCEL_FIELDS | GYRO_FIELDS | MAG_FIELDS | BARO_FIELDS
RESET_FIELD = 1 << 31  # the simulator reset its state (HIL_SENSOR_UPDATED_RESET)

G0 = 9.80665  # m/s², standard gravity: the mG unit of HIL_STATE_QUATERNION
EARTH_RADIUS = 6378137.0  # m, WGS-84 equatorial radius used by the flat-earth approximation
COG_MIN_SPEED = 0.01  # m/s: below this ground speed HIL_GPS reports cog as unknown (65535)

_ARMED_MODE = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_LOCKSTEP_FLAG = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
_SAFETY_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED

# Message classes and ids, looked up once.
_HilSensor = mavlink.MAVLink_hil_sensor_message
_HilGps = mavlink.MAVLink_hil_gps_message
_HilStateQuaternion = mavlink.MAVLink_hil_state_quaternion_message
_HilActuatorControls = mavlink.MAVLink_hil_actuator_controls_message
_SetActuatorControlTarget = mavlink.MAVLink_set_actuator_control_target_message
_AttitudeQuaternion = mavlink.MAVLink_attitude_quaternion_message
_Attitude = mavlink.MAVLink_attitude_message
_LocalPositionNed = mavlink.MAVLink_local_position_ned_message
_AttitudeTarget = mavlink.MAVLink_attitude_target_message
_PositionTarget = mavlink.MAVLink_position_target_local_ned_message
# POSITION_TARGET_LOCAL_NED type_mask: acceleration and yaw rate ignored; position ignored too
# where there is no position set-point (attitude mode).
_PT_IGNORE_ACCEL_RATE = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
                         | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                         | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                         | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
_PT_IGNORE_POSITION = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_HighresImu = mavlink.MAVLink_highres_imu_message
_Heartbeat = mavlink.MAVLink_heartbeat_message

_ID_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
_ID_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS
_ID_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_ID_HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ID_SET_ACTUATOR_CONTROL_TARGET = mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET

_INT16_MAX = 32767
_UINT16_MAX = 65535
_INT32_MAX = 2147483647
_UINT32_MASK = 0xFFFFFFFF

_HIL_SENSOR_FLOATS = (
    "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag",
    "abs_pressure", "diff_pressure", "pressure_alt", "temperature",
)  # fmt: skip


# --- small helpers ------------------------------------------------------------------------------


def make_mav(system: int, component: int) -> mavlink.MAVLink:
    """A MAVLink 2 packer/parser with ``file=None`` for packing and robust parsing on."""
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.robust_parsing = True
    return mav


def pack(mav: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    """Pack ``msg`` as a MAVLink 2 packet from ``mav``'s system/component, advancing ``mav.seq``.

    (``msg.pack(mav)`` alone does not advance the sequence number; ``mav.send`` does, but needs a
    file.)
    """
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) & 0xFF
    return buf


def frame_header(buf: bytes | bytearray) -> tuple[int, int, int]:
    """The sender and sequence number of a whole MAVLink 1 or 2 frame, from its header alone.

    Parameters
    ----------
    buf : bytes or bytearray
        The frame, from its start byte (``msg.get_msgbuf()``; a ``MAVLink_unknown``'s too).

    Returns
    -------
    tuple of int
        ``(system, component, seq)``.
    """
    if buf[0] == 0xFD:  # MAVLink 2: STX, len, incompat, compat, seq, sysid, compid
        return buf[5], buf[6], buf[4]
    return buf[3], buf[4], buf[2]  # MAVLink 1: STX, len, seq, sysid, compid


def _ticks(time_s: float, per_second: float) -> int:
    """Seconds to a whole number of clock ticks; negative or non-finite times are an error."""
    try:
        t = round(time_s * per_second)
    except (ValueError, OverflowError):
        raise LinkError(f"time {time_s!r} s is not finite") from None
    if t < 0:
        raise LinkError(f"time {time_s!r} s is negative")
    return t


def _usec(time_s: float) -> int:
    """Seconds to ``time_usec`` (uint64), rounded."""
    return _ticks(time_s, 1e6)


def _ms(time_s: float) -> int:
    """Seconds to ``time_boot_ms`` (uint32, wraps after 49.7 days)."""
    return _ticks(time_s, 1e3) & _UINT32_MASK


def _int(x: float, lo: int, hi: int, what: str) -> int:
    """Round a scaled value to an integer field, saturating at the field's range."""
    try:
        i = round(x)
    except (ValueError, OverflowError):
        raise LinkError(f"{what} is not finite ({x!r})") from None
    if i > hi:
        return hi
    if i < lo:
        return lo
    return i


def _bad_field(msg: mavlink.MAVLink_message, names: tuple[str, ...]) -> None:
    """Raise LinkError naming the first non-finite float field (scalar or array) of ``msg``."""
    for name in names:
        value = getattr(msg, name)
        if isinstance(value, (list, tuple)):
            for k, v in enumerate(value):
                if not math.isfinite(v):
                    raise LinkError(f"{msg.get_type()}.{name}[{k}] is not finite ({v!r})")
        elif not math.isfinite(value):
            raise LinkError(f"{msg.get_type()}.{name} is not finite ({value!r})")


def _check_type(msg: mavlink.MAVLink_message, msg_id: int, name: str) -> None:
    if msg.get_msgId() != msg_id:
        raise LinkError(f"expected {name}, got {msg.get_type()}")


# --- encoders: SI to message objects ------------------------------------------------------------


def _imu_fields(gyro, accel, mag, abs_pressure_hpa, pressure_alt_m, temperature_c) -> tuple:
    """The IMU fields HIL_SENSOR and HIGHRES_IMU share, in their wire order (diff_pressure 0)."""
    return (accel[0], accel[1], accel[2], gyro[0], gyro[1], gyro[2], mag[0], mag[1], mag[2],
            abs_pressure_hpa, 0.0, pressure_alt_m, temperature_c)


def hil_sensor(
    time_s: float,
    gyro: Vec3,
    accel: Vec3,
    mag: Vec3,
    abs_pressure_hpa: float,
    pressure_alt_m: float,
    temperature_c: float,
    fields_updated: int = ALL_SENSOR_FIELDS,
    imu_id: int = 0,
) -> mavlink.MAVLink_hil_sensor_message:
    """HIL_SENSOR (107).

    ``gyro`` body FRD rad/s; ``accel`` body FRD specific force m/s² (level at rest z ≈ -9.81);
    ``mag`` body FRD gauss; ``abs_pressure_hpa`` hPa; ``pressure_alt_m`` m (up);
    ``temperature_c`` °C; ``time_s`` simulated seconds (to ``time_usec``).  ``imu_id`` 0 is the
    primary IMU (PX4 keys lockstep on it).  diff_pressure is 0.
    """
    return _HilSensor(_usec(time_s),
                      *_imu_fields(gyro, accel, mag, abs_pressure_hpa, pressure_alt_m,
                                   temperature_c),
                      fields_updated, imu_id)


def hil_gps(
    time_s: float,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    vel_ned: Vec3,
    eph_m: float | None = 0.3,
    epv_m: float | None = 0.4,
    fix_type: int = 3,
    satellites: int = 10,
) -> mavlink.MAVLink_hil_gps_message:
    """HIL_GPS (113).

    ``lat_deg``/``lon_deg`` degrees (to degE7); ``alt_m`` metres MSL, up (to mm); ``vel_ned`` NED
    m/s (to vn/ve/vd cm/s); ground speed ``vel`` cm/s; course over ground ``cog`` cdeg 0..35999
    from north, 65535 (unknown) below :data:`COG_MIN_SPEED`.  ``eph_m``/``epv_m`` horizontal and
    vertical dilution/accuracy in m (to cm; ``None`` for unknown, 65535).  Out-of-range values
    saturate at the field limits (±327 m/s for velocity).
    """
    vn, ve, vd = vel_ned
    speed = math.sqrt(vn * vn + ve * ve)
    if speed < COG_MIN_SPEED:
        cog = _UINT16_MAX
    else:
        cog = round(math.degrees(math.atan2(ve, vn)) * 100.0) % 36000
    return _HilGps(
        _usec(time_s),
        fix_type,
        _int(lat_deg * 1e7, -_INT32_MAX, _INT32_MAX, "HIL_GPS lat"),
        _int(lon_deg * 1e7, -_INT32_MAX, _INT32_MAX, "HIL_GPS lon"),
        _int(alt_m * 1e3, -_INT32_MAX, _INT32_MAX, "HIL_GPS alt"),
        _UINT16_MAX if eph_m is None else _int(eph_m * 100.0, 0, _UINT16_MAX - 1, "HIL_GPS eph"),
        _UINT16_MAX if epv_m is None else _int(epv_m * 100.0, 0, _UINT16_MAX - 1, "HIL_GPS epv"),
        _int(speed * 100.0, 0, _UINT16_MAX - 1, "HIL_GPS vel"),
        _int(vn * 100.0, -_INT16_MAX, _INT16_MAX, "HIL_GPS vn"),
        _int(ve * 100.0, -_INT16_MAX, _INT16_MAX, "HIL_GPS ve"),
        _int(vd * 100.0, -_INT16_MAX, _INT16_MAX, "HIL_GPS vd"),
        cog,
        satellites,
    )


def gps_raw_int(fix: mavlink.MAVLink_hil_gps_message) -> mavlink.MAVLink_gps_raw_int_message:
    """GPS_RAW_INT (24) reporting the fix a HIL_GPS carries (same units: degE7, mm MSL, cm, cm/s,
    cdeg; no fix: its fix_type and zeros).  The extension fields (``alt_ellipsoid``, accuracies)
    are left 0, unknown.
    """
    return mavlink.MAVLink_gps_raw_int_message(
        fix.time_usec, fix.fix_type, fix.lat, fix.lon, fix.alt, fix.eph, fix.epv, fix.vel,
        fix.cog, fix.satellites_visible)


def hil_state_quaternion(
    time_s: float,
    q: Quat,
    rates: Vec3,
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    vel_ned: Vec3,
    accel_body: Vec3,
) -> mavlink.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION (115), the ground truth.

    ``q`` (w, x, y, z) body FRD to NED; ``rates`` body FRD rad/s; ``lat_deg``/``lon_deg`` degrees
    (to degE7); ``alt_m`` metres MSL, up (to mm); ``vel_ned`` NED m/s (to vx..vz cm/s);
    ``accel_body`` body FRD m/s² (to xacc..zacc mG = a / 9.80665 * 1000; pass the specific force,
    as in HIL_SENSOR).  ind_airspeed = true_airspeed = |vel_ned| cm/s (no wind model).
    """
    vx, vy, vz = vel_ned
    ax, ay, az = accel_body
    airspeed = _int(
        math.sqrt(vx * vx + vy * vy + vz * vz) * 100.0, 0, _UINT16_MAX, "HIL_STATE_QUATERNION vel"
    )
    mg = 1000.0 / G0
    return _HilStateQuaternion(
        _usec(time_s),
        (q[0], q[1], q[2], q[3]),
        rates[0], rates[1], rates[2],
        _int(lat_deg * 1e7, -_INT32_MAX, _INT32_MAX, "HIL_STATE_QUATERNION lat"),
        _int(lon_deg * 1e7, -_INT32_MAX, _INT32_MAX, "HIL_STATE_QUATERNION lon"),
        _int(alt_m * 1e3, -_INT32_MAX, _INT32_MAX, "HIL_STATE_QUATERNION alt"),
        _int(vx * 100.0, -_INT16_MAX, _INT16_MAX, "HIL_STATE_QUATERNION vx"),
        _int(vy * 100.0, -_INT16_MAX, _INT16_MAX, "HIL_STATE_QUATERNION vy"),
        _int(vz * 100.0, -_INT16_MAX, _INT16_MAX, "HIL_STATE_QUATERNION vz"),
        airspeed,
        airspeed,
        _int(ax * mg, -_INT16_MAX, _INT16_MAX, "HIL_STATE_QUATERNION xacc"),
        _int(ay * mg, -_INT16_MAX, _INT16_MAX, "HIL_STATE_QUATERNION yacc"),
        _int(az * mg, -_INT16_MAX, _INT16_MAX, "HIL_STATE_QUATERNION zacc"),
    )  # fmt: skip


def hil_actuator_controls(
    time_s: float,
    commands: list[float] | tuple[float, ...],
    armed: bool,
    lockstep: bool = False,
) -> mavlink.MAVLink_hil_actuator_controls_message:
    """HIL_ACTUATOR_CONTROLS (93).

    ``commands`` normalized motor commands 0..1 (up to 16) into controls[0..n-1], the rest 0;
    ``time_s`` the sensor time being answered.  mode = SAFETY_ARMED | CUSTOM_MODE_ENABLED when
    ``armed`` else 0; flags bit 0 = HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP when ``lockstep``.
    """
    n = len(commands)
    if n > 16:
        raise LinkError(f"HIL_ACTUATOR_CONTROLS carries 16 controls, got {n}")
    controls = [float(c) for c in commands]
    controls.extend([0.0] * (16 - n))
    return _HilActuatorControls(
        _usec(time_s), controls, _ARMED_MODE if armed else 0, _LOCKSTEP_FLAG if lockstep else 0
    )


def set_actuator_control_target(
    time_s: float,
    commands: list[float] | tuple[float, ...],
    target_system: int,
    target_component: int,
    group: int = 0,
) -> mavlink.MAVLink_set_actuator_control_target_message:
    """SET_ACTUATOR_CONTROL_TARGET (139): up to 8 normalized commands into controls[8], rest 0.

    ``group`` is group_mlx (0 = flight control group).  PX4 accepted it up to v1.13.
    """
    n = len(commands)
    if n > 8:
        raise LinkError(f"SET_ACTUATOR_CONTROL_TARGET carries 8 controls, got {n}")
    controls = [float(c) for c in commands]
    controls.extend([0.0] * (8 - n))
    return _SetActuatorControlTarget(
        _usec(time_s), group, target_system, target_component, controls
    )


def attitude_quaternion(
    time_s: float, q: Quat, rates: Vec3
) -> mavlink.MAVLink_attitude_quaternion_message:
    """ATTITUDE_QUATERNION (31): ``q`` (w, x, y, z) body FRD to NED as q1..q4; ``rates`` body FRD
    rad/s; ``time_s`` to time_boot_ms."""
    return _AttitudeQuaternion(_ms(time_s), q[0], q[1], q[2], q[3], rates[0], rates[1], rates[2])


def attitude(time_s: float, q: Quat, rates: Vec3) -> mavlink.MAVLink_attitude_message:
    """ATTITUDE (30): ZYX Euler angles (rad) of ``q`` (w, x, y, z); ``rates`` body FRD rad/s."""
    roll, pitch, yaw = as_euler(q)
    return _Attitude(_ms(time_s), roll, pitch, yaw, rates[0], rates[1], rates[2])


def local_position_ned(
    time_s: float, position: Vec3, velocity: Vec3
) -> mavlink.MAVLink_local_position_ned_message:
    """LOCAL_POSITION_NED (32): ``position`` NED m from home, ``velocity`` NED m/s."""
    return _LocalPositionNed(
        _ms(time_s),
        position[0], position[1], position[2],
        velocity[0], velocity[1], velocity[2],
    )  # fmt: skip


def attitude_target(
    time_s: float, q: Quat, rates: Vec3, thrust: float
) -> mavlink.MAVLink_attitude_target_message:
    """ATTITUDE_TARGET (83): the commanded attitude ``q`` (w, x, y, z, body FRD to NED), body
    rates ``rates`` (rad/s) and collective ``thrust`` (0..1 of full thrust)."""
    return _AttitudeTarget(_ms(time_s), 0, list(q), rates[0], rates[1], rates[2], thrust)


def position_target_local_ned(
    time_s: float, position: Vec3 | None, velocity: Vec3, yaw: float
) -> mavlink.MAVLink_position_target_local_ned_message:
    """POSITION_TARGET_LOCAL_NED (85): the commanded NED ``position`` (m; None: none, masked
    out), ``velocity`` (m/s feed-forward) and ``yaw`` (rad)."""
    mask = _PT_IGNORE_ACCEL_RATE
    if position is None:
        mask |= _PT_IGNORE_POSITION
        position = (0.0, 0.0, 0.0)
    return _PositionTarget(_ms(time_s), mavlink.MAV_FRAME_LOCAL_NED, mask,
                           position[0], position[1], position[2],
                           velocity[0], velocity[1], velocity[2], 0.0, 0.0, 0.0, yaw, 0.0)


def highres_imu(
    time_s: float,
    gyro: Vec3,
    accel: Vec3,
    mag: Vec3,
    abs_pressure_hpa: float,
    pressure_alt_m: float,
    temperature_c: float,
) -> mavlink.MAVLink_highres_imu_message:
    """HIGHRES_IMU (105), units and frames as :func:`hil_sensor` (all fields flagged updated)."""
    return _HighresImu(_usec(time_s),
                       *_imu_fields(gyro, accel, mag, abs_pressure_hpa, pressure_alt_m,
                                    temperature_c),
                       ALL_SENSOR_FIELDS, 0)


def servo_output_raw(time_s: float, outputs, pwm_min: float = 1000.0, pwm_max: float = 2000.0
                     ) -> mavlink.MAVLink_servo_output_raw_message:
    """SERVO_OUTPUT_RAW (36): motor outputs 0..1 (up to 8) as µs pulses between pwm_min and
    pwm_max; ``time_s`` to time_usec."""
    us = [int(round(pwm_min + min(max(u, 0.0), 1.0) * (pwm_max - pwm_min))) for u in outputs[:8]]
    us += [0] * (8 - len(us))
    return mavlink.MAVLink_servo_output_raw_message(_usec(time_s) & 0xFFFFFFFF, 0, *us)


def heartbeat(
    mav_type: int, autopilot: int, base_mode: int, system_status: int, custom_mode: int = 0
) -> mavlink.MAVLink_heartbeat_message:
    """HEARTBEAT (0); armed is ``base_mode & MAV_MODE_FLAG_SAFETY_ARMED``."""
    return _Heartbeat(mav_type, autopilot, base_mode, custom_mode, system_status, 3)


# --- decoders: messages to SI -------------------------------------------------------------------


def decode_hil_sensor(msg: mavlink.MAVLink_message) -> tuple[float, Vec3, Vec3, Vec3, float]:
    """HIL_SENSOR to ``(time_s, gyro rad/s, accel m/s², mag gauss, pressure_alt m)``, body FRD.

    Raises LinkError if any float field (including abs/diff pressure, temperature) is not finite.
    """
    _check_type(msg, _ID_HIL_SENSOR, "HIL_SENSOR")
    m = msg
    # All fields are float32 on the wire, so the sum cannot overflow unless one is inf/nan.
    total = (
        m.xacc + m.yacc + m.zacc + m.xgyro + m.ygyro + m.zgyro + m.xmag + m.ymag + m.zmag
        + m.abs_pressure + m.diff_pressure + m.pressure_alt + m.temperature
    )  # fmt: skip
    if not math.isfinite(total):
        _bad_field(m, _HIL_SENSOR_FLOATS)
    return (
        m.time_usec * 1e-6,
        (m.xgyro, m.ygyro, m.zgyro),
        (m.xacc, m.yacc, m.zacc),
        (m.xmag, m.ymag, m.zmag),
        m.pressure_alt,
    )


def decode_hil_gps(msg: mavlink.MAVLink_message) -> tuple[float, float, float, float, Vec3]:
    """HIL_GPS to ``(time_s, lat_deg, lon_deg, alt_m MSL up, vel_ned m/s)``.

    HIL_GPS has integer fields only; raises LinkError on a wrong message type.
    """
    _check_type(msg, _ID_HIL_GPS, "HIL_GPS")
    m = msg
    return (
        m.time_usec * 1e-6,
        m.lat * 1e-7,
        m.lon * 1e-7,
        m.alt * 1e-3,
        (m.vn * 0.01, m.ve * 0.01, m.vd * 0.01),
    )


def decode_hil_state_quaternion(
    msg: mavlink.MAVLink_message,
) -> tuple[float, Quat, Vec3, float, float, float, Vec3]:
    """HIL_STATE_QUATERNION to ``(time_s, q (w,x,y,z), rates rad/s body FRD, lat_deg, lon_deg,
    alt_m MSL up, vel_ned m/s)``.  The mG accelerations are ``msg.xacc * 9.80665e-3`` m/s².

    Raises LinkError if the quaternion or a rate is not finite.
    """
    _check_type(msg, _ID_HIL_STATE_QUATERNION, "HIL_STATE_QUATERNION")
    m = msg
    aq = m.attitude_quaternion
    q = (aq[0], aq[1], aq[2], aq[3])
    if not math.isfinite(q[0] + q[1] + q[2] + q[3] + m.rollspeed + m.pitchspeed + m.yawspeed):
        _bad_field(m, ("attitude_quaternion", "rollspeed", "pitchspeed", "yawspeed"))
    return (
        m.time_usec * 1e-6,
        q,
        (m.rollspeed, m.pitchspeed, m.yawspeed),
        m.lat * 1e-7,
        m.lon * 1e-7,
        m.alt * 1e-3,
        (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01),
    )


def decode_actuator_commands(
    msg: mavlink.MAVLink_message, n: int
) -> tuple[float, list[float], bool | None]:
    """HIL_ACTUATOR_CONTROLS or SET_ACTUATOR_CONTROL_TARGET to ``(time_s, commands[:n], armed)``.

    ``armed`` is the SAFETY_ARMED bit of HIL_ACTUATOR_CONTROLS.mode, ``None`` for
    SET_ACTUATOR_CONTROL_TARGET (which carries no arming state).  Raises LinkError if any control
    is not finite, if ``n`` exceeds the message's controls, or on another message type.
    """
    msg_id = msg.get_msgId()
    if msg_id == _ID_HIL_ACTUATOR_CONTROLS:
        armed: bool | None = bool(msg.mode & _SAFETY_ARMED)
    elif msg_id == _ID_SET_ACTUATOR_CONTROL_TARGET:
        armed = None
    else:
        raise LinkError(
            f"expected HIL_ACTUATOR_CONTROLS or SET_ACTUATOR_CONTROL_TARGET, got {msg.get_type()}"
        )
    controls = msg.controls
    if n > len(controls) or n < 0:
        raise LinkError(f"{msg.get_type()} carries {len(controls)} controls, {n} requested")
    # float32 values from the wire cannot overflow a double sum; only inf/nan make it non-finite
    # (for in-process doubles near 1e308 _bad_field checks element-wise and finds nothing).
    if not math.isfinite(sum(controls)):
        _bad_field(msg, ("controls",))
    return msg.time_usec * 1e-6, list(controls[:n]), armed


# --- geodesy and atmosphere ---------------------------------------------------------------------


def ned_to_geodetic(
    position_ned: Vec3, home_lat_deg: float, home_lon_deg: float, home_alt_m: float
) -> tuple[float, float, float]:
    """NED offset (m) from home to ``(lat_deg, lon_deg, alt_m MSL up)``.

    Local flat earth (equirectangular about home, sphere of radius 6378137 m): good to metres over
    tens of km, and the exact inverse of :func:`geodetic_to_ned`.
    """
    n, e, d = position_ned
    lat = home_lat_deg + math.degrees(n / EARTH_RADIUS)
    lon = home_lon_deg + math.degrees(e / (EARTH_RADIUS * math.cos(math.radians(home_lat_deg))))
    return lat, lon, home_alt_m - d


def geodetic_to_ned(
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_m: float,
) -> Vec3:
    """``(lat_deg, lon_deg, alt_m MSL up)`` to the NED offset (m) from home; inverse of
    :func:`ned_to_geodetic`."""
    n = math.radians(lat_deg - home_lat_deg) * EARTH_RADIUS
    e = math.radians(lon_deg - home_lon_deg) * EARTH_RADIUS * math.cos(math.radians(home_lat_deg))
    return n, e, home_alt_m - alt_m


def geodetic_to_ned_array(lat_deg, lon_deg, alt_m, home_lat_deg, home_lon_deg, home_alt_m):
    """:func:`geodetic_to_ned` for numpy arrays (a whole log's fixes at once).

    Parameters
    ----------
    lat_deg, lon_deg : numpy.ndarray
        Fixes, degrees.
    alt_m : numpy.ndarray
        Altitudes up, m (MSL, or above home with ``home_alt_m = 0``).
    home_lat_deg, home_lon_deg, home_alt_m : float
        The origin.

    Returns
    -------
    tuple of numpy.ndarray
        North, east, down offsets from home, m.
    """
    import numpy as np

    n = np.radians(np.asarray(lat_deg, float) - home_lat_deg) * EARTH_RADIUS
    e = np.radians(np.asarray(lon_deg, float) - home_lon_deg) * EARTH_RADIUS * \
        math.cos(math.radians(home_lat_deg))
    return n, e, home_alt_m - np.asarray(alt_m, float)


_ISA_P0 = 1013.25  # hPa
_ISA_T0 = 288.15  # K
_ISA_LAPSE = 0.0065  # K/m
_ISA_EXP = G0 * 0.0289644 / (8.3144598 * _ISA_LAPSE)  # g M / (R L) ≈ 5.2559


def pressure_from_altitude(alt_m: float) -> float:
    """ISA troposphere static pressure (hPa) at geopotential altitude ``alt_m`` (m MSL, < 11 km)."""
    return _ISA_P0 * (1.0 - _ISA_LAPSE * alt_m / _ISA_T0) ** _ISA_EXP


def altitude_from_pressure(pressure_hpa: float) -> float:
    """Inverse of :func:`pressure_from_altitude`: ISA altitude (m MSL) for a pressure in hPa."""
    return _ISA_T0 / _ISA_LAPSE * (1.0 - (pressure_hpa / _ISA_P0) ** (1.0 / _ISA_EXP))


# --- telemetry log ------------------------------------------------------------------------------

_TS = struct.Struct(">Q")


class TlogWriter:
    """A MAVLink telemetry log (.tlog): each record is an 8-byte big-endian µs timestamp followed
    by one MAVLink 2 packet; readable by ``mavutil.mavlink_connection(path)`` and mavlogdump.

    Timestamps are simulated seconds since the start of the flight, passed by the caller.  The
    file is flushed every :attr:`FLUSH_EVERY` records and on close; as a context manager it
    closes (and so flushes) on the way out, exceptions included.
    """

    FLUSH_EVERY = 64

    def __init__(self, path: str | os.PathLike[str], mav: mavlink.MAVLink) -> None:
        self.path = os.fspath(path)
        self.mav = mav
        self._f: BinaryIO | None = open(self.path, "wb")
        self._pending = 0
        self.records = 0

    def write(self, time_s: float, msg: mavlink.MAVLink_message) -> None:
        """Pack ``msg`` with this writer's ``mav`` (advancing its sequence number) and log it.

        To log the exact bytes sent on a link, use :meth:`write_bytes` with ``msg.get_msgbuf()``.
        """
        self.write_bytes(time_s, pack(self.mav, msg))

    def write_bytes(self, time_s: float, packet: bytes | bytearray) -> None:
        """Log one already packed MAVLink packet at simulated time ``time_s`` (s)."""
        f = self._f
        if f is None:
            raise ValueError(f"TlogWriter({self.path!r}) is closed")
        f.write(_TS.pack(_usec(time_s)))
        f.write(packet)
        self.records += 1
        self._pending += 1
        if self._pending >= self.FLUSH_EVERY:
            f.flush()
            self._pending = 0

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()
            self._pending = 0

    @property
    def closed(self) -> bool:
        return self._f is None

    def close(self) -> None:
        """Flush and close; calling it again does nothing."""
        f = self._f
        if f is None:
            return
        self._f = None
        try:
            f.flush()
        finally:
            f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close()

    def __del__(self) -> None:
        # Last resort for a writer never closed; close() is the contract.
        try:
            self.close()
        except Exception:
            pass
