"""The way back after an upset (companion.return_path): it starts at the vehicle's state, never asks
for more than its bound, arrives without overshoot and hands the set-point back without a jump."""

from __future__ import annotations

import math

import pytest

from companion.position import PositionController, PositionLimits
from companion.return_path import ReturnPath

G = 9.80665
DT = 0.004
HOLD = (0.0, 0.0, -10.0)


def _path(limits=PositionLimits()):
    kp, kv, _ = PositionController(DT, G, limits).gains
    return ReturnPath(DT, kp, kv, limits.return_share, limits.return_done, limits.return_time)


def _fly(path, floor, seconds=10.0):
    """Advance the reference until it ends: (north positions, accelerations, ticks)."""
    north, accel = [], []
    for tick in range(round(seconds / DT)):
        if not path.follows(HOLD, (0.0, 0.0, 0.0)):
            return north, accel, tick
        north.append(path.position[0])
        accel.append(math.hypot(*path.advance(floor)))
    return north, accel, None


def test_a_drift_is_stopped_at_its_bound_and_flown_back_without_overshoot():
    """1.5 m/s away from the point, 0.2 m off: the bound while braking is the drift over T
    (1.9 m/s²), the reference stops about v²/2a further out, comes back at less (what flies the
    offset in 3 T) and ends within 5 mm, never crossing the point by more than 1 cm."""
    limits = PositionLimits()
    path = _path(limits)
    path.start((0.2, 0.0, -10.0), (1.5, 0.0, 0.0), HOLD)
    floor = G * math.tan(limits.return_tilt)  # 0.51 m/s²: level hover, no vertical demand
    north, accel, ticks = _fly(path, floor)
    t = limits.return_time
    bound = max(1.5 / t, 4.0 * 0.2 / t**2, floor)
    assert max(accel) <= bound + 1e-12
    assert max(accel) == pytest.approx(bound)  # braking uses it
    out = max(north)
    assert out == pytest.approx(0.2 + 1.5**2 / (2 * bound), abs=0.02)
    turn = north.index(out)
    back = max(4.0 * out / (3.0 * t) ** 2, floor)  # the way back's bound
    assert max(accel[turn + 1:]) <= back + 1e-12
    assert min(north) > -0.01
    assert ticks is not None and ticks * DT < 10.0 * t  # it arrives, and ends
    assert abs(north[-1]) < limits.return_done
    assert not path.active


def test_a_small_drift_is_flown_back_at_the_level_tilt():
    """0.3 m/s: the drift would allow 0.375 m/s²; the floor (3° of tilt) is what it may use."""
    limits = PositionLimits()
    path = _path(limits)
    path.start((0.0, 0.0, -10.0), (0.0, 0.3, 0.0), HOLD)
    floor = G * math.tan(limits.return_tilt)
    _, accel, ticks = _fly(path, floor)
    assert max(accel) == pytest.approx(floor)
    assert ticks is not None


def test_a_new_set_point_ends_the_way_back():
    path = _path()
    path.start((0.5, 0.0, -10.0), (1.0, 0.0, 0.0), HOLD)
    assert path.follows(HOLD, (0.0, 0.0, 0.0))
    path.advance(1.0)
    assert not path.follows((3.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    assert not path.active


def test_after_an_upset_the_position_loop_brakes_gently_and_keeps_its_trim():
    """At the hand-back a vehicle at its point drifting 1 m/s north: the LQR alone asks
    −k_v · 1 m/s = −3.7 m/s² (21° of tilt); the way back starts at the vehicle's state (no
    tracking error) and asks its bound, 1.25 m/s² (the drift over T = 0.8 s: 7.3°).  The trim
    the integral has learnt stays in the command and does not learn while the path flies."""
    limits = PositionLimits()
    pc = PositionController(DT, G, limits)
    pc.integral = [0.2, -0.1, 0.0]
    kp, kv, ki = pc.gains
    state = ((0.0, 0.0, -10.0), (1.0, 0.0, 0.0))
    ordinary = pc.update(*state, HOLD, upset=True, upright=False)  # the law still far from up
    assert ordinary[0] == pytest.approx(-kv * 1.0 - ki * 0.2)
    assert pc.integral == [0.2, -0.1, 0.0]  # moving: no learning
    ax, ay, _ = pc.update(*state, HOLD, upset=True, upright=True)
    assert ax == pytest.approx(-1.0 / limits.return_time - ki * 0.2)
    assert ay == pytest.approx(ki * 0.1)
    # Handed back: the path flies on from where it started, the trim unchanged.
    for _ in range(100):
        pc.update((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), HOLD)
    assert pc.path.active and pc.integral == [0.2, -0.1, 0.0]


def test_without_an_upset_the_loop_is_the_lqr_on_the_set_point():
    pc = PositionController(DT, G, PositionLimits())
    kp, kv, _ = pc.gains
    ax, _, _ = pc.update((0.1, 0.0, -10.0), (1.0, 0.0, 0.0), HOLD, integrate=False)
    assert ax == pytest.approx(-kp * 0.1 - kv * 1.0)
    assert not pc.path.active
