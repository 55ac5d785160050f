"""IMU and position-sensor models, fed from one seeded random generator.

The IMU measures, in body FRD axes: body rates (gyro, rad/s), specific force (accelerometer,
m/s², ``R^T (a − g e3)``: level at rest it reads ``(0, 0, −g)``), the Earth's magnetic field (gauss,
the world magnetic model's at the plant's home: :mod:`eigenquad_core.environment`) and pressure
altitude (m, barometer).  Gyro and accelerometer carry white noise (density ·
√rate per sample), a bias random walk (density · √dt per sample) and a turn-on bias drawn once.
The position sensor (mocap- or GPS-like) measures NED position and velocity with white noise and,
GNSS-like, a slowly wandering position error.

Normal deviates are drawn from the generator in blocks into an array the compiled measurement reads
(:mod:`sitl_plant.kernel`, shared with the batch of many vehicles): a numpy call per sample would
cost more than the physics step, and drawing blocks keeps one seed one flight.
"""

from __future__ import annotations

import math

import numpy as np

from eigenquad_core import environment
from eigenquad_core.samples import ImuSample, PositionSample
from mixer.airframe import ImuParams, PositionSensorParams
from sitl_plant import kernel


class GaussianStream:
    """Standard normal deviates from a numpy Generator, drawn in blocks into an array that the
    compiled sensors (:mod:`sitl_plant.kernel`) read from index :attr:`i` on.

    Refilling early (:meth:`reserve`) does not change the sequence: a Generator's normals drawn
    in blocks are the ones drawn at once, so one seed is one stream whatever the block size.
    """

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self.rng, self.block = rng, block
        self.buf = np.empty(0)  # deviates; those from index i on are unread
        self.i = 0

    def reserve(self, count: int) -> None:
        """Make at least ``count`` deviates unread from :attr:`i`."""
        if self.i + count > self.buf.size:
            self.buf = np.concatenate((self.buf[self.i:], self.rng.standard_normal(self.block)))
            self.i = 0

    def next(self) -> float:
        self.reserve(1)
        self.i += 1
        return float(self.buf[self.i - 1])

    def vec3(self, sigma: float) -> tuple[float, float, float]:
        n = self.next
        return (sigma * n(), sigma * n(), sigma * n())


NO_DEVIATES = np.empty(0)  # the buffer of a noise-free sensor


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


class ImuFaults:
    """What scenario events do to the IMU: bias steps on gyro and accelerometer (added to the
    biases it already has, noise or none) and a gyro that saturates.  Applied to the compiled
    measurement's sample, only on a plant with sensor events."""

    def __init__(self):
        self.gyro_bias = (0.0, 0.0, 0.0)  # rad/s, body FRD
        self.accel_bias = (0.0, 0.0, 0.0)  # m/s², body FRD
        self.gyro_limit = math.inf  # rad/s, each axis

    def apply(self, sample: ImuSample) -> None:
        """Change a sample in place.

        Parameters
        ----------
        sample : ImuSample
            What the healthy IMU measured.
        """
        lim = self.gyro_limit
        g = _add(sample.gyro, self.gyro_bias)
        sample.gyro = (max(-lim, min(lim, g[0])), max(-lim, min(lim, g[1])),
                       max(-lim, min(lim, g[2])))
        sample.accel = _add(sample.accel, self.accel_bias)


