"""The heading reference and the upset-recovery law compiled, for the batched control tick.

The same arithmetic, operation for operation and in the same order, as
:class:`companion.heading.HeadingReference` (``reset``, ``update``) and
:class:`companion.recovery.Recovery` (``engaged``, ``update`` with ``_axis`` and ``_slope``, and
:func:`companion.recovery.thrust_axis_error`), which stay the reference (the MAVLink companion
flies them): a batched campaign's vehicles get the single flight's floats to the last bit.  The
quaternion algebra is :mod:`eigenquad_core.quaternion`'s own functions compiled, the rotors'
authority :func:`companion.authority.authority` (the function the Python law calls), ``x ** 2``
the C library's ``pow`` and ``math.hypot`` / ``math.remainder`` CPython's
(:mod:`eigenquad_core.compiled`).

The constants of one controller are one float64 array, :func:`params`, of length
``P0 + 5 n`` for n rotors; quantities the Python computes from constants on every call
(``enter_rate**2``, ``sin(split)``) are computed once here by CPython, which gives the same float::

    p[0]   heading: accel, rad/s² (HeadingReference.accel, the share already applied)
    p[1]   heading: dt, s
    p[2]   heading: max_rate, rad/s
    p[3]   recovery: dt, s
    p[4]   recovery: lag τ, s
    p[5:8] recovery: I_x, I_y, I_z, kg m² (Recovery.inertia)
    p[8]   cos(enter)                     p[13]  authority_share μ
    p[9]   cos(leave)                     p[14]  sin(split φ)
    p[10]  enter_rate², rad²/s²           p[15]  max_rate, rad/s
    p[11]  leave_rate², rad²/s²           p[16]  bandwidth λ, 1/s
    p[12]  leave_spin, rad/s              p[17]  yaw_share × yaw authority, rad/s²
    p[18:24] the attitude LQR's actuator and rate gains k₁, k₂ of roll, pitch, yaw (in pairs)
    p[24:27] I_x, I_y, I_z, kg m², of the authority (FlightController.inertia)
    p[27]  n, the number of rotors
    p[28:28 + 5 n] FlightController.authority_rows, row by row

The state of one controller is a float64 array of 8, flags as 0.0 / 1.0 where the Python has
``None``::

    s[0]  heading: 1.0 once it has a heading (HeadingReference.yaw is not None)
    s[1]  heading: ψ_r, rad
    s[2]  heading: rate, rad/s
    s[3]  recovery: 1.0 while the law flies (Recovery.active)
    s[4]  recovery: 1.0 when the axis k is set (Recovery.axis is not None)
    s[5:7] recovery: k_x, k_y (body; k_z is 0), meaningful when s[4] is 1.0
    s[7]  recovery: the decaying yaw-rate reference, rad/s (Recovery.yaw_rate)
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion.authority import ROW_COLUMNS, authority
from companion.recovery import _NEAR_FLIP
from eigenquad_core import quaternion as quat
from eigenquad_core.compiled import hypot as _hypot
from eigenquad_core.compiled import pow as _pow
from eigenquad_core.compiled import remainder as _remainder

_authority = numba.njit(cache=True)(authority)  # the controller's own function, compiled

P0 = 28  # constants before the authority rows
STATE = 8
HAS_YAW, YAW, ACTIVE = 0, 1, 3  # state slots a caller reads (module docstring)
_TWO_PI = 2.0 * math.pi

_rotate_inverse, _body_z = quat.rotate_inverse, quat.body_z  # compiled: eigenquad_core.compiled


def params(fc) -> np.ndarray:
    """The compiled functions' constants of one flight controller (module docstring).

    Parameters
    ----------
    fc : companion.controller.FlightController
        Its ``heading``, ``recovery``, ``inertia`` and ``authority_rows`` are read.

    Returns
    -------
    ndarray, shape (28 + 5 n,)
    """
    h, r = fc.heading, fc.recovery
    lim = r.limits
    rows = np.asarray(fc.authority_rows, dtype=float)
    gains = [float(v) for g in r.gains for v in (g.gains[0], g.gains[1])]
    head = [h.accel, h.dt, h.limits.max_rate, r.dt, r.lag, *r.inertia, r._cos_enter,
            r._cos_leave, lim.enter_rate**2, lim.leave_rate**2, lim.leave_spin,
            lim.authority_share, math.sin(lim.split), lim.max_rate, lim.bandwidth,
            r._yaw_accel, *gains, *fc.inertia, rows.shape[0]]
    assert len(head) == P0
    return np.concatenate([np.array(head, dtype=float), rows.ravel()])


def state(fc) -> np.ndarray:
    """The heading reference's and the recovery law's state of one controller (module
    docstring).

    Parameters
    ----------
    fc : companion.controller.FlightController

    Returns
    -------
    ndarray, shape (8,)
    """
    h, r = fc.heading, fc.recovery
    axis = r.axis if r.axis is not None else (0.0, 0.0, 0.0)
    return np.array([h.yaw is not None, h.yaw if h.yaw is not None else 0.0, h.rate,
                     r.active, r.axis is not None, axis[0], axis[1], r.yaw_rate], dtype=float)


# -- heading reference -------------------------------------------------------------------------


@numba.njit(cache=True)
def heading_reset(s, p, yaw, rate):
    """Start the heading at yaw (rad) turning at rate (rad/s): HeadingReference.reset.

    Parameters
    ----------
    s : ndarray, shape (8,)
        State, written.
    p : ndarray, shape (28 + 5 n,)
        :func:`params` (unused: the signature of every function here).
    yaw : float
        rad.
    rate : float
        rad/s, about NED down.
    """
    s[0], s[1], s[2] = 1.0, yaw, rate


@numba.njit(cache=True)
def _heading_step(has, yaw, rate, target, a, dt, max_rate):
    """HeadingReference.update on scalars: (what it returns, ψ_r rad, rate rad/s)."""
    if has == 0.0:  # no heading yet: start at the target, at rest
        yaw, rate = target, 0.0
    if yaw == target and rate == 0.0:
        return target, yaw, rate  # arrived (ψ_r kept: it may be the other zero)
    e = _remainder(target - yaw, _TWO_PI)
    ahead = max(abs(e) - abs(rate) * dt, 0.0)
    speed = min(max_rate, math.sqrt(2.0 * a * ahead), abs(e) / dt)
    want = math.copysign(speed, e)
    step = min(max(want - rate, -a * dt), a * dt)
    rate += step
    yaw = _remainder(yaw + rate * dt, _TWO_PI)
    if abs(_remainder(target - yaw, _TWO_PI)) < 1e-9 and abs(rate) <= a * dt:
        yaw, rate = target, 0.0
    return yaw, yaw, rate


@numba.njit(cache=True)
def heading_update(s, p, target_yaw):
    """Advance the heading one tick toward target_yaw: HeadingReference.update.

    Parameters
    ----------
    s : ndarray, shape (8,)
        State, updated.
    p : ndarray, shape (28 + 5 n,)
        :func:`params`.
    target_yaw : float
        The set-point yaw, rad.

    Returns
    -------
    float
        ψ_r, rad (when it has arrived: target_yaw itself).
    """
    a, dt, max_rate = p[0], p[1], p[2]
    psi, yaw, rate = _heading_step(s[0], s[1], s[2], target_yaw, a, dt, max_rate)
    s[0], s[1], s[2] = 1.0, yaw, rate
    return psi


# -- recovery ------------------------------------------------------------------------------------


@numba.njit(cache=True)
def thrust_axis_error(qw, qx, qy, qz, dn, de, dd):
    """Angle θ (rad) between body +z and a direction, and the direction in body axes:
    :func:`companion.recovery.thrust_axis_error`.

    Parameters
    ----------
    qw, qx, qy, qz : float
        Unit quaternion, body FRD to NED.
    dn, de, dd : float
        Desired direction of body +z, NED (any length > 0).

    Returns
    -------
    tuple of 4 float
        θ (rad) and the unit direction in body axes.
    """
    d = _rotate_inverse((qw, qx, qy, qz), (dn, de, dd))
    n = math.sqrt(_pow(d[0], 2.0) + _pow(d[1], 2.0) + _pow(d[2], 2.0))
    d0, d1, d2 = d[0] / n, d[1] / n, d[2] / n
    return math.atan2(_hypot(d0, d1), d2), d0, d1, d2


@numba.njit(cache=True)
def recovery_engaged(s, p, qw, qx, qy, qz, dn, de, dd, wx, wy, wz):
    """Whether the recovery law flies this tick (entering and leaving it): Recovery.engaged.

    Parameters
    ----------
    s : ndarray, shape (8,)
        State, updated.
    p : ndarray, shape (28 + 5 n,)
        :func:`params`.
    qw, qx, qy, qz : float
        Unit quaternion, body FRD to NED.
    dn, de, dd : float
        Desired direction of body +z, NED (any length > 0).
    wx, wy, wz : float
        Body rates, rad/s.

    Returns
    -------
    bool
    """
    cos_enter, cos_leave, enter_rate2, leave_rate2, leave_spin = p[8], p[9], p[10], p[11], p[12]
    active, has_axis, yaw_rate = s[3], s[4], s[7]
    zb = _body_z((qw, qx, qy, qz))
    n = math.sqrt(_pow(dn, 2.0) + _pow(de, 2.0) + _pow(dd, 2.0))
    cos_angle = (zb[0] * dn + zb[1] * de + zb[2] * dd) / n
    tumble = wx * wx + wy * wy
    if active == 0.0:
        if cos_angle < cos_enter or tumble > enter_rate2:
            active, has_axis, yaw_rate = 1.0, 0.0, wz
    elif cos_angle > cos_leave and abs(wz) < leave_spin and tumble < leave_rate2:
        active = 0.0
    s[3], s[4], s[7] = active, has_axis, yaw_rate
    return active != 0.0


@numba.njit(cache=True)
def _axis(has_axis, kx, ky, d0, d1, d2, wx, wy, wz, dt):
    """k (body, k_z = 0): Recovery._axis; kept (turned with the spin) while upside down."""
    h = _hypot(d0, d1)
    if h > _NEAR_FLIP or d2 > 0.0:
        if h > 1e-12:
            return -d1 / h, d0 / h
        return 1.0, 0.0
    if has_axis == 0.0:
        w = _hypot(wx, wy)
        if w > 0.5:
            return wx / w, wy / w
        return 1.0, 0.0
    c, sn = math.cos(wz * dt), math.sin(wz * dt)
    # the body turns by r dt under k: k turns by −r dt
    return c * kx + sn * ky, -sn * kx + c * ky


@numba.njit(cache=True)
def _slope(speed, top, linear, root, brake, closing, bandwidth):
    """Recovery._slope: d/dt of the commanded closing rate along the motion, rad/s²."""
    if speed <= 0.0 or speed >= top:
        return 0.0
    if speed == linear:
        slope = -bandwidth * closing
    elif root > 1e-9:
        slope = -brake * closing / root
    else:
        return 0.0
    return min(max(slope, -brake), brake)


@numba.njit(cache=True)
def recovery_update(s, p, qw, qx, qy, qz, dn, de, dd, wx, wy, wz, a0, a1, a2, spin_momentum):
    """Angular acceleration command (rad/s², body FRD) of the recovery law: Recovery.update.

    Parameters
    ----------
    s : ndarray, shape (8,)
        State, updated.
    p : ndarray, shape (28 + 5 n,)
        :func:`params`.
    qw, qx, qy, qz : float
        Unit quaternion, body FRD to NED.
    dn, de, dd : float
        Desired direction of body +z, NED (any length > 0).
    wx, wy, wz : float
        Body rates, rad/s.
    a0, a1, a2 : float
        The attitude controller's model of the rotors' angular acceleration, rad/s².
    spin_momentum : float
        H_z, angular momentum about body z of body and rotors, N m s.

    Returns
    -------
    tuple of 3 float
        rad/s², body FRD.
    """
    dt, lag, i0, i1 = p[3], p[4], p[5], p[6]
    share, sin_split, max_rate, bandwidth, yaw_authority = p[13], p[14], p[15], p[16], p[17]
    k1r, k2r, k1p, k2p, k1y, k2y = p[18], p[19], p[20], p[21], p[22], p[23]
    has_axis, kx, ky, yaw_rate = s[4], s[5], s[6], s[7]
    angle, d0, d1, d2 = thrust_axis_error(qw, qx, qy, qz, dn, de, dd)
    k0, k1 = _axis(has_axis, kx, ky, d0, d1, d2, wx, wy, wz, dt)
    closing = wx * k0 + wy * k1
    n = int(p[27])
    budget = share * _authority(p[P0:P0 + ROW_COLUMNS * n].reshape((n, ROW_COLUMNS)),
                                p[24], p[25], p[26], k0, k1, 0.0)
    inertia_k = i0 * _pow(k0, 2.0) + i1 * _pow(k1, 2.0)
    spin = abs(spin_momentum) / inertia_k  # rad/s² of precession per rad/s of tilt rate
    top = min(max_rate, budget * sin_split / max(spin, 1e-9))
    precession = spin * min(max(closing, 0.0), top)
    brake = math.sqrt(max(_pow(budget, 2.0) - _pow(precession, 2.0), 0.0))
    ahead = max(angle - max(closing, 0.0) * dt, 0.0)
    turning = max(a0 * k0 + a1 * k1 + brake, 0.0) * lag
    root = math.sqrt(2.0 * brake * ahead)
    curve = root - turning
    linear = bandwidth * angle
    speed = max(min(top, curve, linear), 0.0)
    r = wz
    slowing = _slope(speed, top, linear, root, brake, closing, bandwidth)
    ref0, ref1 = slowing * k0 + r * speed * k1, slowing * k1 - r * speed * k0
    step = min(abs(yaw_rate), yaw_authority * dt)
    yaw_accel = -math.copysign(step, yaw_rate) / dt
    yaw_rate += yaw_accel * dt
    s[4], s[5], s[6], s[7] = 1.0, k0, k1, yaw_rate
    out0 = ref0 - k1r * (a0 - ref0) - k2r * (wx - speed * k0)
    out1 = ref1 - k1p * (a1 - ref1) - k2p * (wy - speed * k1)
    out2 = yaw_accel - k1y * (a2 - yaw_accel) - k2y * (wz - yaw_rate)
    return out0, out1, out2
