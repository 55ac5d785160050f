"""The compiled attitude controller is the Python one float for float, and slews as it should.

:mod:`companion.attitude_kernel` ports :class:`companion.attitude.AttitudeController` to numba so
that a batch of vehicles runs the single-flight controller's equations.  The two are driven with the
same inputs: the attitudes and body rates of real ``sim`` flights (``flip``: upside down,
``tumble``: 5 rad/s, ``step``: a 90° yaw turn) on the three shipped airframes, toward seeded
targets (random attitudes, turns of 175°-185° that cross the eigenaxis error's hysteresis band,
holds at the reference itself), with resets, both kinds of error (eigenaxis and the Euler
baseline).  Every output and, after every call, every float of the state must be equal bit for
bit, not close.  The test also asserts that the flights reached the branches that matter (the sign
flip, the command limit, the gyroscopic load, the integrator), so equality is not vacuous.

The compiled C-library functions the kernel relies on (sin, cos, atan2, asin, sqrt, remainder,
pow) are checked against CPython's on many random values, and a vehicle that tracks the compiled
reference exactly slews 90° about a mixed axis and stops, below max_rate, along the eigenaxis.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from companion import attitude_kernel as kernel
from companion.attitude import SlewLimits
from companion.controller import ControllerConfig, FlightController
from eigenquad.sim import fly
from eigenquad_core import compiled
from eigenquad_core import quaternion as quat
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

AIRFRAMES = ("default", "quad-x", "heavy-x")
KINDS = ("eigenaxis", "euler")
SCENARIOS = ("flip", "tumble", "step")
DT = 0.004  # s, control 250 Hz
SEGMENT = 40  # ticks between target changes


def bits(values) -> np.ndarray:
    """The floats' bit patterns (so that 0.0 and −0.0 differ, and equality is exact)."""
    return np.asarray(values, dtype=np.float64).view(np.uint64)


@numba.njit
def _math_compiled(x, y, out):
    for i in range(x.shape[0]):
        out[0, i] = math.sin(x[i])
        out[1, i] = math.cos(x[i])
        out[2, i] = math.atan2(x[i], y[i])
        out[3, i] = math.asin(max(-1.0, min(1.0, y[i])))
        out[4, i] = math.sqrt(abs(x[i]))
        out[5, i] = math.remainder(x[i], 2.0 * math.pi)
        out[6, i] = compiled.pow(x[i], 2.0)


def test_compiled_c_library_functions_are_cpythons_float_for_float():
    rng = np.random.default_rng(11)
    x = np.concatenate([rng.normal(size=20000) * 4.0, rng.uniform(-1e-6, 1e-6, 2000),
                        rng.normal(size=2000) * 1e3, rng.uniform(-1.0, 1.0, 2000)])
    y = np.concatenate([rng.uniform(-1.2, 1.2, x.size - 4000),
                        1.0 - rng.uniform(0.0, 1e-9, 2000), rng.normal(size=2000)])
    out = np.empty((7, x.size))
    _math_compiled(x, y, out)
    xs, ys = x.tolist(), y.tolist()
    expect = np.array([[math.sin(v) for v in xs], [math.cos(v) for v in xs],
                       [math.atan2(a, b) for a, b in zip(xs, ys)],
                       [math.asin(max(-1.0, min(1.0, b))) for b in ys],
                       [math.sqrt(abs(v)) for v in xs],
                       [math.remainder(v, 2.0 * math.pi) for v in xs], [v**2 for v in xs]])
    names = ("sin", "cos", "atan2", "asin", "sqrt", "remainder", "pow")
    for name, got, want in zip(names, out, expect):
        assert np.array_equal(bits(got), bits(want)), f"{name} differs"


@pytest.fixture(scope="module")
def flights():
    """(attitudes (T, 4), rates (T, 3)) at 250 Hz of each scenario on each airframe."""
    out = {}
    for airframe in AIRFRAMES:
        for name in SCENARIOS:
            flight = fly(load_scenario(name), load_airframe(airframe), seed=3, control_every=4)
            out[airframe, name] = (flight.data["attitude"][::4], flight.data["rates"][::4])
    return out


def _target(rng, kind: int, reference, attitude):
    """A target attitude of one of four kinds, seeded."""
    if kind == 0:  # uniformly random (either sign of the quaternion)
        return quat.normalize(tuple(rng.normal(size=4)))
    if kind == 1:  # 175°-185° from the reference: the hysteresis band of ±Q_e
        axis = rng.normal(size=3)
        axis *= math.radians(rng.uniform(175.0, 185.0)) / np.linalg.norm(axis)
        return quat.normalize(quat.mul(reference, quat.from_rotation_vector(tuple(axis))))
    if kind == 2:  # the reference itself: no error (the reference brakes to rest)
        return reference
    return attitude  # the vehicle: the reference returns to it


