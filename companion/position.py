"""Position loop: NED position and yaw set-points to a desired acceleration (paper Fig. 5).

Each NED axis is a double integrator with an integral state, ``[p − p_sp, v − v_sp, ∫(p − p_sp)]``,
controlled by an LQR gain from python-control's ``lqr`` (continuous; the loop is far slower than the
control rate), kept in :mod:`companion.gain_cache`. The output acceleration is limited: the
horizontal part by the tilt limit (``|a_h| ≤ (g − a_z) tan(max_tilt)``) and an absolute bound, the
vertical part to what the rotors can push and what gravity can pull. Large position errors are
clipped first, which bounds the speed of a long move instead of tilting to the limit and
overshooting.

A vehicle sinking faster than a landing (an upset, a flip, or the end of a long commanded descent:
over ``arrest_speed``) may use more of the rotors' thrust margin to stop: the upward limit ramps
from ``max_up_accel`` to the ``arrest_accel`` the controller gives (a share of ``T_max/m − g``)
over ``arrest_span`` of extra sink rate, so the limit never jumps.  A fall at 10 m/s stopped at
7.8 m/s² (heavy-x's whole margin) instead of 4 m/s² ends 6 m higher.

After an upset (``update(..., upset=True)`` while the recovery law flies) the horizontal loop
tracks the way back of :mod:`companion.return_path`, a reference that starts at the vehicle's own
state and returns to the set-point at a gentle tilt, instead of the set-point itself; the vertical
loop is unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion import gain_cache
from companion.return_path import ReturnPath


@dataclass(frozen=True)
class PositionLimits:
    """Weights and limits of the position loop."""

    position_scale: float = 0.5  # m: Bryson scale of the position error
    velocity_scale: float = 1.0  # m/s
    integral_scale: float = 2.0  # m s
    accel_scale: float = 2.0  # m/s²
    max_tilt: float = math.radians(35.0)  # rad
    max_horizontal_accel: float = 5.0  # m/s²
    max_up_accel: float = 4.0  # m/s²
    max_down_accel: float = 4.0  # m/s²
    max_error: float = 2.5  # m, position error clip (per axis)
    # The integral holds a steady disturbance (a weak motor, a crosswind's drag): it must be able
    # to hold the largest one the loop can answer, max_horizontal_accel (k_i = 1/s² with these
    # scales, so 5 m s), and it must start learning it: on k_p alone (4.84/s²) that disturbance
    # leaves an offset of 5/4.84 = 1.03 m, so the window is 1.05 m.  With 0.3 m and 1 m s a 5 m/s
    # crosswind (1.6 m/s² of drag) left 0.35 m forever: the offset sat outside the window.
    integral_limit: float = 5.0  # m s
    integral_window: float = 1.05  # m: integrate only inside this error (no windup on moves) ...
    integral_speed: float = 0.2  # m/s: ... and while slower than this (the trim is learnt at rest)
    arrest_speed: float = 1.0  # m/s down: sinking faster than a landing (0.7 m/s) ...
    arrest_span: float = 1.0  # m/s ... ramps the upward limit to the arrest acceleration over this
    # After an upset the way back is a path from the vehicle's state (companion.return_path):
    return_tilt: float = math.radians(3.0)  # rad, the tilt its acceleration may always ask for
    return_time: float = 0.8  # s, T: a drift may use what stops it in T, the way back what flies
    # the offset in 3 T.  T is bounded by the flip (10°, its 1.3 m/s stopped in 0.8 s: 9.3° at
    # worst) and the way back by staying within 5° once braked (flip level for good at 1.3 s)
    return_share: float = 0.8  # of that acceleration for its braking curve
    return_done: float = 0.005  # m and m/s: it ends this close to the set-point
    return_start: float = math.radians(30.0)  # rad: the recovery law aims at it once this close
    # to upright (before, at the ordinary loop's direction)


def design_position(limits: PositionLimits) -> tuple[float, float, float]:
    """LQR gains ``(k_p, k_v, k_i)``: ``a = −k_p e_p − k_v e_v − k_i ∫e_p`` (from the gain
    cache when designed before)."""
    inputs = [limits.position_scale, limits.velocity_scale, limits.integral_scale,
              limits.accel_scale]
    return tuple(gain_cache.cached("position", {"scales": inputs}, lambda: _lqr(limits)))


def _lqr(limits: PositionLimits) -> list[float]:
    """python-control's lqr on the double integrator with an integral state."""
    import control

    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    b = np.array([[0.0], [1.0], [0.0]])
    q = np.diag([1.0 / limits.position_scale**2, 1.0 / limits.velocity_scale**2,
                 1.0 / limits.integral_scale**2])
    r = np.array([[1.0 / limits.accel_scale**2]])
    k, _, _ = control.lqr(a, b, q, r)
    return [float(v) for v in np.ravel(k)]