class Imu:
    """Gyro, accelerometer, magnetometer and barometer with noise and drifting biases.

    ``field_ned`` is the Earth's field (gauss, NED) the magnetometer measures; by default the
    world magnetic model's at :data:`eigenquad_core.environment.DEFAULT_HOME`.  The measurement
    is the compiled :func:`sitl_plant.kernel.imu_sample`.
    """

    def __init__(self, params: ImuParams, noise: GaussianStream | None, field_ned=None):
        self.params, self.noise = params, noise
        self.field_ned = tuple(field_ned or environment.field_ned(*environment.DEFAULT_HOME))
        dt = 1.0 / params.rate
        # Per-sample standard deviations, in imu_sample's order.
        self.sigma = np.array([params.gyro_noise_density * math.sqrt(params.rate),
                               params.accel_noise_density * math.sqrt(params.rate),
                               params.gyro_bias_random_walk * math.sqrt(dt),
                               params.accel_bias_random_walk * math.sqrt(dt),
                               params.mag_noise, params.baro_noise])
        self.field = np.array(self.field_ned)
        self.bias = np.zeros(6)  # gyro rad/s, accel m/s²: walked in place by the kernel
        self._out = np.empty(kernel.IMU_COLUMNS)
        self.faults: ImuFaults | None = None  # scenario events: bias steps, gyro saturation
        if noise is not None:
            self.gyro_bias = noise.vec3(params.gyro_turn_on_bias)
            self.accel_bias = noise.vec3(params.accel_turn_on_bias)

    @property
    def gyro_bias(self) -> tuple[float, float, float]:
        """rad/s, body FRD."""
        return tuple(self.bias[0:3].tolist())

    @gyro_bias.setter
    def gyro_bias(self, value) -> None:
        self.bias[0:3] = value

    @property
    def accel_bias(self) -> tuple[float, float, float]:
        """m/s², body FRD."""
        return tuple(self.bias[3:6].tolist())

    @accel_bias.setter
    def accel_bias(self, value) -> None:
        self.bias[3:6] = value

    def sample(self, time: float, attitude, rates, accel_ned, gravity: float,
               altitude: float) -> ImuSample:
        """Measure, given the true attitude, body rates, NED acceleration (m/s²) and altitude."""
        s = np.zeros(13)
        s[2], s[6:10], s[10:13] = -altitude, attitude, rates
        return self.measure(time, s, np.array(accel_ned, dtype=float), gravity)

    def measure(self, time: float, state, accel, gravity: float) -> ImuSample:
        """Measure a plant state (the layout of :mod:`sitl_plant.rigid_body`, float64 array) with
        its NED acceleration ``accel`` (m/s², float64 array of 3) under ``gravity`` (m/s²)."""
        n = self.noise
        if n is None:
            kernel.imu_sample(state, accel, gravity, self.field, self.sigma, self.bias, False,
                              NO_DEVIATES, 0, self._out)
        else:
            n.reserve(kernel.IMU_DRAWS)
            n.i = kernel.imu_sample(state, accel, gravity, self.field, self.sigma, self.bias,
                                    True, n.buf, n.i, self._out)
        o = self._out.tolist()
        sample = ImuSample(time, (o[0], o[1], o[2]), (o[3], o[4], o[5]), (o[6], o[7], o[8]), o[9])
        if self.faults is not None:
            self.faults.apply(sample)
        return sample


class PositionSensor:
    """NED position and velocity with white noise, plus an optional slow position wander.

    The wander is a first-order Gauss-Markov process per axis (standard deviation
    ``position_drift``, correlation time ``drift_time``), the way a GNSS position error moves
    with the satellite geometry and the atmosphere; with ``position_drift = 0`` no deviate is drawn
    for it, so the noise stream is the one of a white-noise sensor.  When the fix is delivered
    (``delay``, ``first_fix``) is the plant's business: this measures, by the compiled
    :func:`sitl_plant.kernel.position_sample`.
    """

    def __init__(self, params: PositionSensorParams, noise: GaussianStream | None):
        self.params, self.noise = params, noise
        self._drift = np.zeros(3)  # m, NED, the wander now
        a = math.exp(-1.0 / (params.rate * params.drift_time))
        self.sigma = np.array([params.position_noise, params.velocity_noise,
                               params.position_drift * math.sqrt(1.0 - a * a), a,
                               1.0 if params.position_drift > 0.0 else 0.0])
        self._out = np.empty(6)
        if noise is not None and params.position_drift > 0.0:
            self.drift = noise.vec3(params.position_drift)  # stationary from the start

    @property
    def drift(self) -> tuple[float, float, float]:
        """The position wander now, m, NED."""
        return tuple(self._drift.tolist())

    @drift.setter
    def drift(self, value) -> None:
        self._drift[:] = value

    def sample(self, time: float, position, velocity) -> PositionSample:
        """Measure position (m) and velocity (m/s), NED, at ``time`` (s)."""
        return self.measure(time, np.array(tuple(position) + tuple(velocity), dtype=float))

    def measure(self, time: float, state) -> PositionSample:
        """Measure the position and velocity of a plant state (float64 array, position and
        velocity first) at ``time`` (s)."""
        n = self.noise
        if n is None:
            kernel.position_sample(state, self.sigma, self._drift, False, NO_DEVIATES, 0,
                                   self._out)
        else:
            n.reserve(9)
            n.i = kernel.position_sample(state, self.sigma, self._drift, True, n.buf, n.i,
                                         self._out)
        o = self._out.tolist()
        return PositionSample(time, (o[0], o[1], o[2]), (o[3], o[4], o[5]))
