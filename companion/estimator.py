"""Attitude, position and velocity from the IMU and a position/velocity sensor.

A velocity-aided complementary filter, the kind a flight controller runs without an EKF:

- Prediction at the IMU rate: the attitude integrates the bias-corrected gyro (exact exponential
  step), velocity integrates ``R̂ f + g e3`` (``f`` the measured specific force), position the
  velocity.
- At each position-sensor sample the innovations ``ν_p = p_m − p̂`` and ``ν_v = v_m − v̂`` correct
  position and velocity, and the velocity innovation corrects the tilt: an attitude error ``δ``
  (NED rotation vector) makes the predicted acceleration wrong by ``δ × f_ned``, so
  ``δ⊥ ≈ f_ned × ν̇_v / |f|²``.  Unlike "the accelerometer points down", this holds while the
  vehicle accelerates, which a quadrotor's accelerometer alone cannot tell from tilt.
- The magnetometer corrects heading only (its horizontal projection), so a disturbed field cannot
  tilt the estimate.  That projection points to magnetic north;
  :meth:`Estimator.set_declination` (the world magnetic model's declination at the position fix,
  as PX4's EKF2 takes it) makes the heading refer to true north.
- The gyro bias is the integral of the corrections (Mahony's integral term).
- Delayed fixes (a GNSS fix is 0.1-0.25 s old when it arrives): with ``position_delay`` > 0 the
  filter keeps a short history (its whole state after each IMU step, plain tuples, and the IMU
  sample), fuses a fix against the state at the time the fix was measured (arrival time minus
  ``position_delay``), and re-propagates the stored IMU samples from there to now, rewriting the
  history on the way.  The replay is the exact delayed-state correction for this filter: its
  corrections are rates spread over the samples after a fix, and attitude, biases and velocity
  are coupled, so no closed-form shift of the present state would be exact; replaying costs
  ``delay x IMU rate`` prediction steps per fix (200 at 0.2 s and 1 kHz), against nothing per
  IMU step but the snapshot.  Without a delay nothing is stored and a fix corrects the present.
  The replay moves the present state by a step (the correction of a fix spreads over the samples
  after its measurement, which are all in the past by then); the output the controller reads keeps
  where it was and follows the filter with time constant ``output_time`` (PX4's output predictor
  does the same for its delayed-horizon EKF), so that 5 Hz steps do not jolt the motors.

The estimator never sees the plant's state: it is built from sensor samples, and starts either from
a known state (a vehicle already flying: :meth:`Estimator.start_at`) or from the first samples at
rest (accelerometer and magnetometer, :meth:`Estimator.start_at_rest`).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

from eigenquad_core import quaternion as quat


@dataclass(frozen=True)
class EstimatorGains:
    """Correction time constants of the complementary filter."""

    position_time: float = 0.15  # s
    velocity_time: float = 0.25  # s
    tilt_time: float = 1.0  # s
    heading_time: float = 2.0  # s
    bias_time: float = 5.0  # s
    accel_bias_time: float = 5.0  # s
    # s, time constant over which a delayed fix's correction (replayed to now as a step) reaches
    # the output the controller sees; no effect without a fix delay
    output_time: float = 0.2


@dataclass
class Estimate:
    """The estimator's output."""

    time: float = 0.0  # s
    attitude: quat.Quat = quat.IDENTITY  # (w, x, y, z), body FRD to NED
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s, bias corrected
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, NED
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s, NED


HISTORY_MARGIN = 0.05  # s of history kept beyond the assumed fix delay
MAG_SPAN = 0.5  # s: a field older than this corrects nothing (a gap, not a slow sensor)


