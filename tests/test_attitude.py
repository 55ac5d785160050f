"""Attitude set-points and the slew reference: the numbers a pilot would check.

The reference may ask of the rotors what they have about its axis less the derived margin
(companion/attitude.py), never more, and never turns faster than max_rate; the eigenaxis rotation
takes the shortest path (path ratio ≤ 1.02) on the shipped and on seeded random targets, and the
fair Euler baseline (Euler error through the ZYX kinematics) reaches a 157° mixed-axis target.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.attitude import euler_error, lag_mismatch, slew_lag_margin
from companion.controller import FlightController
from companion.eigenaxis import shortest_error
from eigenquad.bench_control import (
    TARGET_DURATION,
    attitude_scenario,
    attitude_targets,
    fly_attitude_pair,
)
from eigenquad.metrics import evaluate
from eigenquad.sim import fly
from eigenquad_core import quaternion as quat
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

AIRFRAMES = ("default", "quad-x", "heavy-x")
SHIPPED = ("attitude", "attitude-large")
RANDOM_TARGETS = 8  # per airframe, of the bench's seeded 50 (seed 1)


def _size(v) -> float:
    return math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)


def _share(fc, v) -> float:
    """|v| as a share of the rotors' authority about v's own direction."""
    n = _size(v)
    return 0.0 if n < 1e-9 else n / fc.authority((v[0] / n, v[1] / n, v[2] / n))


def slew(airframe: str, target, seconds: float = 3.0):
    """The reference flown by a vehicle that tracks it exactly, from level rest; per tick:
    (reference accel share, command share, output share, rate, remaining angle along the initial
    eigenaxis, remaining angle off it)."""
    fc = FlightController(load_airframe(airframe), 0.001)
    ac = fc.attitude
    ac.reset(quat.IDENTITY, (0.0, 0.0, 0.0))
    axis = np.array(shortest_error(quat.IDENTITY, target))
    axis /= np.linalg.norm(axis)
    rows = []
    for _ in range(round(seconds / fc.dt)):
        v = ac.update(ac.reference, ac.reference_rate, target)
        ac.achieved(v)
        # The remaining rotation in the start frame (body = NED at the start).
        left = np.array(quat.rotate(ac.reference, shortest_error(ac.reference, target)))
        along = float(left @ axis)
        rows.append((_share(fc, ac.reference_accel), _share(fc, ac.command), _share(fc, v),
                     _size(ac.reference_rate), along, float(np.linalg.norm(left - along * axis))))
    return fc, np.array(rows)


SLEW_TARGETS = {
    "yaw 179°": quat.from_yaw(math.radians(179.0)),
    "roll 180°": quat.from_rotation_vector((math.pi, 0.0, 0.0)),
    "mixed 157°": load_scenario("attitude-large").setpoints[-1].attitude,
    "mixed 84°": load_scenario("attitude").setpoints[-1].attitude,
}


@pytest.mark.parametrize("airframe", AIRFRAMES)
@pytest.mark.parametrize("name", SLEW_TARGETS)
def test_slew_stays_inside_the_authority_less_the_margin_and_below_max_rate(airframe, name):
    fc, rows = slew(airframe, SLEW_TARGETS[name])
    limit = 1.0 - slew_lag_margin(fc.airframe)
    accel, command, output, rate, along, off = rows.T
    assert command.max() <= limit + 1e-9  # what the reference asks of the rotors
    assert accel.max() <= limit * 1.005  # its angular acceleration, a lag of the command
    assert output.max() <= limit * 1.005  # the LQR's command, tracking it exactly
    assert command.max() >= 0.8 * limit  # and it does use the authority: not a fixed half
    assert rate.max() <= fc.config.slew.max_rate * 1.001
    # About the eigenaxis all the way (within 0.5°); the braking curve lands on the target by
    # 3 s without passing it (by more than 0.02°).
    assert math.degrees(off.max()) < 0.5
    assert math.degrees(along.min()) > -0.02
    assert math.degrees(abs(along[-1]) + off[-1]) < 0.05


def test_lag_margin_is_zero_for_a_symmetric_motor_and_grows_with_the_asymmetry():
    assert lag_mismatch(0.02, 0.02) == pytest.approx(0.0, abs=1e-12)
    assert 0.0 < lag_mismatch(0.0125, 0.025) < lag_mismatch(0.01, 0.04) < 0.5
    assert lag_mismatch(0.0125, 0.025) == pytest.approx(lag_mismatch(0.02, 0.04))  # a shape


def test_euler_error_is_the_rotation_vector_for_small_errors():
    """W(φ, θ) Δ(Euler) is the body rotation to first order, anywhere away from gimbal lock."""
    rng = np.random.default_rng(6)
    for _ in range(30):
        e = rng.uniform([-3.0, -1.3, -3.0], [3.0, 1.3, 3.0])
        q = quat.from_euler(*e)
        target = quat.mul(q, quat.from_rotation_vector(tuple(rng.normal(size=3) * 1e-3)))
        assert np.allclose(euler_error(q, target), shortest_error(q, target), atol=1e-5)


def _angle(target) -> float:
    return math.degrees(quat.angle_between(quat.IDENTITY, target))


@pytest.mark.parametrize("airframe", AIRFRAMES)
@pytest.mark.parametrize("scenario", SHIPPED)
def test_eigenaxis_path_ratio_on_the_shipped_targets(airframe, scenario):
    target = load_scenario(scenario).setpoints[-1].attitude
    eigen, euler = fly_attitude_pair(target, load_airframe(airframe), seed=1)
    assert eigen["path_ratio"] <= 1.02
    assert eigen["final_attitude_error"] < 2.0 and not eigen["crashed"]
    # The fair Euler baseline gets there too (within 2°, to stay), by a path no shorter.
    assert euler["settle_time"] < 6.0 and euler["final_attitude_error"] < 2.0
    assert euler["path_ratio"] >= eigen["path_ratio"]


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_eigenaxis_path_ratio_on_random_targets(airframe):
    """The first of the bench's seeded random targets (30-175°, any axis): the shortest path;
    the Euler baseline on all 50 is the bench's (``eigenquad bench control``)."""
    af = load_airframe(airframe)
    for angle, target in attitude_targets(RANDOM_TARGETS, seed=1):
        assert 30.0 <= _angle(target) <= 175.0 and _angle(target) == pytest.approx(angle)
        flight = fly(attitude_scenario(target, TARGET_DURATION["eigenaxis"]), af, seed=1)
        m = evaluate(flight)
        assert m["path_ratio"] <= 1.02, (angle, m)
        assert m["settle_time"] < 2.5 and not m["crashed"], (angle, m)
