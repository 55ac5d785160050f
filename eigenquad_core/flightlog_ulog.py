"""PX4 ULog (.ulg) into a :class:`~eigenquad_core.flightlog.FlightLog`, through pyulog.

pyulog already gives dicts of numpy arrays per topic; here the topics are mapped once to the
unified series: vehicle_attitude q (scalar first, body FRD to NED: PX4's convention is ours) ->
attitude; vehicle_angular_velocity xyz -> rates; vehicle_local_position x..z, vx..vz -> position,
velocity; sensor_combined -> imu; actuator_motors control (0..1) where present, else
actuator_outputs (µs, PWM_MAIN_MINn/MAXn) -> motors; vehicle_status arming_state/nav_state ->
armed, mode; vehicle_land_detected landed -> landed.  Time: each topic's ``timestamp`` (µs on
the vehicle's boot clock) from the log's start.
"""

from __future__ import annotations

import numpy as np

from eigenquad_core.flightlog import (
    MOTORS_BY_TYPE,
    PWM_DEFAULT,
    FlightLog,
    LogError,
    boot_duration,
    find_gaps,
    normalize_pwm,
    stack,
)
from eigenquad_core.quaternion import normalize_array

ARMING_STATE_ARMED = 2  # vehicle_status.arming_state
# vehicle_status.nav_state (PX4 msg/VehicleStatus.msg NAVIGATION_STATE_*)
NAV_STATE = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER",
             5: "AUTO_RTL", 6: "POSITION_SLOW", 7: "FREE5", 8: "FREE4", 9: "FREE3", 10: "ACRO",
             11: "FREE2", 12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD", 15: "STAB",
             16: "FREE1", 17: "AUTO_TAKEOFF", 18: "AUTO_LAND", 19: "AUTO_FOLLOW_TARGET",
             20: "AUTO_PRECLAND", 21: "ORBIT", 22: "AUTO_VTOL_TAKEOFF"}


def read_ulog(path: str) -> FlightLog:
    """Read a PX4 ULog.

    Parameters
    ----------
    path : str
        The .ulg file.

    Returns
    -------
    FlightLog
        Unified series on the vehicle clock.

    Raises
    ------
    LogError
        pyulog cannot read the file, or it has no data.
    """
    from pyulog import ULog

    try:
        ulog = ULog(path)
    except Exception as exc:  # pyulog raises plain Exceptions on bad headers
        raise LogError(f"{path}: not a readable ULog ({exc})") from None
    if not ulog.data_list:
        raise LogError(f"{path}: ULog without any logged topic")
    log = FlightLog(path, "ulog", autopilot="px4")
    t0 = ulog.start_timestamp
    topics = {}
    for d in ulog.data_list:
        name = d.name if d.multi_id == 0 else f"{d.name}_{d.multi_id}"
        topics[name] = d.data
    log.counts = {n: len(v["timestamp"]) for n, v in sorted(topics.items())}
    log.messages = sum(log.counts.values())
    stamps = np.sort(np.concatenate([v["timestamp"] for v in topics.values()])).astype(float)
    stamps = stamps[stamps >= t0]  # a topic stamped 0 (never set) is not a sample in time
    log.span_s = float((max(ulog.last_timestamp, stamps[-1] if len(stamps) else t0) - t0) * 1e-6)
    _clock(log, topics, t0)
    params = ulog.initial_parameters
    log.vehicle = _vehicle(topics, params)
    log.series = _series(log, topics, params, t0)
    log.gaps = find_gaps((stamps - t0) * 1e-6, log.span_s)
    if getattr(ulog, "file_corruption", False):
        log.damage.append("pyulog found corrupt data and skipped it")
    for drop in ulog.dropouts:
        log.damage.append(f"logger dropout of {drop.duration} ms at "
                          f"{(drop.timestamp - t0) * 1e-6:.1f} s")
    return log


