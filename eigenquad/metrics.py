"""Figures of merit of a recorded flight, as a pilot would read them.

All figures refer to the scenario's *last* set-point change (t = 0 with only one set-point):

- ``settle_time``, s: from the change until the position stays within 5 cm of the set-point
  (attitude set-points: the attitude within 2°).
- ``heading_settle``, s: until the heading stays within 2° of the set-point's yaw.
- ``overshoot``, %: of a position step, travelled beyond the set-point along the step.
- ``altitude_loss``, m: the largest descent below the starting height.
- ``level_time``, s: until the tilt stays within 5° of level (position set-points).
- ``path_ratio``: ∫|ω|dt until first within 2° of the target attitude, over the initial shortest
  angle (attitude set-points, and heading changes over 20°).
- ``position_rms``, m: RMS distance to the set-point over the whole flight.
- ``final_position_error``, m, and ``final_attitude_error``, deg: at the end.
"""

from __future__ import annotations

import math

import numpy as np

from eigenquad_core import quaternion

POSITION_BAND = 0.05  # m
ATTITUDE_BAND = math.radians(2.0)
LEVEL_BAND = math.radians(5.0)


def _stays_within(t: np.ndarray, err: np.ndarray, band: float, t0: float) -> float:
    """Time after t0 from which err stays below band (nan if it never settles)."""
    after = t >= t0
    outside = np.nonzero(after & (err > band))[0]
    if len(outside) == 0:
        return 0.0
    last = outside[-1]
    return float(t[last + 1] - t0) if last + 1 < len(t) else math.nan


# Array forms of angle_between and the tilt (yaw from quaternion.as_euler_array): a flight's
# figures are computed over all its rows at once, where the scalar functions would loop.


def _angles(attitude: np.ndarray, target) -> np.ndarray:
    w = np.abs(attitude @ np.asarray(target, dtype=float))
    return 2.0 * np.arccos(np.minimum(w, 1.0))


def _yaw(attitude: np.ndarray) -> np.ndarray:
    return quaternion.as_euler_array(attitude)[:, 2]


def _tilt(attitude: np.ndarray) -> np.ndarray:
    x, y = attitude[:, 1], attitude[:, 2]
    return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))


UPRIGHT_TILT = math.radians(30.0)  # upright: tilt at most this ...
UPRIGHT_STAY = math.radians(45.0)  # ... and never again above this
BACK_STAY = (1.0, math.radians(10.0))  # back: from then on within 1 m of the hold point, tilt 10°,
BACK_AT = (0.5, math.radians(5.0))  # and within 0.5 m and 5° at that moment


def upright_time(t: np.ndarray, tilt: np.ndarray) -> float:
    """First time (s) the tilt is ≤ 30° and never again above 45° (nan if never).

    Parameters
    ----------
    t : array (n,)
        Times, s.
    tilt : array (n,)
        Angle between body z and NED down, rad.
    """
    return _first_for_good(t, tilt <= UPRIGHT_TILT, tilt > UPRIGHT_STAY)


def back_time(t: np.ndarray, distance: np.ndarray, tilt: np.ndarray) -> float:
    """First time (s) from which the vehicle stays within 1 m of the hold point with tilt ≤ 10°,
    being within 0.5 m and 5° then (nan if never).

    Parameters
    ----------
    t : array (n,)
        Times, s.
    distance : array (n,)
        Distance to the hold point, m.
    tilt : array (n,)
        Tilt, rad.
    """
    at = (distance <= BACK_AT[0]) & (tilt <= BACK_AT[1])
    leaves = (distance > BACK_STAY[0]) | (tilt > BACK_STAY[1])
    return _first_for_good(t, at, leaves)


def _first_for_good(t: np.ndarray, arrived: np.ndarray, left: np.ndarray) -> float:
    """First time arrived holds after the last time left holds (nan if none)."""
    out = np.nonzero(left)[0]
    start = int(out[-1]) + 1 if len(out) else 0
    hits = np.nonzero(arrived[start:])[0]
    return float(t[start + int(hits[0])]) if len(hits) else math.nan


def tilt_angles(attitude: np.ndarray) -> np.ndarray:
    """Tilt (rad, angle between body z and NED down) of each row of an (n, 4) attitude array."""
    return _tilt(attitude)


