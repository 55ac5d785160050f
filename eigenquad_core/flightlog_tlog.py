"""MAVLink telemetry logs (.tlog) into a :class:`~eigenquad_core.flightlog.FlightLog`.

Framing is :mod:`eigenquad_core.tlog_frames` (bulk, numpy); here the vehicle's messages are picked,
decoded per type and converted once to SI (MAVLink's cm, mm, mG, mrad/s, degE7, µs, ms).
Which messages feed which series, first found wins:

* attitude: ATTITUDE_QUATERNION, else ATTITUDE (Euler, converted by eigenquad_core.quaternion);
* rates: ATTITUDE_QUATERNION, else ATTITUDE (rollspeed, pitchspeed, yawspeed);
* position and velocity: LOCAL_POSITION_NED, else GLOBAL_POSITION_INT (flat earth around the
  first fix, relative altitude up);
* imu: HIGHRES_IMU (SI), else SCALED_IMU, else RAW_IMU (ArduPilot sends mG and mrad/s in both);
* motors: HIL_ACTUATOR_CONTROLS (0..1 already), else SERVO_OUTPUT_RAW (µs, MOT_PWM_MIN/MAX from
  PARAM_VALUE where the log has them);
* armed and mode: the vehicle's HEARTBEAT; landed: EXTENDED_SYS_STATE landed_state.
"""

from __future__ import annotations

import numpy as np

from eigenquad_core import tlog_frames as tf
from eigenquad_core.flightlog import (
    BOGUS,
    G0,
    MOTORS_BY_TYPE,
    PWM_DEFAULT,
    FlightLog,
    LogError,
    boot_duration,
    euler_series,
    find_gaps,
    normalize_pwm,
    stack,
)

# MAV_TYPEs that are not the vehicle: ground stations, companions, gimbals, ADS-B, cameras, ...
NOT_VEHICLE = {6, 18, 26, 27, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45}
MAV_AUTOPILOT_INVALID = 8
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM_MODE_ENABLED = 1


def _ids(*names):
    return [getattr(tf.dialect, f"MAVLINK_MSG_ID_{n}") for n in names]


def _enum_name(enum: str, value: int, prefix: str) -> str:
    entry = tf.dialect.enums.get(enum, {}).get(int(value))
    return entry.name[len(prefix):].lower() if entry is not None else "unknown"


def read_tlog(path: str) -> FlightLog:
    """Read a tlog.

    Parameters
    ----------
    path : str
        The file.

    Returns
    -------
    FlightLog
        Unified series, counts, damage report; ``frames``/``frame_t``/``pace_t`` for streaming.

    Raises
    ------
    LogError
        No valid MAVLink frame in the file.
    """
    data = np.fromfile(path, dtype=np.uint8)
    frames = tf.frame_file(data)
    if len(frames.start) == 0:
        what = "no valid MAVLink frame"
        if frames.bad_packets:
            what += f" ({frames.bad_packets} packets fail CRC)"
        raise LogError(f"{path}: {what} in {len(data)} bytes: not a usable tlog")
    log = FlightLog(path, "tlog", frames=frames, messages=len(frames.start),
                    bad_packets=frames.bad_packets, bad_ids=dict(frames.bad_ids),
                    skipped_bytes=frames.skipped_bytes, duplicates=frames.duplicates)
    t_abs, log.backwards, bogus = _receive_time(frames.stamp_us)
    t = t_abs - t_abs[0]
    log.frame_t = t
    log.span_s = float(t[-1])
    _report_damage(log, frames, bogus)
    _vehicle(log, frames)
    mine = frames.sysid == log.sysid if log.sysid is not None else np.ones(len(t), bool)
    names, counts = unique_counts(frames.msgid[mine])
    log.counts = {_name(i): int(c) for i, c in zip(names.tolist(), counts.tolist())}
    reader = _Reader(frames, t, mine & (frames.compid == log.compid))
    _boot_clock(log, reader)
    log.series.update(_series(log, reader))
    _companion_series(log, _Reader(frames, t, mine & (frames.compid != log.compid)))
    log.gaps = find_gaps(t[mine], log.span_s)
    _pace(log, reader)
    return log


