"""The compiled heading reference and recovery law (companion.recovery_kernel) give the Python
objects' floats exactly.

Every call the control tick made to the heading reference and the recovery law in ``tumble``,
``flip`` and ``upset`` flights on three airframes (entering the law, flying it upside down and
spinning, handing back, the heading's turn after) is replayed through a fresh Python controller's
objects and the compiled functions: outputs and the whole state must be equal (``==``) after every
call, and equal to the flight's.  Random calls follow: every attitude, thrust directions near and
at 180°, spins and tumbles fast and slow, headings near ±π.  As physics: the law's command closes
the thrust-axis error (it turns body +z toward the desired direction).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import recorded

from companion import recovery_kernel as rk
from companion.controller import ControllerConfig, FlightController
from companion.recovery import thrust_axis_error
from eigenquad_core import quaternion as quat
from mixer.airframe import load_airframe


def _controller(name: str) -> FlightController:
    return FlightController(load_airframe(name), recorded.DT, ControllerConfig())


def _same_state(s, fc) -> bool:
    """The compiled state equals the Python objects' (k compared only where it is set)."""
    ref = rk.state(fc)
    if s[4] == 1.0 and ref[4] == 1.0:
        return recorded.identical(s, ref)
    return recorded.identical(s[:5], ref[:5]) and recorded.identical(s[7], ref[7])


def _replay(fc, s, p, name, args):
    """One call through both; (python result, compiled result)."""
    if name == "heading_reset":
        fc.heading.reset(*args)
        return None, rk.heading_reset(s, p, *args)
    if name == "heading_update":
        return fc.heading.update(*args), rk.heading_update(s, p, *args)
    if name == "recovery_engaged":
        q, direction, rates = args
        return (fc.recovery.engaged(q, direction, rates),
                rk.recovery_engaged(s, p, *q, *direction, *rates))
    if name == "recovery_update":
        q, direction, rates, accel, spin = args
        return (fc.recovery.update(q, direction, rates, accel, spin),
                rk.recovery_update(s, p, *q, *direction, *rates, *accel, spin))
    raise AssertionError(name)


@pytest.mark.parametrize("airframe,scenario", recorded.flights())
def test_flown_calls_give_the_same_commands_and_state(airframe, scenario):
    fc = _controller(airframe)
    p, s = rk.params(fc), rk.state(fc)
    counts = dict.fromkeys(("heading_reset", "heading_update", "recovery_engaged",
                            "recovery_update"), 0)
    kept = 0  # updates upside down that kept (turned) the axis
    for name, args, result in recorded.calls(airframe, scenario):
        if name == "fc_reset":
            fc.recovery.active = False  # what FlightController.reset does besides its calls
            s[3] = 0.0
            continue
        if name not in counts:
            continue
        had_axis = fc.recovery.axis is not None
        python, compiled = _replay(fc, s, p, name, args)
        assert python == result
        if name != "heading_reset":
            assert recorded.identical(compiled, python), (name, args)
        assert _same_state(s, fc), (name, args)
        counts[name] += 1
        if name == "recovery_update":
            d = thrust_axis_error(args[0], args[1])[1]
            kept += had_axis and math.hypot(d[0], d[1]) <= math.sin(math.radians(10)) \
                and d[2] <= 0.0
    assert counts["recovery_engaged"] > 900 and counts["recovery_update"] > 0
    assert counts["heading_update"] > 0
    if scenario == "flip":
        assert kept > 0  # 180° away: the axis carried over from tick to tick


def _random_calls(rng, count):
    for _ in range(count):
        q = quat.normalize(tuple(rng.normal(size=4)))
        kind = rng.integers(4)
        zb = np.array(quat.body_z(q))
        rates = tuple(rng.normal(size=3) * rng.choice([0.0, 0.1, 1.0, 5.0, 20.0]))
        if kind == 0:  # the direction opposite body +z, within a few degrees
            direction = tuple(-zb + rng.normal(size=3) * rng.choice([0.0, 1e-9, 0.05]))
        elif kind == 1:  # nearly there and slow: the law hands back
            direction = tuple(zb + rng.normal(size=3) * 0.1)
            rates = tuple(rng.normal(size=3) * rng.choice([0.0, 0.1, 0.5]))
        else:
            direction = tuple(rng.normal(size=3) + (0.0, 0.0, 2.0 * kind - 5.0))
        direction = tuple(v * rng.uniform(0.1, 20.0) for v in direction)
        accel = tuple(rng.normal(size=3) * rng.choice([0.0, 10.0, 100.0]))
        yield q, direction, rates, accel, float(rng.normal() * rng.choice([0.0, 0.1, 1.0]))


@pytest.mark.parametrize("airframe", ["default", "quad-x", "heavy-x"])
def test_random_calls_give_the_same_commands_and_state(airframe):
    fc = _controller(airframe)
    p, s = rk.params(fc), rk.state(fc)
    rng = np.random.default_rng(len(airframe))
    entered = left = 0
    for q, direction, rates, accel, spin in _random_calls(rng, 20000):
        was = fc.recovery.active
        python = fc.recovery.engaged(q, direction, rates)
        assert rk.recovery_engaged(s, p, *q, *direction, *rates) is python
        assert _same_state(s, fc)
        entered, left = entered + (python and not was), left + (was and not python)
        if rng.random() < 0.8:  # the law flies while engaged; sometimes also in other states
            python = fc.recovery.update(q, direction, rates, accel, spin)
            assert recorded.identical(
                rk.recovery_update(s, p, *q, *direction, *rates, *accel, spin), python)
            assert _same_state(s, fc)
        if rng.random() < 0.05:
            fc.recovery.active = False
            s[3] = 0.0
    assert entered > 1000 and left > 500


def test_random_headings_give_the_same_floats():
    fc = _controller("quad-x")
    p, s = rk.params(fc), rk.state(fc)
    assert s[0] == 0.0  # no heading before the first call
    rng = np.random.default_rng(9)
    target = 0.0
    for k in range(40000):
        if k % 200 == 0:  # a new set-point, often across ±π
            target = float(rng.choice([math.pi, -math.pi, rng.uniform(-4.0, 4.0)]))
        if k % 997 == 0:
            yaw, rate = float(rng.uniform(-math.pi, math.pi)), float(rng.normal() * 3.0)
            fc.heading.reset(yaw, rate)
            rk.heading_reset(s, p, yaw, rate)
        assert recorded.identical(rk.heading_update(s, p, target), fc.heading.update(target))
        assert recorded.identical(s[:3], rk.state(fc)[:3])


def test_the_law_turns_the_thrust_axis_toward_the_desired_one():
    """From rest with the thrust axis 90° off, the command's tilt part turns body +z toward the
    desired direction: ``d/dt cos θ > 0`` for the rates it builds."""
    fc = _controller("default")
    p, s = rk.params(fc), rk.state(fc)
    rng = np.random.default_rng(4)
    for _ in range(200):
        q = quat.normalize(tuple(rng.normal(size=4)))
        zb = np.array(quat.body_z(q))
        side = np.cross(zb, rng.normal(size=3))
        direction = tuple(side / np.linalg.norm(side))
        s[3] = 0.0
        assert rk.recovery_engaged(s, p, *q, *direction, 0.0, 0.0, 0.0)
        accel = rk.recovery_update(s, p, *q, *direction, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        # A small rate along the command: body z moves by (ω dt) × z_b in body axes.
        d_body = np.array(quat.rotate_inverse(q, direction))
        dz = np.cross(np.array(accel) * 1e-3, (0.0, 0.0, 1.0))
        assert float(np.dot(dz, d_body)) > 0.0
        s[4] = 0.0
