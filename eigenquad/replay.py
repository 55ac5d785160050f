"""``eigenquad replay LOG``: inspect, plot, export and re-broadcast flight logs of any format.

The modes work on :class:`eigenquad_core.flightlog.FlightLog` alone (the unified series), so a mode
added later (``controller``, ``plant``) reads the same series whatever the file was.

* ``inspect`` (default): vehicle, autopilot, duration, armed / in-air periods, flight modes,
  rates, gaps, clock resets and damage; ``--json`` one object for scripts.
* ``stream --connect URL [--speed X]``: the log's own packets (tlog) sent onto a MAVLink link,
  paced by the log's clock (see :attr:`FlightLog.pace_t`).
* ``--plot FILE.png``, ``--export FILE.npz|FILE.csv [--from S] [--to S]``.

Exit status: 0 when something was read (damage is reported, one line each, on stderr), 2 when
nothing usable was found or a mode's messages are missing.  Never a traceback for bad input.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from eigenquad_core.config import UsageError
from eigenquad_core.flightlog import FlightLog, LogError, read_log

EXIT_NOTHING = 2
PLOT_SERIES = ("attitude", "rates", "position", "motors")


def run(args) -> int:
    """Run ``eigenquad replay`` for parsed arguments; the exit status.

    Parameters
    ----------
    args : argparse.Namespace
        ``log``, ``mode``, ``json``, ``plot``, ``export``, ``start``, ``end``, ``connect``,
        ``speed``.

    Returns
    -------
    int
        0 when something was replayed, 2 when nothing usable was found.
    """
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise UsageError(f"--to {args.end:g} must be after --from {args.start:g}")
    try:
        log = read_log(args.log)
    except LogError as exc:
        print(f"eigenquad replay: {exc}", file=sys.stderr)
        return EXIT_NOTHING
    for line in log.damage:
        print(f"eigenquad replay: {args.log}: {line}", file=sys.stderr)
    if log.sysid is None and log.format == "tlog" and not log.series:
        print(f"eigenquad replay: {args.log}: no messages from a vehicle (HEARTBEAT of a "
              "vehicle type): nothing to replay", file=sys.stderr)
        return EXIT_NOTHING
    status = 0
    if args.mode == "stream":
        status = stream(log, args)
    if args.mode in ("controller", "plant"):
        return model_mode(log, args)
    if args.plot:
        status = max(status, plot(log, args.plot, args.start, args.end))
    if args.export:
        status = max(status, export(log, args.export, args.start, args.end))
    if args.mode == "inspect":
        summary = inspect_summary(log)
        _print(json.dumps(summary) if args.json else format_summary(summary))
    return status


def model_mode(log: FlightLog, args) -> int:
    """``--mode controller`` (:mod:`eigenquad.replay_controller`: the eigenaxis controller over
    the log beside the autopilot) or ``--mode plant`` (:mod:`eigenquad.replay_plant`: the plant
    driven by the recorded motors against the record); ``--plot`` draws the comparison.

    Parameters
    ----------
    log : FlightLog
        The read log.
    args : argparse.Namespace
        ``mode``, ``airframe``, ``window``, ``start``, ``end``, ``json``, ``plot``.

    Returns
    -------
    int
        0, or 2 when the log lacks what the mode needs.
    """
    from eigenquad.replay_controller import ReplayError
    from mixer.airframe import load_airframe

    airframe = load_airframe(args.airframe)
    if args.mode == "controller":
        from eigenquad.replay_controller import format_report, replay_controller
        from eigenquad.replay_controller import plot_comparison as draw

        run_mode = lambda: replay_controller(log, airframe, args.start, args.end)  # noqa: E731
        title = f"{log.path}: eigenaxis ({airframe.name}) against the autopilot"
    else:
        from eigenquad.replay_plant import format_report, replay_plant
        from eigenquad.replay_plant import plot_drift as draw

        run_mode = lambda: replay_plant(log, airframe, args.start, args.end,  # noqa: E731
                                        getattr(args, "window", 1.0))
        title = f"{log.path}: plant ({airframe.name}) driven by the recorded motors"
    try:
        result = run_mode()
    except ReplayError as exc:
        print(f"eigenquad replay: {exc}", file=sys.stderr)
        return EXIT_NOTHING
    m = result["metrics"]
    _print(json.dumps(m) if args.json else format_report(m))
    if args.plot:
        try:
            draw(result, args.plot, title)
        except OSError as exc:
            raise UsageError(f"--plot {args.plot}: {exc.strerror or exc}") from None
    return 0


def _print(text: str) -> None:
    """Print to stdout; a reader that went away (``| head``) is not an error."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())


