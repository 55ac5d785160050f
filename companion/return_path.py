"""The way back after an upset: a horizontal reference from the vehicle's own state to the hold.

An upset leaves the vehicle off its point and moving (a one-axis flip: 1-1.3 m/s sideways at
upright, every thrust of the flip having pushed the same way).  The position loop's LQR, asked for
that error at once, tilts to its 5 m/s² limit (12-15°) the moment the attitude is back, so the
vehicle is level again only after the speed is gone.  A pilot (and PX4, whose position set-point
after a disturbance is a smooth, acceleration-limited trajectory from the vehicle's state, not a
step) first levels, then brakes and flies back gently.  So while the recovery law flies, and from
its hand-back on, the horizontal position loop tracks a reference ``(p_r, v_r)`` that starts at
the vehicle's estimated position and velocity and is flown back to the set-point by the position
loop's own law on an ideal double integrator, with its acceleration bounded by a gentle tilt::

    e = p_r − p_sp,  ė = v_r − v_sp
    w = −ê min(√(2 s a_r |e|), (k_p / k_v) |e|)        (a braking curve, the LQR's own ratio near 0)
    a = sat_{a_r}(k_v (w − ė)),   a_r = (g − a_z) tan θ_r

(θ_r: :attr:`companion.position.PositionLimits.return_tilt`; ``s`` the share of ``a_r`` for the
braking curve, the rest left to the reference to catch it; ``a_z`` the vertical command, so that
θ_r is a tilt whatever the thrust arresting a fall).  Near the set-point the reference is the
LQR's own proportional-derivative law (``a = −k_p e − k_v ė``); far from it the braking curve and
the bound keep every demand under θ_r.  The vehicle flies ``a + LQR(p − p_r, v − v_r)``: at the
hand-back the tracking error is zero, so the command is the gentle ``a``.  The path ends (the
set-point is the reference again, with no jump: the reference is on it) once the reference is
within :attr:`PositionLimits.return_done` of it in position and speed, or when the set-point
moves (a new waypoint is a move, flown by the ordinary loop).
"""

from __future__ import annotations

import math


class ReturnPath:
    """Horizontal reference position (m, NED) and velocity (m/s) back to a held point.

    Parameters
    ----------
    dt : float
        Control period, s.
    kp, kv : float
        The position loop's LQR gains, 1/s² and 1/s.
    share : float
        Share of the acceleration bound used by the braking curve, 0..1.
    done : float
        The path ends within this distance (m) and relative speed (m/s) of the set-point.
    """

    def __init__(self, dt: float, kp: float, kv: float, share: float, done: float,
                 time: float):
        self.dt, self.kp, self.kv, self.share, self.done = dt, kp, kv, share, done
        self.time = time
        self.active = False
        self.drift_accel = 0.0  # m/s², the bound the drift at the start asks for
        self.position = (0.0, 0.0)  # m, north and east
        self.velocity = (0.0, 0.0)  # m/s
        self.target = (0.0, 0.0)  # m: the set-point the path leads to

    def start(self, position, velocity, target) -> None:
        """Start (or restart) at the vehicle's horizontal state, toward target.

        Parameters
        ----------
        position, velocity : sequence of 2 or 3 float
            Vehicle position (m) and velocity (m/s), NED (the first two are used).
        target : sequence of 2 or 3 float
            The held set-point, m NED.
        """
        self.active = True
        self.position = (position[0], position[1])
        self.velocity = (velocity[0], velocity[1])
        self.target = (target[0], target[1])
        speed = math.hypot(velocity[0], velocity[1])
        distance = math.hypot(position[0] - target[0], position[1] - target[1])
        self.drift_accel = max(speed / self.time, 4.0 * distance / self.time**2)

    def update(self, target, target_velocity, floor: float):
        """This tick's reference, then advance it one tick.

        Returns ``(position, velocity, acceleration)``, each (north, east) in m, m/s and m/s², or
        None when the path ends (``active`` False) because the set-point has moved or the
        reference has arrived.

        Parameters
        ----------
        target : sequence of 2 or 3 float
            Set-point position, m NED.
        target_velocity : sequence of 2 or 3 float
            Set-point velocity, m/s NED.
        floor : float
            Reference acceleration allowed whatever the drift, m/s².
        """
        if target[0] != self.target[0] or target[1] != self.target[1]:
            self.active = False
            return None
        ex, ey = self.position[0] - target[0], self.position[1] - target[1]
        vx, vy = self.velocity[0] - target_velocity[0], self.velocity[1] - target_velocity[1]
        distance = math.hypot(ex, ey)
        if distance < self.done and math.hypot(vx, vy) < self.done:
            self.active = False
            return None
        bound = max(self.drift_accel, floor)
        speed = min(math.sqrt(2.0 * self.share * bound * distance), self.kp / self.kv * distance)
        wx, wy = (-ex / distance * speed, -ey / distance * speed) if distance > 0.0 else (0.0, 0.0)
        ax, ay = self.kv * (wx - vx), self.kv * (wy - vy)
        size = math.hypot(ax, ay)
        if size > bound:
            ax, ay = ax * bound / size, ay * bound / size
        now = (self.position, self.velocity, (ax, ay))
        self.velocity = (self.velocity[0] + ax * self.dt, self.velocity[1] + ay * self.dt)
        self.position = (self.position[0] + self.velocity[0] * self.dt,
                         self.position[1] + self.velocity[1] * self.dt)
        return now
