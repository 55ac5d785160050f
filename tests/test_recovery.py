"""Recovery from any attitude: the thrust-axis-first law, its metrics and the thrust gate.

The sweep's starts come from :func:`eigenquad.bench_recovery.random_start` (the bench flies 200 a
airframe for 10 s; here 20 for 4 s, enough for upright and altitude loss).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.eigenaxis import desired_thrust, thrust_gate
from companion.heading import HeadingReference
from companion.recovery import thrust_axis_error
from eigenquad.bench_recovery import fly_start, random_start
from eigenquad.metrics import back_time, evaluate, tilt_angles, upright_time
from eigenquad.sim import fly
from eigenquad_core import quaternion as quat
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

AIRFRAMES = ("default", "quad-x", "heavy-x")
G = 9.80665
DEG = math.pi / 180.0


# -- metrics on trajectories with known answers -----------------------------------------------

def test_upright_is_the_first_time_within_30_deg_never_again_above_45():
    t = np.arange(0.0, 1.0, 0.1)
    tilt = np.array([150, 100, 25, 50, 40, 29, 35, 44, 10, 5]) * DEG
    assert upright_time(t, tilt) == pytest.approx(0.5)  # 0.2 does not count: 50° at 0.3
    assert math.isnan(upright_time(t, np.full(10, 60.0 * DEG)))
    assert upright_time(t, np.zeros(10)) == 0.0


def test_back_needs_0_5_m_and_5_deg_then_1_m_and_10_deg_from_then_on():
    t = np.arange(0.0, 1.0, 0.1)
    dist = np.array([3.0, 2.0, 0.4, 1.2, 0.9, 0.7, 0.45, 0.3, 0.8, 0.2])
    tilt = np.array([90, 40, 3, 3, 8, 4, 6, 4, 9, 1]) * DEG
    # 1.2 m at 0.3 s resets; 0.5 s is within 1 m but 0.7 m > 0.5; 0.6 s has 6° > 5°; 0.7 s is it.
    assert back_time(t, dist, tilt) == pytest.approx(0.7)
    assert math.isnan(back_time(t, np.full(10, 2.0), np.zeros(10)))


def test_tilt_angles_of_known_rotations():
    rows = np.array([quat.IDENTITY, quat.from_euler(0.3, 0, 1.0), quat.from_euler(math.pi, 0, 0),
                     quat.from_yaw(2.0)])
    assert tilt_angles(rows) == pytest.approx([0.0, 0.3, math.pi, 0.0], abs=1e-7)


def test_random_start_is_reproducible_and_inside_its_bounds():
    a, b, c = random_start(5), random_start(5), random_start(6)
    assert a == b and a != c
    for seed in range(50):
        init = random_start(seed).initial
        assert quat.norm(init.attitude) == pytest.approx(1.0)
        assert max(abs(w) for w in init.body_rates) <= 6.0
        assert math.sqrt(sum(v * v for v in init.velocity)) <= 3.0
        assert init.position == (0.0, 0.0, -40.0)


# -- the thrust gate and the pieces of the law ------------------------------------------------

def test_thrust_gate_is_the_projection_on_the_current_axis():
    assert thrust_gate(1.0) == 1.0
    assert thrust_gate(math.cos(60.0 * DEG)) == pytest.approx(0.5)
    for deg in (90.0, 120.0, 180.0):
        assert thrust_gate(math.cos(deg * DEG)) == pytest.approx(0.0, abs=1e-12)
    gates = [thrust_gate(math.cos(d * DEG)) for d in range(0, 181)]
    assert all(a >= b for a, b in zip(gates, gates[1:]))  # never more thrust further away
    m = 1.5
    for deg in (0.0, 30.0, 60.0, 89.0, 91.0, 150.0):  # hover asked, the body rolled by deg
        t = desired_thrust((0.0, 0.0, 0.0), G, m, quat.from_euler(deg * DEG, 0.0, 0.0))
        assert t == pytest.approx(m * G * max(0.0, math.cos(deg * DEG)), abs=1e-9)


def test_vertical_thrust_law_keeps_the_lift_then_ramps_to_zero_at_the_horizon():
    m, lift = 1.5, 1.5 * (G + 1.0)
    for deg in (0.0, 30.0, 60.0, 70.0):  # cos β ≥ 0.3: the vertical part is kept (26)
        t = desired_thrust((0.0, 0.0, -1.0), G, m, quat.from_euler(deg * DEG, 0, 0), "vertical")
        assert t * math.cos(deg * DEG) == pytest.approx(lift)
    cap = math.degrees(math.acos(0.3))
    thrusts = [desired_thrust((0.0, 0.0, -1.0), G, m, quat.from_euler(d * DEG, 0, 0), "vertical")
               for d in np.linspace(cap, 90.0, 20)]
    assert thrusts[0] == pytest.approx(lift / 0.3)  # continuous at the cap
    assert all(a >= b for a, b in zip(thrusts, thrusts[1:]))
    assert thrusts[-1] == pytest.approx(0.0, abs=1e-9)
    for deg in (100.0, 180.0):
        assert desired_thrust((0.0, 0.0, -1.0), G, m, quat.from_euler(deg * DEG, 0, 0),
                              "vertical") == 0.0


def test_a_yaw_spin_does_not_change_the_thrust_axis_error():
    """θ̇ = −ω·k: the error's rate is the same with and without a spin about body z."""
    q = quat.from_euler(2.0, -0.4, 0.7)
    n = (0.0, 0.0, 1.0)
    dt = 1e-6
    theta, d = thrust_axis_error(q, n)
    k = np.array([-d[1], d[0], 0.0]) / math.hypot(d[0], d[1])
    for spin in (0.0, 6.0, -20.0):
        w = (1.5, -0.8, spin)
        after, _ = thrust_axis_error(quat.mul(q, quat.from_rotation_vector(
            tuple(c * dt for c in w))), n)
        assert (after - theta) / dt == pytest.approx(-float(np.dot(w, k)), rel=1e-4)


