"""The position loop compiled: :meth:`companion.position.PositionController.update` and ``reset``.

The same arithmetic, operation for operation and in the same order, as the Python loop (which
stays the reference: the MAVLink companion flies it), so a batched campaign's vehicles get the
single flight's accelerations to the last bit.  ``math.hypot`` is CPython's own algorithm, not the
C library's: :func:`eigenquad_core.compiled.hypot` reproduces it.

The constants are one float64 array, :func:`params` (all derived from the controller's limits,
gains, period and gravity; ``tan(max_tilt)`` is computed once by CPython, as the loop computes it
each call)::

    p[0]  dt, s                     p[8]   integral_limit, m s
    p[1]  gravity, m/s²             p[9]   arrest_speed, m/s
    p[2]  k_p, 1/s²                 p[10]  arrest_span, m/s
    p[3]  k_v, 1/s                  p[11]  max_up_accel, m/s²
    p[4]  k_i, 1/s³                 p[12]  arrest_accel, m/s² (at least max_up_accel)
    p[5]  max_error, m              p[13]  max_down_accel, m/s²
    p[6]  integral_speed, m/s       p[14]  max_horizontal_accel, m/s²
    p[7]  integral_window, m        p[15]  tan(max_tilt)

and the way back after an upset (:class:`companion.return_path.ReturnPath`)::

    p[16] tan(return_tilt)          p[19] T, return_time, s
    p[17] share of its bound        p[20] k_p / k_v, 1/s
    p[18] done, m and m/s

The state is the integral of the clipped position error, ``s[0..2]`` (m s, NED), as
:attr:`PositionController.integral`, then the way back's: ``s[3]`` active (1.0 / 0.0), ``s[4]``
the drift's acceleration bound (m/s²), ``s[5:7]`` its reference position (m, N and E),
``s[7:9]`` velocity (m/s), ``s[9:11]`` the set-point it leads to (m), ``s[11:15]`` reference less
set-point (position m, velocity m/s; what :meth:`ReturnPath.follows` remembers).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion.position import PositionController
from eigenquad_core.compiled import hypot as _hypot

PARAMS = 21
STATE = 15


def params(pc: PositionController) -> np.ndarray:
    """The compiled loop's constants of one position controller (module docstring).

    Parameters
    ----------
    pc : PositionController
        The controller (``FlightController.position``).

    Returns
    -------
    ndarray, shape (21,)
    """
    lim = pc.limits
    kp, kv, ki = pc.gains
    path = pc.path
    return np.array([pc.dt, pc.gravity, kp, kv, ki, lim.max_error, lim.integral_speed,
                     lim.integral_window, lim.integral_limit, lim.arrest_speed, lim.arrest_span,
                     lim.max_up_accel, pc.arrest_accel, lim.max_down_accel,
                     lim.max_horizontal_accel, math.tan(lim.max_tilt), math.tan(lim.return_tilt),
                     path.share, path.done, path.time, path.kp / path.kv], dtype=float)


def state(pc: PositionController) -> np.ndarray:
    """The integral state of one position controller, m s, NED.

    Parameters
    ----------
    pc : PositionController

    Returns
    -------
    ndarray, shape (15,)
    """
    w = pc.path
    return np.array([*pc.integral, w.active, w.drift_accel, *w.position, *w.velocity, *w.target,
                     *w._relative], dtype=float)


@numba.njit(cache=True)
def reset(s):
    """Clear the integral and end any way back: :meth:`PositionController.reset`.

    Parameters
    ----------
    s : ndarray, shape (15,)
        State, written.
    """
    s[0] = s[1] = s[2] = 0.0
    s[3] = 0.0


@numba.njit(cache=True)
def _axis(z, e, v, integrate, dt, kp, kv, ki, max_error, speed, window, limit):
    """One NED axis of the loop: (acceleration before the limits, m/s²; the integral, m s).

    Scalars only: compiled code that reads its arrays in one place keeps numba's reference
    counting out of the tick (an array read inside a branch costs four atomic operations).
    """
    e = min(max(e, -max_error), max_error)
    moving = abs(v) > speed
    if integrate and abs(e) < window and not moving:
        z = min(max(z + e * dt, -limit), limit)
    return -kp * e - kv * v - ki * z, z


@numba.njit(cache=True)
def _start(s, p, pn, pe, vn, ve, tn, te):
    """:meth:`ReturnPath.start` at the vehicle's horizontal state, toward the set-point."""
    time = p[19]
    s[3], s[5], s[6], s[7], s[8], s[9], s[10] = 1.0, pn, pe, vn, ve, tn, te
    speed = _hypot(vn, ve)
    distance = _hypot(pn - tn, pe - te)
    s[4] = max(speed / time, 4.0 * distance / (time * time))


