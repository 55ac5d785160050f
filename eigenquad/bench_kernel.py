"""Kernel benchmark: vehicle-steps per second of the compiled physics, single and batched.

``eigenquad bench kernel`` (or ``python tools/bench_kernel.py``) measures, in one run on one core:

- the per-flight closed loop (baseline): ``eigenquad sim`` of the ``tumble`` scenario (physics
  1 kHz, control 250 Hz, sensor noise and the estimator on), a sample of ``--flights`` seeds;
- the single plant's physics alone (:class:`sitl_plant.plant.Plant`: the compiled RK4 step with
  ground contact, called from Python once a step);
- :class:`sitl_plant.batch.PlantBatch` at N = 1, 10, 100, 1000 (``--sizes``): the same compiled
  step looped over N tumbling vehicles, commands set once per 4 physics steps (250 Hz) from a
  precomputed seeded table, as a batched controller would set them; physics alone, then with the
  sensors as a flight reads them (noisy IMU every step, a fix every 20 steps, each vehicle on its
  own seeded stream).

A vehicle-step is one physics step of one vehicle.  The batch figures are the plant only (the
estimator and the controller are not compiled yet), so their ratio to the closed-loop baseline
is an upper bound of what batching gives a campaign, not the campaign's speed; the µs a
vehicle-step costs says what is left of the 2 µs a vehicle-step that 10^6 vehicle-steps/s on two
cores allow.  On a shared machine the figures are noisy.
"""

from __future__ import annotations

import time

import numpy as np

from eigenquad.cli import OneLineParser
from eigenquad_core import quaternion as quat

EVERY = 4  # physics steps per command change (control 250 Hz at 1 kHz)


def closed_loop(flights: int) -> tuple[int, float, float]:
    """Fly ``flights`` seeds of ``tumble`` in process (control 250 Hz); (steps, wall s, CPU s).

    Parameters
    ----------
    flights : int
        Seeds 0..flights-1.
    """
    from eigenquad.sim import fly
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe

    scenario, airframe = load_scenario("tumble"), load_airframe("default")
    fly(scenario, airframe, seed=0, control_every=EVERY)  # warm: gain design, compilation
    steps, t0, c0 = 0, time.perf_counter(), time.process_time()
    for seed in range(flights):
        steps += fly(scenario, airframe, seed=seed, control_every=EVERY).steps
    return steps, time.perf_counter() - t0, time.process_time() - c0


def tumblers(count: int, seed: int = 0, noise: bool = False) -> list:
    """``count`` plants of the default airframe at 100 m, seeded attitudes and rates up to 5 rad/s.

    Parameters
    ----------
    count : int
        Vehicles.
    seed : int
        Seed of their initial states.
    noise : bool
        Sensor noise on (vehicle i seeded ``seed + i``).
    """
    from mixer.airframe import load_airframe
    from sitl_plant.plant import Plant

    airframe = load_airframe("default")
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        p = Plant(airframe, noise=noise, seed=seed + i)
        p.reset((0.0, 0.0, -100.0), (0.0, 0.0, 0.0), quat.normalize(tuple(rng.normal(size=4))),
                tuple(rng.uniform(-5.0, 5.0, 3)))
        out.append(p)
    return out


def command_table(plants, ticks: int, seed: int = 1) -> np.ndarray:
    """Hover commands ± 0.1, shape (ticks, N, n), seeded.

    Parameters
    ----------
    plants : list of Plant
        The vehicles (their hover commands).
    ticks : int
        Command changes.
    seed : int
        Seed of the perturbations.
    """
    hover = np.array([p.commands for p in plants])
    rng = np.random.default_rng(seed)
    return hover + rng.uniform(-0.1, 0.1, (ticks,) + hover.shape)


