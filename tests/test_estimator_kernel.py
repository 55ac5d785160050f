"""The compiled estimator (companion.estimator_kernel) is the Python Estimator, bit for bit.

Every sequence of IMU samples and fixes goes to both, and the outputs must be equal (``==``, and
the same bits, signs of zero included) after every call, the whole state (history included) at the
end: a vehicle in the batched loop estimates exactly what the single flight does.  The sequences
are real closed-loop flights of the plant (a tumble from a warm start with undelayed 50 Hz fixes,
a ground take-off from a cold start on 5 Hz fixes 0.2 s late, its declination from the world
model at each fix) and made-up ones that reach the filter's corners: gaps, free fall, restarts,
fixes older than the history, a state taken over mid-flight.  Where it is cheap the physics is
checked too (the bias learnt at rest, the heading referred to true north, the flight tracked).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from harness import run_cli

from companion import estimator_kernel as ek
from companion.controller import ControllerConfig, FlightController
from companion.estimator import HISTORY_MARGIN, Estimator
from companion.mission import Mission
from eigenquad.bench_fixes import with_fixes
from eigenquad_core import link
from eigenquad_core import quaternion as quat
from eigenquad_core.environment import DEFAULT_HOME, DeclinationCache, field_ned
from eigenquad_core.samples import ImuSample, PositionSample
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe
from sitl_plant.plant import Plant

G = 9.80665
RATE = 1000.0  # Hz, IMU


def row(estimate) -> np.ndarray:
    """Estimator.estimate() as the kernel's output row (13,)."""
    return np.array([*estimate.attitude, *estimate.rates, *estimate.position,
                     *estimate.velocity], dtype=float)


