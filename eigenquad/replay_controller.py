"""``eigenquad replay LOG --mode controller``: what the eigenaxis controller would have commanded.

The recorded state (the log's estimate where it has one, as a companion's ``est_*`` series: what
the controller saw; else the vehicle's attitude, rates, position and velocity) and the recorded
set-points (the position set-point where all three axes are commanded, else the attitude
set-point and its collective thrust, else holding the recorded attitude) are fed into
:class:`companion.controller.FlightController` for the chosen airframe, at the controller's own
rate (states interpolated between the log's samples, set-points held), over the span the motors
ran.  Beside what the autopilot commanded:

* motor commands 0..1, per motor: the log's outputs against ours at the log's output times;
* body moments (N m) about roll, pitch and yaw: ours as the allocation gave them (after its
  saturation), the autopilot's from its outputs through the airframe's motor model and
  allocation (rotor thrusts of the outputs at steady state, their moments).

Per axis and per motor: Pearson correlation and RMS difference.  The airframe's rotor order must be
the log's output order (PX4's and ArduPilot's quadrotor X: front right, back left, front left,
back right, as ``px4-fmuv6c-example`` and ``quad-x``).
"""

from __future__ import annotations

import math

import numpy as np

CONTROL_RATE = 250.0  # Hz, the controller's rate in the replay (the companion's default)
RUNNING = 0.05  # mean motor output above which the motors are taken as running
AXES = ("roll", "pitch", "yaw")


class ReplayError(ValueError):
    """The log lacks what the mode needs: one line naming the file and the series."""


def _state_series(log):
    """(attitude, rates, position, velocity) series: the estimate where the log has it."""
    s = log.series
    if "est_attitude" in s and "est_rates" in s:
        return (s["est_attitude"], s["est_rates"], s.get("est_position"), s.get("est_velocity"))
    return s.get("attitude"), s.get("rates"), s.get("position"), s.get("velocity")


def _interp(t, series, key):
    """Columns of ``series[key]`` linearly interpolated at times ``t`` (held at the ends)."""
    v = series[key]
    return np.column_stack([np.interp(t, series["t"], v[:, k]) for k in range(v.shape[1])])


def _interp_quaternion(t, series):
    """Unit quaternions at ``t``: component-wise interpolation of a sign-continuous series,
    normalized (nlerp: the log's samples are close together)."""
    q = np.array(series["q"], dtype=float)
    flip = np.cumsum(np.r_[0, (np.sum(q[1:] * q[:-1], axis=1) < 0)]) % 2 == 1
    q[flip] *= -1.0
    out = _interp(t, {"t": series["t"], "q": q}, "q")
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _held(t, series):
    """Index of the sample in force at each of ``t`` (the last at or before it; -1: none)."""
    return np.searchsorted(series["t"], t, side="right") - 1


def running_span(log) -> tuple[float, float]:
    """First and last time (s) the recorded motors ran (mean output above :data:`RUNNING`).

    Parameters
    ----------
    log : eigenquad_core.flightlog.FlightLog
        The log (a ``motors`` series needed).

    Returns
    -------
    tuple of float
        Start and end, s on the log's time axis.
    """
    m = log.series["motors"]
    on = np.flatnonzero(m["u"].mean(axis=1) > RUNNING)
    if len(on) < 2:
        raise ReplayError(f"{log.path}: the motors never ran (outputs at or below {RUNNING}): "
                          "nothing to compare")
    return float(m["t"][on[0]]), float(m["t"][on[-1]])


