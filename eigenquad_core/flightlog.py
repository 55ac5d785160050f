"""One reader for flight logs: MAVLink tlog, PX4 ULog and ArduPilot DataFlash into one time series.

Every reader returns a :class:`FlightLog` whose ``series`` hold the same quantities with the same
units and conventions whatever the file was (DESIGN.md), as dicts of numpy arrays (pyulog's style):

============  =====================================================================================
series        keys (N samples)
============  =====================================================================================
attitude      ``t`` (N,), ``q`` (N, 4): Hamilton quaternion, scalar first ``(w, x, y, z)``,
              rotating body FRD vectors into NED
rates         ``t``, ``omega`` (N, 3): body rates p, q, r, rad/s
position      ``t``, ``pos`` (N, 3): NED, m, from the log's local origin (or the first fix)
velocity      ``t``, ``vel`` (N, 3): NED, m/s
imu           ``t``, ``gyro`` (N, 3) rad/s and ``accel`` (N, 3) specific force m/s², body FRD
motors        ``t``, ``u`` (N, k): motor outputs normalized 0..1 (PWM mapped with the log's own
              MOT_PWM_MIN/MAX or PWM_MAIN_MINn/MAXn, 1000-2000 µs when it has none)
armed         ``t``, ``armed`` (N,) bool
mode          ``t``, ``mode`` (N,) str: the flight mode's name (ArduPilot copter mode names, PX4
              navigation states)
landed        ``t``, ``landed`` (N,) bool, where the log says (EXTENDED_SYS_STATE,
              vehicle_land_detected)
att_setpoint  ``t``, ``q`` (N, 4) the commanded attitude (same convention as ``attitude``),
              ``thrust`` (N,) collective 0..1 (NaN where the log has none)
pos_setpoint  ``t``, ``pos`` (N, 3): the commanded NED position, m (NaN axes not commanded),
              ``yaw`` (N,) the commanded heading, rad (NaN: none; tlog and ULog)
              (set-points and motors of a tlog: the vehicle's, else its system's other components)
est_attitude  a tlog's other components of the vehicle's system (a companion, component 191):
est_rates,    its estimate, same keys as ``attitude``, ``rates``, ``position``, ``velocity``
est_position,
est_velocity
height        ``t``, ``up`` (N,): height above home, m, only where a log has no position (a
              tlog without a fix: GLOBAL_POSITION_INT relative_alt), for in-air periods
============  =====================================================================================

Time ``t`` is in seconds from the start of the log on the log's own axis: the receive time of each
tlog record, the vehicle's clock for ULog and DataFlash.  Each series is in file order and sorted
(a tlog record stamped before the one before it is held at that time, and counted).
``duration_s`` comes from the vehicle's boot clock where the log has one: each boot-clock step back
of more than :data:`RESET_STEP` s is a clock reset, reported, and the spans either side are added.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from eigenquad_core.quaternion import from_euler_array, normalize_array

RESET_STEP = 1.0  # s: a boot clock stepping back further than this restarted (small steps back
# are messages of different types stamped at slightly different times)
GAP = 2.0  # s without a message from the vehicle reported as a gap
CLIMB = 0.5  # m above the altitude at arming taken as airborne (no landed flag in the log)
BOGUS = 10.0  # s: a tlog stamp this far from both neighbours (which agree) is a bad stamp
PWM_DEFAULT = (1000.0, 2000.0)  # µs: motor output range when the log has no parameters
G0 = 9.80665  # m/s^2 per g (MAVLink's mG)

MOTORS_BY_TYPE = {"quadrotor": 4, "hexarotor": 6, "octorotor": 8, "tricopter": 3,
                  "coaxial": 2, "helicopter": 1}


class LogError(ValueError):
    """A file that holds no usable log: one line naming the file and what is wrong."""


@dataclass
class FlightLog:
    """A flight log as one time series, with what the reader found wrong in it.

    Attributes
    ----------
    path : str
        The file.
    format : str
        ``"tlog"``, ``"ulog"`` or ``"dataflash"``.
    vehicle, autopilot : str
        MAV_TYPE and MAV_AUTOPILOT names in lower case (``"quadrotor"``, ``"ardupilotmega"``,
        ``"px4"``), ``"unknown"`` when the log does not say.
    series : dict
        Name -> dict of numpy arrays (see the module docstring).
    duration_s : float
        Seconds on the vehicle's boot clock (resets not folded in), else on the log's time axis.
    clock_resets : list of dict
        ``{"at_s", "from_s", "to_s"}``: log time of the step, boot clock before and after (s).
    counts : dict
        Message (topic) name -> number of messages of the vehicle's own system.
    messages : int
        Valid messages in the file (all systems).
    damage : list of str
        One line per kind of damage found (skipped bytes, bad packets, cut frame, bad stamps).
    """

    path: str
    format: str
    vehicle: str = "unknown"
    autopilot: str = "unknown"
    series: dict = field(default_factory=dict)
    duration_s: float = 0.0
    span_s: float = 0.0
    clock_resets: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    messages: int = 0
    bad_packets: int = 0
    bad_ids: dict = field(default_factory=dict)
    skipped_bytes: int = 0
    duplicates: int = 0
    backwards: int = 0
    truncated: str | None = None
    gaps: list = field(default_factory=list)
    damage: list = field(default_factory=list)
    in_air_source: str = ""
    sysid: int | None = None
    compid: int = 1
    pwm_range: tuple | None = None  # µs of motor output 0 and 1, where PWM was mapped
    frames: object = None  # tlog: eigenquad_core.tlog_frames.Frames, for stream
    frame_t: np.ndarray | None = None  # tlog: each frame's receive time, s from the start
    pace_t: np.ndarray | None = None  # tlog: each frame's time on the pacing clock, s
    pace_clock: str = ""

    @property
    def rates_hz(self) -> dict:
        """Mean rate (Hz) per message name of the vehicle's own system over the duration."""
        d = self.duration_s if self.duration_s > 0 else self.span_s
        return {k: (v / d if d > 0 else 0.0) for k, v in sorted(self.counts.items())}

    @property
    def modes(self) -> list:
        """Flight-mode periods ``[{"mode", "start_s", "end_s"}]`` on the log's time axis."""
        s = self.series.get("mode")
        if not s or len(s["t"]) == 0:
            return []
        return [{"mode": str(v), "start_s": a, "end_s": b}
                for v, a, b in _runs(s["t"], s["mode"], self.span_s)]

    @property
    def armed_periods(self) -> list:
        """Armed periods ``[{"start_s", "end_s"}]``."""
        s = self.series.get("armed")
        if not s or len(s["t"]) == 0:
            return []
        return [{"start_s": a, "end_s": b} for v, a, b in _runs(s["t"], s["armed"], self.span_s)
                if v]

    @property
    def in_air_periods(self) -> list:
        """In-air periods ``[{"start_s", "end_s"}]``: landed flags where logged, else armed and
        more than :data:`CLIMB` m above the altitude at arming (``in_air_source`` says which)."""
        s = self.series.get("landed")
        if s and len(s["t"]):
            self.in_air_source = "landed flag"
            return [{"start_s": a, "end_s": b} for v, a, b in _runs(s["t"], s["landed"],
                                                                   self.span_s) if not v]
        pos, h = self.series.get("position"), self.series.get("height")
        if pos and len(pos["t"]):
            t_all, up_all = pos["t"], -pos["pos"][:, 2]
        elif h and len(h["t"]):
            t_all, up_all = h["t"], h["up"]
        else:
            self.in_air_source = "none (no landed flag, no position)"
            return []
        self.in_air_source = "armed and climb"
        out = []
        for p in self.armed_periods:
            inside = (t_all >= p["start_s"]) & (t_all <= p["end_s"])
            if not inside.any():
                continue
            t, height = t_all[inside], up_all[inside] - up_all[inside][0]
            up = np.flatnonzero(height > CLIMB)
            if len(up):
                out.append({"start_s": float(t[up[0]]), "end_s": float(t[up[-1]])})
        return out