def _fly_both(fc, attitudes, rates, seed: int) -> dict[str, int]:
    """Drive fc.attitude and the kernel with one flight's inputs; assert equality at every call.

    Returns how often the branches worth reaching were reached.
    """
    ac = fc.attitude
    p, s = kernel.params(fc), kernel.state(ac)
    assert s[kernel.HAS_REF] == 0.0
    rng = np.random.default_rng(seed)
    seen = {"sign flips": 0, "limited": 0, "gyro load": 0, "integrating": 0, "no error": 0}
    target = quat.IDENTITY
    limit = 1.0 - ac.lag_margin
    sign = s[kernel.SIGN]
    for k in range(len(attitudes)):
        q, w = tuple(attitudes[k].tolist()), tuple(rates[k].tolist())
        if k % 400 == 399:
            ac.reset(q, w)
            kernel.reset(s, p, *q, *w)
            assert np.array_equal(bits(kernel.state(ac)), bits(s))
        if k % 97 == 0 and ac.reference is not None:  # the heading reference turns it
            turn = float(rng.uniform(-0.05, 0.05))
            ac.reference = quat.mul(ac.reference, quat.from_yaw(turn))
            kernel.turn_reference(s, turn)
        if k % SEGMENT == 0 and ac.reference is not None:
            target = _target(rng, int(rng.integers(4)), ac.reference, q)
        seen["no error"] += target == ac.reference  # the reference's error is zero
        before = list(ac.integral)
        v = ac.update(q, w, target)
        got = kernel.update(s, p, *q, *w, *target)
        assert got == v and np.array_equal(bits(got), bits(v)), f"update differs at tick {k}"
        assert np.array_equal(bits(kernel.state(ac)), bits(s)), f"state differs at tick {k}"
        delivered = tuple(min(max(x, -150.0), 150.0) for x in v)  # the mixer's saturation
        ac.achieved(delivered)
        kernel.achieved(s, p, *delivered)
        assert np.array_equal(bits(kernel.state(ac)), bits(s)), f"achieved differs at tick {k}"
        axis = quat.normalize((0.0, *rng.normal(size=3)))[1:]
        assert kernel.available(s, p, *axis) == ac.available(axis)
        assert kernel.authority_of(p, *axis) == fc.authority(axis)
        # What the tick reached.
        seen["sign flips"] += s[kernel.SIGN] != sign
        sign = s[kernel.SIGN]
        u = ac.command
        size = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
        if size > 0.0:
            room = ac.available((u[0] / size, u[1] / size, u[2] / size))
            seen["limited"] += abs(size - room) <= 1e-9 * room
        seen["gyro load"] += ac._share() < limit
        seen["integrating"] += ac.integral != before
    return seen


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_kernel_is_the_python_controller_bit_for_bit_on_recorded_flights(flights, airframe,
                                                                       kind):
    total: dict[str, int] = {}
    for i, name in enumerate(SCENARIOS):
        fc = FlightController(load_airframe(airframe), DT, ControllerConfig(kind=kind))
        attitudes, rates = flights[airframe, name]
        for key, count in _fly_both(fc, attitudes, rates, seed=100 + i).items():
            total[key] = total.get(key, 0) + count
    # The branches were reached (not an equality of idle controllers).
    assert total["limited"] > 50 and total["gyro load"] > 50 and total["integrating"] > 50
    if kind == "eigenaxis":
        assert total["sign flips"] > 0
    assert total["no error"] > 0


@pytest.mark.parametrize("kind", KINDS)
def test_kernel_reads_the_configured_limits_and_period(flights, kind):
    """Control at 1 kHz, a pilot's lower accel share, rate and bandwidth, a wider integral
    window: params carries them, and the kernel is still the class bit for bit."""
    slew = SlewLimits(max_rate=5.0, accel_fraction=0.6, bandwidth=8.0, rate_time=0.03,
                      integral_limit=0.1, integral_window=0.3)
    fc = FlightController(load_airframe("quad-x"), 0.001, ControllerConfig(kind=kind, slew=slew))
    p = kernel.params(fc)
    assert (p[kernel.DT], p[kernel.MAX_RATE], p[kernel.ACCEL_FRACTION]) == (0.001, 5.0, 0.6)
    attitudes, rates = flights["quad-x", "tumble"]
    seen = _fly_both(fc, np.repeat(attitudes, 4, axis=0), np.repeat(rates, 4, axis=0), seed=7)
    assert seen["limited"] > 50 and seen["integrating"] > 50


def test_eigenaxis_runs_flip_the_sign_of_the_error_in_the_band(flights):
    """A target 175°-185° away is met: the kept sign flips when the error passes the band."""
    fc = FlightController(load_airframe("default"), DT, ControllerConfig(kind="eigenaxis"))
    attitudes, rates = flights["default", "tumble"]
    assert _fly_both(fc, attitudes, rates, seed=100)["sign flips"] >= 2