def unique_counts(values: np.ndarray):
    """Sorted distinct values of an integer array and how often each occurs.

    ``np.unique`` does the same but imports ``numpy.ma`` on first use (15 ms of a process
    whose whole job takes a few hundred).

    Parameters
    ----------
    values : numpy.ndarray
        1-D integer array.

    Returns
    -------
    distinct, counts : numpy.ndarray
        Sorted distinct values, and the number of each.
    """
    v = np.sort(values, kind="stable")
    if len(v) == 0:
        return v, np.zeros(0, dtype=np.int64)
    first = np.concatenate(([0], np.flatnonzero(v[1:] != v[:-1]) + 1))
    return v[first], np.diff(np.concatenate((first, [len(v)])))


def _name(msgid: int) -> str:
    cls = tf.message_class(msgid)
    return cls.msgname if cls is not None else f"ID_{msgid}"


def _receive_time(stamp_us: np.ndarray):
    """Receive times (s, sorted), records stamped before their predecessor, isolated bad stamps.

    A stamp far (> BOGUS s) from both neighbours that agree with each other is a bad stamp and
    takes its predecessor's time; then any step back is held at the time before (counted).
    """
    t = stamp_us.astype(np.float64) * 1e-6
    bogus = 0
    if len(t) >= 3:
        prev, nxt = t[:-2], t[2:]
        mid = t[1:-1]
        odd = (np.abs(mid - prev) > BOGUS) & (np.abs(mid - nxt) > BOGUS) & \
            (np.abs(nxt - prev) <= BOGUS)
        idx = np.flatnonzero(odd) + 1
        t[idx] = t[idx - 1]
        bogus = len(idx)
        if abs(t[0] - t[1]) > BOGUS and abs(t[1] - t[2]) <= BOGUS:  # the first record
            t[0], bogus = t[1], bogus + 1
        if abs(t[-1] - t[-2]) > BOGUS and abs(t[-2] - t[-3]) <= BOGUS:  # the last record
            t[-1], bogus = t[-2], bogus + 1
    back = int(np.count_nonzero(t[1:] < t[:-1]))
    return np.maximum.accumulate(t), back, bogus


def _report_damage(log: FlightLog, frames: tf.Frames, bogus: int) -> None:
    if frames.skipped_bytes:
        ids = ", ".join(f"id {k} x{v}" for k, v in sorted(frames.bad_ids.items()))
        log.damage.append(f"{frames.skipped_bytes} bytes skipped in {len(frames.skips)} spans"
                          + (f"; {frames.bad_packets} packets fail CRC ({ids})" if ids else ""))
    if frames.truncated:
        pos, mid, have, need = frames.truncated
        log.truncated = f"last frame cut off at byte {pos}: {_name(mid)}, {have} of {need} bytes"
        log.damage.append(log.truncated)
    if frames.duplicates:
        log.damage.append(f"{frames.duplicates} duplicated records dropped")
    if bogus:
        log.damage.append(f"{bogus} records with a bad timestamp (given their neighbours' time)")
    if log.backwards:
        log.damage.append(f"{log.backwards} records stamped before the record before them "
                          "(held at that time)")


class _Reader:
    """Decodes the vehicle's messages of one type on demand, times attached."""

    def __init__(self, frames: tf.Frames, t: np.ndarray, mine: np.ndarray):
        self.frames, self.t, self.mine = frames, t, mine
        self._cache = {}
        index = np.flatnonzero(mine)
        self._order = index[np.argsort(frames.msgid[index], kind="stable")]
        self._ids = frames.msgid[self._order]

    def present(self) -> list:
        """Message ids the vehicle component sent."""
        return unique_counts(self._ids)[0].tolist()

    def get(self, name: str):
        """Fields (dict of arrays, ``t`` and ``_index`` added) of message ``name``, or None."""
        if name in self._cache:
            return self._cache[name]
        msgid = getattr(tf.dialect, f"MAVLINK_MSG_ID_{name}")
        a, b = np.searchsorted(self._ids, [msgid, msgid + 1])
        index = self._order[a:b]  # file order: the sort was stable
        out = None
        if len(index):
            out = tf.decode(self.frames, index, msgid)
            out["t"], out["_index"] = self.t[index], index
        self._cache[name] = out
        return out