def imu_row(imu: ImuSample) -> np.ndarray:
    """An ImuSample as the kernel's IMU array (10,)."""
    return np.array([*imu.gyro, *imu.accel, *imu.mag, imu.pressure_alt], dtype=float)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal float for float, the sign of zero and NaNs (None) included."""
    return a.shape == b.shape and bool((a.view(np.int64) == b.view(np.int64)).all())


class Twin:
    """A Python Estimator and the kernel fed the same calls, compared after each."""

    def __init__(self, estimator: Estimator, imu_rate: float = RATE, capacity: int | None = None):
        self.py = estimator
        self.p = ek.params(estimator)
        if capacity is None:
            capacity = ek.history_capacity(estimator.position_delay, imu_rate)
        self.s = ek.state(estimator, capacity)
        self.out = np.empty(ek.OUTPUT_COLUMNS)
        self.calls = 0
        self.max_count = 0

    def check(self) -> None:
        self.calls += 1
        ek.output(self.s, self.out)
        want = row(self.py.estimate())
        assert np.array_equal(self.out, want), (self.calls, self.out - want)
        assert same_bits(self.out, want), self.calls
        assert ek.started(self.s) == self.py.started

    def start_at(self, time, attitude, position, velocity) -> None:
        self.py.start_at(time, attitude, position, velocity)
        ek.start_at(self.s, self.p, time, *attitude, *position, *velocity)
        self.check()

    def start_at_rest(self, imu: ImuSample, position) -> None:
        self.py.start_at_rest(imu, position)
        ek.start_at_rest(self.s, self.p, imu.time, imu_row(imu), *position)
        self.check()

    def set_declination(self, declination: float) -> None:
        self.py.set_declination(declination)
        ek.set_declination(self.s, declination)

    def predict(self, imu: ImuSample) -> None:
        self.py.predict(imu)
        ek.predict(self.s, self.p, imu.time, imu_row(imu))
        self.max_count = max(self.max_count, int(self.s[ek.COUNT]))
        assert self.s[ek.COUNT] == len(self.py._history)
        self.check()

    def correct_position(self, fix: PositionSample) -> None:
        self.py.correct_position(fix)
        ek.correct_position(self.s, self.p, fix.time,
                            np.array([*fix.position, *fix.velocity], dtype=float))
        self.check()

    def assert_same_state(self) -> None:
        """The whole state equal, history entry for entry, nothing dropped."""
        ref = ek.state(self.py, int(self.s[ek.CAPACITY]))
        assert same_bits(self.s[:ek.HEAD], ref[:ek.HEAD])
        assert self.s[ek.COUNT] == ref[ek.COUNT] and self.s[ek.DROPPED] == 0.0
        assert same_bits(ek.history(self.s), ek.history(ref))


# -- real flights -------------------------------------------------------------------------------


def fly_twin(scenario_name: str, airframe, seed: int, duration: float):
    """The closed loop of :func:`eigenquad.sim.fly` (plant, Python estimator, controller,
    mission), the kernel estimator fed every sample beside the Python one.  Returns the twin
    and the plant."""
    scenario = load_scenario(scenario_name)
    plant = Plant.from_scenario(scenario, airframe, seed, RATE, True, events=False)
    fc = FlightController(airframe, 1.0 / RATE, ControllerConfig(kind="eigenaxis"))
    twin = Twin(Estimator(airframe.gravity, position_delay=airframe.position_sensor.delay))
    declination = DeclinationCache(scenario.declination)
    mission = Mission(scenario)
    in_air = scenario.initial.motors != "stopped"
    first_fix = None
    if not in_air and (plant.first_fix_steps or plant.position_delay_steps):
        while first_fix is None:  # the wait for a first fix, as sim's
            if plant.position_due:
                first_fix = plant.sample_position()
            if first_fix is None:
                if plant.imu_due:
                    plant.sample_imu()
                plant.step()
    t0 = plant.time
    for _ in range(round(duration * RATE)):
        now = plant.time
        imu = plant.sample_imu()
        if first_fix is not None:
            pos, first_fix = first_fix, None
        else:
            pos = plant.sample_position() if plant.position_due else None
        if pos is not None:
            pos.time = now
            twin.set_declination(declination.at(
                *link.ned_to_geodetic(pos.position, *scenario.home)))
        if not twin.py.started and (pos is not None or in_air):
            if in_air:
                attitude, _ = scenario.initial.realize(np.random.default_rng([seed, 1]))
                twin.start_at(imu.time, attitude, scenario.initial.position,
                              scenario.initial.velocity)
            else:
                twin.start_at_rest(imu, pos.position)
            fc.reset(twin.py.estimate())
        if twin.py.started:
            twin.predict(imu)
            if pos is not None:
                twin.correct_position(pos)
            est = twin.py.estimate()
            target = mission.target(now - t0, est)
            plant.set_commands([0.0] * plant.n if target is None else fc.update(est, target))
        plant.step()
    return twin, plant


def test_tumble_warm_start_undelayed_fixes_flies_the_same_estimate():
    """An upset at 5 rad/s recovered on the Python estimate; the kernel's equal all along."""
    twin, plant = fly_twin("tumble", load_airframe("default"), seed=3, duration=4.0)
    twin.assert_same_state()
    assert twin.s[ek.CAPACITY] == 0.0  # no delay: no history kept
    est = twin.py.estimate()
    # Recovered and tracked: the estimate is where the vehicle is.
    assert math.degrees(quat.angle_between(est.attitude, plant.attitude)) < 2.0
    assert math.dist(est.position, plant.position) < 0.3  # m


def test_ground_take_off_cold_start_on_late_slow_fixes_flies_the_same_estimate():
    """5 Hz fixes 0.2 s late, the filter fusing each against the past and replaying 200 IMU
    samples, the output blending the steps; a cold start at rest after the first fix."""
    gnss = with_fixes(load_airframe("default"), 5.0, 0.2, 1.0)
    twin, plant = fly_twin("hover-ground", gnss, seed=1, duration=6.0)
    twin.assert_same_state()
    assert twin.py.replayed > 20 * 150  # about 30 late fixes, each replayed ~200 samples
    assert twin.s[ek.BLENDING] == 1.0 and twin.py.field_heading != 0.0
    est = twin.py.estimate()
    assert plant.position[2] < -4.0  # climbed towards 5 m
    assert math.degrees(quat.angle_between(est.attitude, plant.attitude)) < 2.0
    assert math.dist(est.position, plant.position) < 0.3  # m


# -- made-up sequences --------------------------------------------------------------------------


