"""Rigid body + rotors: conservation laws and the exact hover equilibrium, with numbers.

DESIGN.md erratum 7: with aerodynamic torques off, the total angular momentum of body plus rotors
must be conserved; that settles the signs of the gyroscopic and rotor-reaction terms at once.  The
momentum is computed here from the airframe data (H = R(q) (I ω + Σ s_j I_r ω_j e_z)), independently
of the plant, and compared with :meth:`Dynamics.angular_momentum` as well.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from eigenquad_core import quaternion as quat
from mixer.airframe import load_airframe
from sitl_plant.rigid_body import N_BODY, Dynamics, DynamicsOptions, initial_state

DT = 1e-3
STEPS = 10_000  # 10 s
TORQUE_FREE = DynamicsOptions(aerodynamic_torques=False, thrust=False, gravity=False)
ATTITUDE = quat.from_euler(0.3, -0.4, 1.1)
TUMBLE = (3.0, -2.0, 1.5)
AIRFRAMES = ["default", "quad-x"]


def modified_copy(tmp_path, base: str, pattern: str, replacement: str, name: str):
    """A temp copy of a shipped airframe with one line changed, loaded through load_airframe."""
    text = open(load_airframe(base).source, encoding="utf-8").read()
    text, count = re.subn(pattern, replacement, text, flags=re.M)
    assert count == 1, pattern
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return load_airframe(str(path))


def momentum(airframe, s) -> np.ndarray:
    """Total angular momentum about the centre of mass, NED, from the airframe data alone."""
    ix, iy, iz = airframe.inertia
    rotors = sum(r.spin * r.motor.rotor_inertia * s[N_BODY + j]
                 for j, r in enumerate(airframe.rotors))
    body = np.array([ix * s[10], iy * s[11], iz * s[12] + rotors])
    return np.array(quat.as_matrix(tuple(s[6:10]))) @ body


def same_spin_pair(airframe) -> tuple[int, int]:
    """Two rotors that spin the same way: indices 0 and 2 ("+": motors 1 and 3), 0 and 1 ("X")."""
    first = airframe.rotors[0].spin
    pair = [j for j, r in enumerate(airframe.rotors) if r.spin == first][:2]
    assert len(pair) == 2
    return pair[0], pair[1]


def run(dyn, s, commands_at, steps=STEPS, every=10):
    """Integrate; yield (step index, state) every `every` steps (and the first and last)."""
    yield 0, s
    for k in range(1, steps + 1):
        s = dyn.step(s, commands_at(k), DT)
        if k % every == 0 or k == steps:
            yield k, s


def hover_commands(dyn):
    return [m.command_for_speed(m.hover_speed) for m in dyn.motors]


def max_momentum_drift(airframe, dyn, s0, commands_at, steps=STEPS, scale=None):
    """Largest |H(t) − H(0)| / |H(0)| (or / scale, where H(0) may be zero) over the run."""
    h0 = momentum(airframe, s0)
    scale = float(np.linalg.norm(h0)) if scale is None else scale
    assert scale > 0.0
    worst, last = 0.0, s0
    for _, s in run(dyn, s0, commands_at, steps):
        h = momentum(airframe, s)
        worst = max(worst, float(np.linalg.norm(h - h0)) / scale)
        last = s
    return worst, last


@pytest.mark.parametrize("name", AIRFRAMES + ["triaxial"])
def test_angular_momentum_conserved_tumbling_with_rotors(name, tmp_path):
    if name == "triaxial":  # unequal moments: the full Euler-equation coupling (intermediate axis)
        airframe = modified_copy(tmp_path, "default", r"^inertia = .*$",
                                 "inertia = [0.021, 0.034, 0.052]", "triaxial.toml")
    else:
        airframe = load_airframe(name)
    dyn = Dynamics(airframe, TORQUE_FREE)
    # One same-spin pair 10 % above hover, the other 10 % below, each held by its steady command:
    # at equal speeds the pairs' momenta would cancel and hide the gyroscopic term ω × h.
    pair = same_spin_pair(airframe)
    speeds = [m.hover_speed * (1.1 if j in pair else 0.9) for j, m in enumerate(dyn.motors)]
    u = [m.command_for_speed(w) for m, w in zip(dyn.motors, speeds, strict=True)]
    s0 = initial_state((0, 0, 0), (0, 0, 0), ATTITUDE, TUMBLE, speeds)
    rotor_h = dyn.rotor_momentum(s0)
    assert abs(rotor_h) == pytest.approx(4 * 0.1 * 2e-5 * dyn.motors[0].hover_speed, rel=1e-12)
    assert np.allclose(dyn.angular_momentum(s0), momentum(airframe, s0), rtol=1e-14, atol=1e-15)
    worst, last = max_momentum_drift(airframe, dyn, s0, lambda _k: u)
    assert worst < 1e-6
    # The rotors kept their speed (constant commands), so this was a gyroscopic tumble:
    assert np.allclose(last[N_BODY:], speeds, rtol=1e-12)
    # ... and the body's rates did change (the test is not of a trivially steady state).
    assert np.linalg.norm(np.subtract(last[10:13], TUMBLE)) > 0.1


@pytest.mark.parametrize("name", AIRFRAMES)
@pytest.mark.parametrize("final_command", [1.0, 0.0])
def test_angular_momentum_conserved_while_pair_changes_speed(name, final_command):
    """Tumbling; at t = 2 s a same-spin pair steps from the hover command to 1.0 (or 0)."""
    airframe = load_airframe(name)
    dyn = Dynamics(airframe, TORQUE_FREE)
    pair = same_spin_pair(airframe)
    hover = hover_commands(dyn)
    stepped = [final_command if j in pair else u for j, u in enumerate(hover)]
    s0 = initial_state((0, 0, 0), (0, 0, 0), ATTITUDE, TUMBLE, [m.hover_speed for m in dyn.motors])
    worst, last = max_momentum_drift(airframe, dyn, s0,
                                     lambda k: hover if k <= 2000 else stepped)
    assert worst < 1e-6
    # The pair's momentum really changed: to max_speed, or to (near) rest.
    for j in pair:
        expected = dyn.motors[j].params.max_speed if final_command == 1.0 else 0.0
        assert last[N_BODY + j] == pytest.approx(expected, abs=1e-6 * 1100.0)


@pytest.mark.parametrize("name", AIRFRAMES)
@pytest.mark.parametrize("final_command", [1.0, 0.0])
def test_body_counter_rotates_by_momentum_exchange(name, final_command):
    """From rest, a same-spin pair spins up (down): I_z Δr = −Δh, the body yaws the other way.

    The two rotor pairs cancel at hover, so H(0) = 0: the drift is measured relative to the
    rotors' momentum Σ I_r ω_j (0.063 kg m²/s at hover) instead.
    """
    airframe = load_airframe(name)
    dyn = Dynamics(airframe, TORQUE_FREE)
    pair = same_spin_pair(airframe)
    hover = hover_commands(dyn)
    stepped = [final_command if j in pair else u for j, u in enumerate(hover)]
    s0 = initial_state((0, 0, 0), (0, 0, 0), ATTITUDE, (0, 0, 0),
                       [m.hover_speed for m in dyn.motors])
    scale = sum(r.motor.rotor_inertia * w
                for r, w in zip(airframe.rotors, s0[N_BODY:], strict=True))
    assert np.linalg.norm(momentum(airframe, s0)) < 1e-12 * scale
    worst, last = max_momentum_drift(airframe, dyn, s0,
                                     lambda k: hover if k <= 500 else stepped, steps=3000,
                                     scale=scale)
    assert worst < 1e-6
    i_r = airframe.rotors[pair[0]].motor.rotor_inertia
    spin = airframe.rotors[pair[0]].spin
    dh = sum(spin * i_r * (last[N_BODY + j] - s0[N_BODY + j]) for j in pair)
    # Spinning up to 1100 rad/s from 793.5: |Δh| = 2 · 2e-5 · 306.5 = 0.01226 kg m²/s.
    assert abs(dh) > 0.9 * 2 * i_r * min(1100.0 - 793.5, 793.5)
    i_z = airframe.inertia[2]
    dr = last[12] - s0[12]
    assert i_z * dr == pytest.approx(-dh, rel=0.01)
    # A pure yaw exchange: roll and pitch rates stay zero, the rest of the rotors unchanged.
    assert abs(last[10]) < 1e-12 and abs(last[11]) < 1e-12
    for j in range(len(airframe.rotors)):
        if j not in pair:
            assert last[N_BODY + j] == pytest.approx(s0[N_BODY + j], rel=1e-12)
    # Sign: spinning a counter-clockwise (spin −1) pair up turns the body clockwise seen from
    # above, i.e. positive yaw rate in FRD (z down).
    assert math.copysign(1.0, dr) == -spin * (1.0 if final_command == 1.0 else -1.0)


def test_torque_free_tumble_conserves_energy_and_momentum(tmp_path):
    """Rotors stopped, no gravity: ½ ωᵀIω and |H| constant, |q| = 1 (default and triaxial)."""
    triaxial = modified_copy(tmp_path, "default", r"^inertia = .*$",
                             "inertia = [0.021, 0.034, 0.052]", "triaxial.toml")
    for airframe in (load_airframe("default"), triaxial):
        dyn = Dynamics(airframe, TORQUE_FREE)
        n = len(airframe.rotors)
        s0 = initial_state((0, 0, 0), (0, 0, 0), ATTITUDE, TUMBLE, [0.0] * n)
        e0 = dyn.rotational_energy(s0)
        ix, iy, iz = airframe.inertia
        assert e0 == pytest.approx(0.5 * (ix * 9.0 + iy * 4.0 + iz * 2.25), rel=1e-15)
        h0 = momentum(airframe, s0)
        worst_e = worst_h = worst_abs_h = worst_q = 0.0
        stopped = [0.0] * n
        for _, s in run(dyn, s0, lambda _k, u=stopped: u, every=1):
            worst_e = max(worst_e, abs(dyn.rotational_energy(s) - e0) / e0)
            h = momentum(airframe, s)
            worst_abs_h = max(worst_abs_h,
                              abs(np.linalg.norm(h) - np.linalg.norm(h0)) / np.linalg.norm(h0))
            worst_h = max(worst_h, float(np.linalg.norm(h - h0) / np.linalg.norm(h0)))
            worst_q = max(worst_q, abs(math.sqrt(sum(c * c for c in s[6:10])) - 1.0))
        assert worst_e < 1e-6
        assert worst_abs_h < 1e-6
        assert worst_h < 1e-6
        assert worst_q < 1e-12
        assert s[N_BODY:] == [0.0] * n


def test_rk4_is_fourth_order_on_torque_free_precession(tmp_path):
    """An axisymmetric body (I₁ = I₂ = 0.02, I₃ = 0.04 kg m²) spinning torque-free precesses in
    closed form: ω₃ constant, (ω₁, ω₂) turning at Ω = (I₃ − I₁) ω₃ / I₁.  The body rates after
    2 s against that solution, at steps of 20, 10 and 5 ms: each halving divides the error by
    16 ± 1 (fourth order: measured 15.998 and 16.000), and at 5 ms it is under 1e-6 rad/s."""
    body = modified_copy(tmp_path, "default", r"^inertia = .*$", "inertia = [0.02, 0.02, 0.04]",
                         "axisymmetric.toml")
    dyn = Dynamics(body, TORQUE_FREE)
    n = len(body.rotors)
    a, b, c = 2.0, -1.0, 6.0  # rad/s
    spin = (0.04 - 0.02) * c / 0.02
    t_end = 2.0
    exact = (a * math.cos(spin * t_end) - b * math.sin(spin * t_end),
             a * math.sin(spin * t_end) + b * math.cos(spin * t_end), c)
    errors = []
    for dt in (0.02, 0.01, 0.005):
        s = initial_state((0, 0, 0), (0, 0, 0), quat.IDENTITY, (a, b, c), [0.0] * n)
        for _ in range(round(t_end / dt)):
            s = dyn.step(s, [0.0] * n, dt)
        errors.append(float(np.linalg.norm(np.array(s[10:13]) - np.array(exact))))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    print(f"RK4 errors {errors}, ratios {ratios}")
    assert all(15.0 < r < 17.0 for r in ratios), ratios
    assert errors[2] < 1e-6


def hover_airframes(tmp_path):
    yield load_airframe("default")
    yield load_airframe("quad-x")
    for kind in ("speed", "thrust"):
        yield modified_copy(tmp_path, "default", r'^command = "duty"', f'command = "{kind}"',
                            f"default-{kind}.toml")


def test_exact_hover_equilibrium(tmp_path):
    """Full physics: level, rotors at hover speed, hover commands: nothing moves for 10 s."""
    for airframe in hover_airframes(tmp_path):
        dyn = Dynamics(airframe)
        speeds = [m.hover_speed for m in dyn.motors]
        u = [m.command_for_speed(w) for m, w in zip(dyn.motors, speeds, strict=True)]
        s0 = initial_state((1.0, -2.0, -10.0), (0, 0, 0), quat.IDENTITY, (0, 0, 0), speeds)
        s = s0
        for _ in range(STEPS):
            s = dyn.step(s, u, DT)
        drift = math.dist(s[0:3], s0[0:3])
        assert drift < 1e-3, airframe.name
        assert max(abs(v) for v in s[3:6]) < 1e-6
        assert max(abs(v) for v in s[10:13]) < 1e-9
        assert quat.angle_between(tuple(s[6:10]), quat.IDENTITY) < 1e-9
        assert np.allclose(s[N_BODY:], speeds, rtol=1e-9)


def test_hover_equilibrium_is_not_trivial():
    """Control for the test above: 1 % less command on one rotor must visibly move the body."""
    airframe = load_airframe("default")
    dyn = Dynamics(airframe)
    speeds = [m.hover_speed for m in dyn.motors]
    u = [m.command_for_speed(w) for m, w in zip(dyn.motors, speeds, strict=True)]
    u[0] *= 0.99
    s = initial_state((0, 0, 0), (0, 0, 0), quat.IDENTITY, (0, 0, 0), speeds)
    for _ in range(1000):
        s = dyn.step(s, u, DT)
    # Front rotor weaker: nose drops (negative pitch rate) and the body sinks (z grows, NED).
    assert s[11] < -1e-3
    assert s[2] > 1e-3
