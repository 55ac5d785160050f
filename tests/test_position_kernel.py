"""The compiled position loop (companion.position_kernel) gives the Python loop's floats exactly.

Every tick of ``tumble``, ``flip`` and ``upset`` flights on three airframes is replayed through a
fresh Python loop and the compiled one, resets included: accelerations and the integral must be
equal (``==``) after every call, and equal to the flight's.  Random ticks follow, with errors and
speeds from inside the integral's window to far beyond the clips, falls that use the arrest
margin, and ``integrate=False``.  As physics: the output keeps the tilt and acceleration limits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import recorded

from companion import position_kernel as pk
from companion.controller import ControllerConfig, FlightController
from mixer.airframe import load_airframe


def _controller(name: str) -> FlightController:
    return FlightController(load_airframe(name), recorded.DT, ControllerConfig())


def _both(pc, s, p, args, integrate=True):
    position, velocity, target, target_velocity, *flags = args
    upset, upright = flags if flags else (False, True)  # as the controller calls it, after upsets
    python = pc.update(position, velocity, target, target_velocity, integrate, upset=upset,
                       upright=upright)
    compiled = pk.update(s, p, *position, *velocity, *target, *target_velocity, integrate, upset,
                         upright)
    return python, compiled


@pytest.mark.parametrize("airframe,scenario", recorded.flights())
def test_flown_ticks_give_the_same_accelerations_and_integral(airframe, scenario):
    pc = _controller(airframe).position
    p, s = pk.params(pc), pk.state(pc)
    ticks = integrating = ways = 0
    for name, args, result in recorded.calls(airframe, scenario):
        if name == "position_reset":
            pc.reset()
            pk.reset(s)
        elif name == "position_update":
            before = list(pc.integral)
            python, compiled = _both(pc, s, p, args)
            assert recorded.identical(python, result)
            assert recorded.identical(compiled, python), args
            assert recorded.identical(s, pk.state(pc))  # the integral and the way back
            ticks += 1
            ways += pc.path.active
            integrating += pc.integral != before
        else:
            continue
    assert ticks > 900
    assert integrating > 0  # the flights settle: the integral's path is exercised
    assert ways > 0  # every one of these upsets flies the way back


@pytest.mark.parametrize("airframe", ["default", "heavy-x"])
def test_random_ticks_give_the_same_accelerations_and_integral(airframe):
    pc = _controller(airframe).position
    p, s = pk.params(pc), pk.state(pc)
    lim = pc.limits
    rng = np.random.default_rng(5)
    capped = arresting = ways = 0
    for k in range(30000):
        scale = rng.choice([0.01, 0.1, 1.0, 10.0])
        args = (tuple(rng.normal(size=3) * scale), tuple(rng.normal(size=3) * scale),
                tuple(rng.normal(size=3) * 0.1), tuple(rng.normal(size=3) * 0.1 * scale))
        integrate = bool(k % 7)
        flags = (k % 40 < 4, bool(k % 3))  # an upset now and then, upright or not
        python, compiled = _both(pc, s, p, args + flags, integrate)
        assert recorded.identical(compiled, python), args
        assert recorded.identical(s, pk.state(pc))
        ways += pc.path.active
        an, ae, ad = compiled
        assert -pc.arrest_accel <= ad <= lim.max_down_accel
        cap = min(lim.max_horizontal_accel, (pc.gravity - ad) * math.tan(lim.max_tilt))
        assert math.hypot(an, ae) <= cap * (1.0 + 1e-15)
        capped += math.hypot(an, ae) >= cap * (1.0 - 1e-12)
        arresting += ad < -lim.max_up_accel
        if k % 1000 == 999:
            pc.reset()
            pk.reset(s)
    assert capped > 1000 and arresting > 100 and ways > 1000
