"""Attitude control: an eigenaxis slew reference tracked by the per-axis LQR.

The paper's (30)-(32): a rotation ``ω = c(t) r̂`` about the fixed eigenaxis ``r̂`` with
``∫c dt = α`` reaches the target along the shortest path.  A linear LQR fed a large error would ask
for far more moment than the rotors have (yaw has a quarter of roll's authority), saturate, and
leave the eigenaxis.  So the rotation is shaped first: a reference attitude ``q_r`` slews toward the
target about the current eigenaxis, with its acceleration limited to what the rotors can give about
that axis and its rate to ``max_rate``; the LQR of :mod:`companion.lqr_axis` tracks the reference,
whose errors stay small and linear.  Near the target the reference approaches it exponentially
(bandwidth ``bandwidth``), so small set-point changes are followed without bang-bang chatter.

The error function is pluggable: the eigenaxis error (default) or, for the baseline the paper argues
against, Euler-angle differences per axis (:func:`euler_error`), with the same loop around it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.eigenaxis import EigenaxisError, shortest_error
from eigenquad import quaternion as quat


@dataclass(frozen=True)
class SlewLimits:
    """Shape of the reference rotation."""

    max_rate: float = 8.0  # rad/s
    accel_fraction: float = 0.5  # share of the rotors' moment authority the reference may use
    bandwidth: float = 12.0  # rad/s, exponential approach near the target
    rate_time: float = 0.02  # s, time constant with which the reference rate follows its profile
    integral_limit: float = 0.2  # rad s, LQI integrator clamp
    integral_window: float = 0.2  # rad, integrate only while the tracking error is smaller


def euler_error(attitude: quat.Quat, target: quat.Quat) -> quat.Vec3:
    """Euler-angle differences (roll, pitch, yaw), each wrapped to ±π: the "avionic" error."""
    a, b = quat.as_euler(attitude), quat.as_euler(target)
    return tuple(math.remainder(tb - ta, 2.0 * math.pi) for ta, tb in zip(a, b))


class AttitudeController:
    """Eigenaxis (or Euler baseline) attitude control producing angular acceleration commands.

    Parameters
    ----------
    gains : three AxisGains
        Roll, pitch and yaw LQR designs.
    dt : float
        Control period, s.
    authority : callable
        ``authority(direction) -> float``: the largest angular acceleration (rad/s²) the rotors can
        give about a unit body axis.
    limits : SlewLimits
    euler : bool
        True for the Euler-angle baseline.
    """

    def __init__(self, gains, dt: float, authority, limits: SlewLimits = SlewLimits(),
                 euler: bool = False):
        self.gains, self.dt, self.authority, self.limits = gains, dt, authority, limits
        self.euler = euler
        self._slew_error = euler_error if euler else EigenaxisError()
        self._track_error = euler_error if euler else shortest_error
        self.reference: quat.Quat | None = None
        self.reference_rate = (0.0, 0.0, 0.0)
        self.accel_state = [0.0, 0.0, 0.0]  # model of the rotors' angular acceleration, rad/s²
        self.integral = [0.0, 0.0, 0.0]
        # Per axis, the share of a step the rotor-lag model covers in one tick: 1 − e^(−dt/τ).
        self._lag_step = tuple(1.0 - math.exp(-dt / g.time_constant) for g in gains)

    def reset(self, attitude: quat.Quat, rates) -> None:
        """Start the reference at the vehicle's own attitude and rates (no jump, no windup)."""
        self.reference = attitude
        self.reference_rate = tuple(rates)
        self.accel_state = [0.0, 0.0, 0.0]
        self.integral = [0.0, 0.0, 0.0]

    def _advance_reference(self, target: quat.Quat) -> quat.Vec3:
        """Move the reference one step toward target; returns its angular acceleration."""
        lim = self.limits
        err = self._slew_error(self.reference, target)
        angle = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
        wr = self.reference_rate
        if angle > 1e-9:
            axis = (err[0] / angle, err[1] / angle, err[2] / angle)
            amax = lim.accel_fraction * self.authority(axis)
            # Braking curve for the angle left once the rate's own lag (rate_time) has passed:
            # otherwise the reference brakes late and overshoots by about |ω| rate_time.
            rate = math.sqrt(wr[0] ** 2 + wr[1] ** 2 + wr[2] ** 2)
            ahead = max(angle - rate * lim.rate_time, 0.0)
            speed = min(lim.max_rate, math.sqrt(2.0 * amax * ahead), lim.bandwidth * angle)
            want = (axis[0] * speed, axis[1] * speed, axis[2] * speed)
        else:
            amax = lim.accel_fraction * self.authority((1.0, 0.0, 0.0))
            want = (0.0, 0.0, 0.0)
        k = min(1.0, self.dt / lim.rate_time)
        dw = ((want[0] - wr[0]) * k, (want[1] - wr[1]) * k, (want[2] - wr[2]) * k)
        step = math.sqrt(dw[0] ** 2 + dw[1] ** 2 + dw[2] ** 2)
        if step > 0.0:
            # The rate changes along dw, limited by the authority about that direction.
            dmax = lim.accel_fraction * self.authority((dw[0] / step, dw[1] / step,
                                                        dw[2] / step)) * self.dt
            if step > dmax:
                dw = (dw[0] * dmax / step, dw[1] * dmax / step, dw[2] * dmax / step)
        wr = (wr[0] + dw[0], wr[1] + dw[1], wr[2] + dw[2])
        self.reference_rate = wr
        self.reference = quat.normalize(quat.mul(
            self.reference, quat.from_rotation_vector((wr[0] * self.dt, wr[1] * self.dt,
                                                       wr[2] * self.dt))))
        return (dw[0] / self.dt, dw[1] / self.dt, dw[2] / self.dt)

    def update(self, attitude: quat.Quat, rates, target: quat.Quat) -> quat.Vec3:
        """Angular acceleration command (body, rad/s²) for one control tick."""
        if self.reference is None:
            self.reset(attitude, rates)
        accel_ref = self._advance_reference(target)
        err = self._track_error(attitude, self.reference)
        wr = self.reference_rate
        lim = self.limits
        small = err[0] ** 2 + err[1] ** 2 + err[2] ** 2 < lim.integral_window**2
        out = []
        for i, g in enumerate(self.gains):
            k1, k2, k3, k4 = g.gains
            if small:
                z = self.integral[i] - err[i] * self.dt
                self.integral[i] = min(max(z, -lim.integral_limit), lim.integral_limit)
            v = (accel_ref[i] - k1 * (self.accel_state[i] - accel_ref[i])
                 - k2 * (rates[i] - wr[i]) + k3 * err[i] - k4 * self.integral[i])
            out.append(v)
        return tuple(out)

    def achieved(self, accel) -> None:
        """Tell the actuator model what the mixer actually delivered (rad/s², per axis)."""
        state = self.accel_state
        for i, k in enumerate(self._lag_step):
            state[i] += (accel[i] - state[i]) * k
