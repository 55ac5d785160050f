"""ArduPilot DataFlash logs (.bin) into a :class:`~eigenquad_core.flightlog.FlightLog`.

pymavlink's DFReader indexes the file (its FMT definitions and the offset of every message per
type); the messages used here are then decoded in bulk with numpy dtypes built from DFReader's
own struct formats and multipliers, not one Python object per message.  Sources, converted once:
ATT (Roll/Pitch/Yaw, deg) -> attitude; RATE (R/P/Y, deg/s) -> rates; IMU (rad/s, m/s², first
instance) -> imu; NKF1/XKF1 (PN..PD, VN..VD, core 0) -> position, velocity; RCOU (µs,
MOT_PWM_MIN/MAX from PARM) -> motors; MODE -> mode; ARM, else EV 10/11 -> armed.
Time: TimeUS, the vehicle clock.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys

import numpy as np

from eigenquad_core.flightlog import (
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

_NP = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1",
       "b": "i1", "f": "<f4", "d": "<f8"}
# ArduPilot FRAME_CLASS -> MAV_TYPE name (AP_Motors frame classes)
FRAME_CLASS = {1: "quadrotor", 2: "hexarotor", 3: "octorotor", 4: "octorotor", 5: "hexarotor",
               7: "tricopter", 11: "hexarotor", 12: "octorotor", 13: "quadrotor", 14: "quadrotor"}
EV_ARMED, EV_DISARMED = 10, 11


class _Table:
    """Bulk decoder of one DataFlash message type."""

    def __init__(self, reader, data: np.ndarray, name: str):
        self.fmt = reader.formats[reader.name_to_id[name]]
        offsets = np.asarray(reader.offsets[reader.name_to_id[name]], dtype=np.int64)
        whole = offsets + self.fmt.len <= len(data)
        self.offsets, self.cut = offsets[whole], offsets[~whole]  # cut: runs past the file end
        self.data = data

    def decode(self) -> dict:
        fmt = self.fmt
        codes = re.findall(r"(\d*)([a-zA-Z])", fmt.msg_struct.lstrip("<"))
        fields = []
        for col, (count, code) in zip(fmt.columns, codes):
            count = int(count) if count else 1
            if code == "s":
                fields.append((col, f"S{count}"))
            else:
                fields.append((col, _NP[code]) if count == 1 else (col, _NP[code], (count,)))
        dt = np.dtype(fields)
        offs = self.offsets[self.offsets + 3 + dt.itemsize <= len(self.data)]
        rows = self.data[(offs + 3)[:, None] + np.arange(dt.itemsize)[None, :]]
        rec = np.ascontiguousarray(rows).view(dt).ravel()
        out = {}
        for col, mult in zip(fmt.columns, fmt.msg_mults):
            v = rec[col]
            out[col] = v * mult if mult is not None and v.dtype.kind != "S" else v
        out["_offset"] = offs
        return out


@contextlib.contextmanager
def _quiet_stdout():
    """Silence file descriptors 1 and 2: DFReader's compiled indexer prints a line per byte it
    cannot place there, below Python."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def read_dataflash(path: str) -> FlightLog:
    """Read an ArduPilot DataFlash log.

    Parameters
    ----------
    path : str
        The .bin file.

    Returns
    -------
    FlightLog
        Unified series on the TimeUS clock.

    Raises
    ------
    LogError
        DFReader cannot index the file, or it holds no timed message.
    """
    from pymavlink import DFReader

    try:
        # DFReader prints a line per byte it cannot place ("bad header"); the bytes are counted
        # below and reported once instead
        with _quiet_stdout():
            reader = DFReader.DFReader_binary(path, zero_time_base=False)
    except Exception as exc:  # DFReader raises bare Exceptions on damaged formats
        raise LogError(f"{path}: not a readable DataFlash log ({exc})") from None
    data = np.frombuffer(reader.data_map, dtype=np.uint8)
    log = FlightLog(path, "dataflash", autopilot="ardupilotmega")
    tables = {n: _Table(reader, data, n) for n in reader.name_to_id
              if reader.counts[reader.name_to_id[n]] > 0}
    log.counts = {n: len(t.offsets) for n, t in sorted(tables.items()) if n not in ("FMT", "FMTU")}
    log.messages = sum(log.counts.values())
    for name, table in tables.items():
        if len(table.cut):
            log.truncated = (f"last message cut off at byte {int(table.cut[0])}: {name}, "
                             f"{len(data) - int(table.cut[0])} of {table.fmt.len} bytes")
            log.damage.append(log.truncated)
    # DFReader steps over bytes that are no message: what no whole message covers was skipped
    covered = sum(len(t.offsets) * t.fmt.len for t in tables.values())
    cut = sum(len(data) - int(t.cut[0]) for t in tables.values() if len(t.cut))
    log.skipped_bytes = max(len(data) - covered - cut, 0)
    if log.skipped_bytes:
        log.damage.append(f"{log.skipped_bytes} bytes skipped (no DataFlash message there)")
    offs, boot = _all_times(tables, data)
    if len(boot) == 0:
        raise LogError(f"{path}: no timed message (TimeUS) in the DataFlash log")
    t0 = float(boot.min())
    log.span_s = float(boot.max() - t0)
    log.duration_s, log.clock_resets = boot_duration(boot - t0, boot)
    get = _getter(tables)
    params = _params(get("PARM"))
    log.vehicle = FRAME_CLASS.get(int(params.get("FRAME_CLASS", 0)), _vehicle_from_text(get))
    log.series = _series(log, get, params, t0)
    log.gaps = find_gaps(np.sort(boot - t0), log.span_s)
    log.dataflash_reader = reader
    return log