@numba.njit(cache=True)
def _follows(s, p, tn, te, tvn, tve):
    """:meth:`ReturnPath.follows`: whether the way back still leads."""
    if tn != s[9] or te != s[10]:
        s[3] = 0.0
        return False
    ex, ey, vx, vy = s[5] - tn, s[6] - te, s[7] - tvn, s[8] - tve
    s[11], s[12], s[13], s[14] = ex, ey, vx, vy
    if _hypot(ex, ey) < p[18] and _hypot(vx, vy) < p[18]:
        s[3] = 0.0
    return s[3] == 1.0


@numba.njit(cache=True)
def _advance(s, p, floor):
    """:meth:`ReturnPath.advance`: this tick's reference acceleration (m/s², N and E); the
    reference moves on one tick."""
    dt, kv, share, time, gain = p[0], p[3], p[17], p[19], p[20]
    ex, ey, vx, vy = s[11], s[12], s[13], s[14]
    distance = _hypot(ex, ey)
    away = s[4] if ex * vx + ey * vy >= 0.0 else 0.0
    bound = max(away, 4.0 * distance / (9.0 * time * time), floor)
    speed = min(math.sqrt(2.0 * share * bound * distance), gain * distance)
    if distance > 0.0:
        wx, wy = -ex / distance * speed, -ey / distance * speed
    else:
        wx, wy = 0.0, 0.0
    ax, ay = kv * (wx - vx), kv * (wy - vy)
    size = _hypot(ax, ay)
    if size > bound:
        ax, ay = ax * bound / size, ay * bound / size
    s[7], s[8] = s[7] + ax * dt, s[8] + ay * dt
    s[5], s[6] = s[5] + s[7] * dt, s[6] + s[8] * dt
    return ax, ay


@numba.njit(cache=True)
def update(s, p, pn, pe, pd, vn, ve, vd, tn, te, td, tvn, tve, tvd, integrate=True,
           upset=False, upright=True):
    """Desired acceleration (m/s², NED) for one tick: :meth:`PositionController.update`.

    Parameters
    ----------
    s : ndarray, shape (15,)
        State (:func:`state`), updated.
    p : ndarray, shape (21,)
        :func:`params`.
    pn, pe, pd : float
        Position estimate, m, NED.
    vn, ve, vd : float
        Velocity estimate, m/s, NED.
    tn, te, td : float
        Target position, m, NED.
    tvn, tve, tvd : float
        Target (feed-forward) velocity, m/s, NED.
    integrate : bool
        Whether the integral may change this tick.
    upset : bool
        The recovery law flies: the way back starts again at the vehicle's state.
    upright : bool
        Within ``return_start`` of upright: the horizontal loop may track the way back.

    Returns
    -------
    tuple of 3 float
        ``(a_n, a_e, a_d)``, m/s².
    """
    dt, gravity, kp, kv, ki, max_error, speed, window, limit = (p[0], p[1], p[2], p[3], p[4],
                                                                p[5], p[6], p[7], p[8])
    arrest_speed, arrest_span, max_up, arrest = p[9], p[10], p[11], p[12]
    max_down, max_horizontal, tan_tilt = p[13], p[14], p[15]
    if upset:
        _start(s, p, pn, pe, vn, ve, tn, te)
    way = (upright or not upset) and s[3] == 1.0 and _follows(s, p, tn, te, tvn, tve)
    if way:  # the horizontal loop tracks the way back; the trim learnt so far stays
        tn, te, tvn, tve = s[5], s[6], s[7], s[8]
    zn, ze, zd = s[0], s[1], s[2]
    learn = integrate and not way
    an, zn = _axis(zn, pn - tn, vn - tvn, learn, dt, kp, kv, ki, max_error, speed, window,
                   limit)
    ae, ze = _axis(ze, pe - te, ve - tve, learn, dt, kp, kv, ki, max_error, speed, window,
                   limit)
    ad, zd = _axis(zd, pd - td, vd - tvd, integrate, dt, kp, kv, ki, max_error, speed, window,
                   limit)
    s[0], s[1], s[2] = zn, ze, zd
    falling = min(max((vd - arrest_speed) / arrest_span, 0.0), 1.0)
    up = max_up + (arrest - max_up) * falling
    az = min(max(ad, -up), max_down)
    if way:  # plus the way back's own acceleration, bounded by a tilt at this thrust
        wn, we = _advance(s, p, (gravity - az) * p[16])
        an += wn
        ae += we
    horizontal = _hypot(an, ae)
    cap = min(max_horizontal, (gravity - az) * tan_tilt)
    if horizontal > cap:
        an *= cap / horizontal
        ae *= cap / horizontal
    return an, ae, az
