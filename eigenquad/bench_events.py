"""Event benchmark: what scenario events cost the physics step and the closed loop.

``eigenquad bench events`` (or ``python tools/bench_events.py``) flies a hover of ``--duration``
s in-process (default airframe, 250 Hz control, estimator on) with no events and with each kind
of event in force from t = 0 (or one waiting to fire at the end: the cost of an event not yet due),
and steps the plant alone (IMU sampled when due, no controller) the same way.  Every case runs
``--rounds`` times, interleaved, and the least CPU time per physics step is kept (process time:
less disturbed than wall time by other work on a shared machine, still noisy).  Printed: µs per
step and the ratio to the no-event baseline measured in the same run.  Without events the plant
holds no event runner, so that baseline is the code without events.
"""

from __future__ import annotations

import tempfile
import textwrap
import time
from pathlib import Path

from eigenquad.cli import OneLineParser, positive_float
from eigenquad.sim import fly
from eigenquad_core.config import UsageError
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe
from sitl_plant.plant import Plant

CASES = {
    "no events": "",
    "event not yet due": 'kind = "motor"\nt = {late}\nmotor = 1\nefficiency = 0.9',
    "motor efficiency 0.8": 'kind = "motor"\nt = 0.0\nmotor = 1\nefficiency = 0.8',
    "motor stuck at 0.6": 'kind = "motor"\nt = 0.0\nmotor = 1\nstuck = 0.6',
    "wind 5 m/s (drag)": 'kind = "wind"\nt = 0.0\nvelocity = [0.0, 5.0, 0.0]',
    "wind 3 m/s + Dryden 1 m/s": 'kind = "wind"\nt = 0.0\nvelocity = [0.0, 3.0, 0.0]\n'
                                 'turbulence = 1.0',
    "impulse 1 N": 'kind = "impulse"\nt = 0.0\nt_end = {late}\nforce = [1.0, 0.0, 0.0]',
    "gyro bias step": 'kind = "sensor"\nt = 0.0\ngyro_bias = [0.01, 0.0, 0.0]',
}
HOVER = """
name = "bench-events"
duration = {duration}
[initial]
position = [0.0, 0.0, -10.0]
motors = "hover"
[[setpoint]]
t = 0.0
position = [0.0, 0.0, -10.0]
"""


def scenarios(folder: Path, duration: float) -> dict:
    """Each case's scenario, written to ``folder`` and loaded.

    Parameters
    ----------
    folder : Path
        Where the files go.
    duration : float
        s, the hover's length.
    """
    out = {}
    for i, (name, event) in enumerate(CASES.items()):
        text = textwrap.dedent(HOVER.format(duration=duration))
        if event:
            text += "[[event]]\n" + event.format(late=0.95 * duration) + "\n"
        path = folder / f"case{i}.toml"
        path.write_text(text)
        out[name] = load_scenario(str(path))
    return out


def plant_step_cost(scenario, airframe, steps: int) -> float:
    """CPU s per physics step of the plant alone (IMU sampled when due).

    Parameters
    ----------
    scenario, airframe
        What to step.
    steps : int
        How many steps.
    """
    plant = Plant.from_scenario(scenario, airframe, 1)
    plant.step()  # a turbulence generator draws its first block here
    t0 = time.process_time()
    for _ in range(steps):
        if plant.imu_due:
            plant.sample_imu()
        plant.step()
    return (time.process_time() - t0) / steps


def closed_loop_cost(scenario, airframe) -> float:
    """CPU s per physics step of an in-process flight (250 Hz control, estimator on).

    Parameters
    ----------
    scenario, airframe
        What to fly.
    """
    t0 = time.process_time()
    flight = fly(scenario, airframe, seed=1, control_every=4)
    return (time.process_time() - t0) / flight.steps


def main(argv: list[str] | None = None) -> int:
    """Run the event benchmark and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench events", description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=positive_float, default=5.0, metavar="S",
                   help="hover length, s (default 5)")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    p.add_argument("--airframe", default="default", metavar="NAME|PATH")
    args = p.parse_args(argv)
    if args.rounds < 1:
        raise UsageError(f"--rounds {args.rounds}: must be at least 1")
    airframe = load_airframe(args.airframe)
    steps = round(args.duration * 1000)
    with tempfile.TemporaryDirectory() as tmp:
        cases = scenarios(Path(tmp), args.duration)
        plant = dict.fromkeys(cases, float("inf"))
        loop = dict.fromkeys(cases, float("inf"))
        for _ in range(args.rounds):
            for name, sc in cases.items():
                plant[name] = min(plant[name], plant_step_cost(sc, airframe, steps))
                loop[name] = min(loop[name], closed_loop_cost(sc, airframe))
    print(f"event cost, {airframe.name}, {args.duration:g} s hover, least of {args.rounds} "
          "rounds (CPU time; noisy on a shared machine)")
    print(f"{'case':28s} {'plant us/step':>13s} {'ratio':>6s} {'closed loop us/step':>20s} "
          f"{'steps/s':>8s} {'ratio':>6s}")
    for name in cases:
        print(f"{name:28s} {plant[name] * 1e6:13.2f} {plant[name] / plant['no events']:6.2f} "
              f"{loop[name] * 1e6:20.1f} {1.0 / loop[name]:8.0f} "
              f"{loop[name] / loop['no events']:6.2f}")
    return 0