def inspect_summary(log: FlightLog) -> dict:
    """What ``inspect`` reports, as one JSON-ready dict.

    Parameters
    ----------
    log : FlightLog
        The read log.

    Returns
    -------
    dict
        ``format``, ``vehicle``, ``autopilot``, ``duration_s`` (vehicle clock), ``span_s`` (log
        time axis), ``messages``, ``bad_packets`` / ``bad_ids``, ``skipped_bytes``,
        ``clock_resets``, ``modes``, ``armed``, ``in_air``, ``rates_hz``, ``counts``, ``gaps``,
        ``damage``, ``series`` (samples per unified series).
    """
    in_air = log.in_air_periods
    return {
        "file": log.path, "format": log.format, "vehicle": log.vehicle,
        "autopilot": log.autopilot, "system_id": log.sysid,
        "duration_s": round(log.duration_s, 6), "span_s": round(log.span_s, 6),
        "messages": log.messages, "bad_packets": log.bad_packets,
        "bad_ids": {str(k): v for k, v in sorted(log.bad_ids.items())},
        "skipped_bytes": log.skipped_bytes, "truncated": log.truncated,
        "duplicates": log.duplicates, "backwards_stamps": log.backwards,
        "clock_resets": log.clock_resets, "modes": log.modes, "armed": log.armed_periods,
        "in_air": in_air, "in_air_source": log.in_air_source,
        "rates_hz": {k: round(v, 4) for k, v in log.rates_hz.items()}, "counts": log.counts,
        "gaps": log.gaps, "damage": log.damage,
        "series": {k: int(len(v["t"])) for k, v in log.series.items()},
        "pwm_range_us": log.pwm_range,
    }


def _periods(periods) -> str:
    return ", ".join(f"{p['start_s']:.1f}-{p['end_s']:.1f} s" for p in periods) or "none"


def format_summary(s: dict) -> str:
    """The inspect summary as lines for a terminal.

    Parameters
    ----------
    s : dict
        :func:`inspect_summary`'s result.

    Returns
    -------
    str
        Several lines, no trailing newline.
    """
    lines = [
        f"{s['file']}: {s['format']}, {s['vehicle']} ({s['autopilot']}), system {s['system_id']}",
        f"duration {s['duration_s']:.1f} s on the vehicle clock; log spans {s['span_s']:.1f} s",
        f"messages {s['messages']}; bad packets {s['bad_packets']}"
        + (f" (ids {', '.join(f'{k} x{v}' for k, v in s['bad_ids'].items())})"
           if s["bad_ids"] else "") + f"; skipped bytes {s['skipped_bytes']}",
        f"armed: {_periods(s['armed'])}",
        f"in air ({s['in_air_source']}): {_periods(s['in_air'])}",
        "modes: " + (", ".join(f"{m['mode']} {m['start_s']:.1f}-{m['end_s']:.1f} s"
                               for m in s["modes"]) or "none"),
        "clock resets: " + (", ".join(f"at {r['at_s']:.1f} s ({r['from_s']:.1f} -> "
                                      f"{r['to_s']:.1f} s)" for r in s["clock_resets"])
                            or "none"),
        "gaps > 2 s: " + (", ".join(f"{g['start_s']:.1f} s +{g['length_s']:.1f} s"
                                    for g in s["gaps"]) or "none"),
        "series: " + (", ".join(f"{k} {n}" for k, n in s["series"].items()) or "none"),
        "rates (Hz, vehicle's own messages):",
    ]
    lines += [f"  {name:32s} {rate:9.3f}  ({s['counts'][name]})"
              for name, rate in s["rates_hz"].items()]
    return "\n".join(lines)


def _window(t, start, end):
    keep = np.ones(len(t), dtype=bool)
    if start is not None:
        keep &= t >= start
    if end is not None:
        keep &= t <= end
    return keep


def windowed(log: FlightLog, start, end) -> dict:
    """The unified series cut to ``start <= t <= end`` (None: open).

    Parameters
    ----------
    log : FlightLog
        The read log.
    start, end : float or None
        Window on the log's time axis, s.

    Returns
    -------
    dict
        Series name -> dict of arrays, each cut.
    """
    out = {}
    for name, series in log.series.items():
        keep = _window(series["t"], start, end)
        out[name] = {k: v[keep] for k, v in series.items()}
    return out