def _vehicle(log: FlightLog, frames: tf.Frames) -> None:
    """The vehicle: the (sysid, compid) sending most HEARTBEATs of a vehicle MAV_TYPE."""
    index = np.flatnonzero(frames.msgid == 0)
    log.compid = 1
    if len(index) == 0:
        log.damage.append("no HEARTBEAT: vehicle type unknown, every system counted")
        return
    hb = tf.decode(frames, index, 0)
    vehicle = ~np.isin(hb["type"], list(NOT_VEHICLE)) & (hb["autopilot"] != MAV_AUTOPILOT_INVALID)
    if not vehicle.any():
        log.damage.append("no HEARTBEAT from a vehicle (only ground stations or companions)")
        return
    key = frames.sysid[index].astype(np.int64) * 256 + frames.compid[index]
    keys, counts = unique_counts(key[vehicle])
    best = int(keys[np.argmax(counts)])
    log.sysid, log.compid = best // 256, best % 256
    pick = vehicle & (key == best)
    log.vehicle = _enum_name("MAV_TYPE", np.bincount(hb["type"][pick]).argmax(), "MAV_TYPE_")
    log.autopilot = _enum_name("MAV_AUTOPILOT", np.bincount(hb["autopilot"][pick]).argmax(),
                               "MAV_AUTOPILOT_")
    log._heartbeat = {k: v[pick] for k, v in hb.items()}
    log._heartbeat_index = index[pick]


def _boot_clock(log: FlightLog, reader: _Reader) -> None:
    """duration_s and clock resets from every time_boot_ms the vehicle sent (file order)."""
    parts_i, parts_b = [], []
    for msgid in reader.present():
        cls = tf.message_class(msgid)
        if cls is None or "time_boot_ms" not in cls.fieldnames:
            continue
        d = reader.get(cls.msgname)
        parts_i.append(d["_index"])
        parts_b.append(d["time_boot_ms"].astype(np.float64) * 1e-3)
    if not parts_i:
        log.duration_s = log.span_s
        log.damage.append("no time_boot_ms from the vehicle: duration from the receive clock")
        return
    order = np.argsort(np.concatenate(parts_i), kind="stable")
    index = np.concatenate(parts_i)[order]
    boot = np.concatenate(parts_b)[order]
    log.duration_s, log.clock_resets = boot_duration(reader.t[index], boot)
    log._boot = (index, boot)


def _series(log: FlightLog, r: _Reader) -> dict:
    s = {}
    aq, att = r.get("ATTITUDE_QUATERNION"), r.get("ATTITUDE")
    if aq is not None:
        s["attitude"] = {"t": aq["t"], "q": stack(aq["q1"], aq["q2"], aq["q3"], aq["q4"])}
        s["rates"] = {"t": aq["t"],
                      "omega": stack(aq["rollspeed"], aq["pitchspeed"], aq["yawspeed"])}
    elif att is not None:
        s["attitude"] = euler_series(att["t"], att["roll"], att["pitch"], att["yaw"])
        s["rates"] = {"t": att["t"],
                      "omega": stack(att["rollspeed"], att["pitchspeed"], att["yawspeed"])}
    lp, gp = r.get("LOCAL_POSITION_NED"), r.get("GLOBAL_POSITION_INT")
    if lp is not None:
        s["position"] = {"t": lp["t"], "pos": stack(lp["x"], lp["y"], lp["z"])}
        s["velocity"] = {"t": lp["t"], "vel": stack(lp["vx"], lp["vy"], lp["vz"])}
    elif gp is not None:
        from eigenquad_core.link import geodetic_to_ned_array

        ok = (gp["lat"] != 0) | (gp["lon"] != 0)
        if ok.any():
            lat, lon = gp["lat"][ok] * 1e-7, gp["lon"][ok] * 1e-7
            up = gp["relative_alt"][ok] * 1e-3
            n, e, d = geodetic_to_ned_array(lat, lon, up, lat[0], lon[0], 0.0)
            s["position"] = {"t": gp["t"][ok], "pos": stack(n, e, d)}
            s["velocity"] = {"t": gp["t"][ok],
                             "vel": stack(gp["vx"][ok], gp["vy"][ok], gp["vz"][ok]) * 1e-2}
    if "position" not in s and gp is not None:  # no fix (indoors): the barometric height still
        s["height"] = {"t": gp["t"], "up": gp["relative_alt"] * 1e-3}
    s.update(_setpoints(r))
    imu = _imu(r)
    if imu is not None:
        s["imu"] = imu
    motors = _motors(log, r)
    if motors is not None:
        s["motors"] = motors
    s.update(_heartbeat_series(log, r))
    ext = r.get("EXTENDED_SYS_STATE")
    if ext is not None and (ext["landed_state"] > 0).any():
        known = ext["landed_state"] > 0  # 0: MAV_LANDED_STATE_UNDEFINED
        s["landed"] = {"t": ext["t"][known], "landed": ext["landed_state"][known] == 1}
    return s


