"""Closed-loop flights in-process, with sensor noise on: the numbers a pilot would check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eigenquad.metrics import evaluate
from eigenquad.sim import fly
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

AIRFRAMES = ("default", "quad-x", "heavy-x")


def flown(scenario: str, airframe: str = "default", controller: str = "eigenaxis", seed: int = 1):
    flight = fly(load_scenario(scenario), load_airframe(airframe), controller=controller,
                 seed=seed)
    assert not flight.crashed
    return flight, evaluate(flight)


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_hover_holds_within_5_cm_rms(airframe):
    _, m = flown("hover", airframe)
    assert m["position_rms"] < 0.05


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_two_metre_step_settles_in_3_s_without_overshoot(airframe):
    _, m = flown("step", airframe)
    assert m["settle_time"] <= 3.0  # to 5 cm, from the step
    assert m["heading_settle"] <= 3.0  # the 90° turn that comes with it, to 2°
    assert m["overshoot"] < 1.0  # % of the 2 m step (the bench: 0.2 default, 0.3 quad-x)


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_flip_recovers_level_in_1_5_s_losing_under_8_m(airframe):
    flight, m = flown("flip", airframe)
    # within 5° of level from then on: 1.35 / 1.27 / 1.31 s (default / quad-x / heavy-x, seed 1),
    # the flip's drift braked within 0.8 s of the hand-back and the way back flown within 5°
    # (default 1.07 s before the way back, braking at 12-15° of tilt; 2.77 s with the drift's
    # bound kept on the way back)
    assert m["level_time"] <= 1.5
    assert m["altitude_loss"] < 8.0
    assert m["final_position_error"] < 0.1


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_179_degree_yaw_step_settles_to_2_degrees_in_2_5_s(airframe):
    _, m = flown("yaw", airframe)
    assert m["heading_settle"] <= 2.5


def test_take_off_from_the_ground_reaches_5_m():
    flight, m = flown("takeoff")
    assert flight.data["position"][0, 2] == 0.0  # started on the ground
    assert m["final_position_error"] < 0.05
    assert m["overshoot"] < 2.0  # % of the 5 m climb (the bench: 0.7)


@pytest.mark.parametrize("seed", (1, 2, 3))
def test_tumbling_start_recovers(seed):
    _, m = flown("tumble", seed=seed)
    assert m["final_position_error"] < 0.1
    assert m["level_time"] < 4.0


@pytest.mark.parametrize("airframe", AIRFRAMES)
@pytest.mark.parametrize("scenario", ("attitude", "attitude-large", "yaw"))
def test_eigenaxis_rotation_path_is_the_shortest(scenario, airframe):
    """∫|ω|dt to within 2° over the initial angle: under 1.1 for the eigenaxis controller."""
    _, m = flown(scenario, airframe)
    assert m["path_ratio"] < 1.1
    assert m["final_attitude_error"] < 2.0


def test_fair_euler_baseline_takes_no_shorter_path_on_a_mixed_axis_manoeuvre():
    """84° about a mixed axis: both reach it; the eigenaxis path is the shorter (or equal)."""
    _, eigen = flown("attitude")
    _, euler = flown("attitude", controller="euler")
    assert euler["final_attitude_error"] < 2.0
    assert eigen["path_ratio"] <= euler["path_ratio"]


def test_fair_euler_baseline_reaches_a_large_mixed_axis_target_the_long_way():
    """157°: the Euler error mapped through the kinematics W(φ, θ) converges (to 2°) where raw
    Euler differences fed in as body rates never did; its path follows the straight line in
    Euler angles (as far as the body rate can be turned), far longer than the eigenaxis one."""
    _, eigen = flown("attitude-large")
    _, euler = flown("attitude-large", controller="euler")
    assert eigen["settle_time"] < 1.5
    assert euler["settle_time"] < 2.5
    assert euler["final_attitude_error"] < 2.0
    assert euler["path_ratio"] > 1.5 > 1.02 >= eigen["path_ratio"]


def test_one_seed_one_flight():
    a, _ = flown("step", seed=7)
    b, _ = flown("step", seed=7)
    c, _ = flown("step", seed=8)
    for key in ("position", "attitude", "commands"):
        assert np.array_equal(a.data[key], b.data[key])
    assert not np.array_equal(a.data["position"], c.data["position"])


def test_estimator_tracks_the_true_attitude_in_hover():
    flight, _ = flown("hover")
    q, qe = flight.data["attitude"], flight.data["est_attitude"]
    err = 2.0 * np.arccos(np.minimum(np.abs(np.sum(q * qe, axis=1)), 1.0))
    assert math.degrees(err.max()) < 1.0
    p, pe = flight.data["position"], flight.data["est_position"]
    assert np.sqrt(np.mean(np.sum((p - pe) ** 2, axis=1))) < 0.03
