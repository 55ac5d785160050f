"""The way back after an upset: a horizontal reference from the vehicle's own state to the hold.

An upset leaves the vehicle off its point and moving (a one-axis flip: 1.2-1.5 m/s sideways at
upright, every thrust of the flip having pushed the same way).  The position loop's LQR, asked for
that error at once, tilts to its 5 m/s² limit (12-15°) the moment the attitude is back, so the
vehicle was level again only after the speed was gone (1.0-1.1 s into a flip).  A pilot (and PX4,
whose position set-point after a disturbance is a smooth, acceleration-limited trajectory from the
vehicle's state, not a step) first levels, then brakes and flies back without hard tilts.  So
after an upset the horizontal position loop tracks a reference ``(p_r, v_r)`` that starts at the
vehicle's estimated position and velocity and is flown back to the set-point by the position
loop's own law on an ideal double integrator, its acceleration bounded::

    e = p_r − p_sp,  ė = v_r − v_sp
    w = −ê min(√(2 s a_r |e|), (k_p / k_v) |e|)        (a braking curve; the LQR's own ratio near 0)
    a = sat_{a_r}(k_v (w − ė))
    a_r = max((g − a_z) tan θ_r,  4 |e| / (3T)²,  [while e · ė > 0] max(|v₀| / T, 4 |e₀| / T²))

``θ_r`` (:attr:`companion.position.PositionLimits.return_tilt`, 3°) is the tilt the way back
may always ask for, ``a_z`` the vertical command (so θ_r is a tilt whatever the thrust arresting a
fall).  While the reference still moves away, the drift at the start (``v₀``, ``e₀``: the
vehicle's velocity and offset then) may use what stops it in ``T`` (``return_time``, 0.8 s) or
flies that offset in ``T`` (bang-bang, ``e₀ = a T²/4``): a large upset is braked firmly, a small
drift gently (a flip's 1.3 m/s at 1.6 m/s², 5-9° of tilt).  On the way back the bound is what
flies the present offset in ``3T`` (at least the floor), so that the offset a flip leaves (0.9 m)
is flown back within 5° of level and a sweep start's 3-5 m at 8-15°, decreasing as it closes.
``s`` is the share of ``a_r`` the braking curve uses (the rest lets the reference catch the
curve).  Near the set-point the reference is the LQR's own proportional-derivative law
(``a = −k_p e − k_v ė``).

The vehicle flies ``a + LQR(p − p_r, v − v_r)`` (the position integral's trim kept, not learning):
the reference starts at the vehicle's state, so the tracking error starts at zero and the command
is the gentle ``a``.  The controller starts the path again every tick the recovery law flies (the
path starts where the vehicle is when the law hands back) and lets the law aim at it once the
vehicle is within ``return_start`` (30°) of upright, so the law's last part already aims at the
gentle direction and the hand-back does not swing the tilt over (before that the law flies the
ordinary loop's direction, as it did: its sideways demand is what breaks the symmetry of a
start near 180°).  The path ends (the set-point is the reference again, with no jump: the
reference is on it) once the reference is within ``return_done`` of it in position and speed, or
when the set-point moves (a new waypoint is a move, flown by the ordinary loop).
"""

from __future__ import annotations

import math


class ReturnPath:
    """Horizontal reference position (m, NED) and velocity (m/s) back to a held point.

    Parameters
    ----------
    dt : float
        Control period, s.
    kp : float
        The position loop's LQR position gain, 1/s².
    kv : float
        Its velocity gain, 1/s.
    share : float
        Share of the acceleration bound used by the braking curve, 0..1.
    done : float
        The path ends within this distance (m) and relative speed (m/s) of the set-point.
    time : float
        T: the drift at the start may use the acceleration that stops it in T, the way back
        what flies the offset in 3 T, s.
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
        self._relative = (0.0, 0.0, 0.0, 0.0)  # m, m/s: reference less set-point (follows)

    def start(self, position, velocity, target) -> None:
        """Start (or restart) at the vehicle's horizontal state, toward target.

        Parameters
        ----------
        position : sequence of 2 or 3 float
            Vehicle position, m NED (north and east are used).
        velocity : sequence of 2 or 3 float
            Vehicle velocity, m/s NED.
        target : sequence of 2 or 3 float
            The held set-point, m NED.
        """
        self.active = True
        self.position = (position[0], position[1])
        self.velocity = (velocity[0], velocity[1])
        self.target = (target[0], target[1])
        speed = math.hypot(velocity[0], velocity[1])
        distance = math.hypot(position[0] - target[0], position[1] - target[1])
        self.drift_accel = max(speed / self.time, 4.0 * distance / (self.time * self.time))

    def follows(self, target, target_velocity) -> bool:
        """Whether the path still leads (else it ends: ``active`` False): the set-point has not
        moved and the reference is not yet within ``done`` of it.  Remembers the set-point for
        :meth:`advance`.

        Parameters
        ----------
        target : sequence of 2 or 3 float
            Set-point position, m NED.
        target_velocity : sequence of 2 or 3 float
            Set-point velocity, m/s NED.
        """
        if target[0] != self.target[0] or target[1] != self.target[1]:
            self.active = False
            return False
        self._relative = (self.position[0] - target[0], self.position[1] - target[1],
                          self.velocity[0] - target_velocity[0],
                          self.velocity[1] - target_velocity[1])
        ex, ey, vx, vy = self._relative
        if math.hypot(ex, ey) < self.done and math.hypot(vx, vy) < self.done:
            self.active = False
        return self.active

    def advance(self, floor: float) -> tuple[float, float]:
        """This tick's reference acceleration (m/s², north and east); the reference then moves
        on one tick.  Call after :meth:`follows` returned True.

        Parameters
        ----------
        floor : float
            Reference acceleration allowed whatever the drift, m/s².
        """
        ex, ey, vx, vy = self._relative
        distance = math.hypot(ex, ey)
        # The drift's own bound while the reference still moves away; on the way back what flies
        # the present offset in 3 T (bang-bang: e = a τ²/4); at least the floor.
        away = self.drift_accel if ex * vx + ey * vy >= 0.0 else 0.0
        bound = max(away, 4.0 * distance / (9.0 * self.time * self.time), floor)
        speed = min(math.sqrt(2.0 * self.share * bound * distance), self.kp / self.kv * distance)
        wx, wy = (-ex / distance * speed, -ey / distance * speed) if distance > 0.0 else (0.0, 0.0)
        ax, ay = self.kv * (wx - vx), self.kv * (wy - vy)
        size = math.hypot(ax, ay)
        if size > bound:
            ax, ay = ax * bound / size, ay * bound / size
        self.velocity = (self.velocity[0] + ax * self.dt, self.velocity[1] + ay * self.dt)
        self.position = (self.position[0] + self.velocity[0] * self.dt,
                         self.position[1] + self.velocity[1] * self.dt)
        return (ax, ay)