def export(log: FlightLog, path: str, start, end) -> int:
    """Write the unified series to .npz (``<series>.<key>`` arrays) or .csv (one row a sample).

    Parameters
    ----------
    log : FlightLog
        The read log.
    path : str
        ``FILE.npz`` or ``FILE.csv``.
    start, end : float or None
        Window, s.

    Returns
    -------
    int
        0, or 2 when the window holds no sample.
    """
    series = windowed(log, start, end)
    if not any(len(s["t"]) for s in series.values()):
        print(f"eigenquad replay: {log.path}: no sample between --from and --to: nothing "
              "exported", file=sys.stderr)
        return EXIT_NOTHING
    try:
        if path.endswith(".npz"):
            arrays = {f"{n}.{k}": v for n, s in series.items() for k, v in s.items()}
            np.savez_compressed(path, **arrays)
        else:
            _write_csv(path, series)
    except OSError as exc:
        raise UsageError(f"--export {path}: {exc.strerror or exc}") from None
    return 0


CSV_COLUMNS = {"attitude": ("q", ("qw", "qx", "qy", "qz")),
               "rates": ("omega", ("p", "q", "r")),
               "position": ("pos", ("north", "east", "down")),
               "velocity": ("vel", ("vn", "ve", "vd")),
               "imu": ("gyro", ("gyro_x", "gyro_y", "gyro_z")),
               "armed": ("armed", ("armed",)), "mode": ("mode", ("mode",)),
               "landed": ("landed", ("landed",)), "height": ("up", ("up",)),
               "att_setpoint": ("q", ("sp_qw", "sp_qx", "sp_qy", "sp_qz")),
               "pos_setpoint": ("pos", ("sp_north", "sp_east", "sp_down"))}


def _write_csv(path: str, series: dict) -> None:
    """One row per sample: ``series,t`` then that series' columns (others empty)."""
    k = series["motors"]["u"].shape[1] if "motors" in series else 0
    columns = [c for _, cs in CSV_COLUMNS.values() for c in cs]
    columns[columns.index("gyro_z") + 1:columns.index("gyro_z") + 1] = ["acc_x", "acc_y", "acc_z"]
    columns.insert(columns.index("sp_qz") + 1, "sp_thrust")
    columns += [f"u{i + 1}" for i in range(k)]
    where = {c: i for i, c in enumerate(columns)}
    with open(path, "w") as fh:
        fh.write("series,t," + ",".join(columns) + "\n")
        for name, s in series.items():
            cols = _series_columns(name, s, k)
            for i in range(len(s["t"])):
                row = [""] * len(columns)
                for c, values in cols:
                    row[where[c]] = _fmt(values[i])
                fh.write(f"{name},{s['t'][i]:.6f}," + ",".join(row) + "\n")


def _series_columns(name, s, k):
    if name == "motors":
        return [(f"u{j + 1}", s["u"][:, j]) for j in range(k)]
    key, names = CSV_COLUMNS[name]
    v = s[key]
    cols = [(c, v[:, j] if v.ndim == 2 else v) for j, c in enumerate(names)]
    if name == "imu":
        cols += [(c, s["accel"][:, j]) for j, c in enumerate(("acc_x", "acc_y", "acc_z"))]
    if name == "att_setpoint":
        cols.append(("sp_thrust", s["thrust"]))
    return cols


def _fmt(v) -> str:
    if isinstance(v, np.bool_ | bool):
        return "1" if v else "0"
    if isinstance(v, float | np.floating):
        return f"{v:.7g}"
    return str(v)