def replay_controller(log, airframe, start=None, end=None, rate: float = CONTROL_RATE) -> dict:
    """Run the controller over a log and compare it with the autopilot.

    Parameters
    ----------
    log : eigenquad_core.flightlog.FlightLog
        The log: ``attitude``/``rates`` (or the estimate's) and ``motors`` needed.
    airframe : mixer.airframe.Airframe
        The airframe the controller is designed for.
    start, end : float or None
        Window, s on the log's time axis (None: where the motors ran).
    rate : float
        Controller rate, Hz.

    Returns
    -------
    dict
        ``metrics`` (JSON-ready: ``motors`` and ``moments``, each a list of {name,
        correlation, rms_difference}, their means, ``span_s``, ``ticks``, ``state``,
        ``setpoints``) and ``series`` (arrays for the plot: ``t``, ``ours``, ``theirs``,
        ``moment_t``, ``our_moment``, ``their_moment``).
    """
    from companion.controller import FlightController, Target
    from companion.estimator import Estimate

    att, rates, pos, vel = _state_series(log)
    missing = [n for n, v in (("attitude", att), ("rates", rates),
                              ("motors", log.series.get("motors"))) if v is None]
    if missing:
        raise ReplayError(f"{log.path}: no {', '.join(missing)} in the log: the controller mode "
                          "needs the recorded state and motor outputs")
    n = len(airframe.rotors)
    rec = log.series["motors"]
    if rec["u"].shape[1] < n:
        raise ReplayError(f"{log.path}: {rec['u'].shape[1]} motor outputs in the log, the "
                          f"airframe {airframe.name} has {n} rotors")
    t0, t1 = running_span(log)
    t0, t1 = max(t0, start if start is not None else -math.inf), min(
        t1, end if end is not None else math.inf)
    if t1 - t0 < 10.0 / rate:
        raise ReplayError(f"{log.path}: less than {10.0 / rate:g} s of running motors in the "
                          "window: nothing to compare")
    dt = 1.0 / rate
    grid = np.arange(t0, t1, dt)
    q = _interp_quaternion(grid, att)
    w = _interp(grid, rates, "omega")
    p = _interp(grid, pos, "pos") if pos is not None else np.zeros((len(grid), 3))
    v = _interp(grid, vel, "vel") if vel is not None else np.zeros((len(grid), 3))
    targets, kinds = _targets(log, grid, q, p if pos is not None else None, airframe, Target)
    fc = FlightController(airframe, dt)
    fc.reset(Estimate(grid[0], tuple(q[0]), tuple(w[0]), tuple(p[0]), tuple(v[0])))
    ours = np.empty((len(grid), n))
    moments = np.empty((len(grid), 3))
    for i, ti in enumerate(grid.tolist()):
        est = Estimate(ti, tuple(q[i].tolist()), tuple(w[i].tolist()), tuple(p[i].tolist()),
                       tuple(v[i].tolist()))
        ours[i] = np.clip(fc.update(est, targets[i]), 0.0, 1.0)
        moments[i] = fc.mixer.allocation.forward(fc.thrusts)[1:4]  # what the rotors give
    keep = (rec["t"] >= t0) & (rec["t"] <= grid[-1])
    rt, ru = rec["t"][keep], rec["u"][keep, :n]
    ours_at = np.column_stack([np.interp(rt, grid, ours[:, k]) for k in range(n)])
    their_moment = recorded_moments(ru, airframe)
    our_moment_at = np.column_stack([np.interp(rt, grid, moments[:, k]) for k in range(3)])
    motor_rows = [_compare(f"motor {k + 1}", ours_at[:, k], ru[:, k]) for k in range(n)]
    moment_rows = [_compare(a, our_moment_at[:, k], their_moment[:, k])
                   for k, a in enumerate(AXES)]
    metrics = {
        "airframe": airframe.name, "span_s": [round(t0, 3), round(float(grid[-1]), 3)],
        "ticks": len(grid), "rate_hz": rate, "compared_samples": int(len(rt)),
        "state": "estimate" if att is log.series.get("est_attitude") else "vehicle",
        "setpoints": kinds, "motors": motor_rows, "moments": moment_rows,
        "motor_correlation": _mean(r["correlation"] for r in motor_rows),
        "moment_correlation": _mean(r["correlation"] for r in moment_rows),
    }
    series = {"t": rt, "ours": ours_at, "theirs": ru, "our_moment": our_moment_at,
              "their_moment": their_moment}
    return {"metrics": metrics, "series": series}


def _targets(log, grid, q, position, airframe, target_cls):
    """One controller Target per grid time, and how many of each kind."""
    from eigenquad_core.quaternion import as_euler_array

    s = log.series
    full = sum(r.motor.max_thrust for r in airframe.rotors)
    yaw = as_euler_array(q)[:, 2]
    att_sp, pos_sp = s.get("att_setpoint"), s.get("pos_setpoint")
    ia = _held(grid, att_sp) if att_sp is not None else np.full(len(grid), -1)
    ip = _held(grid, pos_sp) if pos_sp is not None and position is not None else \
        np.full(len(grid), -1)
    if att_sp is not None:
        sp_yaw = as_euler_array(att_sp["q"])[:, 2]
    out, kinds = [], {"position": 0, "attitude": 0, "hold": 0}
    for i in range(len(grid)):
        if ip[i] >= 0 and np.all(np.isfinite(pos_sp["pos"][ip[i]])):
            heading = float(pos_sp["yaw"][ip[i]]) if "yaw" in pos_sp else math.nan
            if not math.isfinite(heading):
                heading = float(sp_yaw[ia[i]]) if ia[i] >= 0 else float(yaw[i])
            out.append(target_cls(position=tuple(pos_sp["pos"][ip[i]].tolist()), yaw=heading))
            kinds["position"] += 1
        elif ia[i] >= 0:
            thrust = float(att_sp["thrust"][ia[i]])
            out.append(target_cls(attitude=tuple(att_sp["q"][ia[i]].tolist()),
                                  thrust=thrust * full if math.isfinite(thrust) else None))
            kinds["attitude"] += 1
        else:
            out.append(target_cls(attitude=tuple(q[i].tolist())))
            kinds["hold"] += 1
    return out, kinds


