"""Axis models (34)-(35) and their LQR gains, designed with python-control per airframe."""

from __future__ import annotations

import dataclasses

import control
import numpy as np
import pytest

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


@pytest.mark.parametrize("name", ("default", "quad-x"))
def test_gains_are_python_controls_dlqr_on_the_airframes_axis_models(name):
    airframe = load_airframe(name)
    motor = MotorModel.from_airframe(airframe, 0)
    roll, pitch, yaw = design_attitude(airframe, DT)
    q, r = lqr_weights(AxisWeights())
    for gains, direct in ((roll, 0.0), (pitch, 0.0), (yaw, yaw_direct_share(motor))):
        sysd = control.c2d(axis_model(motor.time_constant, direct), DT, method="zoh")
        k, _, _ = control.dlqr(sysd, q, r)
        assert np.allclose(gains.gains, np.ravel(k), rtol=1e-9)
        # Closed loop stable at the control rate.
        closed = sysd.A - sysd.B @ np.atleast_2d(gains.gains)
        assert np.max(np.abs(np.linalg.eigvals(closed))) < 1.0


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
