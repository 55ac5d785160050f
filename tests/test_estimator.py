"""The estimator's promises (README): a cold start aligns from the accelerometer and the
magnetometer, and the gyro bias is learnt while the vehicle sits still, on noise-free samples
made here from a known attitude."""

from __future__ import annotations

import math

import pytest

from companion.estimator import Estimator
from eigenquad_core import quaternion as quat
from eigenquad_core.environment import DEFAULT_HOME, field_ned
from eigenquad_core.samples import ImuSample, PositionSample

G = 9.80665
RATE = 1000.0  # Hz, IMU
FIX_EVERY = 100  # IMU samples per position fix (10 Hz)
FIELD = field_ned(*DEFAULT_HOME, declination=0.0)  # the estimator's default: no declination


def at_rest(q, t: float, gyro_bias=(0.0, 0.0, 0.0)) -> ImuSample:
    """What a still IMU at attitude q measures: gravity's reaction and the earth's field, body
    axes, and only its bias on the gyro."""
    accel = quat.rotate_inverse(q, (0.0, 0.0, -G))
    mag = quat.rotate_inverse(q, FIELD)
    return ImuSample(t, tuple(gyro_bias), accel, mag, 0.0)


@pytest.mark.parametrize("euler_deg", [(0.0, 0.0, 0.0), (10.0, -5.0, 120.0), (-20.0, 15.0, -90.0),
                                       (3.0, 25.0, 179.0)])
def test_cold_start_aligns_tilt_and_heading_from_the_first_sample(euler_deg):
    q = quat.from_euler(*(math.radians(a) for a in euler_deg))
    est = Estimator(G)
    est.start_at_rest(at_rest(q, 0.0), (1.0, 2.0, -0.5))
    e = est.estimate()
    assert math.degrees(quat.angle_between(e.attitude, q)) < 1e-6
    assert e.position == (1.0, 2.0, -0.5) and e.velocity == (0.0, 0.0, 0.0)


def test_gyro_bias_is_learnt_at_rest_and_the_attitude_held():
    """A still vehicle whose gyro reads a constant bias: the estimator learns the bias (its
    rates go to zero) and the attitude stops moving, where integrating the raw gyro would turn
    it by |bias| t (82° in this minute).

    What it cannot do at rest: the tilt error made while the bias was still being learnt stays,
    taken up by the accelerometer-bias estimate, which only a turn tells apart from tilt (about
    1.2° of tilt here, and 2.5° of heading from projecting the magnetometer with that tilt).
    """
    bias = (0.01, -0.02, 0.008)  # rad/s
    q = quat.from_euler(math.radians(5.0), math.radians(-3.0), math.radians(40.0))
    est = Estimator(G)
    est.start_at_rest(at_rest(q, 0.0), (0.0, 0.0, -10.0))
    errors = {}
    n = int(60.0 * RATE)
    for k in range(1, n + 1):
        t = k / RATE
        est.predict(at_rest(q, t, bias))
        if k % FIX_EVERY == 0:
            est.correct_position(PositionSample(t, (0.0, 0.0, -10.0), (0.0, 0.0, 0.0)))
        if k % int(20 * RATE) == 0:
            errors[round(t)] = math.degrees(quat.angle_between(est.estimate().attitude, q))
    for learnt, true in zip(est.bias, bias):
        assert learnt == pytest.approx(true, abs=0.02 * max(abs(b) for b in bias))
    assert max(abs(r) for r in est.estimate().rates) < 1e-4  # rad/s, bias-corrected
    assert abs(errors[60] - errors[20]) < 0.05  # degrees: no drift once the bias is learnt
    assert errors[60] < 3.5
    e = est.estimate()
    assert math.dist(e.position, (0.0, 0.0, -10.0)) < 0.01
    assert math.hypot(*e.velocity) < 0.01