def at_rest(q, t: float, field, rng, gyro_bias=(0.0, 0.0, 0.0)) -> ImuSample:
    """What a still IMU at attitude q measures, with white noise (MEMS-class: 0.003 rad/s,
    0.03 m/s², 0.002 gauss) and a gyro bias."""
    accel = quat.rotate_inverse(q, (0.0, 0.0, -G))
    mag = quat.rotate_inverse(q, field)
    gyro = tuple(b + 0.003 * n for b, n in zip(gyro_bias, rng.normal(size=3)))
    accel = tuple(a + 0.03 * n for a, n in zip(accel, rng.normal(size=3)))
    mag = tuple(m + 0.002 * n for m, n in zip(mag, rng.normal(size=3)))
    return ImuSample(t, gyro, accel, mag, 0.0)


@pytest.mark.parametrize("delay", [0.0, 0.2])
def test_at_rest_with_a_gyro_bias_and_a_declination(delay):
    """Noisy samples of a still vehicle whose gyro has a bias, where the field's declination is
    0.3 rad: the heading refers to true north from the first sample, the bias is learnt (as the
    Python's test shows), 10 Hz fixes ``delay`` s late."""
    declination = 0.3
    field = field_ned(*DEFAULT_HOME, declination=declination)
    rng = np.random.default_rng(11)
    bias = (0.01, -0.02, 0.008)  # rad/s
    q = quat.from_euler(math.radians(5.0), math.radians(-3.0), math.radians(40.0))
    home = (0.0, 0.0, -10.0)
    twin = Twin(Estimator(G, position_delay=delay))
    twin.set_declination(declination)
    twin.start_at_rest(at_rest(q, 0.0, field, rng), home)
    assert math.degrees(quat.angle_between(twin.py.q, q)) < 1.0  # noise only
    for k in range(1, 20001):
        t = k / RATE
        twin.predict(at_rest(q, t, field, rng, bias))
        if k % 100 == 0 and t >= delay:
            twin.correct_position(PositionSample(t, home, (0.0, 0.0, 0.0)))
    twin.assert_same_state()
    learnt = twin.s[ek.BIAS:ek.BIAS + 3]
    assert np.allclose(learnt, bias, atol=0.002)  # rad/s: 10 % of the largest
    assert math.degrees(quat.angle_between(twin.py.q, q)) < 3.5


def test_compiled_from_two_vectors_squares_as_cpython():
    """The tilt of a cold start: numba's ``x * x`` for the Python's ``x ** 2`` (an ulp off once
    in a thousand) changes it about 40 times in 100,000; through quaternion._square compiled
    as the C pow, never."""
    rng = np.random.default_rng(9)
    vectors = rng.normal(size=(100_000, 3)) * G
    for u in vectors.tolist():
        want = quat.from_two_vectors(u, (0.0, 0.0, 1.0))
        assert ek._from_two_vectors(tuple(u), (0.0, 0.0, 1.0)) == want


def test_cold_starts_at_many_attitudes_are_the_same():
    """The start at rest at 5000 random attitudes and declinations, its alignment checked
    against the attitude the samples were made at."""
    rng = np.random.default_rng(4)
    field = field_ned(*DEFAULT_HOME, declination=0.0)
    py = Estimator(G)
    p, s, out = ek.params(py), ek.state(py, 0), np.empty(ek.OUTPUT_COLUMNS)
    worst = 0.0
    for _ in range(5000):
        q = quat.normalize(tuple(rng.normal(size=4).tolist()))
        if quat.body_z(q)[2] < 0.1:
            continue  # upside down: "at rest" is not a thing
        declination = float(rng.uniform(-0.5, 0.5))
        turned = quat.rotate(quat.from_yaw(declination), field)
        imu = ImuSample(0.0, (0.0, 0.0, 0.0), quat.rotate_inverse(q, (0.0, 0.0, -G)),
                        quat.rotate_inverse(q, turned), 0.0)
        py.set_declination(declination)
        ek.set_declination(s, declination)
        py.start_at_rest(imu, (1.0, 2.0, -3.0))
        ek.start_at_rest(s, p, 0.0, imu_row(imu), 1.0, 2.0, -3.0)
        ek.output(s, out)
        assert same_bits(out, row(py.estimate()))
        worst = max(worst, quat.angle_between(py.q, q))
    assert math.degrees(worst) < 1e-6