def plot(log: FlightLog, path: str, start=None, end=None) -> int:
    """Draw attitude (deg), body rates (deg/s), NED position (m) and motors (0..1) against time.

    Parameters
    ----------
    log : FlightLog
        The read log.
    path : str
        The PNG to write.
    start, end : float or None
        Window, s.

    Returns
    -------
    int
        0, or 2 when the log has none of the four series.
    """
    series = windowed(log, start, end)
    have = [n for n in PLOT_SERIES if n in series and len(series[n]["t"])]
    if not have:
        print(f"eigenquad replay: {log.path}: no attitude, rates, position or motor outputs "
              "to plot", file=sys.stderr)
        return EXIT_NOTHING
    missing = [n for n in PLOT_SERIES if n not in have]
    if missing:
        print(f"eigenquad replay: {log.path}: no {', '.join(missing)} in the log: not plotted",
              file=sys.stderr)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from eigenquad_core.quaternion import as_euler_array

    fig, axes = plt.subplots(len(have), 1, sharex=True, figsize=(10, 2.4 * len(have)))
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, have):
        s = series[name]
        if name == "attitude":
            ax.plot(s["t"], np.degrees(as_euler_array(s["q"])), lw=0.8)
            ax.legend(["roll", "pitch", "yaw"], loc="upper right")
            ax.set_ylabel("attitude (deg)")
        elif name == "rates":
            ax.plot(s["t"], np.degrees(s["omega"]), lw=0.8)
            ax.legend(["p", "q", "r"], loc="upper right")
            ax.set_ylabel("body rates (deg/s)")
        elif name == "position":
            ax.plot(s["t"], s["pos"], lw=0.8)
            ax.legend(["north", "east", "down"], loc="upper right")
            ax.set_ylabel("position NED (m)")
        else:
            ax.plot(s["t"], s["u"], lw=0.6)
            ax.legend([f"motor {i + 1}" for i in range(s["u"].shape[1])], loc="upper right")
            ax.set_ylabel("motor output (0..1)")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    axes[0].set_title(f"{log.path}: {log.format}, {log.vehicle}")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=90)
    except OSError as exc:
        raise UsageError(f"--plot {path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    return 0


def stream(log: FlightLog, args) -> int:
    """Send the log's packets onto ``args.connect`` paced by the log's clock at ``args.speed``.

    Parameters
    ----------
    log : FlightLog
        A tlog (its frames are what is sent).
    args : argparse.Namespace
        ``connect``, ``speed``, ``start``, ``end``, ``json``.

    Returns
    -------
    int
        0 when packets were sent, 2 when the log has none to send.
    """
    if not args.connect:
        raise UsageError("stream needs --connect URL")
    if log.frames is not None:
        pace, packet = log.pace_t, log.frames.raw
    else:  # ULog / DataFlash: no packets in the file; send the unified series as MAVLink
        pace, packets = synthesize(log)
        if len(packets) == 0:
            print(f"eigenquad replay: {log.path}: nothing to stream (no attitude, position, "
                  "IMU or motor outputs)", file=sys.stderr)
            return EXIT_NOTHING
        packet = packets.__getitem__
        log.pace_clock = "vehicle clock"
    sel = np.flatnonzero(_window(pace, args.start, args.end))
    if len(sel) == 0:
        print(f"eigenquad replay: {log.path}: no packet between --from and --to",
              file=sys.stderr)
        return EXIT_NOTHING
    from eigenquad_core.transport import open_link

    link = open_link(args.connect, peers="heartbeat", blocking_send=True, connect_tries=10,
                     report=lambda text: print(f"eigenquad replay: {text}", file=sys.stderr))
    sent, wall = _send_paced(link, packet, sel, pace, args.speed)
    link.close()
    span = float(pace[sel[-1]] - pace[sel[0]])
    report = {"streamed": sent, "log_span_s": span, "wall_s": wall, "speed": args.speed,
              "clock": log.pace_clock}
    if args.json:
        _print(json.dumps(report))
    else:
        _print(f"streamed {sent} packets: {span:.2f} s of log ({log.pace_clock}) in {wall:.2f} s "
              f"at {args.speed:g}x")
    return 0 if sent else EXIT_NOTHING


def _send_paced(link, packet, sel, pace, speed):
    """Send packets ``packet(k)`` for k in ``sel`` when their time comes; (sent, wall seconds)."""
    rel = (pace[sel] - pace[sel[0]]) / speed
    bar = _progress(len(sel))
    t0 = time.perf_counter()
    sent, i, n = 0, 0, len(sel)
    while i < n:
        now = time.perf_counter() - t0
        _listen(link)
        if rel[i] > now:
            time.sleep(min(rel[i] - now, 0.05))
            continue
        j = int(np.searchsorted(rel, now, side="right"))  # every frame due by now
        for k in sel[i:j].tolist():
            sent += bool(link.send(packet(k)))
        if bar is not None:
            bar.update(j - i)
        i = j
    if bar is not None:
        bar.close()
    return sent, time.perf_counter() - t0


def _listen(link) -> None:
    """A udpin link sends to whoever spoke to it: note every sender as a peer."""
    if hasattr(link, "heard"):
        for _, addr in link.read():
            if addr is not None:
                link.heard(addr)
    if hasattr(link, "poll"):
        link.poll(time.monotonic())


def _progress(total: int):
    """A tqdm bar on a terminal, None otherwise."""
    if not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit="pkt", file=sys.stderr, leave=False)