def _clock(log, topics, t0):
    """duration_s from the boot clock; a topic whose timestamps step back is a reset."""
    resets = []
    for name, v in topics.items():
        ts = v["timestamp"].astype(np.float64) * 1e-6
        _, r = boot_duration(ts - t0 * 1e-6, ts)  # per topic: topics interleave in time
        for x in r:
            x["topic"] = name
        resets += r
    log.clock_resets = resets
    log.duration_s = log.span_s if not resets else log.span_s - sum(
        x["from_s"] - x["to_s"] for x in resets)


def _vehicle(topics, params) -> str:
    from pymavlink.dialects.v20 import minimal  # MAV_TYPE names; a full dialect costs 0.1 s

    status = topics.get("vehicle_status")
    mav_type = None
    if status is not None and "system_type" in status and len(status["system_type"]):
        mav_type = int(np.bincount(status["system_type"]).argmax())
    if mav_type is None and "MAV_TYPE" in params:
        mav_type = int(params["MAV_TYPE"])
    entry = minimal.enums["MAV_TYPE"].get(mav_type) if mav_type is not None else None
    return entry.name[len("MAV_TYPE_"):].lower() if entry is not None else "unknown"


def _cols(d, name, n):
    return stack(*(d[f"{name}[{i}]"] for i in range(n)))


def _series(log, topics, params, t0) -> dict:
    s = {}

    def t(d):
        return (d["timestamp"].astype(np.float64) - t0) * 1e-6
    if (d := topics.get("vehicle_attitude")) is not None:
        s["attitude"] = {"t": t(d), "q": normalize_array(_cols(d, "q", 4))}
    if (d := topics.get("vehicle_angular_velocity")) is not None:
        s["rates"] = {"t": t(d), "omega": _cols(d, "xyz", 3)}
    if (d := topics.get("vehicle_local_position")) is not None:
        s["position"] = {"t": t(d), "pos": stack(d["x"], d["y"], d["z"])}
        s["velocity"] = {"t": t(d), "vel": stack(d["vx"], d["vy"], d["vz"])}
    if (d := topics.get("sensor_combined")) is not None:
        s["imu"] = {"t": t(d), "gyro": _cols(d, "gyro_rad", 3),
                    "accel": _cols(d, "accelerometer_m_s2", 3)}
    k = MOTORS_BY_TYPE.get(log.vehicle, 4)
    if (d := topics.get("actuator_motors")) is not None:
        s["motors"] = {"t": t(d), "u": np.clip(np.nan_to_num(_cols(d, "control", k)), 0, 1)}
    elif (d := topics.get("actuator_outputs")) is not None:
        lo = [params.get(f"PWM_MAIN_MIN{i + 1}", params.get("PWM_MAIN_MIN", PWM_DEFAULT[0]))
              for i in range(k)]
        hi = [params.get(f"PWM_MAIN_MAX{i + 1}", params.get("PWM_MAIN_MAX", PWM_DEFAULT[1]))
              for i in range(k)]
        log.pwm_range = (lo, hi)
        s["motors"] = {"t": t(d), "u": normalize_pwm(_cols(d, "output", k), lo, hi)}
    if (d := topics.get("vehicle_attitude_setpoint")) is not None:
        # thrust_body z is negative up (FRD): the collective command 0..1 is its magnitude
        s["att_setpoint"] = {"t": t(d), "q": normalize_array(_cols(d, "q_d", 4)),
                             "thrust": -np.asarray(d["thrust_body[2]"], float)}
    if (d := topics.get("vehicle_local_position_setpoint")) is not None:
        s["pos_setpoint"] = {"t": t(d), "pos": stack(d["x"], d["y"], d["z"]),
                             "yaw": np.asarray(d["yaw"], float)}
    if (d := topics.get("vehicle_status")) is not None:
        s["armed"] = {"t": t(d), "armed": d["arming_state"] == ARMING_STATE_ARMED}
        s["mode"] = {"t": t(d), "mode": np.array([NAV_STATE.get(n, f"nav_state {n}")
                                                  for n in d["nav_state"].tolist()])}
    if (d := topics.get("vehicle_land_detected")) is not None:
        s["landed"] = {"t": t(d), "landed": d["landed"] != 0}
    return s