class Wander:
    """A vehicle turning at random (rates about 0.5 rad/s) and pushed around its path by a
    random acceleration (about 0.3 m/s², velocity damped at 0.5/s, as a position hold), its true
    state integrated, and what its sensors measure: IMU samples with MEMS-class noise, fixes of
    the true state ``delay`` s ago with GNSS-class noise (0.1 m, 0.05 m/s)."""

    def __init__(self, rng, dt: float, q, position, velocity, delay: float = 0.0):
        self.rng, self.dt, self.t = rng, dt, 0.0
        self.q, self.p, self.v = q, np.array(position, float), np.array(velocity, float)
        self.rates, self.push = np.zeros(3), np.zeros(3)
        self.free_fall = False
        self.field = field_ned(*DEFAULT_HOME, declination=0.0)
        self.past = [(self.p.copy(), self.v.copy())]  # true position and velocity per sample
        self.delay_steps = round(delay / dt)

    def imu(self) -> ImuSample:
        """Advance one sample and measure it."""
        rng, dt = self.rng, self.dt
        self.rates = 0.99 * self.rates + 0.07 * rng.normal(size=3)
        self.push = 0.99 * self.push + 0.04 * rng.normal(size=3)
        self.q = quat.normalize(quat.mul(self.q, quat.from_rotation_vector(
            tuple((self.rates * dt).tolist()))))
        a = np.array([0.0, 0.0, G]) if self.free_fall else self.push - 0.5 * self.v
        force = quat.rotate_inverse(self.q, tuple((a - (0.0, 0.0, G)).tolist()))
        self.p += self.v * dt + 0.5 * a * dt * dt
        self.v += a * dt
        self.t += dt
        self.past.append((self.p.copy(), self.v.copy()))
        mag = quat.rotate_inverse(self.q, self.field)
        return ImuSample(self.t, tuple((self.rates + 0.003 * rng.normal(size=3)).tolist()),
                         tuple((np.array(force) + 0.03 * rng.normal(size=3)).tolist()),
                         tuple((np.array(mag) + 0.002 * rng.normal(size=3)).tolist()),
                         float(-self.p[2]))

    def fix(self) -> PositionSample:
        """The fix arriving now: the truth of ``delay`` ago, measured."""
        p, v = self.past[max(0, len(self.past) - 1 - self.delay_steps)]
        return PositionSample(self.t, tuple((p + 0.1 * self.rng.normal(size=3)).tolist()),
                              tuple((v + 0.05 * self.rng.normal(size=3)).tolist()))


def assert_tracks(twin: Twin, world: Wander, degrees: float, metres: float) -> None:
    est = twin.py.estimate()
    assert math.degrees(quat.angle_between(est.attitude, world.q)) < degrees
    assert math.dist(est.position, world.p) < metres


def test_gaps_free_fall_restarts_and_old_fixes():
    """The filter's corners, delayed fixes on: a 0.15 s IMU gap (not integrated), free fall (no
    tilt correction from a fix), a fix after a 0.7 s silence (not fused as a rate), a restart
    with history kept (forgotten), a fix measured before all the history (replayed from its
    oldest entry), irregular fix times, a declination set in flight."""
    rng = np.random.default_rng(5)
    world = Wander(rng, 1e-3, quat.from_euler(0.2, -0.1, 1.0), (1.0, 2.0, -30.0),
                   (0.5, -0.2, 0.1), delay=0.2)
    twin = Twin(Estimator(G, position_delay=0.2))
    twin.start_at(0.0, world.q, tuple(world.p.tolist()), tuple(world.v.tolist()))

    def fly(n, fix_every):
        for k in range(n):
            twin.predict(world.imu())
            if fix_every and k % fix_every == fix_every - 1:
                twin.correct_position(world.fix())

    fly(1500, 200)
    assert_tracks(twin, world, 2.0, 0.5)
    for _ in range(150):  # an IMU gap
        world.imu()
    fly(800, 137)
    world.free_fall = True  # |f| < 1 m/s²
    fly(400, 0)
    before = twin.s[ek.CORRECTION:ek.CORRECTION + 3].copy()
    fly(300, 100)
    # Fixes measured in free fall do not move the tilt correction.
    assert np.array_equal(twin.s[ek.CORRECTION:ek.CORRECTION + 3], before)
    world.free_fall = False
    fly(700, 0)  # 0.7 s without fixes
    fly(400, 200)
    # A restart in flight: history and output offset forgotten.
    twin.start_at(world.t, world.q, tuple(world.p.tolist()), tuple(world.v.tolist()))
    assert twin.s[ek.COUNT] == 0.0 and twin.s[ek.BLENDING] == 0.0
    fly(50, 0)
    before = twin.py.replayed
    twin.correct_position(world.fix())  # measured 0.2 s ago: before the 50 samples since
    assert twin.py.replayed == before + 49  # from the oldest entry
    fly(700, 173)
    twin.set_declination(-0.1)
    fly(700, 211)
    twin.assert_same_state()
    assert_tracks(twin, world, 7.0, 0.5)  # the heading turned towards the declination


