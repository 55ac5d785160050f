"""``eigenquad replay LOG --mode plant``: how well the airframe file explains the vehicle.

Along the span the motors ran, windows of ``--window`` s (default 1 s) are restarted one after the
other: each places :class:`sitl_plant.plant.Plant` (noise-free, no ground) in the vehicle's
recorded state at the window's start (attitude, body rates, position and velocity; the rotors at
the steady speed of the recorded outputs), drives it with the recorded motor outputs (each held
until the next) and compares its attitude and rates with the recorded ones at the log's attitude
samples.  Per window: the attitude error (deg, the angle between simulated and recorded) and the
rate error (deg/s, norm of the difference) at its end and the largest within it; over the windows
their median and worst.
"""

from __future__ import annotations

import math

import numpy as np

WINDOW = 1.0  # s, default window length
PLANT_RATE = 1000.0  # Hz, physics steps in the replay
WARMUP = 0.1  # s the rotors run on the recorded outputs before a window (motor lag: 10-50 ms)
FAR_BELOW = 1e9  # m NED z of the ground: no contact in a window


def replay_plant(log, airframe, start=None, end=None, window: float = WINDOW) -> dict:
    """Drive the plant with a log's motor outputs over restarted windows.

    Parameters
    ----------
    log : eigenquad_core.flightlog.FlightLog
        The log: ``attitude``, ``rates`` and ``motors`` needed (``position``/``velocity`` used
        where present).
    airframe : mixer.airframe.Airframe
        The airframe file under test.
    start, end : float or None
        Window of the log, s (None: where the motors ran).
    window : float
        Length of each restarted window, s.

    Returns
    -------
    dict
        ``metrics`` (JSON-ready: ``windows``, ``attitude_error_deg`` and ``rate_error_dps``, each
        {median, worst} of the windows' end errors, ``attitude_max_deg`` {median, worst} of the
        windows' largest errors) and ``series`` for the plot (``t``, ``sim_q``, ``rec_q``,
        ``attitude_error_deg``, ``rate_error_dps``, ``window_start``).
    """
    from eigenquad.replay_controller import ReplayError, _interp, running_span
    from sitl_plant.plant import Plant

    s = log.series
    missing = [n for n in ("attitude", "rates", "motors") if n not in s]
    if missing:
        raise ReplayError(f"{log.path}: no {', '.join(missing)} in the log: the plant mode needs "
                          "the recorded attitude, rates and motor outputs")
    n = len(airframe.rotors)
    rec = s["motors"]
    if rec["u"].shape[1] < n:
        raise ReplayError(f"{log.path}: {rec['u'].shape[1]} motor outputs in the log, the "
                          f"airframe {airframe.name} has {n} rotors")
    t0, t1 = running_span(log)
    t0 = max(t0, start if start is not None else -math.inf)
    t1 = min(t1, end if end is not None else math.inf)
    starts = np.arange(t0, t1 - window + 1e-9, window)
    if len(starts) == 0:
        raise ReplayError(f"{log.path}: less than one {window:g} s window of running motors")
    att, rates = s["attitude"], s["rates"]
    plant = Plant(airframe, rate=PLANT_RATE, noise=False, ground=FAR_BELOW)
    rows, out_t, out_sim, out_rec, out_ae, out_re = [], [], [], [], [], []
    for nominal in starts.tolist():
        j = int(np.searchsorted(att["t"], nominal))
        if j >= len(att["t"]):
            break
        w0 = float(att["t"][j])  # a window starts at an attitude sample: its state exactly
        pick = np.flatnonzero((att["t"] > w0) & (att["t"] <= w0 + window))
        if len(pick) == 0:
            continue
        _start(plant, s, rec, w0, n, _interp)
        errs_a, errs_r = [], []
        for i in pick.tolist():
            while w0 + plant.time - WARMUP < att["t"][i] - 0.5 * plant.dt:
                plant.set_commands(_held_row(rec, w0 + plant.time - WARMUP, n))
                plant.step()
            sim_q = plant.attitude
            ea = _angle(sim_q, att["q"][i])
            w_rec = _interp(np.array([att["t"][i]]), rates, "omega")[0]
            er = math.degrees(math.dist(plant.body_rates, w_rec))
            errs_a.append(ea)
            errs_r.append(er)
            out_t.append(att["t"][i])
            out_sim.append(sim_q)
            out_rec.append(att["q"][i])
            out_ae.append(ea)
            out_re.append(er)
        rows.append({"start_s": round(w0, 3), "attitude_error_deg": errs_a[-1],
                     "attitude_max_deg": max(errs_a), "rate_error_dps": errs_r[-1]})
    if not rows:
        raise ReplayError(f"{log.path}: no attitude samples in the windows")
    metrics = {"airframe": airframe.name, "window_s": window, "windows": len(rows),
               "span_s": [round(t0, 3), round(t1, 3)]}
    for key in ("attitude_error_deg", "attitude_max_deg", "rate_error_dps"):
        v = np.array([r[key] for r in rows])
        metrics[key] = {"median": float(np.median(v)), "worst": float(v.max()),
                        "worst_at_s": rows[int(v.argmax())]["start_s"]}
    series = {"t": np.array(out_t), "sim_q": np.array(out_sim), "rec_q": np.array(out_rec),
              "attitude_error_deg": np.array(out_ae), "rate_error_dps": np.array(out_re),
              "window_start": starts}
    return {"metrics": metrics, "series": series}