def test_heading_reference_keeps_its_acceleration_and_rate_limits_and_arrives():
    ref = HeadingReference(accel=1.7, dt=0.001)
    ref.reset(0.0)
    rates, yaws = [0.0], []
    for _ in range(5000):
        yaws.append(ref.update(math.radians(120.0)))
        rates.append(ref.rate)
    steps = np.abs(np.diff(rates)) / 0.001
    assert steps.max() <= 1.7 + 1e-9
    assert max(abs(r) for r in rates) <= 4.0
    assert yaws[-1] == pytest.approx(math.radians(120.0))
    # Time-optimal: 2 √(θ/a) at least, and not much more.
    t_arrive = 0.001 * next(i for i, y in enumerate(yaws) if abs(y - math.radians(120)) < 1e-6)
    assert 2.0 * math.sqrt(math.radians(120.0) / 1.7) <= t_arrive + 0.002 < 2.3


# -- flights ----------------------------------------------------------------------------------

@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_twenty_sweep_starts_upright_within_1_s_without_touching_the_ground(airframe):
    af = load_airframe(airframe)
    rows = [fly_start(af, "eigenaxis", seed, duration=4.0) for seed in range(20)]
    assert max(r["upright"] for r in rows) <= 1.0
    assert not any(r["touched"] for r in rows)


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_twenty_sweep_starts_lose_at_most_8_m_at_p95(airframe):
    af = load_airframe(airframe)
    losses = sorted(fly_start(af, "eigenaxis", seed, duration=4.0)["loss"] for seed in range(20))
    # p95 of 20: the second worst.  Measured (the sweep's seeds 0-19, 4 s): 5.90 m default,
    # 5.08 m quad-x, 6.81 m heavy-x (was 8.69 m before the mixer gave collective priority over
    # yaw and the recovery fed forward its braking curve's slope).
    assert losses[-2] <= 8.0