@numba.njit
def _slew_fleet(states, p, targets, ticks, rates_out):
    """Vehicles tracking their reference exactly, in one compiled loop: the batch's shape."""
    for k in range(ticks):
        for j in range(states.shape[0]):
            s = states[j]
            v = kernel.update(s, p, s[0], s[1], s[2], s[3], s[4], s[5], s[6],
                              targets[j, 0], targets[j, 1], targets[j, 2], targets[j, 3])
            kernel.achieved(s, p, v[0], v[1], v[2])
            rates_out[k, j] = math.sqrt(s[4] * s[4] + s[5] * s[5] + s[6] * s[6])


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_a_90_degree_slew_reaches_the_target_along_the_eigenaxis_and_stops(airframe):
    """From level rest, a vehicle on the reference turns 90° about a mixed axis: within 1° in
    2 s, at rest at the end, never faster than max_rate; the eigenaxis turns along the shortest
    path (length ≤ 1.02 × 90°), the Euler baseline along a longer one; and each vehicle of a
    compiled fleet loop is the Python controller's flight."""
    axis = np.array([0.6, 0.48, 0.64])
    target = quat.from_rotation_vector(tuple(math.radians(90.0) * axis / np.linalg.norm(axis)))
    ticks = round(3.0 / DT)
    paths = {}
    for kind in KINDS:
        fc = FlightController(load_airframe(airframe), DT, ControllerConfig(kind=kind))
        p = kernel.params(fc)
        states = np.zeros((2, kernel.STATE_SIZE))
        for s in states:
            s[:] = kernel.state(fc.attitude)
            kernel.reset(s, p, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        rates = np.empty((ticks, 2))
        _slew_fleet(states, p, np.array([target, target]), ticks, rates)
        ac = fc.attitude
        ac.reset(quat.IDENTITY, (0.0, 0.0, 0.0))
        angles = []
        for _ in range(ticks):
            ac.achieved(ac.update(ac.reference, ac.reference_rate, target))
            angles.append(math.degrees(quat.angle_between(ac.reference, target)))
        for s in states:
            assert np.array_equal(bits(s), bits(kernel.state(ac)))
        assert rates.max() <= ac.limits.max_rate
        assert min(i for i, a in enumerate(angles) if a < 1.0) * DT < 2.0
        assert angles[-1] < 1e-3 and rates[-1, 0] < 1e-4
        paths[kind] = math.degrees(rates[:, 0].sum() * DT)
    assert 90.0 <= paths["eigenaxis"] <= 1.02 * 90.0
    assert paths["euler"] > paths["eigenaxis"]


def test_state_and_params_read_a_fresh_controller():
    """Slots hold what the docstring says: no reference yet, the sign +1, n rotors' rows."""
    fc = FlightController(load_airframe("heavy-x"), DT, ControllerConfig())
    p, s = kernel.params(fc), kernel.state(fc.attitude)
    n = fc.authority_rows.shape[0]
    assert p.shape == (kernel.PARAM_SIZE + 5 * n,) and p[kernel.N_ROTORS] == n
    assert s.shape == (kernel.STATE_SIZE,) and s[kernel.HAS_REF] == 0.0 and s[kernel.SIGN] == 1.0
    assert p[kernel.EULER] == 0.0 and p[kernel.TAU] == fc.attitude._tau
    assert np.array_equal(p[kernel.ROWS:].reshape(n, 5), fc.authority_rows)


ALLOCATIONS = """
import numpy as np
from numba.core.runtime import rtsys
from companion import attitude_kernel as kernel
from companion.attitude import SlewLimits
from companion.controller import ControllerConfig, FlightController
from eigenquad.bench_attitude import fleet
from mixer.airframe import load_airframe

rng = np.random.default_rng(5)
ticks = 1000
attitudes = rng.normal(size=(ticks, 4))
attitudes /= np.linalg.norm(attitudes, axis=1)[:, None]
targets = np.repeat(attitudes[::40], 40, axis=0)[::-1].copy()
rates = rng.normal(size=(ticks, 3)) * 3.0
for kind in ("eigenaxis", "euler"):
    fc = FlightController(load_airframe("default"), 0.004, ControllerConfig(kind=kind))
    p = kernel.params(fc)
    states = np.tile(kernel.state(fc.attitude), (10, 1))
    fleet(states.copy(), p, attitudes[:2], rates[:2], targets[:2])  # numba's runtime started
    counts = []
    for n in (2, ticks):
        before = rtsys.get_allocation_stats().alloc
        fleet(states, p, attitudes[:n], rates[:n], targets[:n])
        counts.append(rtsys.get_allocation_stats().alloc - before)
    print(kind, *counts)
"""


def test_the_compiled_tick_allocates_nothing():
    """10 vehicles for 2 ticks and for 1000 ticks cost the same allocations (those of the call
    from Python): the tick itself allocates none."""
    env = {**os.environ, "NUMBA_NRT_STATS": "1"}  # counted only when set before numba starts
    out = subprocess.run([sys.executable, "-c", ALLOCATIONS], capture_output=True, text=True,
                         env=env, timeout=600, check=True).stdout.splitlines()
    assert len(out) == 2
    for line in out:
        kind, short, long = line.split()
        assert int(short) == int(long), f"{kind}: {short} allocations for 2 ticks, {long} for 1000"
