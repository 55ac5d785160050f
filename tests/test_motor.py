"""ESC/motor/propeller model: step responses, steady state and the static inverse, with numbers.

Every check integrates or evaluates :class:`MotorModel` built from an airframe file; the expected
values come from the airframe data (time constants, max_speed, kT, mass, g), not from the model.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mixer.airframe import load_airframe
from mixer.motor import DUTY, SPEED, THRUST, MotorModel

KINDS = {"duty": DUTY, "speed": SPEED, "thrust": THRUST}
E_FOLD = 1.0 - math.exp(-1.0)  # 63.2 %


def airframe_with_command(tmp_path, kind: str, base: str = "default"):
    """The shipped airframe with its [motor] command key changed, loaded from a temp copy."""
    source = load_airframe(base).source
    text = open(source, encoding="utf-8").read()
    text, count = re.subn(r'^command = "duty"', f'command = "{kind}"', text, flags=re.M)
    assert count == 1
    path = tmp_path / f"{base}-{kind}.toml"
    path.write_text(text, encoding="utf-8")
    return load_airframe(str(path))


@pytest.fixture(params=list(KINDS))
def motor(request, tmp_path) -> MotorModel:
    airframe = airframe_with_command(tmp_path, request.param)
    model = MotorModel.from_airframe(airframe, 0)
    assert model.kind == KINDS[request.param]
    return model


def integrate(model: MotorModel, command: float, w0: float, t_end: float, **kw):
    return solve_ivp(lambda _t, y: [model.acceleration(command, y[0])], (0.0, t_end), [w0],
                     method="DOP853", rtol=1e-10, atol=1e-9, **kw)


def test_hover_speed_carries_the_weight(tmp_path):
    for kind in KINDS:
        airframe = airframe_with_command(tmp_path, kind)
        models = [MotorModel.from_airframe(airframe, i) for i in range(len(airframe.rotors))]
        total = sum(m.params.thrust_coefficient * m.hover_speed**2 for m in models)
        assert total == pytest.approx(airframe.mass * airframe.gravity, rel=1e-14)
        # 1.5 kg, kT = 5.84e-6: ω_h = sqrt(1.5 · 9.80665 / 4 / 5.84e-6) = 793.54 rad/s.
        assert models[0].hover_speed == pytest.approx(793.541, abs=1e-3)


@pytest.mark.parametrize("fraction", [1.02, 0.98])
def test_small_step_time_constant(motor, fraction):
    """From hover to the command holding (1 ± 2 %) ω_h: 63.2 % of the change after τ_up / τ_down."""
    p = motor.params
    w0 = motor.hover_speed
    w1 = fraction * w0
    command = motor.command_for_speed(w1)
    # The model is at rest at hover under the hover command, and the new command holds w1.
    assert motor.acceleration(motor.command_for_speed(w0), w0) == pytest.approx(0.0, abs=1e-9)
    assert motor.acceleration(command, w1) == pytest.approx(0.0, abs=1e-9)
    target = w0 + E_FOLD * (w1 - w0)

    def crossing(_t, y):
        return y[0] - target

    tau = p.time_constant_up if fraction > 1.0 else p.time_constant_down
    sol = integrate(motor, command, w0, 20.0 * tau, events=crossing)
    assert sol.success and len(sol.t_events[0]) == 1
    t63 = sol.t_events[0][0]
    assert t63 == pytest.approx(tau, rel=0.02)
    # Settled at w1 after 20 τ (e^-20 ≈ 2e-9 of the step is left).
    assert sol.y[0, -1] == pytest.approx(w1, rel=1e-9)
    # Monotonic approach: no overshoot for a first-order actuator.
    if fraction > 1.0:
        assert np.all(np.diff(sol.y[0]) >= 0.0)
    else:
        assert np.all(np.diff(sol.y[0]) <= 0.0)


def test_steady_state_at_full_command_is_max_speed(motor):
    p = motor.params
    assert motor.speed_for_command(1.0) == pytest.approx(p.max_speed, rel=1e-12)
    assert motor.command_for_speed(p.max_speed) == pytest.approx(1.0, rel=1e-12)
    # ω̇ = 0 at max_speed under command 1.0; ω̇ · τ_up is a speed error scale.
    assert abs(motor.acceleration(1.0, p.max_speed)) * p.time_constant_up < 1e-9 * p.max_speed
    # Integrating from rest: the speed settles at max_speed (100 τ_up: nothing of the step left).
    sol = integrate(motor, 1.0, 0.0, 100.0 * p.time_constant_up)
    assert sol.success
    assert sol.y[0, -1] == pytest.approx(p.max_speed, rel=1e-9)
    # Command 0 settles at rest (speed never negative on the way).
    sol = integrate(motor, 0.0, p.max_speed, 400.0 * p.time_constant_down)
    assert np.all(sol.y[0] > -1e-6)
    assert abs(sol.y[0, -1]) < 1e-6 * p.max_speed


def test_speed_command_round_trip(motor):
    p = motor.params
    for w in np.linspace(0.0, p.max_speed, 201):
        u = motor.command_for_speed(float(w))
        assert 0.0 <= u <= 1.0 + 1e-15
        assert motor.speed_for_command(u) == pytest.approx(w, rel=1e-12, abs=1e-9 * p.max_speed)
    for u in np.linspace(0.0, 1.0, 101):
        w = motor.speed_for_command(float(u))
        assert motor.command_for_speed(w) == pytest.approx(u, rel=1e-12, abs=1e-12)
    # Monotonic: more command, more speed.
    speeds = [motor.speed_for_command(float(u)) for u in np.linspace(0.0, 1.0, 101)]
    assert np.all(np.diff(speeds) > 0.0)


def test_command_for_thrust_of_hover_share_gives_hover_speed(motor):
    airframe_share = motor.params.thrust_coefficient * motor.hover_speed**2
    assert airframe_share == pytest.approx(1.5 * 9.80665 / 4, rel=1e-14)
    u = motor.command_for_thrust(airframe_share)
    assert motor.speed_for_command(u) == pytest.approx(motor.hover_speed, rel=1e-12)
    assert motor.command_for_speed(motor.hover_speed) == pytest.approx(u, rel=1e-14)
    # The integrated model settles there too, from rest.
    sol = integrate(motor, u, 0.0, 60.0 * motor.params.time_constant_down)
    assert sol.y[0, -1] == pytest.approx(motor.hover_speed, rel=1e-9)
    # Thrust command law: for "thrust", the command is the thrust fraction of max_thrust.
    if motor.kind == THRUST:
        assert u == pytest.approx(airframe_share / motor.params.max_thrust, rel=1e-14)
    if motor.kind == SPEED:
        assert u == pytest.approx(motor.hover_speed / motor.params.max_speed, rel=1e-14)


def test_duty_time_constant_too_long_is_rejected(tmp_path):
    """τ_up = I_r/(G1 K + 2 kQ ω_h) needs G1 K > 0: τ_up ≥ I_r/(2 kQ ω_h) = 0.036 s is refused."""
    source = load_airframe("default").source
    text = open(source, encoding="utf-8").read()
    text, count = re.subn(r"^time_constant_up = 0\.0125", "time_constant_up = 0.05", text,
                          flags=re.M)
    assert count == 1
    path = tmp_path / "slow.toml"
    path.write_text(text, encoding="utf-8")
    from eigenquad_core.config import ConfigError

    with pytest.raises(ConfigError, match="time_constant_up"):
        load_airframe(str(path))
