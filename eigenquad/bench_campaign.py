"""Campaign benchmark: flights per minute and vehicle-steps per second, per flight and batched.

``eigenquad bench campaign`` (or ``python tools/bench_campaign.py``) flies a campaign (default:
2000 flights of the shipped ``tumble``, 10 s each, physics 1 kHz, control 250 Hz, estimator and
sensor noise on) in one run:

- the per-flight loop (:func:`eigenquad.sim.fly`, one vehicle at a time) in this process, no
  Dask, on the first ``--sample`` flights: the baseline;
- the compiled closed loop (:mod:`eigenquad.closed_loop`) in this process on one batch of the
  campaign, the same flights as the baseline first (the one-core batched figure);
- a LocalCluster of 1 worker process and of 2 (one thread each), the whole campaign batched each
  time, into a temporary directory (cluster start-up excluded, worker imports and gain designs
  included).

A vehicle-step is one physics step of one vehicle (with its sensors, estimator and, every fourth
step, its controller).  Printed: flights/min, vehicle-steps/s, and the scaling efficiency of 2
workers over 1 (rate ratio / 2).  On a shared machine the figures are noisy.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

from eigenquad.cli import OneLineParser
from eigenquad_core.config import ConfigError


def per_flight(spec, count: int) -> tuple[float, int, float]:
    """Fly the first ``count`` flights here, one after another.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    count : int
        Flights to fly (each with every controller of the spec).

    Returns
    -------
    flights, steps, wall_s
        Flights flown, physics steps, seconds.
    """
    from eigenquad.campaign import fly_flight, sample_flight

    t0 = time.perf_counter()
    rows = [fly_flight(s.scenario, s.airframe, c, s.seed, spec.settings)
            for s in (sample_flight(spec, i) for i in range(min(count, spec.flights)))
            for c in spec.controllers]
    return len(rows), sum(r["steps"] for r in rows), time.perf_counter() - t0


def batched(spec) -> tuple[int, int, float]:
    """Fly the campaign's first batch here with the compiled closed loop (one core).

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.

    Returns
    -------
    flights, steps, wall_s
        Flights flown, physics steps, seconds: the batch's second flight, as a worker flies
        every batch after its first (numba's code loaded, gains designed, memory mapped).
    """
    from eigenquad.campaign import fly_batch

    fly_batch(spec, 0)
    t0 = time.perf_counter()
    rows = fly_batch(spec, 0)
    return len(rows), sum(r["steps"] for r in rows), time.perf_counter() - t0


def on_cluster(spec, workers: int) -> tuple[int, int, float]:
    """Fly the whole campaign on a fresh LocalCluster of ``workers`` processes.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    workers : int
        Worker processes (one thread each).

    Returns
    -------
    flights, steps, wall_s
        Flights flown, physics steps, seconds from the first task to the last part written.
    """
    from eigenquad.campaign_run import local_cluster, run

    cluster, client = local_cluster(workers)
    try:
        client.wait_for_workers(workers)
        with tempfile.TemporaryDirectory(prefix="bench-campaign-") as out:
            result = run(spec, Path(out), client)
    finally:
        client.close()
        cluster.close()
    return result.flights_flown, result.steps_flown, result.wall_s


def _line(label: str, flights: int, steps: int, wall: float) -> str:
    return (f"  {label:<28} {flights:4d} flights in {wall:7.1f} s: "
            f"{60.0 * flights / wall:7.1f} flights/min, {steps / wall:9.0f} vehicle-steps/s")


def main(argv: list[str] | None = None) -> int:
    """Run the campaign benchmark and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench campaign", description=__doc__.split("\n")[0])
    p.add_argument("--campaign", default="tumble", metavar="NAME|PATH")
    p.add_argument("--flights", type=int, default=2000)
    p.add_argument("--batch", type=int, default=100, help="flights per task (default 100)")
    p.add_argument("--sample", type=int, default=5,
                   help="flights of the in-process per-flight baseline (default 5)")
    p.add_argument("--workers", default="1,2", help="cluster sizes to measure (default 1,2)")
    args = p.parse_args(argv)
    for name in ("flights", "batch", "sample"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be at least 1")
    try:
        sizes = [int(w) for w in args.workers.split(",")]
    except ValueError:
        p.error(f"--workers {args.workers!r}: give worker counts such as 1,2")
    if not sizes or min(sizes) < 1:
        p.error("--workers: counts must be at least 1")
    from eigenquad.campaign import load_campaign

    try:
        spec = load_campaign(args.campaign, flights=args.flights)
    except ConfigError as exc:
        p.error(str(exc))
    spec = replace(spec, batch=args.batch)
    s = spec.settings
    print(f"campaign {spec.name}: {spec.flights} flights of {spec.scenario.duration:g} s, "
          f"physics {s.rate:g} Hz, control {s.rate / s.control_every:g} Hz, noise "
          f"{'on' if s.noise else 'off'}, batches of {spec.batch}; {', '.join(spec.controllers)}")
    flights, steps, wall = per_flight(spec, args.sample)
    base = steps / wall
    print(_line("per-flight loop, in process", flights, steps, wall))
    print(f"  baseline: {base:.0f} vehicle-steps/s per core (the batched path is compared "
          "with this)")
    flights, steps, wall = batched(spec)
    print(_line("batched, in process (1 core)", flights, steps, wall)
          + f"  ({steps / wall / base:.1f}x baseline)")
    rates = {}
    for n in sizes:
        flights, steps, wall = on_cluster(spec, n)
        rates[n] = steps / wall
        print(_line(f"LocalCluster, {n} worker{'s' if n > 1 else ''}", flights, steps, wall)
              + f"  ({rates[n] / base:.2f}x baseline)")
    if 1 in rates:
        for n in sizes:
            if n > 1:
                print(f"  scaling efficiency {n} workers over 1: "
                      f"{rates[n] / rates[1] / n:.0%}")
    print("  (timings on a shared machine are noisy)")
    return 0
