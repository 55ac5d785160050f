"""Fix benchmark: delayed, slow and absent position fixes, in-process.

``eigenquad bench fixes`` (or ``python tools/bench_fixes.py``) flies, on one airframe with its
position sensor set GNSS-like (``--rate`` Hz fixes, ``--delay`` s old on arrival, no fix for the
first ``--first-fix`` s):

- the default mission, which must wait on the ground for the first fix and then fly as it does
  with fixes from the start (its figures beside those of a flight with undelayed fixes);
- three hovers of ``--hover`` s at 5 m after a ground take-off (scenario ``hover-ground``): the
  reference (same fix rate, no delay, fix from the start), the delayed fixes with the estimator's
  delay compensation (EQ_POS_DELAY = the delay) and without it (EQ_POS_DELAY = 0).

Per hover: the RMS distance to the set-point over the hover (from ``SETTLE`` s after the flight
starts, once the climb is over), over its first and last 20 s, their ratio (an oscillation that
grows shows as a ratio well above 1), the RMS against the reference's, the RMS tilt and the
largest motor command (how hard the corrections jolt the vehicle).  Targets: RMS at most
1.5x the reference, last/first at most 1.2.  Wall time per flight is printed too (noisy on a shared
machine): the delayed estimator replays ``delay x IMU rate`` IMU samples per fix.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from eigenquad.cli import OneLineParser, positive_float
from eigenquad.metrics import evaluate, format_table
from eigenquad.sim import fly
from eigenquad_core.config import UsageError
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

SETTLE = 5.0  # s after the flight starts: the climb to the hover height is over
WINDOW = 20.0  # s, the first and last windows compared
HOVER_SCENARIO = "hover-ground"
RMS_TARGET = 1.5  # at most this times the reference hover's RMS
GROWTH_TARGET = 1.2  # last-window RMS at most this times the first's


def with_fixes(airframe, rate: float, delay: float, first_fix: float):
    """``airframe`` with its position sensor's rate (Hz), delay (s) and first fix (s) replaced."""
    sensor = dataclasses.replace(airframe.position_sensor, rate=rate, delay=delay,
                                 first_fix=first_fix)
    return dataclasses.replace(airframe, position_sensor=sensor)


def hover_scenario(hover: float):
    """The ground take-off and hold of ``hover`` s (after SETTLE s of climb)."""
    return dataclasses.replace(load_scenario(HOVER_SCENARIO), duration=SETTLE + hover)


def hover_figures(flight) -> dict:
    """RMS distance (m) to the last set-point over the hover and its first and last WINDOW s.

    Parameters
    ----------
    flight : eigenquad.sim.Flight
        A flight of :func:`hover_scenario`.

    Returns
    -------
    dict
        ``rms``, ``first``, ``last`` (m), ``growth`` (last / first), ``tilt`` (RMS tilt over
        the hover, deg) and ``command`` (the largest motor command, 0..1).
    """
    t = flight.data["time"]
    goal = np.array(flight.scenario.setpoints[-1].position)
    err = np.linalg.norm(flight.data["position"] - goal, axis=1)
    end = flight.scenario.duration

    def rms(a: float, b: float) -> float:
        sel = (t >= a) & (t <= b)
        return float(np.sqrt(np.mean(err[sel] ** 2)))

    first, last = rms(SETTLE, SETTLE + WINDOW), rms(end - WINDOW, end)
    hover = t >= SETTLE
    q = flight.data["attitude"][hover]
    tilt = 2.0 * np.arcsin(np.minimum(1.0, np.hypot(q[:, 1], q[:, 2])))
    return {"rms": rms(SETTLE, end), "first": first, "last": last, "growth": last / first,
            "tilt": math.degrees(float(np.sqrt(np.mean(tilt ** 2)))),
            "command": float(np.max(flight.data["commands"][hover]))}


def take_off_time(flight, height: float = 0.05) -> float:
    """Plant time (s since power-up) at which the vehicle first rose ``height`` m off the ground."""
    z0 = flight.scenario.initial.position[2]
    up = np.nonzero(flight.data["position"][:, 2] < z0 - height)[0]
    return flight.fix_wait + float(flight.data["time"][up[0]]) if len(up) else math.nan


def estimator_cost(airframe, delay: float, rate: float, seconds: float = 5.0) -> float:
    """Wall µs per IMU sample of the estimator alone (predict, plus the fix fusion and replay),
    fed noise-free samples of a level hover with fixes at ``rate`` Hz arriving ``delay`` s late.
    """
    from companion.estimator import Estimator
    from eigenquad_core.environment import DEFAULT_HOME, field_ned
    from eigenquad_core.samples import ImuSample, PositionSample

    g, imu_rate = airframe.gravity, airframe.imu.rate
    est = Estimator(g, position_delay=delay)
    est.start_at(0.0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -5.0), (0.0, 0.0, 0.0))
    every = max(1, round(imu_rate / rate))
    n = round(seconds * imu_rate)
    field = field_ned(*DEFAULT_HOME, declination=0.0)  # the estimator's default: no declination
    samples = [ImuSample(k / imu_rate, (0.0, 0.0, 0.0), (0.0, 0.0, -g), field, 5.0)
               for k in range(1, n + 1)]
    t0 = time.perf_counter()
    for k, imu in enumerate(samples, 1):
        est.predict(imu)
        if k % every == 0:
            est.correct_position(PositionSample(imu.time, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0)))
    return (time.perf_counter() - t0) / n * 1e6