def _companion_series(log: FlightLog, r: _Reader) -> None:
    """What other components of the vehicle's system logged (a companion's estimate, set-points
    and motor commands: component 191 of ``eigenquad companion``), where the vehicle did not."""
    s = log.series
    aq, lp = r.get("ATTITUDE_QUATERNION"), r.get("LOCAL_POSITION_NED")
    if aq is not None:
        s["est_attitude"] = {"t": aq["t"], "q": stack(aq["q1"], aq["q2"], aq["q3"], aq["q4"])}
        s["est_rates"] = {"t": aq["t"],
                          "omega": stack(aq["rollspeed"], aq["pitchspeed"], aq["yawspeed"])}
    if lp is not None:
        s["est_position"] = {"t": lp["t"], "pos": stack(lp["x"], lp["y"], lp["z"])}
        s["est_velocity"] = {"t": lp["t"], "vel": stack(lp["vx"], lp["vy"], lp["vz"])}
    for k, v in _setpoints(r).items():
        s.setdefault(k, v)
    if "motors" not in s:
        motors = _motors(log, r)
        if motors is not None:
            s["motors"] = motors


def _setpoints(r: _Reader) -> dict:
    """ATTITUDE_TARGET and POSITION_TARGET_LOCAL_NED, where the vehicle sent them."""
    s = {}
    at = r.get("ATTITUDE_TARGET")
    if at is not None:
        from eigenquad_core.quaternion import normalize_array

        s["att_setpoint"] = {"t": at["t"], "q": normalize_array(at["q"].astype(float)),
                             "thrust": at["thrust"].astype(float)}
    pt = r.get("POSITION_TARGET_LOCAL_NED")
    if pt is not None:
        pos = stack(pt["x"], pt["y"], pt["z"])
        pos[(pt["type_mask"] & 0x7) != 0] = np.nan  # bits 0-2: position ignored
        yaw = pt["yaw"].astype(float)
        yaw[(pt["type_mask"] & 0x400) != 0] = np.nan  # bit 10: yaw ignored
        s["pos_setpoint"] = {"t": pt["t"], "pos": pos, "yaw": yaw}
    return s


def _imu(r: _Reader):
    hi, hs = r.get("HIGHRES_IMU"), r.get("HIL_SENSOR")
    if hs is not None and (hi is None or len(hs["t"]) > len(hi["t"])):
        hi = hs  # a simulator's sensors (same fields and units as HIGHRES_IMU)
    if hi is not None:
        return {"t": hi["t"], "gyro": stack(hi["xgyro"], hi["ygyro"], hi["zgyro"]),
                "accel": stack(hi["xacc"], hi["yacc"], hi["zacc"])}
    for name in ("SCALED_IMU", "RAW_IMU"):
        m = r.get(name)
        if m is not None:  # mrad/s and mG (ArduPilot's RAW_IMU carries the same units)
            return {"t": m["t"], "gyro": stack(m["xgyro"], m["ygyro"], m["zgyro"]) * 1e-3,
                    "accel": stack(m["xacc"], m["yacc"], m["zacc"]) * (G0 * 1e-3)}
    return None


def _params(r: _Reader) -> dict:
    pv = r.get("PARAM_VALUE")
    if pv is None:
        return {}
    names = [bytes(n).split(b"\0")[0].decode("ascii", "replace") for n in pv["param_id"]]
    return dict(zip(names, pv["param_value"].astype(float).tolist()))


def _motors(log: FlightLog, r: _Reader):
    k = MOTORS_BY_TYPE.get(log.vehicle, 4)
    hil = r.get("HIL_ACTUATOR_CONTROLS")
    if hil is not None:
        return {"t": hil["t"], "u": np.clip(hil["controls"][:, :k].astype(float), 0.0, 1.0)}
    so = r.get("SERVO_OUTPUT_RAW")
    if so is None:
        return None
    params = _params(r)
    lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
    if not (lo > 0 and hi > lo):  # ArduPilot's 0 means "the throttle channel's range"
        lo = params.get("RC3_MIN", PWM_DEFAULT[0]) if lo <= 0 else lo
        hi = params.get("RC3_MAX", PWM_DEFAULT[1]) if hi <= lo else hi
    if not hi > lo:
        lo, hi = PWM_DEFAULT
    log.pwm_range = (lo, hi)
    pwm = stack(*(so[f"servo{i + 1}_raw"] for i in range(k)))
    return {"t": so["t"], "u": normalize_pwm(pwm, lo, hi)}


