"""The heading reference: the set-point yaw, reached at the pace the yaw authority allows.

While a position is held the thrust axis comes first (issue 6; PX4's yaw weight is the same idea):
the attitude target is the tilt the acceleration asks for, at once, composed with a heading ψ_r
that moves toward the set-point yaw along a braking curve at the yaw angular acceleration the
rotors can give, less the margin the slew reference keeps for the LQR (:mod:`companion.attitude`).
A change of ψ_r turns the target about its own z axis (``Q_t ⊗ Q_y(ψ + δψ) = Q_d ⊗ Q_z(δψ)``), and
the controller turns the slew reference with it, which leaves the reference's thrust axis where it
is: the eigenaxis error the slew works on is the tilt alone, about an axis perpendicular to both
thrust axes, and gets the authority about that axis, not the yaw's (the paper's caveat after (32):
one eigenaxis moves every axis at the pace of the slowest).  A tilt fixed in NED then stays fixed
while the body turns under it, so a step with a large turn flies straight at the goal.

The curve is the time-optimal one, ``ψ̇ = sign(e) min(r_max, √(2 a |e|), |e|/dt)``, its rate
changed by at most ``a dt`` a tick; its end is met exactly, and the slew reference behind it
gives the smooth exponential approach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class HeadingLimits:
    """Shape of the heading reference."""

    authority_share: float = 1.0  # share of the yaw acceleration the slew reference may use
    # (the authority less its derived margin, companion.attitude) that the heading may use
    max_rate: float = 4.0  # rad/s


class HeadingReference:
    """Heading ψ_r (rad) and its rate (rad/s), moved toward a set-point yaw each tick.

    Parameters
    ----------
    accel : float
        Largest heading acceleration the reference may use, rad/s² (already the share).
    dt : float
        Control period, s.
    limits : HeadingLimits
    """

    def __init__(self, accel: float, dt: float, limits: HeadingLimits = HeadingLimits()):
        self.accel, self.dt, self.limits = accel, dt, limits
        self.yaw: float | None = None
        self.rate = 0.0

    def reset(self, yaw: float, rate: float = 0.0) -> None:
        """Start at heading yaw (rad) turning at rate (rad/s, about NED down)."""
        self.yaw, self.rate = yaw, rate

    def update(self, target: float) -> float:
        """Advance one tick toward target yaw (rad); returns ψ_r (rad)."""
        if self.yaw is None:
            self.reset(target)
        if self.yaw == target and self.rate == 0.0:
            return target  # arrived: the common case, kept cheap for the control tick
        dt, a = self.dt, self.accel
        e = math.remainder(target - self.yaw, 2.0 * math.pi)
        # Brake for the angle left once this tick's motion has passed (a discrete-time curve).
        ahead = max(abs(e) - abs(self.rate) * dt, 0.0)
        speed = min(self.limits.max_rate, math.sqrt(2.0 * a * ahead), abs(e) / dt)
        want = math.copysign(speed, e)
        step = min(max(want - self.rate, -a * dt), a * dt)
        self.rate += step
        self.yaw = math.remainder(self.yaw + self.rate * dt, 2.0 * math.pi)
        if abs(math.remainder(target - self.yaw, 2.0 * math.pi)) < 1e-9 and \
                abs(self.rate) <= a * dt:
            self.yaw, self.rate = target, 0.0
        return self.yaw
