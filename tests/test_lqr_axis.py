"""Axis models (34)-(35) and their LQR gains, designed with python-control per airframe."""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest
import scipy.linalg

from companion.controller import FlightController
from companion.lqr_axis import (
    AxisWeights,
    axis_model,
    design_attitude,
    lqr_weights,
    yaw_direct_share,
)
from mixer.airframe import load_airframe
from mixer.motor import MotorModel

DT = 0.004


def zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization from one matrix exponential (not python-control's)."""
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = a, b
    e = scipy.linalg.expm(block * dt)
    return e[:n, :n], e[:n, n:]


def riccati_by_doubling(a, b, q, r) -> np.ndarray:
    """The infinite-horizon discrete LQR gain from the structured doubling algorithm's fixed
    point of the Riccati equation (plain numpy, no solver): ``A ← A W⁻¹ A``, ``G ← G + A W⁻¹ G
    Aᵀ``, ``H ← H + Aᵀ H W⁻¹ A`` with ``W = I + G H``, from ``A, B R⁻¹ Bᵀ, Q``; H → P."""
    g, h = b @ np.linalg.solve(r, b.T), q.copy()
    eye = np.eye(a.shape[0])
    for _ in range(100):
        w = eye + g @ h
        wa, wg = np.linalg.solve(w, a), np.linalg.solve(w, g)
        h_next = h + a.T @ h @ wa
        a, g = a @ wa, g + a @ wg @ a.T
        if np.max(np.abs(h_next - h)) <= 1e-14 * np.max(np.abs(h_next)):
            h = h_next
            break
        h = h_next
    else:
        raise AssertionError("the doubling iteration did not converge")
    return h


def closed_loop_cost(a, b, q, r, k) -> float:
    """trace S with S = Q + KᵀRK + (A − BK)ᵀ S (A − BK): the LQR cost summed over unit initial
    states, infinite for an unstable loop."""
    acl = a - b @ k
    if np.max(np.abs(np.linalg.eigvals(acl))) >= 1.0:
        return np.inf
    return float(np.trace(scipy.linalg.solve_discrete_lyapunov(acl.T, q + k.T @ r @ k)))


@pytest.mark.parametrize("name", ("default", "quad-x"))
def test_gains_are_the_riccati_fixed_point_and_minimize_the_cost(name):
    """Each axis's gains against references of our own: from the Riccati equation's fixed
    point (structured doubling) on a ZOH model made by one matrix exponential (within 1e-6), a
    stable loop at the control rate, and a cost no perturbation of the gains lowers (1 % of
    each gain, both signs, and 50 random directions)."""
    airframe = load_airframe(name)
    motor = MotorModel.from_airframe(airframe, 0)
    roll, pitch, yaw = design_attitude(airframe, DT)
    q, r = lqr_weights(AxisWeights())
    q, r = np.asarray(q, dtype=float), np.atleast_2d(np.asarray(r, dtype=float))
    rng = np.random.default_rng(0)
    for gains, direct in ((roll, 0.0), (pitch, 0.0), (yaw, yaw_direct_share(motor))):
        model = axis_model(motor.time_constant, direct)
        a, b = zoh(np.asarray(model.A), np.asarray(model.B), DT)
        k = np.atleast_2d(gains.gains)
        p = riccati_by_doubling(a, b, q, r)
        assert np.allclose(k, np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a), rtol=1e-6,
                           atol=1e-9)
        best = closed_loop_cost(a, b, q, r, k)
        assert np.isfinite(best)
        steps = [np.eye(k.size)[i] * 0.01 * abs(k[0, i]) * sign
                 for i in range(k.size) for sign in (1.0, -1.0) if k[0, i] != 0.0]
        steps += [0.01 * np.abs(k[0]) * rng.standard_normal(k.size) for _ in range(50)]
        for step in steps:
            assert closed_loop_cost(a, b, q, r, k + step) >= best * (1.0 - 1e-12)


def test_axis_model_units_angle_follows_acceleration():
    """Step in commanded angular acceleration v: after the lag, θ grows as v t² / 2."""
    sys = axis_model(0.02)
    t = np.linspace(0.0, 2.0, 2001)
    _, y = control.forced_response(sys, t, np.full_like(t, 3.0))
    tau = 0.02  # a first-order lag delays the double integration by τ
    assert y[-1] == pytest.approx(0.5 * 3.0 * (2.0 - tau) ** 2, rel=1e-3)


def test_yaw_model_carries_the_rotor_reaction_torque():
    airframe = load_airframe("default")
    motor = MotorModel.from_airframe(airframe, 0)
    rho = yaw_direct_share(motor)
    p = motor.params
    assert rho == pytest.approx(p.rotor_inertia /
                                (2 * p.drag_coefficient * motor.hover_speed * motor.time_constant))
    assert 1.0 < rho < 5.0  # the reaction of the rotors' acceleration dominates at first


def test_gains_follow_the_airframe_not_a_table(tmp_path):
    base = load_airframe("default")
    slow = dataclasses.replace(base.rotors[0].motor, time_constant_up=0.03,
                               time_constant_down=0.06)
    slow_frame = dataclasses.replace(base, rotors=tuple(dataclasses.replace(r, motor=slow)
                                                        for r in base.rotors))
    assert design_attitude(slow_frame, DT)[0].gains != design_attitude(base, DT)[0].gains
    # Moments scale with the airframe's inertia: the same angular-acceleration command.
    heavy = dataclasses.replace(base, inertia=tuple(2 * i for i in base.inertia))
    a, b = FlightController(base, DT), FlightController(heavy, DT)
    assert b._moment((1.0, 2.0, 3.0), (0.0, 0.0, 0.0), b._spin()) == pytest.approx(
        tuple(2 * m for m in a._moment((1.0, 2.0, 3.0), (0.0, 0.0, 0.0), a._spin())))
