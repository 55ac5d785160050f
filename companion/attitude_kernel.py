"""The attitude controller compiled: :class:`companion.attitude.AttitudeController` on flat arrays.

The batched campaign loop advances N vehicles in one compiled loop, so the controller's tick must be
callable from numba-compiled code.  This module is that tick, operation for operation the Python
class (numba compiles without fast-math: no re-association, no fused multiply-add), so that its
outputs and its state are bit-for-bit the class's: one seed gives one flight in the single-flight
and in the batched path.  The Python class stays the reference (the MAVLink companion flies it);
``tests/test_attitude_kernel.py`` drives both with the same inputs and compares every float.

What is compiled rather than copied: the quaternion algebra (:mod:`eigenquad_core.quaternion`),
the eigenaxis errors (:func:`companion.eigenaxis.shortest_error`,
:func:`companion.eigenaxis.signed_error`, the step of :class:`companion.eigenaxis.EigenaxisError`
with its sign passed in and out), the Euler baseline's error
(:func:`companion.attitude.euler_error`) and the rotors' authority
(:func:`companion.authority.authority`) are the Python functions themselves, compiled.  The
methods of the class (``_generate``, ``_share``, ``available``, ``_feed_forward``,
``_advance_reference``, ``update``, ``reset``, ``achieved``) are ported: they read an object's
attributes, and their ``x ** 2`` must be the C library's ``pow`` here
(:func:`eigenquad_core.compiled.pow`; compiled, ``x ** 2`` would become ``x * x``, an ulp away
about once in a thousand).

Two flat float64 arrays, so that a batch holds them as rows of (N, size) arrays:

``p`` (:data:`PARAM_SIZE` + 5 n,), the constants, from :func:`params`
    ``GAINS`` (12: k1..k4 of roll, pitch, yaw), ``DT`` (s), the
    :class:`~companion.attitude.SlewLimits` ``MAX_RATE`` (rad/s), ``ACCEL_FRACTION``,
    ``BANDWIDTH`` (rad/s), ``RATE_TIME`` (s), ``INTEGRAL_LIMIT`` (rad s), ``INTEGRAL_WINDOW``
    (rad); ``EULER`` (1.0 for the Euler baseline, 0.0 for the eigenaxis error), ``INERTIA`` (3,
    kg m², the gyroscopic load), ``LAG_MARGIN`` (m of :mod:`companion.attitude`), ``FLOOR``
    (rad/s², half the least authority), ``GYRO_BOUND`` (1), ``LAG_STEP`` (3: 1 − e^(−dt/τ)),
    ``DIRECT_STEP`` (3: the ρ lag's step), ``TAU`` (s), ``AXIS_MODEL`` (9: per axis lag step, its
    mean share over a tick, ρ), ``W_SWITCH`` (w of the eigenaxis error at 180° plus the hysteresis
    band), ``RATE_GAIN`` (1/s: ``1/max(rate_time, dt)``), ``WINDOW_SQ`` (rad²:
    ``integral_window**2``), ``AUTH_INERTIA`` (3, kg m², the inertia the authority is computed
    with), ``N_ROTORS`` (n), then ``ROWS`` (5 n: the (n, 5) table of
    :func:`companion.authority.authority_rows`, row by row).
``s`` (:data:`STATE_SIZE`,), the state, from :func:`state`, changed by :func:`reset`,
    :func:`update` and :func:`achieved`
    ``REF`` (4: the reference quaternion w, x, y, z), ``REF_RATE`` (3, rad/s, body),
    ``REF_ACCEL`` (3, rad/s²: α_r), ``COMMAND`` (3, rad/s²: u), ``ACCEL_STATE`` (3, rad/s²: the
    model of the rotors' angular acceleration), ``INTEGRAL`` (3, rad s), ``HAS_REF`` (1.0 once a
    reference exists; 0.0 for the class's ``reference is None``), ``RATES`` (3, rad/s: the
    vehicle's rates of the last tick, the gyroscopic load), ``REF_ACCEL_STATE`` (3, rad/s²: a_r),
    ``REF_COMMAND`` (3, rad/s²: v_r), ``SIGN`` (±1: the eigenaxis error's choice of ``±Q_e``).

Nothing here allocates: the compiled functions read and write these arrays and return tuples.
What the flight controller does to its attitude loop from outside (the heading turn of the
reference, ``reset`` keeping ``accel_state`` when the recovery hands back) is the caller's, on
these slots; :func:`turn_reference` is the first of them.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import register_jitable

from companion import attitude as _attitude
from companion import eigenaxis as _eigenaxis
from companion.authority import ROW_COLUMNS, authority
from eigenquad_core import compiled as _compiled  # noqa: F401 - math.remainder for euler_error
from eigenquad_core import quaternion as quat
from eigenquad_core.compiled import pow as _pow

_authority = numba.njit(cache=True)(authority)  # the controller's own function, compiled

# The Python functions themselves, compiled wherever compiled code calls them (register_jitable
# makes the original function callable from numba; its callees are registered first).
for _f in (_eigenaxis.shortest_error, _eigenaxis.signed_error, _attitude.euler_difference,
           _attitude.euler_error):  # the quaternion functions: eigenquad_core.compiled
    register_jitable(_f)
_shortest_error = _eigenaxis.shortest_error
_signed_error = _eigenaxis.signed_error
_euler_error = _attitude.euler_error
_normalize, _mul, _from_rotation_vector = quat.normalize, quat.mul, quat.from_rotation_vector
_from_yaw = quat.from_yaw

# Slots of p.
GAINS = 0
DT = 12
MAX_RATE = 13
ACCEL_FRACTION = 14
BANDWIDTH = 15
RATE_TIME = 16
INTEGRAL_LIMIT = 17
INTEGRAL_WINDOW = 18
EULER = 19
INERTIA = 20
LAG_MARGIN = 23
FLOOR = 24
GYRO_BOUND = 25
LAG_STEP = 26
DIRECT_STEP = 29
TAU = 32
AXIS_MODEL = 33  # 9 values: per axis (lag step, mean share, ρ)
W_SWITCH = 42
RATE_GAIN = 43
WINDOW_SQ = 44
AUTH_INERTIA = 45
N_ROTORS = 48
ROWS = 49
PARAM_SIZE = ROWS  # p has PARAM_SIZE + ROW_COLUMNS * n entries

# Slots of s.
REF = 0
REF_RATE = 4
REF_ACCEL = 7
COMMAND = 10
ACCEL_STATE = 13
INTEGRAL = 16
HAS_REF = 19
RATES = 20
REF_ACCEL_STATE = 23
REF_COMMAND = 26
SIGN = 29
STATE_SIZE = 30


def params(fc) -> np.ndarray:
    """The constants of a flight controller's attitude loop, as :func:`update` reads them.

    Parameters
    ----------
    fc : companion.controller.FlightController
        A constructed controller: its ``attitude`` (gains, period, limits, kind, inertia, lag
        margin and the derived constants) and its ``authority_rows``.

    Returns
    -------
    numpy.ndarray
        Shape (:data:`PARAM_SIZE` + 5 n,), float64, n the number of rotors (module docstring).
    """
    ac = fc.attitude
    lim = ac.limits
    rows = np.asarray(fc.authority_rows, dtype=float)
    n = rows.shape[0]
    p = np.zeros(PARAM_SIZE + ROW_COLUMNS * n)
    for i, g in enumerate(ac.gains):
        p[GAINS + 4 * i:GAINS + 4 * i + 4] = g.gains
    p[DT] = ac.dt
    p[MAX_RATE], p[ACCEL_FRACTION], p[BANDWIDTH] = lim.max_rate, lim.accel_fraction, lim.bandwidth
    p[RATE_TIME], p[INTEGRAL_LIMIT] = lim.rate_time, lim.integral_limit
    p[INTEGRAL_WINDOW] = lim.integral_window
    p[EULER] = 1.0 if ac.euler else 0.0
    p[INERTIA:INERTIA + 3] = ac.inertia
    p[LAG_MARGIN], p[FLOOR], p[GYRO_BOUND] = ac.lag_margin, ac._floor, ac._gyro_bound
    p[LAG_STEP:LAG_STEP + 3] = ac._lag_step
    p[DIRECT_STEP:DIRECT_STEP + 3] = ac._direct_step
    p[TAU] = ac._tau
    p[AXIS_MODEL:AXIS_MODEL + 9] = [v for axis in ac._axis_model for v in axis]
    slew = ac._slew_error
    p[W_SWITCH] = slew._w_switch if isinstance(slew, _eigenaxis.EigenaxisError) else 0.0
    # Derived once here as the Python derives them every tick (same operations, same floats).
    p[RATE_GAIN] = 1.0 / max(lim.rate_time, ac.dt)
    p[WINDOW_SQ] = lim.integral_window**2
    p[AUTH_INERTIA:AUTH_INERTIA + 3] = fc.inertia
    p[N_ROTORS] = n
    p[ROWS:] = rows.ravel()
    return p


def state(ac) -> np.ndarray:
    """The state of a Python attitude controller as :func:`update` reads it.

    Parameters
    ----------
    ac : companion.attitude.AttitudeController
        The controller (a ``reference`` of None becomes ``HAS_REF`` 0.0).

    Returns
    -------
    numpy.ndarray
        Shape (:data:`STATE_SIZE`,), float64 (module docstring).
    """
    s = np.zeros(STATE_SIZE)
    if ac.reference is not None:
        s[REF:REF + 4] = ac.reference
        s[HAS_REF] = 1.0
    s[REF_RATE:REF_RATE + 3] = ac.reference_rate
    s[REF_ACCEL:REF_ACCEL + 3] = ac.reference_accel
    s[COMMAND:COMMAND + 3] = ac.command
    s[ACCEL_STATE:ACCEL_STATE + 3] = ac.accel_state
    s[INTEGRAL:INTEGRAL + 3] = ac.integral
    s[RATES:RATES + 3] = ac._rates
    s[REF_ACCEL_STATE:REF_ACCEL_STATE + 3] = ac._ref_accel_state
    s[REF_COMMAND:REF_COMMAND + 3] = ac._ref_command
    slew = ac._slew_error
    s[SIGN] = slew.sign if isinstance(slew, _eigenaxis.EigenaxisError) else 1.0
    return s


@numba.njit(cache=True)
def _rows(p):
    """The (n, 5) authority table stored in ``p``, as a view (made once a tick: a view costs more
    than the authority's loop)."""
    n = int(p[N_ROTORS])
    return p[ROWS:ROWS + ROW_COLUMNS * n].reshape((n, ROW_COLUMNS))


@numba.njit(cache=True)
def _authority_in(p, rows, x, y, z):
    """:func:`companion.authority.authority` about (x, y, z) with the table ``rows`` of ``p``."""
    return _authority(rows, p[AUTH_INERTIA], p[AUTH_INERTIA + 1], p[AUTH_INERTIA + 2], x, y, z)


@numba.njit(cache=True)
def authority_of(p, x, y, z):
    """Largest angular acceleration (rad/s²) the rotors give about a unit body axis.

    :func:`companion.authority.authority` with the rows and inertia stored in ``p``
    (``FlightController.authority``).

    Parameters
    ----------
    p : ndarray, shape (PARAM_SIZE + 5 n,)
        :func:`params`.
    x, y, z : float
        The axis, body FRD, unit length.
    """
    return _authority_in(p, _rows(p), x, y, z)


@numba.njit(cache=True)
def _share(s, p, rows):
    """``1 − m − g`` at the rates in ``s``: ``AttitudeController._share``."""
    wx, wy, wz = s[RATES], s[RATES + 1], s[RATES + 2]
    if p[GYRO_BOUND] * (wx * wx + wy * wy + wz * wz) < 1e-3 * p[FLOOR]:
        return 1.0 - p[LAG_MARGIN]
    ix, iy, iz = p[INERTIA], p[INERTIA + 1], p[INERTIA + 2]
    gx = (wy * iz * wz - wz * iy * wy) / ix
    gy = (wz * ix * wx - wx * iz * wz) / iy
    gz = (wx * iy * wy - wy * ix * wx) / iz
    size = math.sqrt(gx * gx + gy * gy + gz * gz)
    load = (size / _authority_in(p, rows, gx / size, gy / size, gz / size) if size > 1e-9
            else 0.0)
    return max(1.0 - p[LAG_MARGIN] - load, 0.0)


@numba.njit(cache=True)
def available(s, p, x, y, z):
    """Angular acceleration (rad/s²) the reference may ask about a unit body axis now.

    ``AttitudeController.available``: ``f A(n) (1 − m − g)`` at the rates of the last tick.

    Parameters
    ----------
    s : ndarray, shape (STATE_SIZE,)
        State.
    p : ndarray, shape (PARAM_SIZE + 5 n,)
        :func:`params`.
    x, y, z : float
        The axis, body FRD, unit length.
    """
    rows = _rows(p)
    return p[ACCEL_FRACTION] * _authority_in(p, rows, x, y, z) * _share(s, p, rows)


@numba.njit(cache=True)
def _slew_error(s, p, target):
    """The error that shapes the rotation, reference to target (rad, body): eigenaxis with its
    sign kept in ``s[SIGN]``, or the Euler baseline's."""
    reference = (s[REF], s[REF + 1], s[REF + 2], s[REF + 3])
    if p[EULER] != 0.0:
        return _euler_error(reference, target)
    err, sign = _signed_error(reference, target, s[SIGN], p[W_SWITCH])
    s[SIGN] = sign
    return err


@numba.njit(cache=True)
def _generate(s, p, rows, target):
    """The command u (body, rad/s²) turning the reference toward target: ``_generate``."""
    err = _slew_error(s, p, target)
    angle = math.sqrt(_pow(err[0], 2.0) + _pow(err[1], 2.0) + _pow(err[2], 2.0))
    w0, w1, w2 = s[REF_RATE], s[REF_RATE + 1], s[REF_RATE + 2]
    lead = p[TAU]
    px = w0 + lead * s[REF_ACCEL]
    py = w1 + lead * s[REF_ACCEL + 1]
    pz = w2 + lead * s[REF_ACCEL + 2]
    scale = p[ACCEL_FRACTION] * _share(s, p, rows)
    floor = p[FLOOR]
    if angle > 1e-9:
        a0, a1, a2 = err[0] / angle, err[1] / angle, err[2] / angle
        rate = math.sqrt(_pow(w0, 2.0) + _pow(w1, 2.0) + _pow(w2, 2.0))
        ahead = max(angle - rate * (p[RATE_TIME] + lead), 0.0)
        speed = min(p[MAX_RATE], p[BANDWIDTH] * ahead)
        if speed * speed > 2.0 * scale * floor * ahead:
            brake = scale * _authority_in(p, rows, -a0, -a1, -a2)
            speed = min(speed, math.sqrt(2.0 * brake * ahead))
        want0, want1, want2 = a0 * speed, a1 * speed, a2 * speed
    else:
        want0 = want1 = want2 = 0.0
    k = p[RATE_GAIN]
    u0, u1, u2 = (want0 - px) * k, (want1 - py) * k, (want2 - pz) * k
    size = math.sqrt(_pow(u0, 2.0) + _pow(u1, 2.0) + _pow(u2, 2.0))
    if size > scale * floor:
        umax = scale * _authority_in(p, rows, u0 / size, u1 / size, u2 / size)
        if size > umax:
            u0, u1, u2 = u0 * umax / size, u1 * umax / size, u2 * umax / size
    return u0, u1, u2


@numba.njit(cache=True)
def _advance_reference(s, p):
    """Propagate the reference one tick on the axis model under v_r: ``_advance_reference``."""
    dt = p[DT]
    m = AXIS_MODEL
    vr0, vr1, vr2 = s[REF_COMMAND], s[REF_COMMAND + 1], s[REF_COMMAND + 2]
    ar0, ar1, ar2 = s[REF_ACCEL_STATE], s[REF_ACCEL_STATE + 1], s[REF_ACCEL_STATE + 2]
    a0 = (1.0 - p[m + 2]) * (vr0 + (ar0 - vr0) * p[m + 1]) + p[m + 2] * vr0
    a1 = (1.0 - p[m + 5]) * (vr1 + (ar1 - vr1) * p[m + 4]) + p[m + 5] * vr1
    a2 = (1.0 - p[m + 8]) * (vr2 + (ar2 - vr2) * p[m + 7]) + p[m + 8] * vr2
    s[REF_ACCEL_STATE] += (vr0 - ar0) * p[m]
    s[REF_ACCEL_STATE + 1] += (vr1 - ar1) * p[m + 3]
    s[REF_ACCEL_STATE + 2] += (vr2 - ar2) * p[m + 6]
    w0, w1, w2 = s[REF_RATE], s[REF_RATE + 1], s[REF_RATE + 2]
    reference = (s[REF], s[REF + 1], s[REF + 2], s[REF + 3])
    q = _normalize(_mul(reference, _from_rotation_vector((w0 * dt, w1 * dt, w2 * dt))))
    s[REF], s[REF + 1], s[REF + 2], s[REF + 3] = q
    s[REF_RATE], s[REF_RATE + 1], s[REF_RATE + 2] = w0 + a0 * dt, w1 + a1 * dt, w2 + a2 * dt
    s[REF_ACCEL], s[REF_ACCEL + 1], s[REF_ACCEL + 2] = a0, a1, a2


@numba.njit(cache=True)
def reset(s, p, qw, qx, qy, qz, wx, wy, wz):
    """Start the reference at the vehicle's attitude and rates: ``AttitudeController.reset``.

    The eigenaxis error's sign and the stored rates are kept, as the class keeps them.

    Parameters
    ----------
    s : ndarray, shape (STATE_SIZE,)
        State, changed in place.
    p : ndarray, shape (PARAM_SIZE + 5 n,)
        :func:`params`.
    qw, qx, qy, qz : float
        The vehicle's attitude, unit quaternion (NED from body FRD).
    wx, wy, wz : float
        The vehicle's body rates, rad/s.
    """
    s[REF], s[REF + 1], s[REF + 2], s[REF + 3] = qw, qx, qy, qz
    s[REF_RATE], s[REF_RATE + 1], s[REF_RATE + 2] = wx, wy, wz
    for i in range(3):
        s[REF_ACCEL + i] = 0.0
        s[COMMAND + i] = 0.0
        s[REF_ACCEL_STATE + i] = 0.0
        s[REF_COMMAND + i] = 0.0
        s[ACCEL_STATE + i] = 0.0
        s[INTEGRAL + i] = 0.0
    s[HAS_REF] = 1.0


@numba.njit(cache=True)
def _axis(s, p, i, small, rate, err_i):
    """One axis of the LQR's output v (rad/s²), its integrator advanced first when small."""
    g = GAINS + 4 * i
    if small:
        z = s[INTEGRAL + i] - err_i * p[DT]
        s[INTEGRAL + i] = min(max(z, -p[INTEGRAL_LIMIT]), p[INTEGRAL_LIMIT])
    return (s[REF_COMMAND + i] - p[g] * (s[ACCEL_STATE + i] - s[REF_ACCEL_STATE + i])
            - p[g + 1] * (rate - s[REF_RATE + i]) + p[g + 2] * err_i
            - p[g + 3] * s[INTEGRAL + i])


@numba.njit(cache=True)
def update(s, p, qw, qx, qy, qz, wx, wy, wz, tw, tx, ty, tz):
    """Angular acceleration command (body, rad/s²) for one tick: ``AttitudeController.update``.

    Resets first when there is no reference (``s[HAS_REF]`` 0.0).

    Parameters
    ----------
    s : ndarray, shape (STATE_SIZE,)
        State, changed in place.
    p : ndarray, shape (PARAM_SIZE + 5 n,)
        :func:`params`.
    qw, qx, qy, qz : float
        The vehicle's attitude, unit quaternion (NED from body FRD).
    wx, wy, wz : float
        The vehicle's body rates, rad/s.
    tw, tx, ty, tz : float
        The target attitude, unit quaternion.

    Returns
    -------
    tuple of 3 float
        v, rad/s², body FRD.
    """
    if s[HAS_REF] == 0.0:
        reset(s, p, qw, qx, qy, qz, wx, wy, wz)
    s[RATES], s[RATES + 1], s[RATES + 2] = wx, wy, wz
    u0, u1, u2 = _generate(s, p, _rows(p), (tw, tx, ty, tz))
    s[COMMAND], s[COMMAND + 1], s[COMMAND + 2] = u0, u1, u2
    # v_r: u after the per-axis rotor-reaction lag (_feed_forward).
    s[REF_COMMAND] += (u0 - s[REF_COMMAND]) * p[DIRECT_STEP]
    s[REF_COMMAND + 1] += (u1 - s[REF_COMMAND + 1]) * p[DIRECT_STEP + 1]
    s[REF_COMMAND + 2] += (u2 - s[REF_COMMAND + 2]) * p[DIRECT_STEP + 2]
    err = _shortest_error((qw, qx, qy, qz), (s[REF], s[REF + 1], s[REF + 2], s[REF + 3]))
    small = (_pow(err[0], 2.0) + _pow(err[1], 2.0) + _pow(err[2], 2.0)) < p[WINDOW_SQ]
    v0 = _axis(s, p, 0, small, wx, err[0])
    v1 = _axis(s, p, 1, small, wy, err[1])
    v2 = _axis(s, p, 2, small, wz, err[2])
    _advance_reference(s, p)
    return v0, v1, v2


@numba.njit(cache=True)
def achieved(s, p, a0, a1, a2):
    """Tell the actuator model what the mixer delivered: ``AttitudeController.achieved``.

    Parameters
    ----------
    s : ndarray, shape (STATE_SIZE,)
        State, changed in place.
    p : ndarray, shape (PARAM_SIZE + 5 n,)
        :func:`params`.
    a0, a1, a2 : float
        Angular acceleration delivered about body x, y, z, rad/s².
    """
    s[ACCEL_STATE] += (a0 - s[ACCEL_STATE]) * p[LAG_STEP]
    s[ACCEL_STATE + 1] += (a1 - s[ACCEL_STATE + 1]) * p[LAG_STEP + 1]
    s[ACCEL_STATE + 2] += (a2 - s[ACCEL_STATE + 2]) * p[LAG_STEP + 2]


@numba.njit(cache=True)
def turn_reference(s, turn):
    """Turn the reference about its own z axis: ``reference = reference ⊗ Q_z(turn)``.

    What :meth:`companion.controller.FlightController._thrust_first` does to the Python
    controller's reference when the heading reference moves (nothing without a reference).

    Parameters
    ----------
    s : ndarray, shape (STATE_SIZE,)
        State, changed in place.
    turn : float
        Heading change, rad.
    """
    if s[HAS_REF] == 0.0:
        return
    q = _mul((s[REF], s[REF + 1], s[REF + 2], s[REF + 3]), _from_yaw(turn))
    s[REF], s[REF + 1], s[REF + 2], s[REF + 3] = q