def evaluate(flight) -> dict:
    """Figures of merit of a :class:`eigenquad.sim.Flight` (see the module docstring)."""
    sc, d = flight.scenario, flight.data
    t, pos, att, rates = d["time"], d["position"], d["attitude"], d["rates"]
    sps = sc.setpoints
    last = sps[-1]
    t0 = max(last.t, 0.0)
    i0 = int(np.searchsorted(t, t0))
    row = {"scenario": sc.name, "controller": flight.controller, "airframe": flight.airframe.name,
           "crashed": flight.crashed, "altitude_loss": max(0.0, float(pos[:, 2].max() - pos[0, 2]))}
    if last.attitude is not None:
        ang = _angles(att, last.attitude)
        row["settle_time"] = _stays_within(t, ang, ATTITUDE_BAND, t0)
        row["final_attitude_error"] = math.degrees(ang[-1])
        row["path_ratio"] = _path_ratio(t, rates, ang, i0)
        return row
    target = sc.positions_at(t)
    perr = np.linalg.norm(pos - target, axis=1)
    yaw_err = np.abs(np.remainder(_yaw(att) - last.yaw + math.pi, 2 * math.pi) - math.pi)
    row.update(settle_time=_stays_within(t, perr, POSITION_BAND, t0),
               heading_settle=_stays_within(t, yaw_err, ATTITUDE_BAND, t0),
               position_rms=float(np.sqrt(np.mean(perr**2))),
               final_position_error=float(perr[-1]), final_attitude_error=math.degrees(yaw_err[-1]),
               level_time=_stays_within(t, _tilt(att), LEVEL_BAND, 0.0))
    if len(sps) > 1 and sps[-2].position is not None:
        step = np.asarray(last.position) - np.asarray(sps[-2].position)
        size = float(np.linalg.norm(step))
        if size > 0.1:
            along = (pos[i0:] - np.asarray(last.position)) @ (step / size)
            row["overshoot"] = max(0.0, float(along.max())) / size * 100.0
        turn = abs(math.remainder(last.yaw - sps[-2].yaw, 2 * math.pi))
        if turn > math.radians(20.0) and size <= 0.1:
            row["path_ratio"] = _path_ratio(t, rates, yaw_err, i0)
    return row


def evaluate_log(log, scenario, airframe, controller: str = "eigenaxis") -> dict:
    """Figures of merit of a flight graded from its log alone: :func:`evaluate` on the vehicle's
    true state as the log holds it (an ``eigenquad fly --log`` tlog: the plant's
    ATTITUDE_QUATERNION and LOCAL_POSITION_NED, 50 Hz).

    Parameters
    ----------
    log : eigenquad_core.flightlog.FlightLog
        The log (``attitude``, ``rates`` and ``position`` series needed).
    scenario : eigenquad_core.scenario.Scenario
        The scenario flown (its set-points and times: the log's time axis starts with it).
    airframe : mixer.airframe.Airframe
        The airframe flown (its name goes into the row).
    controller : str
        The controller's name, for the row.

    Returns
    -------
    dict
        The row :func:`evaluate` gives (``crashed`` False: a log does not say).
    """
    from eigenquad.sim import Flight

    s = log.series
    missing = [k for k in ("attitude", "rates", "position") if k not in s]
    if missing:
        raise ValueError(f"{log.path}: no {', '.join(missing)} in the log: cannot grade the flight")
    t = s["attitude"]["t"]
    pos = s["position"]
    position = np.column_stack([np.interp(t, pos["t"], pos["pos"][:, k]) for k in range(3)])
    data = {"time": t, "attitude": s["attitude"]["q"], "rates": s["rates"]["omega"],
            "position": position}
    return evaluate(Flight(scenario, airframe, controller, data=data))


def _path_ratio(t, rates, angle_error, i0) -> float:
    """∫|ω|dt from i0 until the error first falls within 2°, over the error at i0."""
    within = np.nonzero(angle_error[i0:] <= ATTITUDE_BAND)[0]
    if len(within) == 0 or angle_error[i0] < 1e-6:
        return math.nan
    i1 = i0 + int(within[0])
    speed = np.linalg.norm(rates[i0:i1 + 1], axis=1)
    return float(np.trapezoid(speed, t[i0:i1 + 1]) / angle_error[i0])


COLUMNS = (("scenario", "scenario", "{}"), ("controller", "controller", "{}"),
           ("airframe", "airframe", "{}"), ("settle_time", "settle s", "{:.2f}"),
           ("heading_settle", "heading s", "{:.2f}"),
           ("overshoot", "overshoot %", "{:.1f}"), ("altitude_loss", "alt loss m", "{:.2f}"),
           ("level_time", "level s", "{:.2f}"), ("path_ratio", "path ratio", "{:.3f}"),
           ("position_rms", "pos rms m", "{:.3f}"),
           ("final_position_error", "final pos m", "{:.3f}"),
           ("final_attitude_error", "final att deg", "{:.2f}"), ("crashed", "crashed", "{}"))


def format_table(rows: list[dict]) -> str:
    """Rows of figures as an aligned text table ("-" where a figure does not apply)."""
    cols = [c for c in COLUMNS if any(c[0] in r for r in rows)]
    cells = [[h for _, h, _ in cols]]
    for r in rows:
        cells.append([fmt.format(r[k]) if k in r else "-" for k, _, fmt in cols])
    widths = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells)
