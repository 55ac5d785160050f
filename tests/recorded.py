"""What the flight controller's parts are asked during real flights, for the compiled twins' tests.

:func:`calls` flies a scenario in-process (:func:`eigenquad.sim.fly`, control at 250 Hz) and
records, in the order they happen, the arguments and results of the calls the control tick makes
to its parts: the position loop, the heading reference, the recovery law, the allocation and the
motor-model inverse, and the controller's resets (which clear the recovery's flag directly).  The
recording wraps the real methods and changes nothing they compute.  Flights are cached for the
test session: the mixer, position and recovery tests read the same ones.
"""

from __future__ import annotations

import functools
from dataclasses import replace

from companion.controller import FlightController
from companion.heading import HeadingReference
from companion.position import PositionController
from companion.recovery import Recovery
from eigenquad.sim import fly
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe
from mixer.allocation import Allocation, Mixer

AIRFRAMES = ("default", "quad-x", "heavy-x")
SCENARIOS = ("tumble", "flip", "upset")
CONTROL_EVERY = 4  # physics steps per tick: 250 Hz at 1 kHz
DT = 0.004  # s, the control period that gives
DURATION = 4.0  # s of each scenario: the upset, the recovery and the settling

_HOOKS = (
    (FlightController, "reset", "fc_reset"),
    (PositionController, "update", "position_update"),
    (PositionController, "reset", "position_reset"),
    (HeadingReference, "update", "heading_update"),
    (HeadingReference, "reset", "heading_reset"),
    (Recovery, "engaged", "recovery_engaged"),
    (Recovery, "update", "recovery_update"),
    (Allocation, "thrusts", "thrusts"),
    (Allocation, "forward", "forward"),
    (Mixer, "commands_for", "commands_for"),
)


@functools.cache
def calls(airframe: str, scenario: str, seed: int = 3) -> tuple:
    """The recorded calls of one flight: ``(name, args, result)`` tuples in call order.

    Parameters
    ----------
    airframe, scenario : str
        Names as the command line takes them.
    seed : int
        The flight's seed.
    """
    log: list = []
    saved = []

    def wrap(cls, method, name):
        real = getattr(cls, method)

        def recording(self, *args, **kwargs):
            args = tuple(tuple(a) if isinstance(a, list) else a for a in args)
            at = len(log)  # in the order the calls begin (a reset's inner calls come after it)
            log.append(None)
            result = real(self, *args, **kwargs)
            log[at] = (name, args + tuple(kwargs.values()), result)
            return result

        saved.append((cls, method, real))
        setattr(cls, method, recording)

    for cls, method, name in _HOOKS:
        wrap(cls, method, name)
    try:
        sc = load_scenario(scenario)
        fly(replace(sc, duration=DURATION), load_airframe(airframe), seed=seed,
            control_every=CONTROL_EVERY)
    finally:
        for cls, method, real in reversed(saved):
            setattr(cls, method, real)
    return tuple(log)


def flights():
    """Every (airframe, scenario) pair the tests replay."""
    return [(a, s) for a in AIRFRAMES for s in SCENARIOS]