def main(argv: list[str] | None = None) -> int:
    """Run the fix benchmark and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench fixes", description=__doc__.split("\n")[0])
    p.add_argument("--airframe", default="default", metavar="NAME|PATH")
    p.add_argument("--rate", type=positive_float, default=5.0, metavar="HZ",
                   help="fixes per second (default 5)")
    p.add_argument("--delay", type=float, default=0.2, metavar="S",
                   help="age of a fix on arrival, s (default 0.2)")
    p.add_argument("--first-fix", type=float, default=10.0, metavar="S",
                   help="time to first fix, s (default 10)")
    p.add_argument("--hover", type=positive_float, default=60.0, metavar="S",
                   help="hover length, s (default 60, at least 40)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not 0.0 <= args.delay <= 1.0 or args.first_fix < 0.0 or args.hover < 2 * WINDOW:
        raise UsageError("--delay must be 0..1 s, --first-fix >= 0 s, --hover >= 40 s")
    base = load_airframe(args.airframe)
    reference = with_fixes(base, args.rate, 0.0, 0.0)
    delayed = dataclasses.replace(with_fixes(base, args.rate, args.delay, args.first_fix),
                                  name=f"{base.name}/late")
    fixes = f"{args.rate:g} Hz fixes"
    late = f"{fixes}, {args.delay * 1e3:.0f} ms late, first after {args.first_fix:g} s"

    mission = load_scenario("mission")
    ref_mission = fly(mission, reference, seed=args.seed)
    late_mission = fly(mission, delayed, seed=args.seed)
    print(f"mission on {base.name}: {fixes} from the start, then {late}")
    print(format_table([evaluate(ref_mission), evaluate(late_mission)]))
    print(f"with late fixes: first fix delivered at {late_mission.fix_wait:.2f} s, take-off at "
          f"{take_off_time(late_mission):.2f} s (plant time); "
          f"{'crashed' if late_mission.crashed else 'no crash'}, "
          f"{'landed' if late_mission.landed else 'not landed'}")
    print()

    scenario = hover_scenario(args.hover)
    runs = (("reference", reference, 0.0, f"{fixes}, no delay"),
            ("compensated", delayed, args.delay, late),
            ("uncompensated", delayed, 0.0, late))
    rows = []
    for name, airframe, assumed, what in runs:
        t0 = time.perf_counter()
        flight = fly(scenario, airframe, seed=args.seed, position_delay=assumed)
        wall = time.perf_counter() - t0
        rows.append((name, what, assumed, hover_figures(flight), flight, wall))
    ref_rms = rows[0][3]["rms"]
    print(f"{args.hover:g} s hover at 5 m on {base.name} (after a ground take-off, from "
          f"{SETTLE:g} s), seed {args.seed}; RMS distance to the set-point, m")
    print(f"{'hover':14s} {'EQ_POS_DELAY':>12s} {'RMS':>8s} {'first 20':>9s} {'last 20':>8s} "
          f"{'last/first':>10s} {'RMS/ref':>8s} {'tilt deg':>8s} {'max cmd':>7s} {'wall s':>7s}"
          "  fixes")
    for name, what, assumed, fig, flight, wall in rows:
        crash = "  CRASHED" if flight.crashed else ""
        print(f"{name:14s} {assumed:12.3f} {fig['rms']:8.4f} {fig['first']:9.4f} "
              f"{fig['last']:8.4f} {fig['growth']:10.2f} {fig['rms'] / ref_rms:8.2f} "
              f"{fig['tilt']:8.2f} {fig['command']:7.2f} {wall:7.1f}  {what}{crash}")
    comp = rows[1][3]
    print(f"targets (compensated): RMS/ref <= {RMS_TARGET:g}: {comp['rms'] / ref_rms:.2f}; "
          f"last/first <= {GROWTH_TARGET:g}: {comp['growth']:.2f}")
    print()
    bare = estimator_cost(base, 0.0, args.rate)
    late_cost = estimator_cost(base, args.delay, args.rate)
    fast = estimator_cost(base, args.delay, 50.0)
    print(f"estimator cost per IMU sample (wall, noisy): {bare:.1f} us with undelayed "
          f"{args.rate:g} Hz fixes (baseline), {late_cost:.1f} us ({late_cost / bare:.2f}x) "
          f"with {args.delay * 1e3:.0f} ms late ones (history + replay), {fast:.1f} us "
          f"({fast / bare:.2f}x) with 50 Hz fixes that late")
    return 0