def single_physics(steps: int) -> tuple[int, float, float]:
    """The single plant's step loop, commands changed every 4 steps; (steps, wall s, CPU s).

    Parameters
    ----------
    steps : int
        Physics steps.
    """
    (plant,) = tumblers(1)
    table = command_table([plant], steps // EVERY)[:, 0].tolist()
    plant.step()  # warm
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        if k % EVERY == 0:
            plant.set_commands(table[k // EVERY])
        plant.step()
    return steps, time.perf_counter() - t0, time.process_time() - c0


def batch_physics(n: int, seconds: float, sensors: bool = False) -> tuple[int, float, float]:
    """N vehicles for ``seconds`` of simulated time in a :class:`PlantBatch`; (vehicle-steps,
    wall s, CPU s).

    Parameters
    ----------
    n : int
        Vehicles.
    seconds : float
        Simulated time, s (1 kHz physics).
    sensors : bool
        Also measure a noisy IMU every step and a fix every 20 steps.
    """
    from sitl_plant.batch import PlantBatch

    plants = tumblers(n, noise=sensors)
    ticks = max(1, round(seconds * 1000.0 / EVERY))
    table = command_table(plants, ticks)
    batch = PlantBatch(plants)
    batch.set_commands(table[0])  # warm: every compiled function loaded before the clock
    batch.step()
    batch.sample_imu()
    batch.measure_positions()
    t0, c0 = time.perf_counter(), time.process_time()
    if sensors:
        for tick in range(ticks):
            batch.set_commands(table[tick])
            for k in range(EVERY):
                batch.sample_imu()
                if (tick * EVERY + k) % 20 == 0:
                    batch.measure_positions()
                batch.step()
    else:
        for tick in range(ticks):
            batch.set_commands(table[tick])
            batch.step(EVERY)
    return n * ticks * EVERY, time.perf_counter() - t0, time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    """Run the kernel benchmark and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench kernel", description=__doc__.split("\n")[0])
    p.add_argument("--flights", type=int, default=3,
                   help="tumble flights of the closed-loop baseline (default 3)")
    p.add_argument("--sizes", default="1,10,100,1000", help="batch sizes (default 1,10,100,1000)")
    p.add_argument("--seconds", type=float, default=2.0,
                   help="simulated s per batch measurement (default 2)")
    args = p.parse_args(argv)
    if args.flights < 1:
        p.error("--flights must be at least 1")
    if not args.seconds > 0.0:
        p.error("--seconds must be positive")
    try:
        sizes = [int(s) for s in args.sizes.split(",")]
    except ValueError:
        p.error(f"--sizes {args.sizes!r}: give batch sizes such as 1,10,100")
    if not sizes or min(sizes) < 1:
        p.error("--sizes: sizes must be at least 1")
    print("vehicle-steps/s by the wall clock and per CPU-second of this process (the second is "
          "steadier on a shared machine); ratios to the per-flight closed loop, same clock")
    steps, wall, cpu = closed_loop(args.flights)
    base = (steps / wall, steps / cpu)
    print(_line(f"per-flight closed loop (sim tumble, {args.flights} flights, control 250 Hz, "
                "estimator on)", steps, wall, cpu, base))
    steps, wall, cpu = single_physics(10_000)
    single = steps / cpu
    print(_line("single plant, physics only (the compiled step called from Python)", steps, wall,
                cpu, base))
    for sensors in (False, True):
        what = "physics + sensors" if sensors else "physics only"
        for n in sizes:
            steps, wall, cpu = batch_physics(n, args.seconds, sensors)
            print(_line(f"batch N = {n}, {what}", steps, wall, cpu, base)
                  + f"; {1e6 * cpu / steps:.2f} us CPU a vehicle-step, "
                  f"{steps / cpu / single:.1f}x the single plant")
    print("  one core; the plant only in the batch (estimator and controller not compiled); "
          "timings on a shared machine are noisy")
    return 0


def _line(label: str, steps: int, wall: float, cpu: float, base: tuple[float, float]) -> str:
    return (f"{label}:\n  {steps / wall:10.0f} wall ({steps / wall / base[0]:7.2f}x), "
            f"{steps / cpu:10.0f} per CPU-s ({steps / cpu / base[1]:7.2f}x)")
