"""Control allocation: the matrix from first principles, the inverse, and saturation.

Moments are computed here directly: rotor i at r_i (FRD) with thrust T_i along −z body exerts
r_i × (0, 0, −T_i); its propeller's air drag torque kQ ω_i² opposes the spin vector s_i e_z
(s_i = +1 clockwise seen from above, spin vector along +z, down) and acts on the vehicle.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from eigenquad_core.config import ConfigError
from mixer.airframe import Airframe, Rotor, load_airframe
from mixer.allocation import Allocation, AllocationError, Mixer
from sitl_plant.rigid_body import Dynamics, DynamicsOptions, initial_state

AIRFRAMES = ["default", "quad-x"]


def direct_wrench(airframe, thrusts) -> np.ndarray:
    """(T, Mx, My, Mz) from rotor geometry and spins, without the allocation matrix."""
    force = np.zeros(3)
    moment = np.zeros(3)
    for rotor, t in zip(airframe.rotors, thrusts, strict=True):
        f = np.array([0.0, 0.0, -t])
        force += f
        moment += np.cross(rotor.position, f)
        speed_sq = t / rotor.motor.thrust_coefficient
        spin_axis = np.array([0.0, 0.0, float(rotor.spin)])
        moment += -rotor.motor.drag_coefficient * speed_sq * spin_axis
    return np.array([-force[2], *moment])


def random_feasible_thrusts(alloc, n, seed, yaw_free=False):
    """Rotor thrusts strictly inside 0..max_thrust (optionally with zero yaw moment)."""
    rng = np.random.default_rng(seed)
    tmax = np.array(alloc.max_thrust)
    out = []
    while len(out) < n:
        t = rng.uniform(0.02, 0.98, size=alloc.n) * tmax
        if yaw_free:
            # Remove the yaw component along the yaw column of the inverse, then recheck.
            w = alloc.matrix @ t
            t = t - alloc.inverse[:, 3] * w[3]
            if np.any(t <= 0.0) or np.any(t >= tmax):
                continue
        out.append(t)
    return out


@pytest.mark.parametrize("name", AIRFRAMES)
def test_matrix_equals_moments_from_geometry(name):
    airframe = load_airframe(name)
    alloc = Allocation.from_airframe(airframe)
    rng = np.random.default_rng(11)
    for _ in range(200):
        t = rng.uniform(0.0, 7.0, size=4)
        assert np.allclose(alloc.forward(t), direct_wrench(airframe, t), rtol=0, atol=1e-12)
    # Column by column (unit thrusts) as well.
    for i in range(4):
        e = np.eye(4)[i]
        assert np.allclose(alloc.matrix[:, i], direct_wrench(airframe, e), rtol=0, atol=1e-15)


def test_plus_layout_is_paper_15():
    """(15): Mx = la (T4 − T2), My = la (T1 − T3), Mz = c (T1 − T2 + T3 − T4); la = 0.25 m."""
    airframe = load_airframe("default")
    alloc = Allocation.from_airframe(airframe)
    la = 0.25
    c = 3.5e-7 / 5.84e-6  # kQ/kT = 0.059932 m
    rng = np.random.default_rng(12)
    for _ in range(100):
        t1, t2, t3, t4 = rng.uniform(0.0, 7.0, size=4)
        thrust, mx, my, mz = alloc.forward([t1, t2, t3, t4])
        assert thrust == pytest.approx(t1 + t2 + t3 + t4, rel=1e-15)
        assert mx == pytest.approx(la * (t4 - t2), abs=1e-14)
        assert my == pytest.approx(la * (t1 - t3), abs=1e-14)
        assert mz == pytest.approx(c * (t1 - t2 + t3 - t4), abs=1e-14)
    # Physical reading in FRD: the front motor pitches the nose up (+My), the left motor rolls
    # right wing down (+Mx), the counter-clockwise motor 1 yaws the body clockwise (+Mz).
    assert alloc.forward([1, 0, 0, 0])[2] > 0
    assert alloc.forward([0, 0, 0, 1])[1] > 0
    assert alloc.forward([1, 0, 0, 0])[3] > 0


@pytest.mark.parametrize("name", AIRFRAMES)
def test_plant_moments_match_mixer_forward(name):
    """The plant's I ω̇ at rest with steady rotors equals the mixer's forward wrench."""
    airframe = load_airframe(name)
    dyn = Dynamics(airframe, DynamicsOptions(gravity=False))
    alloc = Allocation.from_airframe(airframe)
    rng = np.random.default_rng(13)
    for _ in range(20):
        t = rng.uniform(0.5, 6.5, size=4)
        speeds = [math.sqrt(ti / r.motor.thrust_coefficient)
                  for ti, r in zip(t, airframe.rotors, strict=True)]
        u = [m.command_for_speed(w) for m, w in zip(dyn.motors, speeds, strict=True)]
        s = initial_state((0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), speeds)
        d = dyn.derivative(s, u)
        assert max(abs(v) for v in d[13:]) < 1e-6  # the rotors hold their speed
        moments = np.multiply(airframe.inertia, d[10:13])
        wrench = alloc.forward(t)
        assert np.allclose(moments, wrench[1:], rtol=0, atol=1e-9)
        assert -d[5] * airframe.mass == pytest.approx(wrench[0], rel=1e-12)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_inverse_reproduces_yaw_free_feasible_wrenches(name):
    alloc = Allocation.from_airframe(load_airframe(name))
    worst = 0.0
    for t in random_feasible_thrusts(alloc, 1000, seed=14, yaw_free=True):
        wrench = alloc.matrix @ t
        assert abs(wrench[3]) < 1e-12
        out = alloc.thrusts(*wrench)
        worst = max(worst, float(np.max(np.abs(np.subtract(alloc.forward(out), wrench)))))
        assert np.allclose(out, t, rtol=0, atol=1e-9)
    assert worst < 1e-9


@pytest.mark.parametrize("name", AIRFRAMES)
def test_inverse_reproduces_every_feasible_wrench(name):
    alloc = Allocation.from_airframe(load_airframe(name))
    for t in random_feasible_thrusts(alloc, 1000, seed=15):
        wrench = alloc.matrix @ t
        out = alloc.thrusts(*wrench)
        assert np.max(np.abs(np.subtract(alloc.forward(out), wrench))) < 1e-9


def bad_requests(hover):
    rng = np.random.default_rng(16)
    requests = [
        (hover, 1e6, -1e6, 1e6), (-10.0, 0.0, 0.0, 0.0), (-10.0, 5.0, 5.0, 5.0),
        (1e9, 0.0, 0.0, 0.0), (1e9, 1e9, 1e9, -1e9), (0.0, 0.0, 0.0, 0.0),
        (math.nan, 0.1, 0.1, 0.1), (hover, math.nan, math.nan, math.nan),
        (math.inf, -math.inf, math.inf, math.nan), (-math.inf, 0.0, 0.0, math.inf),
        (hover, 1e300, -1e300, 1e300), (hover, 0.0, 0.0, -1e300), (-1e300, 1e300, 1e-300, 0.0),
    ]
    for _ in range(500):
        requests.append(tuple(rng.normal(size=4) * np.array([40.0, 5.0, 5.0, 2.0])))
    return requests


@pytest.mark.parametrize("name", AIRFRAMES)
def test_saturated_requests_stay_inside_limits(name):
    airframe = load_airframe(name)
    alloc = Allocation.from_airframe(airframe)
    mixer = Mixer(airframe)
    tmax = np.array(alloc.max_thrust)
    for request in bad_requests(airframe.hover_thrust):
        out = np.array(alloc.thrusts(*request))
        assert np.all(np.isfinite(out)), request
        assert np.all(out >= 0.0) and np.all(out <= tmax), (request, out)
        commands = np.array(mixer.commands(*request))
        assert np.all(np.isfinite(commands)), request
        assert np.all(commands >= 0.0) and np.all(commands <= 1.0), (request, commands)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_near_overflow_requests_stay_finite(name):
    airframe = load_airframe(name)
    alloc = Allocation.from_airframe(airframe)
    mixer = Mixer(airframe)
    hover = airframe.hover_thrust
    for request in ((hover, 0.0, 0.0, 5e307), (hover, 1e308, 1e308, 0.0), (hover, 1e308, 0.0, 0.0),
                    (hover, -1.7e308, 1.7e308, -1.7e308), (1.7e308, 1.7e308, 0.0, 0.0)):
        out = np.array(alloc.thrusts(*request))
        assert np.all(np.isfinite(out)), (request, out)
        assert np.all(out >= 0.0) and np.all(out <= np.array(alloc.max_thrust))
        assert np.all(np.isfinite(mixer.commands(*request))), request


@pytest.mark.parametrize("name", AIRFRAMES)
def test_saturated_roll_pitch_keeps_direction(name):
    """Huge roll/pitch request, no yaw: the achieved (Mx, My) points the requested way."""
    airframe = load_airframe(name)
    alloc = Allocation.from_airframe(airframe)
    rng = np.random.default_rng(17)
    for _ in range(300):
        angle = rng.uniform(-math.pi, math.pi)
        size = rng.uniform(3.0, 1e4)  # N m; the vehicle can do about 1.8 N m
        mx, my = size * math.cos(angle), size * math.sin(angle)
        thrust = rng.uniform(0.0, 30.0)
        achieved = alloc.forward(alloc.thrusts(thrust, mx, my, 0.0))
        amx, amy = achieved[1], achieved[2]
        # Same direction: zero cross product, positive dot product, smaller magnitude.
        norm = math.hypot(amx, amy)
        assert norm > 0.5
        assert abs(amx * my - amy * mx) / (norm * size) < 1e-6
        assert amx * mx + amy * my > 0.0
        assert norm < size
        if abs(my) > 1e-3 * size:
            assert amx / amy == pytest.approx(mx / my, rel=1e-6)
        # No yaw was asked for: none is made unless the collective asked for lies beyond what
        # roll/pitch allow without a yaw moment; then the collective is the nearest any allows.
        least, most = collective_range(alloc, achieved[1], achieved[2])
        lo, hi = yaw_free_range(alloc, achieved[1], achieved[2])
        if lo + 1e-9 < thrust < hi - 1e-9:
            assert abs(achieved[3]) < 1e-9
            assert achieved[0] == pytest.approx(thrust, abs=1e-9)
        else:
            assert achieved[0] == pytest.approx(min(max(thrust, least), most), abs=1e-6)


def yaw_free_range(alloc, mx, my):
    """Least and most collective (N) with roll/pitch (mx, my) and no yaw moment."""
    rp = alloc.inverse[:, 1] * mx + alloc.inverse[:, 2] * my
    d, tmax = alloc.inverse[:, 0], np.array(alloc.max_thrust)
    return float(np.max(-rp / d)), float(np.min((tmax - rp) / d))


def collective_range(alloc, mx, my):
    """Least and most collective (N) with roll/pitch (mx, my) and any yaw: two linear programs."""
    from scipy.optimize import linprog

    tmax = np.array(alloc.max_thrust)
    # Variables: the rotor thrusts; Mx, My fixed, Mz free.
    eq = alloc.matrix[1:3]
    out = []
    for sign in (1.0, -1.0):
        res = linprog(sign * alloc.matrix[0], A_eq=eq, b_eq=[mx, my],
                      bounds=list(zip(np.zeros_like(tmax), tmax)))
        assert res.success
        out.append(float(alloc.matrix[0] @ res.x))
    return out[0], out[1]


@pytest.mark.parametrize("name", ["default", "quad-x", "heavy-x"])
def test_inverted_flip_moment_takes_the_least_collective(name):
    """Collective before yaw: asked for no thrust (upside down, any thrust pushes toward the
    ground) and the largest roll moment, the rotors give the moment with the least thrust: on the
    "+" frame one rotor alone (a yaw moment accepted), on the X frame the two on one side."""
    airframe = load_airframe(name)
    alloc = Allocation.from_airframe(airframe)
    for mx, my in ((100.0, 0.0), (0.0, -100.0), (70.0, 70.0), (-30.0, 80.0)):
        out = np.array(alloc.thrusts(0.0, mx, my, 0.0))
        achieved = alloc.forward(out)
        least, _ = collective_range(alloc, achieved[1], achieved[2])
        assert achieved[0] == pytest.approx(least, abs=1e-6)
        assert achieved[1] * my == pytest.approx(achieved[2] * mx, abs=1e-6)  # direction kept
    out = alloc.thrusts(0.0, 100.0, 0.0, 0.0)
    tmax = alloc.max_thrust[0]
    arm = max(abs(r.position[1]) for r in airframe.rotors)
    if name == "default":  # the "+": the left rotor alone, Mx = la T4
        assert sorted(out) == pytest.approx([0.0, 0.0, 0.0, tmax], abs=1e-9)
        assert alloc.forward(out)[1] == pytest.approx(arm * tmax)
    else:  # the X: both left rotors, no yaw moment needed
        assert sorted(out) == pytest.approx([0.0, 0.0, tmax, tmax], abs=1e-9)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_yaw_gives_way_before_roll_pitch_and_thrust(name):
    """A feasible thrust/roll/pitch request with far too much yaw: only yaw is cut."""
    airframe = load_airframe(name)
    alloc = Allocation.from_airframe(airframe)
    tmax = np.array(alloc.max_thrust)
    hover = airframe.hover_thrust
    for mx, my in ((0.3, -0.2), (-0.5, 0.0), (0.0, 0.6), (0.2, 0.2)):
        for mz in (5.0, -5.0, 0.9, -0.9):
            out = np.array(alloc.thrusts(hover, mx, my, mz))
            achieved = alloc.forward(out)
            assert achieved[0] == pytest.approx(hover, abs=1e-9)
            assert achieved[1] == pytest.approx(mx, abs=1e-9)
            assert achieved[2] == pytest.approx(my, abs=1e-9)
            # Yaw reduced, never reversed ...
            assert 0.0 < achieved[3] / mz < 1.0
            # ... and reduced only as far as needed: some rotor sits at a limit.
            at_limit = np.minimum(out, tmax - out)
            assert np.min(at_limit) < 1e-9
    # With roll/pitch saturated too, roll/pitch keep their direction; yaw is not reversed unless
    # the collective needs it (then the collective is the nearest any yaw allows).
    achieved = alloc.forward(alloc.thrusts(hover, 50.0, -30.0, 10.0))
    assert achieved[1] / achieved[2] == pytest.approx(50.0 / -30.0, rel=1e-6)
    lo, hi = yaw_free_range(alloc, achieved[1], achieved[2])
    if lo <= hover <= hi:
        assert achieved[3] >= -1e-12
    else:
        least, most = collective_range(alloc, achieved[1], achieved[2])
        assert achieved[0] == pytest.approx(min(max(hover, least), most), abs=1e-6)


def line_airframe(direction) -> Airframe:
    base = load_airframe("default")
    motor = base.rotors[0].motor
    ux, uy = direction
    rotors = tuple(Rotor((a * ux, a * uy, 0.0), spin, motor)
                   for a, spin in ((0.3, -1), (0.1, 1), (-0.1, -1), (-0.3, 1)))
    return Airframe("line", base.mass, base.inertia, rotors, base.gravity)


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (0.6, 0.8)])
def test_rotors_on_a_line_are_rejected(direction):
    airframe = line_airframe(direction)
    with pytest.raises(AllocationError, match="rank 3"):
        Allocation.from_airframe(airframe)
    with pytest.raises(AllocationError):
        Mixer(airframe)


def test_rotors_on_a_line_in_a_file_raise_config_error(tmp_path):
    text = open(load_airframe("default").source, encoding="utf-8").read()
    # Move the right and left rotors onto the x axis: all four on a line.
    text, count = re.subn(r"^position = \[0\.0, 0\.25, 0\.0\]", "position = [0.1, 0.0, 0.0]",
                          text, flags=re.M)
    assert count == 1
    text, count = re.subn(r"^position = \[0\.0, -0\.25, 0\.0\]", "position = [-0.1, 0.0, 0.0]",
                          text, flags=re.M)
    assert count == 1
    path = tmp_path / "inline.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_airframe(str(path))
    message = str(info.value)
    assert str(path) in message
    assert "rotor" in message
    assert info.value.key == "rotor"


@pytest.mark.parametrize("name", AIRFRAMES)
def test_roll_pitch_come_before_collective_thrust(name):
    """Roll/pitch that fit, with a collective the rotors cannot give beside them (near full or
    near zero thrust): roll and pitch are met exactly and the collective moves only as far as
    they need, towards what was asked."""
    airframe = load_airframe(name)
    alloc = Allocation.from_airframe(airframe)
    full = float(sum(alloc.max_thrust))
    for mx, my in ((0.4, 0.0), (0.0, -0.4), (0.3, 0.3), (-0.25, 0.1)):
        for thrust in (full, 0.98 * full, 0.0, 0.02 * full):
            out = np.array(alloc.thrusts(thrust, mx, my, 0.0))
            achieved = alloc.forward(out)
            assert achieved[1] == pytest.approx(mx, abs=1e-9)
            assert achieved[2] == pytest.approx(my, abs=1e-9)
            # The collective gave way, but no further than the limits force: a rotor is at its
            # limit on the side the request pushed against.
            if thrust > 0.5 * full:
                assert achieved[0] < thrust and np.max(out - np.array(alloc.max_thrust)) > -1e-9
            else:
                assert achieved[0] > thrust and np.min(out) < 1e-9
