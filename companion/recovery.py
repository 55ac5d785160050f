"""Recovery from upsets: a reduced-attitude law on the thrust direction, blind to a yaw spin.

Only the thrust axis matters to a falling vehicle.  With the desired thrust direction ``n`` (the
unit of ``g e3 − a_des``, (21)-(22)) seen in body axes, ``d = Rᵀ n``, the thrust-axis error is
the angle ``θ = ∠(e3, d)`` about the body axis ``k = e3 × d / |e3 × d|``, perpendicular to both
thrust axes (the tilt part of the eigenaxis error (32)).  Its kinematics follow from
``ḋ = d × ω``::

    θ̇ = −ω · k

so ``θ`` depends on the roll/pitch rates only: a spin about the thrust axis (``r``) does not
disturb it.  The law commands a closing rate along ``k`` from a time-optimal braking curve at a
share of the rotors' authority about ``k``, zero rate across ``k``, and tracks it with the per-axis
LQR's own rate and actuator gains.  The rotors' angular acceleration ``a_k`` follows the command
with the motors' lag τ (the slower, spin-down one): turning it from ``a_k`` to ``−a_b`` costs
``(a_k + a_b) τ`` of rate beyond the ideal curve, so the curve is lowered by that much::

    ω_c = k min(ω_max, √(2 a_b θ) − max(a_k + a_b, 0) τ, λ θ)

(``θ`` is taken one tick ahead; λ the linear end near 0).  In a spinning body the
axis ``k`` turns at ``−r`` about ``e3`` (it is fixed in NED, the body turns under it), so holding
``ω_c`` takes the angular acceleration ``−r e3 × ω_c``: fed forward here (beside the slope of
the curve itself along the present motion, ``−ω_c'(θ) · closing``, continuous in the state), as
the controller feeds forward the gyroscopic ``ω × (Iω + h)`` of (12), so that the tilt rate points
the same way in NED while the body spins.  Together the two are the precession of the spin's
angular momentum ``H_z = I_z r + h`` (h: the rotors'): tipping it at ``ω_c`` takes the moment
``|H_z| ω_c`` across ``k``, on top of the braking moment ``I_k a_b`` along ``k``.  Both come out of
one budget, the share ``μ`` of the moment authority ``I_k A_k`` about ``k``: the precession may
take up to ``sin φ`` of it (``φ = 45°``, an even split at most), the braking what the present rate
leaves::

    ω_c ≤ μ I_k A_k sin φ / |H_z|,        a_b = √((μ A_k)² − (|H_z| ω_k / I_k)²)

so a heavy frame spinning fast tips its thrust axis slower, but never asks for more than the
rotors have (a 2.2 kg X at 5 rad/s of yaw: the precession alone would take 1.2 times its roll
authority at 9 rad/s of tilt rate).  The yaw rate is damped on its own, its reference decaying at
a share of the yaw authority; the mixer keeps roll and pitch before yaw, so damping the spin never
costs tilt.

The law takes over when the thrust-axis error exceeds :attr:`RecoveryLimits.enter` or the vehicle
tumbles faster than :attr:`RecoveryLimits.enter_rate`, and hands back to the
eigenaxis loop (a bumpless reset of its reference) once the error is under
:attr:`RecoveryLimits.leave` with the tilt rate under :attr:`RecoveryLimits.leave_rate` and the
spin under :attr:`RecoveryLimits.leave_spin`: the slew reference lives in the body frame and its
rate changes are limited by the authority about their direction, so in a spinning body it would
tip the thrust axis at the yaw's pace; this law does not.  At 180°
every horizontal axis is as short: the law keeps the one it started on (the present roll/pitch rate
if any, else roll), turned with the body's spin, until ``k`` is defined again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from eigenquad_core import quaternion as quat

_NEAR_FLIP = math.sin(math.radians(10.0))  # |e3 × d| below which (upside down) k is kept


@dataclass(frozen=True)
class RecoveryLimits:
    """When the recovery law flies, and the shape of its braking curve."""

    enter: float = math.radians(60.0)  # rad, thrust-axis error above which the law takes over,
    enter_rate: float = 4.0  # rad/s, or roll/pitch rate above which (a tumble the slew reference,
    # braking at a share of the authority, would carry past the target)
    leave: float = math.radians(10.0)  # rad, error below which the eigenaxis loop takes over...
    leave_rate: float = 2.0  # rad/s, ... once the roll/pitch rate is also below this ...
    leave_spin: float = 1.0  # rad/s, ... and the yaw rate below this
    authority_share: float = 0.8  # μ: of the roll/pitch moment authority, for braking and
    # precession together; the rest is the feedback's
    split: float = math.radians(80.0)  # φ: the budget's split between braking and precession
    yaw_share: float = 1.0  # of the yaw authority for the decay of a spin
    max_rate: float = 12.0  # rad/s, closing rate limit
    arrest_share: float = 1.0  # of the thrust margin T_max/m − g the position loop may use to stop
    # a fall (the rest keeps the collective clear of the roll/pitch moments)
    bandwidth: float = 12.0  # 1/s, linear end of the curve near θ = 0 (λ)


def thrust_axis_error(attitude: quat.Quat, direction) -> tuple[float, quat.Vec3]:
    """Angle θ (rad) between body +z and direction, and direction in body axes.

    Parameters
    ----------
    attitude : tuple of 4 float
        Unit quaternion (w, x, y, z), body FRD to NED.
    direction : sequence of 3 float
        Desired direction of body +z in NED (any length > 0).
    """
    d = quat.rotate_inverse(attitude, direction)
    n = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
    d = (d[0] / n, d[1] / n, d[2] / n)
    return math.atan2(math.hypot(d[0], d[1]), d[2]), d


class Recovery:
    """Reduced-attitude upset recovery producing angular-acceleration commands (rad/s², body).

    Parameters
    ----------
    gains : three AxisGains
        The attitude LQR designs (roll, pitch, yaw); their actuator and rate gains track the
        recovery's rate commands.
    dt : float
        Control period, s.
    authority : callable
        ``authority(direction) -> float``: largest angular acceleration (rad/s²) about a unit body
        axis.
    inertia : sequence of 3 float
        Principal moments of inertia, kg m².
    lag : float
        τ, the slower of the motors' time constants, s.
    limits : RecoveryLimits
    """

    def __init__(self, gains, dt: float, authority, inertia, lag: float,
                 limits: RecoveryLimits = RecoveryLimits()):
        self.gains, self.dt, self.authority, self.limits = gains, dt, authority, limits
        self.inertia, self.lag = tuple(inertia), lag
        self.active = False
        self.axis: quat.Vec3 | None = None  # k, body (z = 0)
        self.yaw_rate = 0.0  # rad/s, the decaying yaw-rate reference
        self._yaw_accel = limits.yaw_share * authority((0.0, 0.0, 1.0))
        self._cos_enter, self._cos_leave = math.cos(limits.enter), math.cos(limits.leave)

    def engaged(self, attitude: quat.Quat, direction, rates) -> bool:
        """Whether the law flies this tick.

        Parameters
        ----------
        attitude : tuple of 4 float
            Unit quaternion (w, x, y, z), body FRD to NED.
        direction : sequence of 3 float
            Desired direction of body +z in NED (any length > 0).
        rates : sequence of 3 float
            Body rates, rad/s.
        """
        lim = self.limits
        zb = quat.body_z(attitude)
        n = math.sqrt(direction[0] ** 2 + direction[1] ** 2 + direction[2] ** 2)
        cos_angle = (zb[0] * direction[0] + zb[1] * direction[1] + zb[2] * direction[2]) / n
        tumble = rates[0] * rates[0] + rates[1] * rates[1]
        if not self.active:
            if cos_angle < self._cos_enter or tumble > lim.enter_rate**2:
                self.active, self.axis, self.yaw_rate = True, None, rates[2]
        elif (cos_angle > self._cos_leave and abs(rates[2]) < lim.leave_spin
              and tumble < lim.leave_rate**2):
            self.active = False
        return self.active

    def _axis(self, d, rates) -> quat.Vec3:
        """k of the module docstring; kept (turned with the spin) while upside down."""
        s = math.hypot(d[0], d[1])
        if s > _NEAR_FLIP or d[2] > 0.0:
            self.axis = (-d[1] / s, d[0] / s, 0.0) if s > 1e-12 else (1.0, 0.0, 0.0)
            return self.axis
        if self.axis is None:
            w = math.hypot(rates[0], rates[1])
            self.axis = (rates[0] / w, rates[1] / w, 0.0) if w > 0.5 else (1.0, 0.0, 0.0)
        else:
            c, s_ = math.cos(rates[2] * self.dt), math.sin(rates[2] * self.dt)
            kx, ky, _ = self.axis  # the body turns by r dt under k: k turns by −r dt
            self.axis = (c * kx + s_ * ky, -s_ * kx + c * ky, 0.0)
        return self.axis

    def _slope(self, speed, top, curve, linear, root, brake, closing) -> float:
        """d/dt of the commanded closing rate along the present motion, rad/s² (the feed-forward).

        The command is a function of the angle, ``ω_c(θ)``, and ``θ̇ = −closing``; so
        ``dω_c/dt = −ω_c'(θ) closing``: ``−a_b closing / √(2 a_b θ)`` on the braking curve,
        ``−λ closing`` on its linear end, 0 at the rate limit (and at 0).  On the curve itself
        (closing = ω_c) this is ``−a_b``.  A feed-forward that jumped from ``−a_b`` to 0 whenever
        the closing rate dipped under the curve (a switch on ``closing > ω_c``) is a step the
        lagging rotors cannot follow: the LQR's actuator gain ``k₁`` (1.26 on heavy-x) turned each
        such step into a command of the opposite sign (+50 rad/s² against −85 on heavy-x's flip,
        every 3-4 ticks), and the rotors, averaging the chatter, braked at about half the
        authority with the collective the full moment leaves.  The slope is continuous in the
        state, and bounded by the braking the budget gives.
        """
        if speed <= 0.0 or speed >= top:
            return 0.0
        if speed == linear:
            slope = -self.limits.bandwidth * closing
        elif root > 1e-9:
            slope = -brake * closing / root
        else:
            return 0.0
        return min(max(slope, -brake), brake)

    def update(self, attitude: quat.Quat, direction, rates, accel_state,
               spin_momentum: float) -> quat.Vec3:
        """Angular acceleration command (rad/s², body FRD) for one tick.

        Parameters
        ----------
        attitude : tuple of 4 float
            Unit quaternion (w, x, y, z), body FRD to NED.
        direction : sequence of 3 float
            Desired direction of body +z in NED (any length > 0).
        rates : sequence of 3 float
            Body rates, rad/s.
        accel_state : sequence of 3 float
            The attitude controller's model of the rotors' angular acceleration, rad/s².
        spin_momentum : float
            H_z, angular momentum about body z of body and rotors, N m s.
        """
        lim = self.limits
        angle, d = thrust_axis_error(attitude, direction)
        k = self._axis(d, rates)
        closing = rates[0] * k[0] + rates[1] * k[1]
        budget = lim.authority_share * self.authority(k)
        inertia_k = self.inertia[0] * k[0] ** 2 + self.inertia[1] * k[1] ** 2
        spin = abs(spin_momentum) / inertia_k  # rad/s² of precession per rad/s of tilt rate
        top = min(lim.max_rate, budget * math.sin(lim.split) / max(spin, 1e-9))
        precession = spin * min(max(closing, 0.0), top)
        brake = math.sqrt(max(budget**2 - precession**2, 0.0))
        ahead = max(angle - max(closing, 0.0) * self.dt, 0.0)
        turning = max(accel_state[0] * k[0] + accel_state[1] * k[1] + brake, 0.0) * self.lag
        root = math.sqrt(2.0 * brake * ahead)
        curve = root - turning
        linear = lim.bandwidth * angle
        speed = max(min(top, curve, linear), 0.0)
        r = rates[2]
        slowing = self._slope(speed, top, curve, linear, root, brake, closing)
        ref_accel = (slowing * k[0] + r * speed * k[1], slowing * k[1] - r * speed * k[0])
        step = min(abs(self.yaw_rate), self._yaw_accel * self.dt)
        yaw_accel = -math.copysign(step, self.yaw_rate) / self.dt
        self.yaw_rate += yaw_accel * self.dt
        want = (speed * k[0], speed * k[1], self.yaw_rate)
        ref = (ref_accel[0], ref_accel[1], yaw_accel)
        out = []
        for i, g in enumerate(self.gains):
            k1, k2 = g.gains[0], g.gains[1]
            out.append(ref[i] - k1 * (accel_state[i] - ref[i]) - k2 * (rates[i] - want[i]))
        return tuple(out)