class PositionController:
    """Desired NED acceleration from position and velocity estimates."""

    def __init__(self, dt: float, gravity: float, limits: PositionLimits = PositionLimits(),
                 arrest_accel: float = 0.0):
        self.dt, self.gravity, self.limits = dt, gravity, limits
        self.arrest_accel = max(arrest_accel, limits.max_up_accel)  # m/s², upward
        self.gains = design_position(limits)
        self.integral = [0.0, 0.0, 0.0]
        self.path = ReturnPath(dt, self.gains[0], self.gains[1], limits.return_share,
                               limits.return_done, limits.return_time)

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self.path.active = False

    def update(self, position, velocity, target, target_velocity=(0.0, 0.0, 0.0),
               integrate: bool = True, upset: bool = False,
               upright: bool = True) -> tuple[float, float, float]:
        """Desired acceleration, NED, m/s².

        ``upset``: the recovery law flies; the way back (:mod:`companion.return_path`) starts
        again at the vehicle's state, and the horizontal loop tracks it if ``upright`` (within
        ``return_start`` of it), else flies the set-point as ever.  After the upset it tracks the
        way back until that ends.
        """
        lim = self.limits
        kp, kv, ki = self.gains
        path = self.path
        if upset:
            path.start(position, velocity, target)
        way = (upright or not upset) and path.active and path.follows(target, target_velocity)
        if way:  # the horizontal loop tracks the way back; the trim learnt so far stays
            (rx, ry), (wx, wy) = path.position, path.velocity
            target = (rx, ry, target[2])
            target_velocity = (wx, wy, target_velocity[2])
        accel = []
        for i in range(3):
            e = min(max(position[i] - target[i], -lim.max_error), lim.max_error)
            moving = abs(velocity[i] - target_velocity[i]) > lim.integral_speed
            learn = integrate and (i == 2 or not way)
            if learn and abs(e) < lim.integral_window and not moving:
                z = self.integral[i] + e * self.dt
                self.integral[i] = min(max(z, -lim.integral_limit), lim.integral_limit)
            accel.append(-kp * e - kv * (velocity[i] - target_velocity[i])
                         - ki * self.integral[i])
        falling = min(max((velocity[2] - lim.arrest_speed) / lim.arrest_span, 0.0), 1.0)
        up = lim.max_up_accel + (self.arrest_accel - lim.max_up_accel) * falling
        az = min(max(accel[2], -up), lim.max_down_accel)
        if way:  # plus the way back's own acceleration, bounded by a tilt at this thrust
            ax, ay = path.advance((self.gravity - az) * math.tan(lim.return_tilt))
            accel[0] += ax
            accel[1] += ay
        horizontal = math.hypot(accel[0], accel[1])
        cap = min(lim.max_horizontal_accel, (self.gravity - az) * math.tan(lim.max_tilt))
        if horizontal > cap:
            accel[0] *= cap / horizontal
            accel[1] *= cap / horizontal
        return (accel[0], accel[1], az)
