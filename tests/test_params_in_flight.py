"""A parameter set in flight changes the gains, not the state (``FlightController.configure``,
which a PARAM_SET of an ``EQ_*`` value runs between two ticks)."""

from __future__ import annotations

import copy
import dataclasses
import math

from companion.controller import FlightController, Target
from companion.estimator import Estimate
from eigenquad_core import quaternion as quat
from mixer.airframe import load_airframe

DT = 0.004
HOLD = Target(position=(0.0, 0.0, -10.0), yaw=0.3)


def wobble(k: int, tilt_deg: float = 6.0) -> Estimate:
    """A vehicle rocking about the hover point: tilt ``tilt_deg`` about a turning axis."""
    a = math.radians(tilt_deg) * math.sin(0.02 * k)
    return Estimate(k * DT, quat.from_euler(a, -0.5 * a, 0.3 + 0.1 * a),
                    (0.2 * math.cos(0.02 * k), -0.1, 0.05), (0.1 * a, -0.2, -10.0 + a),
                    (0.3, -0.1, 0.05 * a))


def flying() -> FlightController:
    """A controller started, as a flight starts it, from the first estimate."""
    fc = FlightController(load_airframe("default"), DT)
    fc.reset(wobble(0))
    return fc


def fly(fc: FlightController, estimates) -> list[list[float]]:
    return [fc.update(e, HOLD) for e in estimates]


def test_reconfigured_with_its_own_settings_mid_hover_it_flies_on_bit_for_bit():
    """200 ticks into a rocking hover (the attitude loop's integrators and rotor-acceleration
    model non-zero), re-configured with the same settings: the next 200 motor commands are the
    ones it would have sent, exactly."""
    fc = flying()
    fly(fc, (wobble(k) for k in range(200)))
    assert any(abs(v) > 1e-6 for v in fc.attitude.integral)
    assert any(abs(v) > 1e-3 for v in fc.attitude.accel_state)
    other = copy.deepcopy(fc)
    other.configure(other.config)
    later = [wobble(k) for k in range(200, 400)]
    assert fly(other, later) == fly(fc, later)


def test_a_gain_set_mid_hover_keeps_integrators_reference_and_rotor_model():
    """The slew bandwidth halved mid-hover: the state it starts the next tick from is the old
    controller's (reference, its rate, the rotor model, the integrators, the position integral),
    and the first command moves by less than 5 % of hover thrust per motor."""
    fc = flying()
    fly(fc, (wobble(k) for k in range(200)))
    before = copy.deepcopy(fc)
    config = fc.config
    fc.configure(dataclasses.replace(config, slew=dataclasses.replace(
        config.slew, bandwidth=0.5 * config.slew.bandwidth)))
    a, b = fc.attitude, before.attitude
    assert (a.reference, a.reference_rate, a.accel_state, a.integral) == \
        (b.reference, b.reference_rate, b.accel_state, b.integral)
    assert fc.position.integral == before.position.integral
    hover = fly(before, [wobble(200)])[0]
    first = fly(fc, [wobble(200)])[0]
    assert max(abs(x - y) for x, y in zip(first, hover)) < 0.05 * max(hover)


def test_a_gain_set_mid_recovery_lets_the_recovery_carry_on():
    """Upset 120° (the recovery law takes over above 60°), then 30° off and still recovering
    (it hands back below 10°): re-configured there with its own settings, it is still in the
    recovery and commands exactly what it would have; a fresh recovery law would have left it
    to the eigenaxis loop at 30°."""
    fc = flying()
    upset = [Estimate(k * DT, quat.from_euler(math.radians(120.0), 0.0, 0.0), (1.0, 0.0, 0.0),
                      (0.0, 0.0, -10.0), (0.0, 0.0, 0.0)) for k in range(10)]
    fly(fc, upset)
    assert fc.recovery.active
    tilted = [Estimate(k * DT, quat.from_euler(math.radians(30.0), 0.0, 0.0), (0.5, 0.0, 0.0),
                       (0.0, 0.0, -10.0), (0.0, 0.0, 0.0)) for k in range(10, 60)]
    fly(fc, tilted[:5])
    assert fc.recovery.active
    other = copy.deepcopy(fc)
    other.configure(other.config)
    assert other.recovery.active
    assert fly(other, tilted[5:]) == fly(fc, tilted[5:])