class Estimator:
    """Velocity-aided complementary filter (see module docstring).

    Parameters
    ----------
    gravity : float
        m/s², along +z NED.
    gains : EstimatorGains
        Correction time constants.
    position_delay : float
        s, the assumed age of a position fix when it arrives (EQ_POS_DELAY); 0 fuses each fix
        against the present state.
    """

    def __init__(self, gravity: float, gains: EstimatorGains = EstimatorGains(),
                 position_delay: float = 0.0):
        self.gravity, self.gains = gravity, gains
        self.position_delay = position_delay
        # (IMU time, IMU sample, state after it), oldest first: only with a position delay.
        self._history: list[tuple[float, object, tuple]] = []
        self.replayed = 0  # IMU samples re-propagated after delayed fixes (for the benchmark)
        # Output minus filter state, position m and velocity m/s, NED: see _blend.
        self._out_p = [0.0, 0.0, 0.0]
        self._out_v = [0.0, 0.0, 0.0]
        self._blending = False
        self.q = quat.IDENTITY
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.bias = [0.0, 0.0, 0.0]
        self.accel_bias = [0.0, 0.0, 0.0]  # m/s², body
        self.rates = (0.0, 0.0, 0.0)
        self.f_ned = (0.0, 0.0, -gravity)  # last specific force, NED
        self.time = 0.0
        self.last_imu_time: float | None = None
        # s, the last sample whose magnetometer was updated (HIL_SENSOR fields_updated)
        self.last_mag_time: float | None = None
        self.last_position_time: float | None = None
        self.started = False
        self.field_heading = 0.0  # rad: true heading of the horizontal field (the declination)
        self._correction = (0.0, 0.0, 0.0)  # NED rotation rate from the last aiding, rad/s
        self._p_rate = [0.0, 0.0, 0.0]  # position correction rate, m/s
        self._v_rate = [0.0, 0.0, 0.0]  # velocity correction rate, m/s²

    def set_declination(self, declination: float) -> None:
        """Refer the magnetometer's heading to true north from now on.

        Parameters
        ----------
        declination : float
            The field's declination at the vehicle, rad, east positive (magnetic north is this
            far clockwise from true north): :class:`eigenquad_core.environment.DeclinationCache`.
        """
        self.field_heading = declination

    # -- start ----------------------------------------------------------------------------------

    def start_at(self, time, attitude, position, velocity) -> None:
        """Start from a known state (a vehicle already in flight)."""
        self.q = quat.normalize(tuple(attitude))
        self.p, self.v = list(position), list(velocity)
        self.time = self.last_imu_time = time
        self.last_mag_time = None
        self.started = True
        self._forget()

    def start_at_rest(self, imu, position) -> None:
        """Start at rest: tilt from the accelerometer, heading from the magnetometer (``imu``
        must carry one: :attr:`eigenquad_core.samples.ImuSample.mag` not None)."""
        down_body = (-imu.accel[0], -imu.accel[1], -imu.accel[2])  # gravity direction, body
        tilt = quat.from_two_vectors(down_body, (0.0, 0.0, 1.0))  # body -> level frame
        m = quat.rotate(tilt, imu.mag)
        heading = math.atan2(m[1], m[0]) - self.field_heading
        self.q = quat.normalize(quat.mul(quat.from_yaw(-heading), tilt))
        self.p, self.v = list(position), [0.0, 0.0, 0.0]
        self.time = self.last_imu_time = self.last_mag_time = imu.time
        self.started = True
        self._forget()

    def start_for(self, scenario, seed: int, imu, position) -> None:
        """Start as a flight of ``scenario`` begins: at rest, or warm from its initial state.

        A scenario that starts on the ground (motors "stopped") is a cold start from the samples.
        One that starts in the air (a flip, a tumble) models an upset in flight: the estimator was
        tracking before t = 0, so it starts from the state the scenario declares, its random parts
        drawn from the same seed as the plant's (``default_rng([seed, 1])``), never from the
        plant's state.
        """
        init = scenario.initial
        if init.motors == "stopped":
            self.start_at_rest(imu, position)
        else:
            attitude, _ = init.realize_for(seed)
            self.start_at(imu.time, attitude, init.position, init.velocity)

    # -- prediction -----------------------------------------------------------------------------

    def predict(self, imu) -> None:
        """Propagate with one IMU sample (gyro rad/s, accel m/s², body FRD)."""
        last = self.last_imu_time
        self._propagate(imu)
        if self._blending and last is not None:
            self._blend(imu.time - last)
        if self.position_delay > 0.0:
            h = self._history
            h.append((imu.time, imu, self._save()))
            if len(h) > 64 and h[0][0] < imu.time - 2.0 * (self.position_delay + HISTORY_MARGIN):
                oldest = imu.time - self.position_delay - HISTORY_MARGIN
                del h[:bisect_right(h, oldest, key=_entry_time)]

    def _propagate(self, imu) -> None:
        dt = imu.time - self.last_imu_time if self.last_imu_time is not None else 0.0
        self.last_imu_time = imu.time
        last_mag = self.last_mag_time
        if imu.mag is not None:
            self.last_mag_time = imu.time
        self.time = imu.time
        b = self.bias
        w = (imu.gyro[0] - b[0], imu.gyro[1] - b[1], imu.gyro[2] - b[2])
        self.rates = w
        if not 0.0 < dt < 0.1:
            return  # first sample or a gap: nothing to integrate over
        self.q = quat.normalize(quat.mul(self.q, quat.from_rotation_vector(
            (w[0] * dt, w[1] * dt, w[2] * dt))))
        ab = self.accel_bias
        f = quat.rotate(self.q, (imu.accel[0] - ab[0], imu.accel[1] - ab[1],
                                 imu.accel[2] - ab[2]))
        self.f_ned = f
        a = (f[0], f[1], f[2] + self.gravity)
        p, v = self.p, self.v
        pr, vr = self._p_rate, self._v_rate
        for i in range(3):
            p[i] += (v[i] + 0.5 * a[i] * dt + pr[i]) * dt
            v[i] += (a[i] + vr[i]) * dt
        # Aiding (tilt, as a rate) and heading corrections, applied as one small rotation.
        c = self._correction
        turn = c[2] * dt
        if imu.mag is not None:
            # A field measured less often than the IMU's (HIL_SENSOR without its MAG bits)
            # corrects the heading for the whole time since the last one: the same correction
            # rate as a field in every sample.
            span = imu.time - last_mag if last_mag is not None else dt
            if 0.0 < span <= MAG_SPAN:
                m = quat.rotate(self.q, imu.mag)
                heading = math.remainder(math.atan2(m[1], m[0]) - self.field_heading,
                                         2.0 * math.pi)
                turn -= heading * span / self.gains.heading_time
        self._correct((c[0] * dt, c[1] * dt, turn))

    # -- corrections ----------------------------------------------------------------------------

    def correct_position(self, sample) -> None:
        """Correct with one position fix (NED position m, velocity m/s).

        ``sample.time`` is when the fix arrived; it was measured ``position_delay`` s earlier, and
        is fused against the state of that time, then the stored IMU samples are replayed to now.
        """
        measured = sample.time - self.position_delay
        h = self._history
        if self.position_delay <= 0.0 or not h or measured >= h[-1][0]:
            self._fuse(sample, measured)
            return
        i = max(0, bisect_right(h, measured, key=_entry_time) - 1)  # last state at or before it
        p_before, v_before = tuple(self.p), tuple(self.v)
        self._load(h[i][2])
        self._fuse(sample, measured)
        for j in range(i + 1, len(h)):
            t, imu, _ = h[j]
            self._propagate(imu)
            h[j] = (t, imu, self._save())
        self.replayed += len(h) - i - 1
        # The replay moves the present state by a step; the output keeps where it was and
        # follows the state smoothly (what PX4's output predictor does for its delayed EKF).
        op, ov = self._out_p, self._out_v
        for k in range(3):
            op[k] += p_before[k] - self.p[k]
            ov[k] += v_before[k] - self.v[k]
        self._blending = True

    def _blend(self, dt: float) -> None:
        """Let the output offsets decay with time constant ``output_time``, each on its own (as
        the filter's own corrections do: a position correction is not a velocity).  The attitude
        is not blended: a replay moves it by about 0.1°, and blending it changed nothing
        measurable."""
        if not 0.0 < dt < 0.1:
            return
        k = math.exp(-dt / self.gains.output_time)
        op, ov = self._out_p, self._out_v
        for i in range(3):
            op[i] *= k
            ov[i] *= k

    def _forget(self) -> None:
        """A new start: no history, no output offset."""
        self._history.clear()
        self._out_p, self._out_v, self._blending = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], False

    def _save(self) -> tuple:
        """The whole filter state, as plain immutable values."""
        return (self.q, tuple(self.p), tuple(self.v), tuple(self.bias), tuple(self.accel_bias),
                self.rates, self.f_ned, self.time, self.last_imu_time, self.last_position_time,
                self._correction, tuple(self._p_rate), tuple(self._v_rate))

    def _load(self, state: tuple) -> None:
        (self.q, p, v, bias, accel_bias, self.rates, self.f_ned, self.time, self.last_imu_time,
         self.last_position_time, self._correction, p_rate, v_rate) = state
        self.p, self.v, self.bias, self.accel_bias = list(p), list(v), list(bias), list(accel_bias)
        self._p_rate, self._v_rate = list(p_rate), list(v_rate)
        # A replay starts at a stored sample: taken as the last field's (exact when every sample
        # has one; with a sparser field the first replayed one corrects for one IMU period).
        self.last_mag_time = self.last_imu_time

    def _fuse(self, sample, time: float) -> None:
        """The correction of one fix measured at ``time`` (s), against the present state."""
        dt = (time - self.last_position_time
              if self.last_position_time is not None else 0.0)
        self.last_position_time = time
        g = self.gains
        nu_p = [sample.position[i] - self.p[i] for i in range(3)]
        nu_v = [sample.velocity[i] - self.v[i] for i in range(3)]
        if not 0.0 < dt < 0.5:
            return
        # Corrections become rates spread over the IMU steps until the next sample, so that the
        # controller sees no steps at the position-sensor rate.
        kp, kv = 1.0 / max(dt, g.position_time), 1.0 / max(dt, g.velocity_time)
        self._p_rate = [kp * e for e in nu_p]
        self._v_rate = [kv * e for e in nu_v]
        # An accelerometer bias b makes the predicted acceleration wrong by R b; the innovation
        # then holds ν_v ≈ τ_v R b.  In steady hover it cannot be told from tilt; once the
        # vehicle turns, a body-fixed bias and an NED tilt error part ways, and this sees it.
        kb = dt / (g.velocity_time * g.accel_bias_time)
        body = quat.rotate_inverse(self.q, nu_v)
        for i in range(3):
            self.accel_bias[i] -= kb * body[i]
        f = self.f_ned
        f2 = f[0] ** 2 + f[1] ** 2 + f[2] ** 2
        if f2 < 1.0:
            return  # near free fall the velocity says nothing about tilt
        # A tilt error δ makes the predicted acceleration wrong by δ × f; the velocity correction
        # (time constant τ_v) then holds an innovation ν_v ≈ τ_v (δ × f), so
        # δ⊥ ≈ f × ν_v / (|f|² τ_v).
        # It is removed over tilt_time, as a rate (a step would jolt the controller).
        k = 1.0 / (f2 * g.velocity_time * g.tilt_time)
        self._correction = ((f[1] * nu_v[2] - f[2] * nu_v[1]) * k,
                            (f[2] * nu_v[0] - f[0] * nu_v[2]) * k,
                            (f[0] * nu_v[1] - f[1] * nu_v[0]) * k)

    def _correct(self, delta_ned) -> None:
        """Rotate the estimate by a small NED rotation vector and feed the bias integrator."""
        self.q = quat.normalize(quat.mul(quat.from_rotation_vector(delta_ned), self.q))
        body = quat.rotate_inverse(self.q, delta_ned)
        k = 1.0 / self.gains.bias_time
        for i in range(3):
            self.bias[i] -= k * body[i]

    def estimate(self) -> Estimate:
        """The output: the filter state, plus the fading offset of replayed corrections."""
        p, v = self.p, self.v
        if self._blending:
            op, ov = self._out_p, self._out_v
            return Estimate(self.time, self.q, self.rates,
                            (p[0] + op[0], p[1] + op[1], p[2] + op[2]),
                            (v[0] + ov[0], v[1] + ov[1], v[2] + ov[2]))
        return Estimate(self.time, self.q, self.rates, tuple(p), tuple(v))


def _entry_time(entry) -> float:
    return entry[0]