def test_a_state_taken_over_mid_flight_continues_the_same():
    """state() copies a Python estimator with a history and a blending output; both go on as
    one."""
    rng = np.random.default_rng(8)
    world = Wander(rng, 1e-3, quat.IDENTITY, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), delay=0.2)
    py = Estimator(G, position_delay=0.2)
    py.start_at(0.0, world.q, tuple(world.p.tolist()), tuple(world.v.tolist()))
    for k in range(2000):
        py.predict(world.imu())
        if k % 200 == 199:
            py.correct_position(world.fix())
    assert py._blending and len(py._history) > 200
    twin = Twin(py)
    twin.check()
    for k in range(1000):
        twin.predict(world.imu())
        if k % 200 == 199:
            twin.correct_position(world.fix())
    twin.assert_same_state()
    assert_tracks(twin, world, 2.0, 0.5)
    with pytest.raises(ValueError, match="more than the capacity"):
        ek.state(py, 10)


@numba.njit
def fly_batch(states, params, times, imus, fixes, out):
    """The batched loop's use: N vehicles' estimators as rows of one array, in compiled code.
    times (steps,), imus (steps, N, 10), fixes (steps, N, 6) NaN where none arrives, out
    (steps, N, 13) receives the outputs."""
    for k in range(times.shape[0]):
        for v in range(states.shape[0]):
            ek.predict(states[v], params[v], times[k], imus[k, v])
            if not np.isnan(fixes[k, v, 0]):
                ek.correct_position(states[v], params[v], times[k], fixes[k, v])
            ek.output(states[v], out[k, v])


def test_vehicles_as_rows_of_one_array_in_a_compiled_loop():
    """Three vehicles with their own fix delays (0.2, 0, 0.1 s) and fix rates in one (N, L)
    state array (rows as long as the longest needs), stepped by a compiled loop: each one's
    output at every step is its Python estimator's."""
    rng = np.random.default_rng(12)
    delays, fix_every, steps = (0.2, 0.0, 0.1), (200, 20, 100), 3000
    worlds = [Wander(rng, 1e-3, quat.from_euler(0.1 * v, 0.0, v), (v, 0.0, -10.0),
                     (0.0, 0.0, 0.0), delay=d) for v, d in enumerate(delays)]
    pys = [Estimator(G, position_delay=d) for d in delays]
    for py, w in zip(pys, worlds):
        py.start_at(0.0, w.q, tuple(w.p.tolist()), tuple(w.v.tolist()))
    width = max(ek.HISTORY + ek.history_capacity(d, RATE) * ek.ENTRY for d in delays)
    states = np.zeros((3, width))
    for v, (py, d) in enumerate(zip(pys, delays)):
        s = ek.state(py, ek.history_capacity(d, RATE))
        states[v, :s.size] = s
    params = np.array([ek.params(py) for py in pys])
    times, imus = np.empty(steps), np.empty((steps, 3, 10))
    fixes, want = np.full((steps, 3, 6), np.nan), np.empty((steps, 3, ek.OUTPUT_COLUMNS))
    for k in range(steps):
        for v, (py, w) in enumerate(zip(pys, worlds)):
            imu = w.imu()
            times[k], imus[k, v] = imu.time, imu_row(imu)
            py.predict(imu)
            if k % fix_every[v] == fix_every[v] - 1:
                fix = w.fix()
                fixes[k, v] = (*fix.position, *fix.velocity)
                py.correct_position(fix)
            want[k, v] = row(py.estimate())
    out = np.empty_like(want)
    fly_batch(states, params, times, imus, fixes, out)
    assert same_bits(out, want)
    assert [int(states[v, ek.CAPACITY]) for v in range(3)] == [
        ek.history_capacity(d, RATE) for d in delays]
    assert states[0, ek.REPLAYED] == pys[0].replayed > 0 and states[1, ek.REPLAYED] == 0.0


