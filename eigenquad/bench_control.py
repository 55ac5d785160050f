"""Control benchmark: figures of merit per scenario and controller, and in-process speed.

``eigenquad bench control`` (or ``python tools/bench_control.py``) flies every benchmark scenario
with the eigenaxis controller and the Euler baseline on one airframe, prints the figures of merit
(:mod:`eigenquad.metrics`) side by side, and measures closed-loop steps per second (physics at
1 kHz, controller every step) against the bare physics step measured in the same run.

Then the attitude set-points, on every shipped airframe: the shipped ``attitude`` (84°) and
``attitude-large`` (157°) targets and ``--attitude-targets`` seeded random ones (angle uniform in
30-175°, axis uniform on the sphere, from level), each flown by both controllers; printed are the
path ratios (``∫|ω|dt`` to within 2° over the initial angle) side by side, the time to settle
within 2°, and whether the Euler baseline reached every target.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from eigenquad.cli import OneLineParser
from eigenquad.metrics import evaluate, format_table
from eigenquad.sim import fly
from eigenquad_core import quaternion as quat
from eigenquad_core.config import ConfigError
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe
from sitl_plant.plant import Plant

SCENARIOS = ("hover", "step", "takeoff", "flip", "yaw", "tumble", "attitude", "attitude-large")
AIRFRAMES = ("default", "quad-x", "heavy-x")
TARGET_ANGLES = (30.0, 175.0)  # deg, range of the random attitude targets
# s of flight per controller for an attitude target (set-point at 0.5 s): the eigenaxis settles
# within 1.8 s on every target and airframe; the Euler baseline, whose body rate must keep turning
# as the Euler angles move, takes up to 5 s on heavy-x (slow yaw).  Not longer: held upside down
# at hover thrust the vehicle falls at up to 2 g, where the estimator's accelerometer tilt
# correction drifts (about 1° at 6 s, 3° at 10 s).
TARGET_DURATION = {"eigenaxis": 4.0, "euler": 7.0}
TARGET_HEIGHT = 1500.0  # m: inverted at hover thrust for seconds, the vehicle falls far


def attitude_targets(count: int, seed: int) -> list[tuple[float, quat.Quat]]:
    """Seeded random attitude targets from level: (angle in deg, unit quaternion) each.

    Angle uniform in :data:`TARGET_ANGLES`, axis uniform on the sphere (normalized gaussian).

    Parameters
    ----------
    count : int
        How many targets.
    seed : int
        Seed of the generator: the same seed gives the same targets.
    """
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        angle = float(rng.uniform(*TARGET_ANGLES))
        axis = rng.standard_normal(3)
        axis = axis / np.linalg.norm(axis)
        rv = tuple(float(c) * math.radians(angle) for c in axis)
        out.append((angle, quat.from_rotation_vector(rv)))
    return out


def attitude_scenario(target: quat.Quat, duration: float, name: str = "attitude-target"):
    """The shipped ``attitude-large`` flight (level hover, then an attitude at hover thrust from
    0.5 s) with another target and duration, started :data:`TARGET_HEIGHT` up.

    Parameters
    ----------
    target : tuple of 4 float
        Unit quaternion (w, x, y, z) of the attitude set-point taken at 0.5 s.
    duration : float
        s of flight.
    name : str
        Label of the scenario.
    """
    base = load_scenario("attitude-large")
    start = (0.0, 0.0, -TARGET_HEIGHT)
    hold = replace(base.setpoints[0], position=start)
    last = replace(base.setpoints[-1], attitude=target, yaw=quat.as_euler(target)[2])
    return replace(base, name=name, duration=duration, setpoints=(hold, last),
                   initial=replace(base.initial, position=start))


def fly_attitude_pair(target: quat.Quat, airframe, seed: int) -> tuple[dict, dict]:
    """Figures of merit of one attitude target flown by the eigenaxis and the Euler baseline.

    Parameters
    ----------
    target : tuple of 4 float
        Unit quaternion (w, x, y, z), from level (:func:`attitude_scenario`).
    airframe : Airframe
    seed : int
        Sensor-noise seed.
    """
    return tuple(evaluate(fly(attitude_scenario(target, TARGET_DURATION[c]), airframe,
                              controller=c, seed=seed))
                 for c in ("eigenaxis", "euler"))


def _reached(row: dict) -> bool:
    """Came within 2° of the target (the end of its path ratio) without touching the ground."""
    return math.isfinite(row["path_ratio"]) and not row["crashed"]


def attitude_report(airframes, count: int, target_seed: int, seed: int) -> list[str]:
    """Lines of the attitude set-point section (see the module docstring).

    Parameters
    ----------
    airframes : sequence of str
        Airframe names or paths.
    count : int
        Number of random targets per airframe.
    target_seed : int
        Seed of the random targets.
    seed : int
        Sensor-noise seed of every flight.
    """
    head = ("airframe", "target", "angle", "eigen path", "euler path", "eigen s", "euler s")
    rows, summary = [head], []
    targets = attitude_targets(count, target_seed)
    for name in airframes:
        airframe = load_airframe(name)
        for shipped in ("attitude", "attitude-large"):
            target = load_scenario(shipped).setpoints[-1].attitude
            angle = math.degrees(quat.angle_between(quat.IDENTITY, target))
            rows.append(_attitude_row(airframe.name, shipped, angle,
                                      *fly_attitude_pair(target, airframe, seed)))
        if not count:
            continue
        flown = [(i, angle, *fly_attitude_pair(q, airframe, seed))
                 for i, (angle, q) in enumerate(targets)]
        for label, k in (("eigenaxis worst", 2), ("euler worst", 3)):
            worst = max(flown, key=lambda f, k=k: _nan_high(f[k]["path_ratio"]))
            rows.append(_attitude_row(airframe.name, f"random #{worst[0]} ({label})", worst[1],
                                      worst[2], worst[3]))
        eigen = np.array([_nan_high(f[2]["path_ratio"]) for f in flown])
        euler = np.array([_nan_high(f[3]["path_ratio"]) for f in flown])
        missed = [f"#{f[0]}" for f in flown if not _reached(f[3])]
        summary.append(
            f"{airframe.name}: {count} random targets (seed {target_seed}): eigenaxis path ratio "
            f"median {np.median(eigen):.3f}, worst {eigen.max():.3f}, reached "
            f"{sum(_reached(f[2]) for f in flown)}/{count}; euler path ratio median "
            f"{np.median(euler):.3f}, worst {euler.max():.3f}, reached "
            f"{count - len(missed)}/{count}" + (f" (missed {' '.join(missed)})" if missed else ""))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    table = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    flights = ", ".join(f"{c} {d:g} s" for c, d in TARGET_DURATION.items())
    return [f"attitude set-points from level at hover thrust, the shipped targets and "
            f"{count} random ones (flights: {flights}; path ratio: ∫|ω|dt to within 2° over the "
            f"initial angle)"] + table + summary


def _nan_high(value: float) -> float:
    """A path ratio with nan (never within 2°) ranked above every real one."""
    return math.inf if math.isnan(value) else value


def _attitude_row(airframe: str, target: str, angle: float, eigen: dict, euler: dict) -> tuple:
    return (airframe, target, f"{angle:.1f}", f"{eigen['path_ratio']:.3f}",
            f"{euler['path_ratio']:.3f}", f"{eigen['settle_time']:.2f}",
            f"{euler['settle_time']:.2f}")


def physics_steps_per_second(airframe, seconds: float = 1.0) -> float:
    """Bare plant speed (RK4 step + IMU sample, no controller): the baseline."""
    plant = Plant.from_scenario(load_scenario("hover"), airframe, seed=0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(500):
            plant.sample_imu()
            plant.step()
        n += 500
    return n / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    """Run the control benchmark and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench control", description=__doc__.split("\n")[0])
    p.add_argument("--airframe", default="default", metavar="NAME|PATH")
    p.add_argument("--scenarios", default=",".join(SCENARIOS),
                   help="comma-separated scenario names or paths")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--attitude-targets", type=int, default=50, metavar="N",
                   help="random attitude targets per airframe (0: shipped targets only)")
    p.add_argument("--attitude-airframes", default=",".join(AIRFRAMES), metavar="NAMES",
                   help="comma-separated airframes of the attitude set-point section "
                        "(empty: skip it)")
    p.add_argument("--target-seed", type=int, default=1,
                   help="seed of the random attitude targets")
    args = p.parse_args(argv)
    if args.attitude_targets < 0:
        p.error(f"--attitude-targets must be 0 or more, not {args.attitude_targets}")
    names = [n for n in args.attitude_airframes.split(",") if n]
    try:
        airframe = load_airframe(args.airframe)
        for name in names:
            load_airframe(name)
    except ConfigError as exc:
        p.error(str(exc))
    rows, speed = [], []
    for name in args.scenarios.split(","):
        scenario = load_scenario(name)
        for controller in ("eigenaxis", "euler"):
            t0 = time.perf_counter()
            flight = fly(scenario, airframe, controller=controller, seed=args.seed)
            elapsed = time.perf_counter() - t0
            rows.append(evaluate(flight))
            speed.append((flight.steps, elapsed))
    print(format_table(rows))
    steps = sum(s for s, _ in speed)
    elapsed = sum(e for _, e in speed)
    closed = steps / elapsed
    bare = physics_steps_per_second(airframe)
    print()
    print(f"closed loop, in-process: {closed:,.0f} steps/s (physics 1 kHz, control every step), "
          f"{closed / 1000.0:.1f}x real time")
    print(f"bare physics baseline:   {bare:,.0f} steps/s (RK4 + IMU sample, no controller)")
    print(f"ratio closed/bare:       {closed / bare:.2f}")
    if names:
        print()
        for line in attitude_report(names, args.attitude_targets, args.target_seed, args.seed):
            print(line, flush=True)
    return 0
