"""The position loop's promises (README): the tilt limit, the acceleration limits, and an
integral trim that learns only near the set-point and at rest (no windup on a move)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.position import PositionController, PositionLimits

G = 9.80665
DT = 0.004


@pytest.mark.parametrize("max_tilt_deg", (35.0, 10.0))
def test_the_commanded_acceleration_never_asks_for_more_tilt_than_the_limit(max_tilt_deg):
    limits = PositionLimits(max_tilt=math.radians(max_tilt_deg))
    pc = PositionController(DT, G, limits)
    rng = np.random.default_rng(4)
    reached = 0.0
    for _ in range(2000):
        p, v = rng.normal(0, 20, 3), rng.normal(0, 10, 3)
        ax, ay, az = pc.update(tuple(p), tuple(v), (0.0, 0.0, -10.0), integrate=False)
        horizontal = math.hypot(ax, ay)
        # The thrust vector m(a − g e3) is tilted by atan(|a_h| / (g − a_z)) from vertical.
        tilt = math.atan2(horizontal, G - az)
        assert tilt <= limits.max_tilt + 1e-12
        assert horizontal <= limits.max_horizontal_accel + 1e-12
        assert -limits.max_up_accel - 1e-12 <= az <= limits.max_down_accel + 1e-12
        reached = max(reached, tilt)
    assert reached == pytest.approx(limits.max_tilt, rel=1e-9)  # the limit itself is reached


def test_the_limit_is_active_on_a_large_error():
    limits = PositionLimits(max_tilt=math.radians(10.0))
    pc = PositionController(DT, G, limits)
    ax, ay, az = pc.update((-50.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, -10.0), integrate=False)
    assert az == 0.0
    assert math.atan2(math.hypot(ax, ay), G - az) == pytest.approx(math.radians(10.0), rel=1e-12)
    assert ax > 0.0 and ay == 0.0  # towards the set-point


def test_no_integral_windup_on_a_move_and_a_bounded_trim_at_rest():
    limits = PositionLimits()
    pc = PositionController(DT, G, limits)
    target = (0.0, 0.0, -10.0)
    # A long move: far from the set-point, or fast: the integral does not learn.
    for k in range(2500):  # 10 s
        pc.update((3.0 - k * 1e-3, 0.0, -10.0), (-0.25, 0.0, 0.0), target)
    assert pc.integral == [0.0, 0.0, 0.0]
    for _ in range(2500):  # near the set-point but moving faster than integral_speed
        pc.update((0.1, 0.0, -10.0), (0.5, 0.0, 0.0), target)
    assert pc.integral == [0.0, 0.0, 0.0]
    # At rest near the set-point: it learns e dt per tick ...
    pc.update((0.1, -0.2, -10.0), (0.0, 0.0, 0.0), target)
    assert pc.integral == pytest.approx([0.1 * DT, -0.2 * DT, 0.0], abs=1e-15)
    # ... and no further than its limit, however long the error stays.
    for _ in range(100_000):
        pc.update((0.1, -0.2, -10.0), (0.0, 0.0, 0.0), target)
    assert pc.integral == pytest.approx([limits.integral_limit, -limits.integral_limit, 0.0])
    # integrate=False (a landing, an attitude set-point) freezes it.
    before = list(pc.integral)
    pc.update((-0.1, 0.1, -10.0), (0.0, 0.0, 0.0), target, integrate=False)
    assert pc.integral == before
