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

The state is the integral of the clipped position error, ``s[0..2]`` (m s, NED), as
:attr:`PositionController.integral`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion.position import PositionController
from eigenquad_core.compiled import hypot as _hypot

PARAMS = 16
STATE = 3


def params(pc: PositionController) -> np.ndarray:
    """The compiled loop's constants of one position controller (module docstring).

    Parameters
    ----------
    pc : PositionController
        The controller (``FlightController.position``).

    Returns
    -------
    ndarray, shape (16,)
    """
    lim = pc.limits
    kp, kv, ki = pc.gains
    return np.array([pc.dt, pc.gravity, kp, kv, ki, lim.max_error, lim.integral_speed,
                     lim.integral_window, lim.integral_limit, lim.arrest_speed, lim.arrest_span,
                     lim.max_up_accel, pc.arrest_accel, lim.max_down_accel,
                     lim.max_horizontal_accel, math.tan(lim.max_tilt)], dtype=float)


def state(pc: PositionController) -> np.ndarray:
    """The integral state of one position controller, m s, NED.

    Parameters
    ----------
    pc : PositionController

    Returns
    -------
    ndarray, shape (3,)
    """
    return np.array(pc.integral, dtype=float)


@numba.njit(cache=True)
def reset(s):
    """Clear the integral: :meth:`PositionController.reset`.

    Parameters
    ----------
    s : ndarray, shape (3,)
        State, written.
    """
    s[0] = s[1] = s[2] = 0.0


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
def update(s, p, pn, pe, pd, vn, ve, vd, tn, te, td, tvn, tve, tvd, integrate=True):
    """Desired acceleration (m/s², NED) for one tick: :meth:`PositionController.update`.

    Parameters
    ----------
    s : ndarray, shape (3,)
        State (:func:`state`), updated.
    p : ndarray, shape (16,)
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

    Returns
    -------
    tuple of 3 float
        ``(a_n, a_e, a_d)``, m/s².
    """
    dt, gravity, kp, kv, ki, max_error, speed, window, limit = (p[0], p[1], p[2], p[3], p[4],
                                                                p[5], p[6], p[7], p[8])
    arrest_speed, arrest_span, max_up, arrest = p[9], p[10], p[11], p[12]
    max_down, max_horizontal, tan_tilt = p[13], p[14], p[15]
    zn, ze, zd = s[0], s[1], s[2]
    an, zn = _axis(zn, pn - tn, vn - tvn, integrate, dt, kp, kv, ki, max_error, speed, window,
                   limit)
    ae, ze = _axis(ze, pe - te, ve - tve, integrate, dt, kp, kv, ki, max_error, speed, window,
                   limit)
    ad, zd = _axis(zd, pd - td, vd - tvd, integrate, dt, kp, kv, ki, max_error, speed, window,
                   limit)
    s[0], s[1], s[2] = zn, ze, zd
    falling = min(max((vd - arrest_speed) / arrest_span, 0.0), 1.0)
    up = max_up + (arrest - max_up) * falling
    az = min(max(ad, -up), max_down)
    horizontal = _hypot(an, ae)
    cap = min(max_horizontal, (gravity - az) * tan_tilt)
    if horizontal > cap:
        an *= cap / horizontal
        ae *= cap / horizontal
    return an, ae, az