def _getter(tables):
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = tables[name].decode() if name in tables else None
        return cache[name]
    return get


def _all_times(tables, data):
    """TimeUS (s) of every message whose first column is a uint64 TimeUS, in file order."""
    offs, times = [], []
    for t in tables.values():
        if t.fmt.columns[:1] == ["TimeUS"] and t.fmt.msg_struct.lstrip("<")[:1] == "Q":
            o = t.offsets[t.offsets + 11 <= len(data)]
            raw = data[(o + 3)[:, None] + np.arange(8)[None, :]]
            offs.append(o)
            times.append(np.ascontiguousarray(raw).view("<u8").ravel() * 1e-6)
    if not offs:
        return np.zeros(0), np.zeros(0)
    o = np.concatenate(offs)
    order = np.argsort(o, kind="stable")
    return o[order], np.concatenate(times)[order]


def _params(parm) -> dict:
    if parm is None:
        return {}
    names = [bytes(n).split(b"\0")[0].decode("ascii", "replace") for n in parm["Name"]]
    return dict(zip(names, parm["Value"].astype(float).tolist()))


def _vehicle_from_text(get) -> str:
    msg = get("MSG")
    if msg is None:
        return "unknown"
    for text in msg["Message"]:
        m = re.search(rb"Frame: (\w+)", bytes(text))
        if m:
            return {b"QUAD": "quadrotor", b"HEXA": "hexarotor", b"OCTA": "octorotor",
                    b"TRI": "tricopter", b"Y6": "hexarotor"}.get(m.group(1), "unknown")
    return "unknown"


def _first_instance(m, column):
    """Rows of the first instance (column ``column`` equal to its first value), or all rows."""
    if m is None or column not in m:
        return m
    keep = m[column] == m[column][0]
    return {k: v[keep] for k, v in m.items()}


def _series(log, get, params, t0) -> dict:
    s = {}

    def t(m):
        return m["TimeUS"].astype(np.float64) * 1e-6 - t0
    att = get("ATT")
    if att is not None:
        s["attitude"] = euler_series(t(att), np.radians(att["Roll"]), np.radians(att["Pitch"]),
                                     np.radians(att["Yaw"]))
    if att is not None:  # ArduPilot logs its attitude target beside the attitude
        sp = euler_series(t(att), np.radians(att["DesRoll"]), np.radians(att["DesPitch"]),
                          np.radians(att["DesYaw"]))
        sp["thrust"] = np.full(len(sp["t"]), np.nan)
        s["att_setpoint"] = sp
    rate = get("RATE")
    if rate is not None:
        s["rates"] = {"t": t(rate), "omega": np.radians(stack(rate["R"], rate["P"], rate["Y"]))}
    imu = _first_instance(get("IMU"), "I")
    if imu is not None:
        s["imu"] = {"t": t(imu), "gyro": stack(imu["GyrX"], imu["GyrY"], imu["GyrZ"]),
                    "accel": stack(imu["AccX"], imu["AccY"], imu["AccZ"])}
    for name in ("XKF1", "NKF1"):
        kf = _first_instance(get(name), "C")
        if kf is not None and len(kf["TimeUS"]):
            s["position"] = {"t": t(kf), "pos": stack(kf["PN"], kf["PE"], kf["PD"])}
            s["velocity"] = {"t": t(kf), "vel": stack(kf["VN"], kf["VE"], kf["VD"])}
            break
    rcou = get("RCOU")
    if rcou is not None:
        k = MOTORS_BY_TYPE.get(log.vehicle, 4)
        lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
        if not (lo > 0 and hi > lo):
            lo, hi = PWM_DEFAULT
        log.pwm_range = (lo, hi)
        s["motors"] = {"t": t(rcou),
                       "u": normalize_pwm(stack(*(rcou[f"C{i + 1}"] for i in range(k))), lo, hi)}
    mode = get("MODE")
    if mode is not None:
        from eigenquad_core.flightlog_tlog import ardupilot_mode_name

        s["mode"] = {"t": t(mode), "mode": np.array(
            [ardupilot_mode_name(log.vehicle, n) for n in mode["ModeNum"].tolist()])}
    arm, ev = get("ARM"), get("EV")
    if arm is not None:
        s["armed"] = {"t": t(arm), "armed": arm["ArmState"] != 0}
    elif ev is not None:
        pick = np.isin(ev["Id"], (EV_ARMED, EV_DISARMED))
        s["armed"] = {"t": np.concatenate(([0.0], t(ev)[pick])),
                      "armed": np.concatenate(([False], ev["Id"][pick] == EV_ARMED))}
    return s
