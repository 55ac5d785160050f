"""Attitude control: an eigenaxis slew reference tracked by the per-axis LQR.

The paper's (30)-(32): a rotation ``ω = c(t) r̂`` about the fixed eigenaxis ``r̂`` with
``∫c dt = α`` reaches the target along the shortest path.  A linear LQR fed a large error would ask
for far more moment than the rotors have (yaw has a quarter of roll's authority), saturate, and
leave the eigenaxis.  So the rotation is shaped first: a reference attitude ``q_r`` slews toward the
target about the current eigenaxis, with its acceleration limited to what the rotors can give about
that axis and its rate to ``max_rate``; the LQR of :mod:`companion.lqr_axis` tracks the reference,
whose errors stay small and linear.  Near the target the reference approaches it exponentially
(bandwidth ``bandwidth``), so small set-point changes are followed without bang-bang chatter.

The reference is the LQR's own axis model, driven by a command
--------------------------------------------------------------
A reference whose angular acceleration jumps (by ``±A`` at the start and ``2A`` at the braking
point of a bang-bang slew) cannot be tracked inside the authority: the rotors lag by τ, so a jump
``Δ`` leaves the tracking error ``a − a_r = −Δ`` and the LQR command ``v = a_r − K(x − x_r)``
jumps to ``a_r + k₁Δ``; at a reversal ``A(1 + 2k₁)``, with ``k₁`` = 0.84 on the default frame and
1.26 on heavy-x.  Tracked exactly, the former half-authority reference (the same generator
without the lag model) asked for up to 1.08 times the authority on the default frame and 4.8
times on heavy-x's yaw: the mixer saturated at the reversals and the rotation left the path.

Here the reference is generated through the model the LQR is designed on
(:func:`companion.lqr_axis.axis_model`): a command ``u`` (rad/s², the rotors' share) passes, per
body axis, through the rotor-reaction lag ``v_r = u/(ρτ s + 1)`` and the motor lag
``a_r = v_r/(τ s + 1)``, and the reference turns at ``α_r = (1 − ρ) a_r + ρ v_r``, which is
``u/(τ s + 1)`` on every axis (for ρ = 0, roll and pitch, ``v_r = u``).  A vehicle on the reference
then needs exactly ``v = v_r``: the feed-forward is the command itself, the tracking error stays
zero on the model, and ``|v| ≤ max |u|`` because a lag of a bounded signal stays in its bound.  So
``u`` may use what the rotors have, less the margin below, and ``α_r``, a lag of ``u``, never
exceeds it.  The rate loop inside the generator, ``u = (ω_want − ω_r − τ α_r)/T`` (``T`` =
``rate_time``), predicts where the lagged acceleration takes the rate; its poles are then
``−1/T`` and ``−1/τ``, both real: no overshoot of the rate profile.

The margin, derived
-------------------
``u`` about its direction ``n`` is limited to ``f A(n) (1 − m − g)``, with ``A(n)`` the rotors'
authority about ``n`` from hover thrust (``authority``), ``f`` = ``accel_fraction`` (1 by default;
a pilot's lower limit), and two loads the feed-forward does not carry:

* ``g``, the gyroscopic moment ``ω × I ω`` the controller adds to every command at the vehicle's
  measured rates (:meth:`companion.controller.FlightController._moment`; tracking, ω = ω_r), as its
  gauge: the share of the authority about its own direction, ``g = |G|/A(Ĝ)`` with
  ``G = I⁻¹(ω × I ω)``.  The authority set is convex and contains 0, so ``u + G`` is inside it
  whenever ``|u|/A(n) + g ≤ 1``.  Zero about a principal axis, it grows with ``|ω|²`` for a mixed
  axis (a vehicle still spinning in yaw while it rolls upright loses much of its roll authority
  to it) and is recomputed each tick.
* ``m``, the feedback the LQR spends on what its model does not see: the rotors speed up with
  ``τ_up`` and slow down with ``τ_down``, while the model lags with their harmonic mean τ.  A
  differential step ``Δ`` of the command (half the rotors up, half down) delivers
  ``1 − ½(e^(−t/τ_up) + e^(−t/τ_down))`` of it where the model expects ``1 − e^(−t/τ)``; the
  largest difference ``ε`` (share of the step, :func:`lag_mismatch`) is an acceleration error the
  feedback must make up, to first order by as much command.  The largest step of ``u`` in a slew is
  its reversal, ``2A``: ``m = 2ε`` (0 for equal time constants; 0.0625 for the shipped frames,
  whose τ_down = 2 τ_up).

The sensor noise the feedback passes on (gyro noise times ``k₂``: 1σ is 0.2-0.9 % of the authority
about roll and yaw on the default and quad-x frames, 2.9 % about heavy-x's weak yaw) is zero-mean
and not counted: it clips only its own peaks, for a tick.

The error that shapes the rotation is pluggable: the eigenaxis error (default) or, for the
baseline the paper argues against, the Euler-angle error mapped through the ZYX kinematics
(:func:`euler_error`), with the same loop around it.  Both compare the vehicle with the nearby
reference by the rotation between them (:func:`companion.eigenaxis.shortest_error`): there the two
errors agree to first order, so the controllers differ only in the path the reference takes; far
from the reference (an upset the rotors cannot follow at once) Euler differences are no rotation,
and with them as the tracking error 4 of 8 seeds of the tumble scenario crashed.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from companion.eigenaxis import EigenaxisError, shortest_error
from eigenquad_core import quaternion as quat


@dataclass(frozen=True)
class SlewLimits:
    """Shape of the reference rotation."""

    max_rate: float = 8.0  # rad/s
    accel_fraction: float = 1.0  # share of the authority left after the derived margin (module doc)
    bandwidth: float = 12.0  # rad/s, exponential approach near the target
    rate_time: float = 0.02  # s, time constant with which the reference rate follows its profile
    integral_limit: float = 0.2  # rad s, LQI integrator clamp
    integral_window: float = 0.2  # rad, integrate only while the tracking error is smaller


@functools.cache  # 0.3 ms a call: once per motor, not once per controller a campaign builds
def lag_mismatch(tau_up: float, tau_down: float) -> float:
    """Largest share of a differential step by which the rotors depart from the model's lag.

    Half the rotors answer with ``τ_up``, half with ``τ_down``; the model lags with their harmonic
    mean ``τ = 2/(1/τ_up + 1/τ_down)`` (:attr:`mixer.motor.MotorModel.time_constant`).  Returns
    ``max_t |½(e^(−t/τ_up) + e^(−t/τ_down)) − e^(−t/τ)|``, dimensionless.

    Parameters
    ----------
    tau_up, tau_down : float
        Spin-up and spin-down small-signal time constants, s.
    """
    tau = 2.0 / (1.0 / tau_up + 1.0 / tau_down)
    horizon = 10.0 * max(tau_up, tau_down)
    worst = 0.0
    for i in range(1, 2001):
        t = horizon * i / 2000
        worst = max(worst, abs(0.5 * (math.exp(-t / tau_up) + math.exp(-t / tau_down))
                               - math.exp(-t / tau)))
    return worst


def euler_difference(attitude: quat.Quat, target: quat.Quat) -> quat.Vec3:
    """ZYX Euler-angle differences (roll, pitch, yaw), rad, attitude to target, wrapped to ±π."""
    a, b = quat.as_euler(attitude), quat.as_euler(target)
    # Written out, not as a generator, so that compiled code runs this very function.
    return (math.remainder(b[0] - a[0], 2.0 * math.pi), math.remainder(b[1] - a[1], 2.0 * math.pi),
            math.remainder(b[2] - a[2], 2.0 * math.pi))


def euler_error(attitude: quat.Quat, target: quat.Quat) -> quat.Vec3:
    """The fair Euler baseline's error: Euler differences mapped to body axes, rad.

    ``W(φ, θ) Δ(φ, θ, ψ)`` at the current roll and pitch
    (:func:`eigenquad_core.quaternion.body_rates_from_euler_rates`): the body rotation that moves
    the Euler angles straight toward the target's.  A rate along it changes the Euler angles along
    the straight line in angle space, so the baseline converges from every attitude whose line keeps
    clear of θ = ±90°; for small errors it is the body rotation vector itself.
    """
    roll, pitch, _ = quat.as_euler(attitude)
    return quat.body_rates_from_euler_rates(roll, pitch, euler_difference(attitude, target))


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
    inertia : sequence of 3 float
        Principal moments of inertia, kg m² (the gyroscopic part of the margin).
    lag_margin : float
        ``m`` of the module docstring, share of the authority (``2 lag_mismatch(τ_up, τ_down)``).
    """

    def __init__(self, gains, dt: float, authority, limits: SlewLimits = SlewLimits(),
                 euler: bool = False, inertia=(1.0, 1.0, 1.0), lag_margin: float = 0.0):
        self.gains, self.dt, self.authority, self.limits = gains, dt, authority, limits
        self.euler = euler
        self.inertia = tuple(inertia)
        self.lag_margin = lag_margin
        self._slew_error = euler_error if euler else EigenaxisError()
        self.reference: quat.Quat | None = None
        self.target: quat.Quat | None = None  # the attitude the reference slews toward (last tick)
        self.reference_rate = (0.0, 0.0, 0.0)
        self.reference_accel = (0.0, 0.0, 0.0)  # α_r, rad/s²: the reference's angular acceleration
        self._rates = (0.0, 0.0, 0.0)  # rad/s, the vehicle's, this tick (the gyroscopic load)
        self.command = (0.0, 0.0, 0.0)  # u, rad/s²: what the reference asks of the rotors
        self._ref_accel_state = [0.0, 0.0, 0.0]  # a_r: the model's rotor acceleration
        self._ref_command = [0.0, 0.0, 0.0]  # v_r: the feed-forward command (u after the ρ lag)
        self.accel_state = [0.0, 0.0, 0.0]  # model of the rotors' angular acceleration, rad/s²
        self.integral = [0.0, 0.0, 0.0]
        # Per axis, the share of a step the rotor-lag model covers in one tick: 1 − e^(−dt/τ).
        self._lag_step = tuple(1.0 - math.exp(-dt / g.time_constant) for g in gains)
        # ... and the ρ lag (time constant ρτ; 1 where ρ = 0, the command acts at once).
        self._direct_step = tuple(1.0 - math.exp(-dt / (g.direct * g.time_constant))
                                  if g.direct > 0.0 else 1.0 for g in gains)
        self._tau = max(g.time_constant for g in gains)
        # Per axis for the reference's propagation: (lag step, its mean share over a tick, ρ).
        self._axis_model = tuple((lam, lam * g.time_constant / dt, g.direct)
                                 for lam, g in zip(self._lag_step, gains))
        # Half the least authority over 200 directions: a floor under which the exact authority
        # (1.6 µs a call) need not be asked, and the bound |G| ≤ c |ω|² of the gyroscopic load.
        self._floor = 0.5 * min(authority(d) for d in _sphere(200))
        ix, iy, iz = self.inertia
        self._gyro_bound = max(abs(iy - iz) / ix, abs(iz - ix) / iy, abs(ix - iy) / iz)

    def reset(self, attitude: quat.Quat, rates) -> None:
        """Start the reference at the vehicle's own attitude and rates (no jump, no windup)."""
        self.reference = attitude
        self.target = None
        self.reference_rate = tuple(rates)
        self.reference_accel = (0.0, 0.0, 0.0)
        self.command = (0.0, 0.0, 0.0)
        self._ref_accel_state = [0.0, 0.0, 0.0]
        self._ref_command = [0.0, 0.0, 0.0]
        self.accel_state = [0.0, 0.0, 0.0]
        self.integral = [0.0, 0.0, 0.0]

    def available(self, axis) -> float:
        """Angular acceleration (rad/s²) the reference may ask about a unit body axis now.

        ``f A(n) (1 − m − g)``: the authority less the derived margin (module docstring), with the
        gyroscopic load g at the vehicle's present rates.
        """
        return self.limits.accel_fraction * self.authority(axis) * self._share()

    def _share(self) -> float:
        """``1 − m − g``: the share of the authority left for the reference (module docstring)."""
        wx, wy, wz = self._rates
        if self._gyro_bound * (wx * wx + wy * wy + wz * wz) < 1e-3 * self._floor:
            return 1.0 - self.lag_margin  # a load below 0.1 % of the authority is not counted
        ix, iy, iz = self.inertia
        # G = I⁻¹ (ω × I ω), the gyroscopic acceleration the moment feed-forward adds.
        gx = (wy * iz * wz - wz * iy * wy) / ix
        gy = (wz * ix * wx - wx * iz * wz) / iy
        gz = (wx * iy * wy - wy * ix * wx) / iz
        size = math.sqrt(gx * gx + gy * gy + gz * gz)
        load = size / self.authority((gx / size, gy / size, gz / size)) if size > 1e-9 else 0.0
        return max(1.0 - self.lag_margin - load, 0.0)

    def _generate(self, target: quat.Quat) -> quat.Vec3:
        """The command u (body, rad/s²) that turns the reference toward target this tick."""
        lim = self.limits
        err = self._slew_error(self.reference, target)
        angle = math.sqrt(err[0] ** 2 + err[1] ** 2 + err[2] ** 2)
        wr, ar = self.reference_rate, self.reference_accel
        # Where the rate is going once the lagged acceleration has acted: ω_r + τ α_r.
        lead = self._tau
        px, py, pz = wr[0] + lead * ar[0], wr[1] + lead * ar[1], wr[2] + lead * ar[2]
        scale = lim.accel_fraction * self._share()
        if angle > 1e-9:
            axis = (err[0] / angle, err[1] / angle, err[2] / angle)
            # Braking curve for the angle left once the rate profile's lags (rate_time, then the
            # motor lag τ) have passed: otherwise the reference brakes late and overshoots.
            rate = math.sqrt(wr[0] ** 2 + wr[1] ** 2 + wr[2] ** 2)
            ahead = max(angle - rate * (lim.rate_time + lead), 0.0)
            speed = min(lim.max_rate, lim.bandwidth * ahead)
            if speed * speed > 2.0 * scale * self._floor * ahead:  # the curve may be lower
                # Braking is about −axis, where the rotors' room (above or below hover) differs.
                brake = scale * self.authority((-axis[0], -axis[1], -axis[2]))
                speed = min(speed, math.sqrt(2.0 * brake * ahead))
            want = (axis[0] * speed, axis[1] * speed, axis[2] * speed)
        else:
            want = (0.0, 0.0, 0.0)
        k = 1.0 / max(lim.rate_time, self.dt)
        u = ((want[0] - px) * k, (want[1] - py) * k, (want[2] - pz) * k)
        size = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
        if size > scale * self._floor:
            # The command is limited by what the rotors have about its own direction.
            umax = scale * self.authority((u[0] / size, u[1] / size, u[2] / size))
            if size > umax:
                u = (u[0] * umax / size, u[1] * umax / size, u[2] * umax / size)
        return u

    def _feed_forward(self, u: quat.Vec3) -> list[float]:
        """v_r: the command u after the per-axis rotor-reaction lag ρτ (u itself where ρ = 0)."""
        vr = self._ref_command
        for i, k in enumerate(self._direct_step):
            vr[i] += (u[i] - vr[i]) * k
        return vr

    def _advance_reference(self) -> None:
        """Propagate the reference one tick on the LQR's axis model under v_r (zero-order hold)."""
        dt = self.dt
        vr, ar = self._ref_command, self._ref_accel_state
        (l0, s0, d0), (l1, s1, d1), (l2, s2, d2) = self._axis_model
        # Per axis: the mean rotor acceleration over the tick (a_r relaxing toward v_r), and the
        # turn rate (1 − ρ) mean + ρ v_r.
        a0 = (1.0 - d0) * (vr[0] + (ar[0] - vr[0]) * s0) + d0 * vr[0]
        a1 = (1.0 - d1) * (vr[1] + (ar[1] - vr[1]) * s1) + d1 * vr[1]
        a2 = (1.0 - d2) * (vr[2] + (ar[2] - vr[2]) * s2) + d2 * vr[2]
        ar[0] += (vr[0] - ar[0]) * l0
        ar[1] += (vr[1] - ar[1]) * l1
        ar[2] += (vr[2] - ar[2]) * l2
        wr = self.reference_rate
        self.reference = quat.normalize(quat.mul(self.reference, quat.from_rotation_vector(
            (wr[0] * dt, wr[1] * dt, wr[2] * dt))))
        self.reference_rate = (wr[0] + a0 * dt, wr[1] + a1 * dt, wr[2] + a2 * dt)
        self.reference_accel = (a0, a1, a2)

    def update(self, attitude: quat.Quat, rates, target: quat.Quat) -> quat.Vec3:
        """Angular acceleration command (body, rad/s²) for one control tick.

        The vehicle is compared with the reference at the same instant; the reference then moves
        on one tick under the same feed-forward the vehicle gets.
        """
        if self.reference is None:
            self.reset(attitude, rates)
        self._rates = rates
        self.target = target
        self.command = self._generate(target)
        vr = self._feed_forward(self.command)
        ar = self._ref_accel_state
        err = shortest_error(attitude, self.reference)
        wr = self.reference_rate
        lim = self.limits
        small = err[0] ** 2 + err[1] ** 2 + err[2] ** 2 < lim.integral_window**2
        out = []
        for i, g in enumerate(self.gains):
            k1, k2, k3, k4 = g.gains
            if small:
                z = self.integral[i] - err[i] * self.dt
                self.integral[i] = min(max(z, -lim.integral_limit), lim.integral_limit)
            v = (vr[i] - k1 * (self.accel_state[i] - ar[i])
                 - k2 * (rates[i] - wr[i]) + k3 * err[i] - k4 * self.integral[i])
            out.append(v)
        self._advance_reference()
        return tuple(out)

    def achieved(self, accel) -> None:
        """Tell the actuator model what the mixer actually delivered (rad/s², per axis)."""
        state = self.accel_state
        for i, k in enumerate(self._lag_step):
            state[i] += (accel[i] - state[i]) * k


def slew_lag_margin(airframe) -> float:
    """``m = 2 ε`` of the module docstring for an airframe (its first rotor's motor), a share.

    Parameters
    ----------
    airframe : mixer.airframe.Airframe
    """
    p = airframe.rotors[0].motor
    return 2.0 * lag_mismatch(p.time_constant_up, p.time_constant_down)


def _sphere(count: int) -> list[quat.Vec3]:
    """count unit vectors spread evenly over the sphere (Fibonacci lattice)."""
    golden = math.pi * (3.0 - math.sqrt(5.0))
    out = []
    for i in range(count):
        z = 1.0 - (2.0 * i + 1.0) / count
        r = math.sqrt(1.0 - z * z)
        out.append((r * math.cos(golden * i), r * math.sin(golden * i), z))
    return out