def _runs(t, values, t_end):
    """Runs of equal values of a step series: ``[(value, start, end)]``."""
    values = np.asarray(values)
    change = np.flatnonzero(values[1:] != values[:-1]) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(values)]))
    return [(values[a].item(), float(t[a]),
             float(t[b]) if b < len(values) else float(max(t_end, t[-1])))
            for a, b in zip(starts, ends)]


def boot_duration(t_log, boot_s):
    """Duration on a boot clock and its resets.

    Parameters
    ----------
    t_log : numpy.ndarray
        Log time of each boot-clock reading (s), file order.
    boot_s : numpy.ndarray
        The vehicle's boot clock at each reading (s), file order.

    Returns
    -------
    duration : float
        Sum over the segments between resets of (last - first reading), s.
    resets : list of dict
        ``{"at_s", "from_s", "to_s"}`` for every step back of more than :data:`RESET_STEP` s.
    """
    if len(boot_s) == 0:
        return 0.0, []
    back = np.flatnonzero(boot_s[1:] < boot_s[:-1] - RESET_STEP) + 1
    resets, duration, first = [], 0.0, 0
    for i in back.tolist():  # a handful: each step back of the clock, not each reading
        seg_max = float(boot_s[first:i].max())
        after = np.sort(boot_s[i:i + 5])  # the middle of the next readings (np.median would
        if after[len(after) // 2] >= seg_max - RESET_STEP:  # import numpy.ma: 15 ms a process
            continue  # one odd reading, not a restarted clock
        duration += seg_max - float(boot_s[first:i].min())
        resets.append({"at_s": float(t_log[i]), "from_s": seg_max, "to_s": float(boot_s[i])})
        first = i
    duration += float(boot_s[first:].max() - boot_s[first:].min())
    return duration, resets


def find_gaps(t, span):
    """Periods longer than :data:`GAP` s with no sample: ``[{"start_s", "length_s"}]``.

    Parameters
    ----------
    t : numpy.ndarray
        Sorted sample times, s.
    span : float
        The log's length, s (a silent end counts as a gap too).

    Returns
    -------
    list of dict
        One entry per gap.
    """
    if len(t) == 0:
        return []
    edges = np.concatenate(([0.0], t, [span]))
    d = np.diff(edges)
    return [{"start_s": float(edges[i]), "length_s": float(d[i])}
            for i in np.flatnonzero(d > GAP).tolist()]


def normalize_pwm(pwm, lo, hi):
    """PWM (µs) to 0..1 between ``lo`` and ``hi`` (per channel), clipped; 0 for no pulse.

    Parameters
    ----------
    pwm : numpy.ndarray
        ``(N, k)`` pulse widths, µs.
    lo, hi : array_like
        ``(k,)`` or scalar: the pulse widths of 0 and of 1, µs.

    Returns
    -------
    numpy.ndarray
        ``(N, k)`` float64 in 0..1.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    u = (np.asarray(pwm, float) - lo) / np.maximum(hi - lo, 1.0)
    return np.clip(np.nan_to_num(u, nan=0.0), 0.0, 1.0)


def sniff(path: str) -> str:
    """The format of a log file from its first bytes: ``"ulog"``, ``"dataflash"`` or ``"tlog"``.

    Parameters
    ----------
    path : str
        The file.

    Returns
    -------
    str
        The format.

    Raises
    ------
    LogError
        The file is missing, empty, or of no format read here.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise LogError(f"{path}: {exc.strerror or exc}") from None
    if not head:
        raise LogError(f"{path}: empty file")
    if head.startswith(b"ULog\x01\x12\x35"):
        return "ulog"
    if head[:3] == b"\xa3\x95\x80":  # DataFlash: a FMT message (id 128) first
        return "dataflash"
    if len(head) > 9 and head[8] in (0xFE, 0xFD):
        return "tlog"
    name = os.path.basename(path).lower()
    if name.endswith(".tlog"):
        return "tlog"  # a damaged start: the tlog reader finds what frames there are
    raise LogError(f"{path}: not a tlog, ULog or DataFlash log (first bytes {head[:8].hex()})")


def read_log(path: str) -> FlightLog:
    """Read any supported log into a :class:`FlightLog`.

    Parameters
    ----------
    path : str
        A .tlog, .ulg or .bin file (recognized by content).

    Returns
    -------
    FlightLog
        The unified time series and what the reader found.

    Raises
    ------
    LogError
        Nothing usable in the file; one line naming it and why.
    """
    kind = sniff(path)
    if kind == "ulog":
        from eigenquad_core.flightlog_ulog import read_ulog

        return read_ulog(path)
    if kind == "dataflash":
        from eigenquad_core.flightlog_dataflash import read_dataflash

        return read_dataflash(path)
    from eigenquad_core.flightlog_tlog import read_tlog

    return read_tlog(path)


def euler_series(t, roll, pitch, yaw):
    """An ``attitude`` series from ZYX Euler angles in rad.

    Parameters
    ----------
    t : numpy.ndarray
        Times, s.
    roll, pitch, yaw : numpy.ndarray
        Angles, rad.

    Returns
    -------
    dict
        ``{"t", "q"}`` with unit quaternions (N, 4), scalar first.
    """
    return {"t": t, "q": normalize_array(from_euler_array(roll, pitch, yaw))}


def stack(*columns):
    """Columns (each (N,)) as one float64 (N, k) array.

    Parameters
    ----------
    *columns : numpy.ndarray
        Equal-length arrays.

    Returns
    -------
    numpy.ndarray
        ``(N, k)`` float64.
    """
    return np.stack([np.asarray(c, float) for c in columns], axis=-1)
