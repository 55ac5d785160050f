"""IMU and position-sensor models, fed from one seeded random generator.

The IMU measures, in body FRD axes: body rates (gyro, rad/s), specific force (accelerometer,
m/s², ``R^T (a − g e3)``: level at rest it reads ``(0, 0, −g)``), the Earth's magnetic field (gauss,
the world magnetic model's at the plant's home: :mod:`eigenquad_core.environment`) and pressure
altitude (m, barometer).  Gyro and accelerometer carry white noise (density ·
√rate per sample), a bias random walk (density · √dt per sample) and a turn-on bias drawn once.
The position sensor (mocap- or GPS-like) measures NED position and velocity with white noise and,
GNSS-like, a slowly wandering position error.

Normal deviates are drawn from the generator in blocks and handed out one by one: a numpy call per
sample would cost more than the physics step, and drawing blocks keeps one seed one flight.
"""

from __future__ import annotations

import math

import numpy as np

from eigenquad_core import environment
from eigenquad_core import quaternion as quat
from eigenquad_core.samples import ImuSample, PositionSample
from mixer.airframe import ImuParams, PositionSensorParams


class GaussianStream:
    """Standard normal deviates from a numpy Generator, drawn in blocks."""

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self.rng, self.block = rng, block
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal(self.block).tolist()
            self._i = 0
        self._i += 1
        return self._buf[self._i - 1]

    def vec3(self, sigma: float) -> tuple[float, float, float]:
        n = self.next
        return (sigma * n(), sigma * n(), sigma * n())


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


class Imu:
    """Gyro, accelerometer, magnetometer and barometer with noise and drifting biases.

    ``field_ned`` is the Earth's field (gauss, NED) the magnetometer measures; by default the
    world magnetic model's at :data:`eigenquad_core.environment.DEFAULT_HOME`.
    """

    def __init__(self, params: ImuParams, noise: GaussianStream | None, field_ned=None):
        self.params, self.noise = params, noise
        self.field_ned = tuple(field_ned or environment.field_ned(*environment.DEFAULT_HOME))
        dt = 1.0 / params.rate
        self._gyro_sigma = params.gyro_noise_density * math.sqrt(params.rate)
        self._accel_sigma = params.accel_noise_density * math.sqrt(params.rate)
        self._gyro_walk = params.gyro_bias_random_walk * math.sqrt(dt)
        self._accel_walk = params.accel_bias_random_walk * math.sqrt(dt)
        if noise is None:
            self.gyro_bias = self.accel_bias = (0.0, 0.0, 0.0)
        else:
            self.gyro_bias = noise.vec3(params.gyro_turn_on_bias)
            self.accel_bias = noise.vec3(params.accel_turn_on_bias)

    def sample(self, time: float, attitude, rates, accel_ned, gravity: float,
               altitude: float) -> ImuSample:
        """Measure, given the true attitude, body rates, NED acceleration (m/s²) and altitude."""
        specific = quat.rotate_inverse(attitude, (accel_ned[0], accel_ned[1],
                                                  accel_ned[2] - gravity))
        mag = quat.rotate_inverse(attitude, self.field_ned)
        n = self.noise
        if n is None:
            return ImuSample(time, tuple(rates), specific, mag, altitude)
        p = self.params
        self.gyro_bias = _add(self.gyro_bias, n.vec3(self._gyro_walk))
        self.accel_bias = _add(self.accel_bias, n.vec3(self._accel_walk))
        gyro = _add(_add(rates, self.gyro_bias), n.vec3(self._gyro_sigma))
        accel = _add(_add(specific, self.accel_bias), n.vec3(self._accel_sigma))
        mag = _add(mag, n.vec3(p.mag_noise))
        return ImuSample(time, gyro, accel, mag, altitude + p.baro_noise * n.next())


class PositionSensor:
    """NED position and velocity with white noise, plus an optional slow position wander.

    The wander is a first-order Gauss-Markov process per axis (standard deviation
    ``position_drift``, correlation time ``drift_time``), the way a GNSS position error moves
    with the satellite geometry and the atmosphere; with ``position_drift = 0`` no deviate is drawn
    for it, so the noise stream is the one of a white-noise sensor.  When the fix is delivered
    (``delay``, ``first_fix``) is the plant's business: this measures.
    """

    def __init__(self, params: PositionSensorParams, noise: GaussianStream | None):
        self.params, self.noise = params, noise
        self.drift = (0.0, 0.0, 0.0)  # m, NED, the wander now
        a = math.exp(-1.0 / (params.rate * params.drift_time))
        self._drift_decay, self._drift_sigma = a, params.position_drift * math.sqrt(1.0 - a * a)
        if noise is not None and params.position_drift > 0.0:
            self.drift = noise.vec3(params.position_drift)  # stationary from the start

    def sample(self, time: float, position, velocity) -> PositionSample:
        """Measure position (m) and velocity (m/s), NED, at ``time`` (s)."""
        n = self.noise
        if n is None:
            return PositionSample(time, tuple(position), tuple(velocity))
        p = self.params
        if p.position_drift > 0.0:
            a, d = self._drift_decay, self.drift
            w = n.vec3(self._drift_sigma)
            self.drift = (a * d[0] + w[0], a * d[1] + w[1], a * d[2] + w[2])
            position = _add(position, self.drift)
        return PositionSample(time, _add(position, n.vec3(p.position_noise)),
                              _add(velocity, n.vec3(p.velocity_noise)))
