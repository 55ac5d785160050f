"""The emulated autopilot (``eigenquad plant --emulate``): what its loops cost a physics step,
against the physics alone in the same run, and how its rate loop answers a body-rate step on
each airframe (the inner loop a companion's rate commands go through).

In process, no network: the plant's physics with the emulation's :class:`Emulation` flying
OFFBOARD rate set-points, its host a minimal stand-in for the plant process (plant, arming and
messages only).
"""

from __future__ import annotations

import io
import math
import time

from eigenquad.cli import OneLineParser
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe
from sitl_plant.emulation import Emulation
from sitl_plant.plant import Plant


class _Host:
    """What :class:`Emulation` uses of the plant process: the plant, arming, messages."""

    def __init__(self, plant):
        self.plant, self.n, self.out = plant, plant.n, io.StringIO()  # its notes unread
        self.armed, self.failsafe_events = True, 0

    def _say(self, severity, text):
        pass

    def _set_armed(self, armed):
        self.armed = armed


def _offboard(airframe, kind: str = "px4"):
    plant = Plant.from_scenario(load_scenario("hover"), airframe, 0, noise=False)
    emulation = Emulation(_Host(plant), kind)
    emulation.enter(emulation.modes[(6, 0)] if kind == "px4" else emulation.modes[4])
    emulation.guided_options = 8
    emulation.guided_flying = True
    return plant, emulation


def step_cost(airframe, steps: int, rounds: int) -> tuple[float, float]:
    """Best per-step wall time (s) of the physics alone and of emulation + physics.

    Parameters
    ----------
    airframe : Airframe
        The vehicle.
    steps : int
        Physics steps a round.
    rounds : int
        Alternated rounds of each; the best of each is kept.

    Returns
    -------
    tuple of 2 float
        s a step: physics alone, emulation and physics.
    """
    bare, emulated = [], []
    for _ in range(rounds):
        plant = Plant.from_scenario(load_scenario("hover"), airframe, 0, noise=False)
        t0 = time.perf_counter()
        for _ in range(steps):
            plant.step()
        bare.append((time.perf_counter() - t0) / steps)
        plant, e = _offboard(airframe)
        t0 = time.perf_counter()
        for _ in range(steps):
            e.sp_rates, e.sp_thrust = (0.1, 0.0, 0.0), e.hover
            e._stamp()
            e.step()
            plant.step()
        emulated.append((time.perf_counter() - t0) / steps)
    return min(bare), min(emulated)


def rate_step(airframe, axis: int, size: float = 1.0) -> tuple[float, float]:
    """Time to 90 % and overshoot of the emulated rate loop for a body-rate step.

    Parameters
    ----------
    airframe : Airframe
        The vehicle.
    axis : int
        0 roll, 1 pitch, 2 yaw.
    size : float
        Step, rad/s.

    Returns
    -------
    tuple of 2 float
        s to 90 % of the step, overshoot in % of it (over 0.5 s).
    """
    plant, e = _offboard(airframe)
    sp = [0.0, 0.0, 0.0]
    sp[axis] = size
    rise, peak = math.nan, 0.0
    for k in range(500):
        e.sp_rates, e.sp_thrust = tuple(sp), e.hover
        e._stamp()
        e.step()
        plant.step()
        w = plant.body_rates[axis]
        if math.isnan(rise) and w >= 0.9 * size:
            rise = (k + 1) * plant.dt
        peak = max(peak, w)
    return rise, 100.0 * (peak - size) / size


def main(argv: list[str] | None = None) -> int:
    """Run the emulation benchmark and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench emulation", description=__doc__.split("\n")[0])
    p.add_argument("--airframes", default="default,quad-x,heavy-x", metavar="A,B",
                   help="airframes of the rate-step table (default default,quad-x,heavy-x)")
    p.add_argument("--steps", type=int, default=3000, help="physics steps a timing round")
    p.add_argument("--rounds", type=int, default=5, help="alternated timing rounds")
    args = p.parse_args(argv)
    default = load_airframe("default")
    bare, emulated = step_cost(default, args.steps, args.rounds)
    print(f"cost a physics step (default airframe, best of {args.rounds} alternated rounds of "
          f"{args.steps}): physics {bare * 1e6:.1f} us, emulation + physics "
          f"{emulated * 1e6:.1f} us; the emulation costs {(emulated - bare) * 1e6:.1f} us "
          f"(ratio {emulated / bare:.2f})")
    print("rate loop, 1 rad/s step: airframe | roll 90 % s, overshoot % | pitch | yaw")
    for name in args.airframes.split(","):
        af = load_airframe(name)
        cells = [rate_step(af, axis) for axis in range(3)]
        print(f"  {name:10s} | " + " | ".join(f"{r:.3f} s, {o:4.1f} %" for r, o in cells))
    return 0