def _start(plant, s, rec, w0: float, n: int, interp) -> None:
    """Place the plant at the recorded state of time ``w0`` with its rotors spinning as the
    recorded outputs spun them: the rotors are run on those outputs for :data:`WARMUP` s first
    (from the steady speed of the first), then the body's state is set to the record's."""
    state = _state_at(s, w0 - WARMUP, interp)
    plant.reset(state["pos"], state["vel"], state["q"], state["omega"])
    u0 = _held_row(rec, w0 - WARMUP, n)
    plant.state[13:13 + n] = [m.speed_for_command(c) for m, c in zip(plant.dynamics.motors, u0)]
    while plant.time < WARMUP - 0.5 * plant.dt:
        plant.set_commands(_held_row(rec, w0 - WARMUP + plant.time, n))
        plant.step()
    state = _state_at(s, w0, interp)
    body = list(state["pos"]) + list(state["vel"]) + list(state["q"]) + list(state["omega"])
    plant.state[:13] = [float(x) for x in body]


def _state_at(s, t, interp) -> dict:
    """The recorded state at time ``t``: the attitude sample in force, interpolated rates,
    position and velocity (zeros where the log has none)."""
    att = s["attitude"]
    i = max(0, int(np.searchsorted(att["t"], t, side="right")) - 1)
    tt = np.array([t])
    out = {"q": tuple(att["q"][i].tolist()), "omega": tuple(interp(tt, s["rates"], "omega")[0])}
    out["pos"] = tuple(interp(tt, s["position"], "pos")[0]) if "position" in s else (0.0,) * 3
    out["vel"] = tuple(interp(tt, s["velocity"], "vel")[0]) if "velocity" in s else (0.0,) * 3
    return out


def _held_row(rec, t: float, n: int) -> list:
    """The recorded motor outputs in force at ``t`` (the last at or before it)."""
    i = max(0, int(np.searchsorted(rec["t"], t, side="right")) - 1)
    return rec["u"][i, :n].tolist()


def _angle(a, b) -> float:
    """Angle between two attitudes, deg."""
    from eigenquad_core.quaternion import angle_between

    return math.degrees(angle_between(tuple(a), tuple(float(x) for x in b)))


def format_report(metrics: dict) -> str:
    """The plant mode's figures as lines for a terminal.

    Parameters
    ----------
    metrics : dict
        ``metrics`` of :func:`replay_plant`.

    Returns
    -------
    str
        A heading and the median and worst errors over the windows.
    """
    m = metrics
    lines = [f"plant replay: airframe {m['airframe']}, {m['windows']} windows of "
             f"{m['window_s']:g} s over {m['span_s'][0]:.2f}-{m['span_s'][1]:.2f} s"]
    for key, what in (("attitude_error_deg", "attitude error at window end, deg"),
                      ("attitude_max_deg", "largest attitude error in a window, deg"),
                      ("rate_error_dps", "rate error at window end, deg/s")):
        v = m[key]
        lines.append(f"{what}: median {v['median']:.2f}, worst {v['worst']:.2f} "
                     f"(window at {v['worst_at_s']:.1f} s)")
    return "\n".join(lines)


def plot_drift(result: dict, path: str, title: str) -> None:
    """Attitude and rate errors of the simulated against the recorded flight (PNG).

    Parameters
    ----------
    result : dict
        What :func:`replay_plant` returned.
    path : str
        The PNG to write.
    title : str
        The figure's title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["series"]
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(10, 5))
    axes[0].plot(s["t"], s["attitude_error_deg"], ".", ms=2)
    axes[0].set_ylabel("attitude error (deg)")
    axes[1].plot(s["t"], s["rate_error_dps"], ".", ms=2)
    axes[1].set_ylabel("rate error (deg/s)")
    for ax in axes:
        for w in s["window_start"]:
            ax.axvline(w, color="0.85", lw=0.5)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=90)
    finally:
        plt.close(fig)