def _flip(axis: str, airframe: str):
    sc = load_scenario("flip")
    attitude = quat.from_euler(math.pi, 0, 0) if axis == "roll" else quat.from_euler(0, math.pi, 0)
    sc = replace(sc, initial=replace(sc.initial, attitude=attitude), duration=3.0)
    flight = fly(sc, load_airframe(airframe), seed=1)
    d = flight.data
    tilt = tilt_angles(d["attitude"])
    return flight, d["time"], tilt


@pytest.mark.parametrize("airframe", AIRFRAMES)
@pytest.mark.parametrize("axis", ("roll", "pitch"))
def test_flip_upright_within_0_6_s(axis, airframe):
    flight, t, tilt = _flip(axis, airframe)
    assert not flight.crashed
    assert upright_time(t, tilt) <= 0.6


def _level_time(t, tilt) -> float:
    """First time within 5° after which the tilt never again exceeds 10° (s; inf if never)."""
    out = np.nonzero(tilt > 10.0 * DEG)[0]
    start = out[-1] + 1 if len(out) else 0
    level = start + np.nonzero(tilt[start:] <= 5.0 * DEG)[0]
    return float(t[level[0]]) if len(level) else math.inf


@pytest.mark.parametrize("airframe", AIRFRAMES)
@pytest.mark.parametrize("axis", ("roll", "pitch"))
def test_flip_loses_at_most_3_m(axis, airframe):
    flight, _, _ = _flip(axis, airframe)
    # Measured (roll / pitch): default 2.29 / 2.30 m, quad-x 2.23 / 2.22 m, heavy-x 2.80 / 2.80 m
    # (2.33, 2.25, 2.82 m before the way back after an upset; 3.10, 2.38, 3.01 m before collective
    # came before yaw in the mixer and the recovery law's braking feed-forward stopped chattering).
    assert evaluate(flight)["altitude_loss"] <= 3.0


@pytest.mark.parametrize("airframe", AIRFRAMES)
@pytest.mark.parametrize("axis", ("roll", "pitch"))
def test_flip_level_by_0_8_s(axis, airframe):
    _, t, tilt = _flip(axis, airframe)
    # Measured (seed 1, roll / pitch): level at 0.441 / 0.441 s default, 0.390 / 0.391 s quad-x,
    # 0.408 / 0.408 s heavy-x, at most 8.8° from then on (0.39-0.44 s and at most 9.3° over noise
    # seeds 1-8: the drift braked in 0.8 s).  Before the way back (companion.return_path) the
    # position loop tilted 12-15° to kill the flip's 1.2-1.5 m/s of drift at once and level came
    # at 0.96-1.07 s.
    assert _level_time(t, tilt) <= 0.8  # within 5°, and within 10° from then on


def test_large_turn_step_on_heavy_x_only_closes_on_the_goal():
    flight = fly(load_scenario("turn-step"), load_airframe("heavy-x"), seed=1)
    m = evaluate(flight)
    d, goal = flight.data, np.array(load_scenario("turn-step").setpoints[-1].position)
    after = d["time"] >= 1.0
    dist = np.linalg.norm(d["position"][after] - goal, axis=1)
    assert (dist - np.minimum.accumulate(dist)).max() <= 0.05
    assert m["settle_time"] <= 3.0


def test_recovery_bench_prints_its_figures():
    """The bench's real output, on one short start (its figures, not its timing)."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "eigenquad.cli", "bench", "recovery", "--starts",
                          "2", "--duration", "1", "--airframes", "quad-x", "--controllers",
                          "eigenaxis,single", "--workers", "1"], capture_output=True, text=True,
                         timeout=600, check=True).stdout
    for controller in ("eigenaxis", "single"):
        assert f"quad-x   {controller:9s} upright by 1.0 s" in out
    lines = out.splitlines()
    for key in ("upright", "loss", "back"):
        assert sum(line.split()[:1] == [key] for line in lines) == 2, out
    assert "(seed " in out