def recorded_moments(u: np.ndarray, airframe) -> np.ndarray:
    """Body moments (N m, roll pitch yaw) of recorded motor outputs through the airframe's
    motor model (steady-state thrust of each output) and allocation.

    Parameters
    ----------
    u : ndarray, shape (N, n)
        Motor outputs 0..1.
    airframe : mixer.airframe.Airframe
        The airframe.

    Returns
    -------
    ndarray, shape (N, 3)
        Moments about body x, y, z.
    """
    from mixer.allocation import Mixer

    mixer = Mixer(airframe)
    thrusts = np.empty_like(u, dtype=float)
    for k, m in enumerate(mixer.motors):
        kt = airframe.rotors[k].motor.thrust_coefficient
        thrusts[:, k] = [kt * m.speed_for_command(min(max(c, 0.0), 1.0)) ** 2 for c in u[:, k]]
    return np.array([mixer.allocation.forward(row)[1:4] for row in thrusts.tolist()])


def _compare(name, ours, theirs) -> dict:
    """Pearson correlation (NaN when either is constant) and RMS difference."""
    ok = np.isfinite(ours) & np.isfinite(theirs)
    a, b = ours[ok], theirs[ok]
    corr = math.nan
    if len(a) > 2 and np.std(a) > 1e-12 and np.std(b) > 1e-12:
        corr = float(np.corrcoef(a, b)[0, 1])
    rms = float(np.sqrt(np.mean((a - b) ** 2))) if len(a) else math.nan
    return {"name": name, "correlation": corr, "rms_difference": rms}


def _mean(values) -> float:
    v = [x for x in values if math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def format_report(metrics: dict) -> str:
    """The comparison as lines for a terminal.

    Parameters
    ----------
    metrics : dict
        ``metrics`` of :func:`replay_controller`.

    Returns
    -------
    str
        A heading and a table: correlation and RMS difference per motor and axis.
    """
    m = metrics
    lines = [f"controller replay: airframe {m['airframe']}, {m['ticks']} ticks at "
             f"{m['rate_hz']:g} Hz over {m['span_s'][0]:.2f}-{m['span_s'][1]:.2f} s, state from "
             f"the {m['state']}, set-points {m['setpoints']}",
             f"{'':10s}  {'correlation':>11s}  {'rms diff':>10s}"]
    for r in m["motors"]:
        lines.append(f"{r['name']:10s}  {r['correlation']:11.3f}  {r['rms_difference']:10.4f}")
    for r in m["moments"]:
        lines.append(f"{r['name'] + ' N m':10s}  {r['correlation']:11.3f}  "
                     f"{r['rms_difference']:10.4f}")
    lines.append(f"mean correlation: motors {m['motor_correlation']:.3f}, moments "
                 f"{m['moment_correlation']:.3f}")
    return "\n".join(lines)


def plot_comparison(result: dict, path: str, title: str) -> None:
    """Ours against the autopilot's: motor commands and body moments against time (PNG).

    Parameters
    ----------
    result : dict
        What :func:`replay_controller` returned.
    path : str
        The PNG to write.
    title : str
        The figure's title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["series"]
    n = s["ours"].shape[1]
    fig, axes = plt.subplots(n + 3, 1, sharex=True, figsize=(10, 1.8 * (n + 3)))
    for k in range(n):
        axes[k].plot(s["t"], s["theirs"][:, k], lw=0.7, label="autopilot")
        axes[k].plot(s["t"], s["ours"][:, k], lw=0.7, label="eigenaxis")
        axes[k].set_ylabel(f"motor {k + 1}")
    for k, a in enumerate(AXES):
        ax = axes[n + k]
        ax.plot(s["t"], s["their_moment"][:, k], lw=0.7, label="autopilot")
        ax.plot(s["t"], s["our_moment"][:, k], lw=0.7, label="eigenaxis")
        ax.set_ylabel(f"{a} (N m)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(title)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=90)
    finally:
        plt.close(fig)
