"""Recovery benchmark: seeded upsets from any attitude, per airframe and controller.

``eigenquad bench recovery`` (or ``python tools/bench_recovery.py``) flies, per airframe, ``N``
seeded starts (default 200): attitude uniform on SO(3), body rates uniform in ±6 rad/s per axis,
velocity up to 3 m/s in a uniformly random direction, 40 m above the ground, holding the start
point for 10 s, sensor noise on, in-process (:func:`eigenquad.sim.fly`).  Per start
(:mod:`eigenquad.metrics`): *upright* (tilt ≤ 30° and never again above 45°), *back* (from then on
within 1 m of the hold point and tilt ≤ 10°, being within 0.5 m and 5° then), the altitude loss and
whether the vehicle touched the ground.  It prints, per airframe and controller, the share upright
by 1.0 s, the share that never touches the ground, and upright / loss / back as median, p95 and
worst with the seed of the worst.

Controllers: ``eigenaxis`` puts the thrust axis first (the recovery law while upset); ``single`` is
the paper's single eigenaxis for the whole error (the behaviour before issue 6) and ``euler`` the
fair Euler baseline in that same single loop, so that the paper's claim (single against euler) and
its limit (single against eigenaxis) are both measured.  Two worker processes, niced.
"""

from __future__ import annotations

import math
import os
from multiprocessing import Pool

import numpy as np

from companion.controller import ControllerConfig
from eigenquad.cli import OneLineParser
from eigenquad.metrics import back_time, tilt_angles, upright_time
from eigenquad.sim import fly
from eigenquad_core.scenario import InitialState, Scenario, Setpoint
from mixer.airframe import load_airframe

AIRFRAMES = ("default", "quad-x", "heavy-x")
CONTROLLERS = {"eigenaxis": ControllerConfig(kind="eigenaxis"),
               "euler": ControllerConfig(kind="euler"),
               "single": ControllerConfig(kind="eigenaxis", priority="eigenaxis")}
HOLD = (0.0, 0.0, -40.0)  # m NED: 40 m above the ground at z = 0
MAX_RATE = 6.0  # rad/s per body axis
MAX_SPEED = 3.0  # m/s


def random_start(seed: int, duration: float = 10.0) -> Scenario:
    """The sweep's start number ``seed`` as a scenario (all its random draws are here).

    Parameters
    ----------
    seed : int
        Start number; the same seed gives the same start.
    duration : float
        Flight time, s.
    """
    rng = np.random.default_rng([seed, 6])
    q = rng.standard_normal(4)
    attitude = tuple(float(c) for c in q / np.linalg.norm(q))  # uniform on SO(3)
    rates = tuple(float(c) for c in rng.uniform(-MAX_RATE, MAX_RATE, 3))
    direction = rng.standard_normal(3)
    speed = MAX_SPEED * float(rng.uniform()) ** (1.0 / 3.0)  # uniform in the ball
    velocity = tuple(float(c) * speed for c in direction / np.linalg.norm(direction))
    initial = InitialState(HOLD, velocity, attitude, rates, math.sqrt(sum(c * c for c in rates)),
                           "hover")
    hold = Setpoint(0.0, HOLD, 0.0, None, None, False)
    return Scenario(f"upset-{seed}", duration, 0.0, initial, (hold,), "bench_recovery")


def fly_start(airframe, controller: str, seed: int, duration: float = 10.0) -> dict:
    """Fly one start and return its figures (upright, back, loss in s, s, m; touched: bool).

    Parameters
    ----------
    airframe : Airframe
    controller : str
        A key of :data:`CONTROLLERS`.
    seed : int
        Start number (:func:`random_start`); also the flight's noise seed.
    duration : float
        Flight time, s.
    """
    flight = fly(random_start(seed, duration), airframe, seed=seed,
                 config=CONTROLLERS[controller])
    d = flight.data
    t, pos = d["time"], d["position"]
    tilt = tilt_angles(d["attitude"])
    distance = np.linalg.norm(pos - np.asarray(HOLD), axis=1)
    touched = bool(flight.crashed or pos[:, 2].max() >= -1e-6)
    return {"seed": seed, "upright": upright_time(t, tilt), "back": back_time(t, distance, tilt),
            "loss": max(0.0, float(pos[:, 2].max() - HOLD[2])), "touched": touched}


def _job(args) -> tuple[str, str, dict]:
    name, controller, seed, duration = args
    return name, controller, fly_start(load_airframe(name), controller, seed, duration)


def _nice() -> None:
    os.nice(10)


def summarize(rows: list[dict], key: str) -> str:
    """Median, p95 and worst of one figure (nan counts as worst), with the worst's seed."""
    values = np.array([r[key] for r in rows], dtype=float)
    finite = np.where(np.isnan(values), np.inf, values)
    worst = int(np.argmax(finite))
    med, p95 = (np.percentile(finite, q, method="higher") for q in (50, 95))
    cells = [f"{v:6.2f}" if math.isfinite(v) else " never" for v in (med, p95, finite[worst])]
    return f"{' '.join(cells)} (seed {rows[worst]['seed']})"


def main(argv: list[str] | None = None) -> int:
    """Run the recovery sweep and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench recovery", description=__doc__.split("\n")[0])
    p.add_argument("--starts", type=int, default=200, help="seeded starts per airframe")
    p.add_argument("--airframes", default=",".join(AIRFRAMES), metavar="NAMES")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), metavar="NAMES",
                   help="comma-separated: " + ", ".join(CONTROLLERS))
    p.add_argument("--duration", type=float, default=10.0, help="s per flight")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    if args.starts < 1 or args.workers < 1 or not args.duration > 0.0:
        p.error("--starts, --workers and --duration must be positive")
    controllers = args.controllers.split(",")
    for c in controllers:
        if c not in CONTROLLERS:
            p.error(f"unknown controller {c!r}: one of {', '.join(CONTROLLERS)}")
    names = args.airframes.split(",")
    for name in names:
        load_airframe(name)  # a bad name stops here, with one line
    jobs = [(n, c, s, args.duration) for n in names for c in controllers
            for s in range(args.starts)]
    with Pool(args.workers, initializer=_nice) as pool:
        results = pool.map(_job, jobs, chunksize=4)
    print(f"{args.starts} starts per airframe, {args.duration:g} s each: upright/back in s, "
          f"loss in m; median p95 worst (seed of the worst; never: not within the flight)")
    for name in names:
        for c in controllers:
            rows = [r for n, cc, r in results if n == name and cc == c]
            by_1s = np.mean([r["upright"] <= 1.0 for r in rows]) * 100.0
            clear = np.mean([not r["touched"] for r in rows]) * 100.0
            print(f"{name:8s} {c:9s} upright by 1.0 s {by_1s:5.1f}%  no ground contact "
                  f"{clear:5.1f}%")
            for key in ("upright", "loss", "back"):
                print(f"{'':19s}{key:8s} {summarize(rows, key)}")
    return 0