def _heartbeat_series(log: FlightLog, r: _Reader) -> dict:
    hb = getattr(log, "_heartbeat", None)
    if hb is None:
        return {}
    t = r.t[log._heartbeat_index]
    armed = (hb["base_mode"] & ARMED) != 0
    return {"armed": {"t": t, "armed": armed},
            "mode": {"t": t, "mode": mode_names(log.autopilot, log.vehicle, hb["base_mode"],
                                                hb["custom_mode"])}}


def mode_names(autopilot: str, vehicle: str, base_mode, custom_mode) -> np.ndarray:
    """Flight-mode names from HEARTBEAT fields, as pymavlink names them.

    Parameters
    ----------
    autopilot : str
        ``"ardupilotmega"``, ``"px4"`` or another MAV_AUTOPILOT name.
    vehicle : str
        MAV_TYPE name (lower case), for ArduPilot's per-vehicle mode numbers.
    base_mode, custom_mode : numpy.ndarray
        The HEARTBEAT fields.

    Returns
    -------
    numpy.ndarray
        Mode name per heartbeat (str).
    """
    out = np.empty(len(custom_mode), dtype=object)
    key = (base_mode.astype(np.int64) << 32) | custom_mode.astype(np.int64)
    for k in unique_counts(key)[0].tolist():
        out[key == k] = _mode_name(autopilot, vehicle, k >> 32, k & 0xFFFFFFFF)
    return out.astype(str)


def _mode_name(autopilot: str, vehicle: str, base: int, custom: int) -> str:
    if autopilot == "px4":
        from pymavlink import mavutil  # 70 ms to import: only for PX4's split custom mode

        return mavutil.interpret_px4_mode(base, custom)
    if autopilot == "ardupilotmega":
        return ardupilot_mode_name(vehicle, custom)
    return f"mode {custom}"


# ArduPilot's mode numbers per vehicle: the dialect's enums, the table mavutil's mode mapping has
ARDUPILOT_MODE_ENUM = {"quadrotor": "COPTER_MODE", "hexarotor": "COPTER_MODE",
                       "octorotor": "COPTER_MODE", "tricopter": "COPTER_MODE",
                       "coaxial": "COPTER_MODE", "helicopter": "COPTER_MODE",
                       "fixed_wing": "PLANE_MODE", "ground_rover": "ROVER_MODE",
                       "surface_boat": "ROVER_MODE", "submarine": "SUB_MODE"}


def ardupilot_mode_name(vehicle: str, number: int) -> str:
    """ArduPilot's name of a flight-mode number (``"STABILIZE"``, ``"LOITER"``, ...).

    Parameters
    ----------
    vehicle : str
        MAV_TYPE name, lower case (copter modes for multirotors).
    number : int
        HEARTBEAT custom_mode, DataFlash MODE.ModeNum.

    Returns
    -------
    str
        The name, or ``"mode N"`` for a number the dialect does not list.
    """
    enum = ARDUPILOT_MODE_ENUM.get(vehicle, "COPTER_MODE")
    entry = tf.dialect.enums.get(enum, {}).get(int(number))
    if entry is None:
        return f"mode {number}"
    return entry.name[len(enum) + 1:]


def _pace(log: FlightLog, r: _Reader) -> None:
    """Each frame's time on the pacing clock: receive time, or the vehicle's boot clock when the
    receive clock had bad or backward stamps (boot clock carried across its resets)."""
    log.pace_t, log.pace_clock = log.frame_t, "receive time"
    boot = getattr(log, "_boot", None)
    if boot is None or not (log.backwards or any("bad timestamp" in d for d in log.damage)):
        return
    index, b = boot
    # unwrap resets: each segment continues where the one before ended
    jump = np.concatenate(([0.0], np.diff(b)))
    jump = np.where(jump < -1.0, 0.0, jump)
    clock = np.maximum.accumulate(np.cumsum(np.maximum(jump, 0.0)))
    at = np.searchsorted(index, np.arange(len(log.frame_t)), side="right") - 1
    pace = np.where(at >= 0, clock[np.maximum(at, 0)], 0.0)
    log.pace_t, log.pace_clock = pace, "vehicle boot clock"