def synthesize(log: FlightLog):
    """MAVLink 2 packets of a log's unified series (for formats that hold no packets).

    HEARTBEAT at 1 Hz (armed flag, ArduPilot mode number where known), ATTITUDE_QUATERNION (rates
    at the attitude's times), LOCAL_POSITION_NED, HIGHRES_IMU and SERVO_OUTPUT_RAW, encoded by
    :mod:`eigenquad_core.link`, the one place SI meets MAVLink's units, from system 1 component 1.

    Parameters
    ----------
    log : FlightLog
        A read log.

    Returns
    -------
    t : numpy.ndarray
        Each packet's time on the log's axis (s), sorted.
    packets : list of bytes
        The packets, in time order.
    """
    from eigenquad_core import link

    mav = link.make_mav(1, 1)
    items = []  # (t, message)
    s = log.series
    t_end = log.span_s
    if "attitude" in s:
        a = s["attitude"]
        if "rates" in s and len(s["rates"]["t"]):
            r = s["rates"]
            w = np.stack([np.interp(a["t"], r["t"], r["omega"][:, j]) for j in range(3)], 1)
        else:
            w = np.zeros((len(a["t"]), 3))
        items += [(t, link.attitude_quaternion(max(t, 0.0), tuple(q), tuple(o)))
                  for t, q, o in zip(a["t"].tolist(), a["q"].tolist(), w.tolist())]
    if "position" in s and "velocity" in s:
        p, v = s["position"], s["velocity"]
        items += [(t, link.local_position_ned(max(t, 0.0), tuple(x), tuple(y)))
                  for t, x, y in zip(p["t"].tolist(), p["pos"].tolist(), v["vel"].tolist())]
    if "imu" in s:
        m = s["imu"]
        items += [(t, link.highres_imu(max(t, 0.0), tuple(g), tuple(f), (0.0, 0.0, 0.0), 0.0,
                                       0.0, 0.0))
                  for t, g, f in zip(m["t"].tolist(), m["gyro"].tolist(), m["accel"].tolist())]
    if "motors" in s:
        lo, hi = 1000.0, 2000.0
        items += [(t, link.servo_output_raw(max(t, 0.0), u, lo, hi))
                  for t, u in zip(s["motors"]["t"].tolist(), s["motors"]["u"].tolist())]
    if not items:
        return np.zeros(0), []
    items += [(t, _heartbeat(log, t)) for t in np.arange(0.0, t_end + 1e-9, 1.0).tolist()]
    items.sort(key=lambda item: item[0])
    return np.array([t for t, _ in items]), [link.pack(mav, msg) for _, msg in items]


def _state_at(series, key, t, default):
    if not series or len(series["t"]) == 0:
        return default
    i = int(np.searchsorted(series["t"], t, side="right")) - 1
    return series[key][max(i, 0)] if i >= 0 else default


def _heartbeat(log: FlightLog, t: float):
    from eigenquad_core import link
    from eigenquad_core.flightlog_tlog import ARDUPILOT_MODE_ENUM, ARMED, CUSTOM_MODE_ENABLED
    from eigenquad_core.tlog_frames import dialect

    armed = bool(_state_at(log.series.get("armed"), "armed", t, False))
    custom = 0
    mode = str(_state_at(log.series.get("mode"), "mode", t, ""))
    if log.autopilot == "ardupilotmega" and mode:
        enum = ARDUPILOT_MODE_ENUM.get(log.vehicle, "COPTER_MODE")
        custom = getattr(dialect, f"{enum}_{mode}", 0)
    mav_type = getattr(dialect, f"MAV_TYPE_{log.vehicle.upper()}", dialect.MAV_TYPE_QUADROTOR)
    autopilot = dialect.MAV_AUTOPILOT_PX4 if log.autopilot == "px4" else \
        dialect.MAV_AUTOPILOT_ARDUPILOTMEGA
    return link.heartbeat(mav_type, autopilot, CUSTOM_MODE_ENABLED | (ARMED if armed else 0),
                          dialect.MAV_STATE_ACTIVE if armed else dialect.MAV_STATE_STANDBY,
                          custom)
