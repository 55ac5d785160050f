"""eigenquad.metrics on made-up trajectories whose figures are known in closed form.

Every closed-loop test judges a flight by these figures, so each is checked here on a trajectory
written down by hand: a step that overshoots by a known amount, an exponential approach whose
settling time is τ ln(step/band), turns at a constant rate, a detour, a wrap through ±180°.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from eigenquad.metrics import evaluate, format_table
from eigenquad.sim import Flight
from eigenquad_core import quaternion as quat
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

DT = 0.001  # s between samples
HEAD = """
name = "made-up"
duration = {duration}
ground = 0.0
[initial]
position = [0.0, 0.0, -5.0]
attitude = [0.0, 0.0, 0.0]
velocity = [0.0, 0.0, 0.0]
body_rates = [0.0, 0.0, 0.0]
motors = "hover"
[[setpoint]]
t = 0.0
position = [0.0, 0.0, -5.0]
yaw = {yaw0}
"""


def scenario(tmp_path, second: str, duration: float = 5.0, yaw0: float = 0.0):
    path = tmp_path / "made-up.toml"
    path.write_text(HEAD.format(duration=duration, yaw0=yaw0) + "[[setpoint]]\n" + second)
    return load_scenario(str(path))


def flight(sc, t, position, attitude, rates=None) -> Flight:
    n = len(t)
    data = {"time": t, "position": np.asarray(position, dtype=float),
            "velocity": np.zeros((n, 3)), "attitude": np.asarray(attitude, dtype=float),
            "rates": np.zeros((n, 3)) if rates is None else np.asarray(rates, dtype=float),
            "commands": np.zeros((n, 4))}
    return Flight(sc, load_airframe("default"), "eigenaxis", data=data)


def times(duration: float) -> np.ndarray:
    return np.arange(round(duration / DT) + 1) * DT


def level(n: int, yaw: float = 0.0) -> np.ndarray:
    return np.tile(quat.from_yaw(yaw), (n, 1))


def test_step_with_a_known_overshoot_and_settling(tmp_path):
    """2 m north at t = 1; at 2.2 m from t = 2 to 3 (10 % overshoot), at 2.0 m after: settled
    2.0 s after the step; 0.3 m lower for a moment: 0.3 m altitude loss."""
    sc = scenario(tmp_path, "t = 1.0\nposition = [2.0, 0.0, -5.0]\nyaw = 0.0\n")
    t = times(5.0)
    pos = np.tile([0.0, 0.0, -5.0], (len(t), 1))
    pos[(t >= 1.0) & (t < 2.0), 0] = 1.0
    pos[(t >= 2.0) & (t < 3.0 - DT / 2), 0] = 2.2
    pos[t >= 3.0 - DT / 2, 0] = 2.0
    pos[(t > 1.5) & (t < 1.6), 2] = -4.7
    m = evaluate(flight(sc, t, pos, level(len(t))))
    assert m["overshoot"] == pytest.approx(10.0, abs=1e-9)
    assert m["settle_time"] == pytest.approx(2.0, abs=DT)
    assert m["altitude_loss"] == pytest.approx(0.3, abs=1e-12)
    assert m["final_position_error"] == pytest.approx(0.0, abs=1e-12)
    assert m["heading_settle"] == 0.0 and m["level_time"] == 0.0
    # RMS: 0 before the step, 1 m for 1 s (and 0.3 m down for 0.1 s of it), 0.2 m for 1 s, 0
    # after, over 5 s.
    assert m["position_rms"] == pytest.approx(math.sqrt((1.0 + 0.09 * 0.1 + 0.04) / 5.0),
                                              rel=1e-3)


def test_exponential_approach_settles_at_tau_ln_step_over_band(tmp_path):
    tau = 0.4
    sc = scenario(tmp_path, "t = 0.5\nposition = [0.0, 3.0, -5.0]\nyaw = 0.0\n")
    t = times(4.0)
    pos = np.tile([0.0, 0.0, -5.0], (len(t), 1))
    after = t >= 0.5
    pos[after, 1] = 3.0 * (1.0 - np.exp(-(t[after] - 0.5) / tau))
    m = evaluate(flight(sc, t, pos, level(len(t))))
    assert m["settle_time"] == pytest.approx(tau * math.log(3.0 / 0.05), abs=DT)
    assert m["overshoot"] == 0.0


def test_never_settling_is_nan_not_a_number_that_passes(tmp_path):
    sc = scenario(tmp_path, "t = 0.5\nposition = [1.0, 0.0, -5.0]\nyaw = 0.0\n")
    t = times(2.0)
    pos = np.tile([0.0, 0.0, -5.0], (len(t), 1))  # never moves
    m = evaluate(flight(sc, t, pos, level(len(t))))
    assert math.isnan(m["settle_time"])
    assert m["final_position_error"] == pytest.approx(1.0)


def test_tilt_decaying_linearly_is_level_when_within_5_degrees(tmp_path):
    """Roll 30° decaying linearly to 0 at 1.5 s: within 5° from 1.25 s on."""
    sc = scenario(tmp_path, "t = 1.0\nposition = [0.0, 0.0, -5.0]\nyaw = 0.0\n")
    t = times(3.0)
    roll = np.radians(30.0) * np.clip(1.0 - t / 1.5, 0.0, None)
    att = np.array([quat.from_euler(r, 0.0, 0.0) for r in roll])
    m = evaluate(flight(sc, t, np.tile([0.0, 0.0, -5.0], (len(t), 1)), att))
    assert m["level_time"] == pytest.approx(1.25, abs=DT)


def test_heading_turn_at_constant_rate_and_its_path_ratio(tmp_path):
    """A 90° turn at 1 rad/s from t = 1: within 2° at (90° − 2°)/(1 rad/s) after the
    set-point; the path ratio is the angle flown until then over 90°: 1 − 2/90."""
    sc = scenario(tmp_path, "t = 1.0\nposition = [0.0, 0.0, -5.0]\nyaw = 90.0\n")
    t = times(4.0)
    turn = math.pi / 2
    yaw = np.clip(t - 1.0, 0.0, turn)
    rates = np.zeros((len(t), 3))
    rates[(t >= 1.0) & (yaw < turn), 2] = 1.0
    att = np.array([quat.from_yaw(y) for y in yaw])
    m = evaluate(flight(sc, t, np.tile([0.0, 0.0, -5.0], (len(t), 1)), att, rates))
    assert m["heading_settle"] == pytest.approx(turn - math.radians(2.0), abs=2 * DT)
    assert m["path_ratio"] == pytest.approx(1.0 - 2.0 / 90.0, abs=2e-3)


def test_heading_error_wraps_through_180_degrees(tmp_path):
    """Set-point 179°, vehicle at −179°: 2° apart, not 358°."""
    sc = scenario(tmp_path, "t = 0.5\nposition = [0.0, 0.0, -5.0]\nyaw = 179.0\n", yaw0=179.0)
    t = times(1.0)
    m = evaluate(flight(sc, t, np.tile([0.0, 0.0, -5.0], (len(t), 1)),
                        level(len(t), math.radians(-179.0))))
    assert m["final_attitude_error"] == pytest.approx(2.0, abs=1e-9)


def test_attitude_set_point_direct_and_with_a_detour(tmp_path):
    """An attitude target 60° about an axis mixing roll, pitch and yaw, reached at a constant
    2 rad/s about that axis: path ratio 1 − 2/60 and settled at (60° − 2°)/(2 rad/s).  With a
    20° detour the wrong way first: (20 + 80 − 2)/60."""
    axis = np.array([1.0, -2.0, 2.0]) / 3.0
    alpha = math.radians(60.0)
    target = quat.from_rotation_vector(tuple(alpha * axis))
    roll, pitch, yaw = (math.degrees(a) for a in quat.as_euler(target))
    sc = scenario(tmp_path, f"t = 0.5\nattitude = [{roll!r}, {pitch!r}, {yaw!r}]\n"
                            f"thrust = \"hover\"\n")
    t = times(3.0)
    for detour in (0.0, math.radians(20.0)):
        # angle about the axis: 0 until 0.5 s, then −detour and back, then up to alpha, 2 rad/s
        s = np.maximum(t - 0.5, 0.0) * 2.0
        angle = np.where(s < detour, -s, np.where(s < 2 * detour, s - 2 * detour,
                                                  np.minimum(s - 2 * detour, alpha)))
        sign = np.where(s < detour, -1.0, 1.0)
        moving = (t >= 0.5) & (angle < alpha)
        att = np.array([quat.from_rotation_vector(tuple(a * axis)) for a in angle])
        rates = np.outer(np.where(moving, 2.0 * sign, 0.0), axis)
        m = evaluate(flight(sc, t, np.tile([0.0, 0.0, -5.0], (len(t), 1)), att, rates))
        flown = 2 * detour + alpha - math.radians(2.0)
        assert m["path_ratio"] == pytest.approx(flown / alpha, abs=3e-3), detour
        assert m["settle_time"] == pytest.approx(flown / 2.0, abs=2 * DT), detour
        assert m["final_attitude_error"] == pytest.approx(0.0, abs=1e-6)


def test_table_has_a_dash_where_a_figure_does_not_apply(tmp_path):
    text = format_table([{"scenario": "a", "settle_time": 1.234}, {"scenario": "b"}])
    lines = text.splitlines()
    assert lines[0].split() == ["scenario", "settle", "s"]
    assert lines[1].split() == ["a", "1.23"] and lines[2].split() == ["b", "-"]
