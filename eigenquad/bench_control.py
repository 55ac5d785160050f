"""Control benchmark: figures of merit per scenario and controller, and in-process speed.

``eigenquad bench control`` (or ``python tools/bench_control.py``) flies every benchmark scenario
with the eigenaxis controller and the Euler baseline on one airframe, prints the figures of merit
(:mod:`eigenquad.metrics`) side by side, and measures closed-loop steps per second (physics at
1 kHz, controller every step) against the bare physics step measured in the same run.
"""

from __future__ import annotations

import time

from eigenquad.cli import OneLineParser
from eigenquad.metrics import evaluate, format_table
from eigenquad.scenario import load_scenario
from eigenquad.sim import fly
from mixer.airframe import load_airframe
from sitl_plant.plant import Plant

SCENARIOS = ("hover", "step", "takeoff", "flip", "yaw", "tumble", "attitude", "attitude-large")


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
    args = p.parse_args(argv)
    airframe = load_airframe(args.airframe)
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
    return 0
