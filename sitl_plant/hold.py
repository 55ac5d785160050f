"""What the emulated autopilot flies by itself when no set-point flies it: hold a position, hold
an altitude level, climb at a rate, land.  Each gives an attitude set-point and a collective
thrust (N) for the attitude and rate loops of :mod:`sitl_plant.rate_loop`.

The emulated autopilot's estimate is the true state (its estimator is perfect): these loops stand
in for PX4's multicopter position controller and ArduPilot's AC_PosControl at the level a pilot
sees (the vehicle stays where it was, level, and lands at the autopilot's landing speed), not
for their filters.  NED, SI::

    a_xy = Kp_xy (p0 − p)_xy − Kd_xy v_xy                  (position modes; zero in altitude modes)
    a_z  = Kp_z (z0 − z) − Kd_z v_z, or Kv_z (v_z,sp − v_z)  (hold, or climb rate)
    body −z along a − g e3 (tilt at most ``max_tilt``), yaw held
    T    = m (g − a_z) / cos(tilt)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from eigenquad_core import quaternion as quat


@dataclass(frozen=True)
class HoldGains:
    """Position, altitude and climb-rate hold gains and limits."""

    kp_xy: float = 1.0  # 1/s², horizontal position error to acceleration
    kd_xy: float = 1.8  # 1/s, horizontal velocity damping
    kp_z: float = 2.0  # 1/s², altitude error to acceleration
    kd_z: float = 3.0  # 1/s, vertical velocity damping
    kv_z: float = 3.0  # 1/s, climb-rate error to acceleration
    max_tilt: float = math.radians(25.0)  # rad
    max_accel_z: float = 4.0  # m/s², |a_z| limit


def level_attitude(yaw: float):
    """The level attitude at heading ``yaw``.

    Parameters
    ----------
    yaw : float
        Heading, rad.

    Returns
    -------
    tuple of 4 float
        Quaternion, scalar first.
    """
    return quat.from_yaw(yaw)


def attitude_for(accel, yaw: float, gravity: float, max_tilt: float):
    """The attitude whose thrust axis gives the acceleration ``accel`` at heading ``yaw``.

    Parameters
    ----------
    accel : tuple of 3 float
        Wanted NED acceleration, m/s².
    yaw : float
        Heading, rad.
    gravity : float
        m/s².
    max_tilt : float
        rad; a larger tilt is cut to this (direction kept).

    Returns
    -------
    tuple of 4 float
        Quaternion, scalar first: body −z along ``accel − g e3`` (tilt-limited).
    """
    ax, ay = accel[0], accel[1]
    up = max(gravity - accel[2], 0.1 * gravity)  # m/s², what the thrust must hold up
    horizontal = math.hypot(ax, ay)
    limit = up * math.tan(max_tilt)
    if horizontal > limit:
        ax, ay = ax * limit / horizontal, ay * limit / horizontal
    c, s = math.cos(yaw), math.sin(yaw)
    # Body z (down through the vehicle) in the heading frame is along −(a − g e3).
    fx, fy = c * ax + s * ay, -s * ax + c * ay
    tilt = quat.from_two_vectors((0.0, 0.0, 1.0), (-fx, -fy, up))
    return quat.mul(quat.from_yaw(yaw), tilt)


def collective(mass: float, gravity: float, accel_z: float, q) -> float:
    """Collective thrust (N) that gives the vertical acceleration ``accel_z`` at attitude ``q``.

    Parameters
    ----------
    mass : float
        kg.
    gravity : float
        m/s².
    accel_z : float
        Wanted NED vertical acceleration, m/s² (down positive).
    q : tuple of 4 float
        Present attitude.

    Returns
    -------
    float
        N, ≥ 0; the tilt correction is capped at 2 (60°).
    """
    cos_tilt = max(quat.body_z(q)[2], 0.5)
    return max(mass * (gravity - accel_z) / cos_tilt, 0.0)


def vertical_accel(gains: HoldGains, z: float, vz: float, z0: float | None,
                   vz_sp: float = 0.0) -> float:
    """Vertical acceleration (NED, m/s²) holding altitude ``z0``, or climb rate ``vz_sp``.

    Parameters
    ----------
    gains : HoldGains
        Gains and the acceleration limit.
    z, vz : float
        Present NED height (m) and vertical speed (m/s, down positive).
    z0 : float or None
        Height to hold (m); None: follow ``vz_sp``.
    vz_sp : float
        Vertical speed set-point, m/s, down positive (used when ``z0`` is None).

    Returns
    -------
    float
        m/s², inside ±``max_accel_z``.
    """
    if z0 is None:
        a = gains.kv_z * (vz_sp - vz)
    else:
        a = gains.kp_z * (z0 - z) - gains.kd_z * vz
    return max(-gains.max_accel_z, min(gains.max_accel_z, a))


def horizontal_accel(gains: HoldGains, position, velocity, hold) -> tuple[float, float]:
    """Horizontal acceleration (NED, m/s²) back to ``hold`` (x, y), or damping only.

    Parameters
    ----------
    gains : HoldGains
        Gains.
    position, velocity : tuple of 3 float
        Present NED position (m) and velocity (m/s).
    hold : tuple of 2 float or None
        North, east to hold (m); None: only stop moving (altitude modes stay level instead,
        they do not call this).

    Returns
    -------
    tuple of 2 float
        a_north, a_east, m/s².
    """
    ax = -gains.kd_xy * velocity[0]
    ay = -gains.kd_xy * velocity[1]
    if hold is not None:
        ax += gains.kp_xy * (hold[0] - position[0])
        ay += gains.kp_xy * (hold[1] - position[1])
    return ax, ay