@pytest.mark.parametrize("delay,rate", [(0.2, 1000.0), (0.1, 100.0), (0.25, 400.0)])
def test_a_long_flight_does_not_overflow_the_history(delay, rate):
    """60 s of samples at ``rate`` with 5 Hz fixes ``delay`` late: the ring holds exactly what the
    Python keeps at every step, never more than its capacity, nothing dropped, and always
    reaches back to the measurement time of the fix that arrives."""
    rng = np.random.default_rng(2)
    world = Wander(rng, 1.0 / rate, quat.IDENTITY, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), delay)
    twin = Twin(Estimator(G, position_delay=delay), imu_rate=rate)
    capacity = int(twin.s[ek.CAPACITY])
    twin.start_at(0.0, world.q, tuple(world.p.tolist()), tuple(world.v.tolist()))
    every = round(rate / 5.0)
    for k in range(round(60.0 * rate)):
        imu = world.imu()
        twin.predict(imu)
        if k % every == every - 1 and imu.time > 2.0 * delay:
            oldest = twin.s[ek._entry(twin.s, 0)]
            assert oldest <= imu.time - delay  # the fix's own time is in the history
            twin.correct_position(world.fix())
    twin.assert_same_state()
    assert_tracks(twin, world, 3.0, 0.5)
    # Room for the next append, and not much more: what the Python keeps is the span it waits
    # for before it prunes, or 64 entries.
    assert twin.max_count < capacity <= twin.max_count + 2 + ek.SPARE_ENTRIES
    assert twin.max_count >= max(64, math.floor(2.0 * (delay + HISTORY_MARGIN) * rate))


def test_a_ring_too_small_drops_its_oldest_and_says_so():
    """A capacity below what the Python keeps cannot be bit-identical: the kernel keeps the
    newest entries and counts the dropped ones (the batch checks DROPPED)."""
    p = ek.params(Estimator(G, position_delay=0.2))
    s = ek.state(Estimator(G, position_delay=0.2), 10)
    ek.start_at(s, p, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    imu = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -G, 0.2, 0.0, 0.4, 0.0])
    for k in range(1, 31):
        ek.predict(s, p, k * 1e-3, imu)
    assert s[ek.COUNT] == 10.0 and s[ek.DROPPED] == 20.0
    assert ek.history(s)[:, ek.ENTRY_TIME].tolist() == [k * 1e-3 for k in range(21, 31)]


def test_params_hold_the_gains_and_the_capacity_the_delay():
    est = Estimator(G, position_delay=0.2)
    p = ek.params(est)
    assert p[ek.GRAVITY] == G and p[ek.POSITION_DELAY] == 0.2
    assert p[ek.OUTPUT_TIME] == est.gains.output_time
    assert p[ek.PARAM_COLUMNS - 1] == 2.0 * (0.2 + HISTORY_MARGIN)
    assert ek.history_capacity(0.0, 1000.0) == 0
    # 0.5 s of history at 1 kHz; at least the 65 the Python holds before it prunes
    assert 502 <= ek.history_capacity(0.2, 1000.0) <= 520
    assert ek.history_capacity(0.01, 100.0) >= 65


def test_bench_estimator_prints_both_paths_per_call_and_refuses_bad_values():
    run = run_cli("bench", "estimator", "--seconds", "1", "--repeats", "1")
    assert run.returncode == 0, run.stderr
    figures = [ln for ln in run.stdout.splitlines() if ln.lstrip().startswith("delay ")]
    assert len(figures) == 4  # predict and correct_position, without and with a delay
    for line in figures:
        kernel_ns = float(line.split("kernel")[1].split("ns")[0])
        python_us = float(line.split("Python")[1].split("us")[0])
        assert kernel_ns > 0.0 and python_us > 0.0
    bad = run_cli("bench", "estimator", "--seconds", "0")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "--seconds" in bad.stderr and "Traceback" not in bad.stderr
