"""What the flight controller's parts are asked during real flights, for the compiled twins' tests.

:func:`calls` flies a scenario in-process (:func:`eigenquad.sim.fly`, control at 250 Hz) and
records, in the order they happen, the arguments and results of the calls the control tick makes
to its parts: the position loop, the heading reference, the recovery law, the allocation and the
motor-model inverse, the desired thrust and attitude (companion.eigenaxis), and the controller's
resets (which clear the recovery's flag directly).  The recording wraps the real functions and
changes nothing they compute.  Flights are cached for the test session: the mixer, position,
recovery and eigenaxis tests read the same ones.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np

from companion import controller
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
    (controller, "desired_thrust", "desired_thrust"),
    (controller, "desired_attitude", "desired_attitude"),
    (controller, "heading_frame", "heading_frame"),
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

    def wrap(owner, attribute, name):
        real = getattr(owner, attribute)
        method = isinstance(owner, type)  # a class's function: its first argument is self

        def recording(*args, **kwargs):
            at = len(log)  # in the order the calls begin (a reset's inner calls come after it)
            log.append(None)
            result = real(*args, **kwargs)
            args = tuple(tuple(a) if isinstance(a, list) else a for a in args[method:])
            log[at] = (name, args + tuple(kwargs.values()), result)
            return result

        saved.append((owner, attribute, real))
        setattr(owner, attribute, recording)

    for owner, attribute, name in _HOOKS:
        wrap(owner, attribute, name)
    try:
        sc = load_scenario(scenario)
        fly(replace(sc, duration=DURATION), load_airframe(airframe), seed=seed,
            control_every=CONTROL_EVERY)
    finally:
        for owner, attribute, real in reversed(saved):
            setattr(owner, attribute, real)
    return tuple(log)


def flights():
    """Every (airframe, scenario) pair the tests replay."""
    return [(a, s) for a in AIRFRAMES for s in SCENARIOS]


def identical(a, b) -> bool:
    """Bit for bit: the same floats, zeros of the same sign (``==`` alone takes −0.0 for 0.0).

    Parameters
    ----------
    a, b : float or sequence of float
        Compared as float64 arrays.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and a.tobytes() == b.tobytes()
