"""The estimator compiled: :class:`companion.estimator.Estimator` on flat float64 arrays.

The batched campaign loop advances N vehicles in one compiled loop; this is their estimator, the
same velocity-aided complementary filter as the Python class (delayed-fix history and replay, the
output blend: see :mod:`companion.estimator`), operation for operation in the Python's order, so
that its floats are the Python's, bit for bit (numba compiles without fast-math; ``x ** 2`` is the
C library's ``pow`` and ``math.remainder`` its ``remainder``, both from
:mod:`eigenquad_core.compiled`; the quaternion algebra is :mod:`eigenquad_core.quaternion`
compiled).  The Python class stays the reference (the MAVLink companion runs it).

A vehicle's estimator is two arrays:

``p`` (:data:`PARAM_COLUMNS`,), its constants (:func:`params`)
    gravity (m/s²), the gains' position, velocity, tilt, heading, bias, accel-bias and output
    time constants (s), position_delay (s), HISTORY_MARGIN (s), then three derived from them
    exactly as the Python computes them: 1 / bias_time (1/s), velocity_time x accel_bias_time
    (s²) and the history span 2 (position_delay + HISTORY_MARGIN) (s).
``s`` (:data:`HISTORY` + capacity x :data:`ENTRY`,), its state (:func:`state`)
    The filter state, what ``Estimator._save`` holds, :data:`FILTER` values from 0:
    attitude w, x, y, z (:data:`Q`, body FRD to NED); position (:data:`P`, m, NED); velocity
    (:data:`V`, m/s, NED); gyro bias (:data:`BIAS`, rad/s, body); accelerometer bias
    (:data:`ACCEL_BIAS`, m/s², body); bias-corrected rates (:data:`RATES`, rad/s); last specific
    force (:data:`F_NED`, m/s², NED); time (:data:`TIME`, s); last IMU time
    (:data:`LAST_IMU_TIME`, s, NaN for None); last fix's measurement time
    (:data:`LAST_POSITION_TIME`, s, NaN for None); the aiding rotation rate
    (:data:`CORRECTION`, rad/s, NED); the position and velocity correction rates
    (:data:`P_RATE`, m/s; :data:`V_RATE`, m/s²).
    Then: the output offsets (:data:`OUT_P`, m; :data:`OUT_V`, m/s, NED); blending
    (:data:`BLENDING`, 1.0 or 0.0); started (:data:`STARTED`, 1.0 or 0.0); the declination
    (:data:`FIELD_HEADING`, rad); IMU samples replayed (:data:`REPLAYED`); the history ring's
    oldest entry (:data:`HEAD`), its length (:data:`COUNT`), its capacity (:data:`CAPACITY`,
    entries) and the entries dropped because it was full (:data:`DROPPED`: 0 when the capacity
    holds what the Python keeps, see :func:`history_capacity`).
    From :data:`HISTORY`, the ring of ``capacity`` entries of :data:`ENTRY` values each: the IMU
    time (s), the sample's gyro (rad/s), accel (m/s²) and mag (gauss), body FRD, and the filter
    state after it (:data:`FILTER` values, the layout above).

The IMU sample is an array (10,) as :data:`sitl_plant.kernel.IMU_COLUMNS` (gyro 3, accel 3,
mag 3, pressure altitude; the estimator does not read the altitude); a fix is an array (6,),
position (m) and velocity (m/s), NED.  Nothing is allocated per call.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion.estimator import HISTORY_MARGIN, Estimator
from eigenquad_core import quaternion as quat
from eigenquad_core.compiled import pow as _pow
from eigenquad_core.compiled import remainder as _remainder

# -- the params vector --------------------------------------------------------------------------
GRAVITY, POSITION_TIME, VELOCITY_TIME, TILT_TIME, HEADING_TIME = 0, 1, 2, 3, 4
BIAS_TIME, ACCEL_BIAS_TIME, OUTPUT_TIME, POSITION_DELAY, MARGIN = 5, 6, 7, 8, 9
INV_BIAS_TIME, VELOCITY_ACCEL_BIAS_TIME, HISTORY_SPAN = 10, 11, 12
PARAM_COLUMNS = 13

# -- the state vector ---------------------------------------------------------------------------
Q, P, V, BIAS, ACCEL_BIAS, RATES, F_NED = 0, 4, 7, 10, 13, 16, 19
TIME, LAST_IMU_TIME, LAST_POSITION_TIME = 22, 23, 24
CORRECTION, P_RATE, V_RATE = 25, 28, 31
FILTER = 34  # values of the filter state (Estimator._save), from 0
OUT_P, OUT_V, BLENDING, STARTED, FIELD_HEADING, REPLAYED = 34, 37, 40, 41, 42, 43
HEAD, COUNT, CAPACITY, DROPPED = 44, 45, 46, 47
HISTORY = 48  # the first history entry
# A history entry: the IMU time, gyro, accel, mag (offsets in the entry), then the filter state.
ENTRY_TIME, ENTRY_IMU, ENTRY_STATE = 0, 1, 10
ENTRY = ENTRY_STATE + FILTER

OUTPUT_COLUMNS = 13  # attitude w, x, y, z; rates p, q, r; position N, E, D; velocity N, E, D
PRUNE_AFTER = 64  # entries the Python keeps before it prunes its history (Estimator.predict)
SPARE_ENTRIES = 8  # history entries beyond what the Python keeps at the nominal IMU rate

# The quaternion algebra stays in its one home: the Python functions, compiled where compiled code
# calls them (registered in eigenquad_core.compiled).
_rotate, _rotate_inverse, _normalize = quat.rotate, quat.rotate_inverse, quat.normalize
_mul = quat.mul
_from_rotation_vector, _from_yaw = quat.from_rotation_vector, quat.from_yaw
_from_two_vectors = quat.from_two_vectors


# -- building the arrays from the Python class --------------------------------------------------


def params(estimator: Estimator) -> np.ndarray:
    """The constants of a constructed estimator, as the kernel reads them.

    Parameters
    ----------
    estimator : Estimator
        Its gravity, gains and position delay are taken.

    Returns
    -------
    ndarray, shape (PARAM_COLUMNS,)
        The params vector (module docstring).
    """
    g, d = estimator.gains, estimator.position_delay
    p = np.empty(PARAM_COLUMNS)
    p[GRAVITY], p[POSITION_TIME], p[VELOCITY_TIME] = (estimator.gravity, g.position_time,
                                                      g.velocity_time)
    p[TILT_TIME], p[HEADING_TIME], p[BIAS_TIME] = g.tilt_time, g.heading_time, g.bias_time
    p[ACCEL_BIAS_TIME], p[OUTPUT_TIME] = g.accel_bias_time, g.output_time
    p[POSITION_DELAY], p[MARGIN] = d, HISTORY_MARGIN
    # The Python computes these each time; the same operations give the same floats.
    p[INV_BIAS_TIME] = 1.0 / g.bias_time
    p[VELOCITY_ACCEL_BIAS_TIME] = g.velocity_time * g.accel_bias_time
    p[HISTORY_SPAN] = 2.0 * (d + HISTORY_MARGIN)
    return p


def history_capacity(position_delay: float, imu_rate: float) -> int:
    """History entries that hold what the Python estimator keeps, at a steady IMU rate.

    The Python prunes its history only once, just after an append, it holds more than 64 entries
    and the oldest is more than the span ``2 (position_delay + HISTORY_MARGIN)`` old; so at the
    append it holds at most ``max(65, span x rate + 2)`` (the span's samples with both ends,
    and one for the rounding of sample times).  This allows that and :data:`SPARE_ENTRIES` more,
    for sample times a little denser than the nominal rate.  An entry is :data:`ENTRY` floats
    (352 bytes): at 0.2 s and 1 kHz, 510 entries, 180 kB a vehicle.

    Parameters
    ----------
    position_delay : float
        s, the estimator's assumed fix delay; 0 keeps no history.
    imu_rate : float
        Hz, IMU samples per second.

    Returns
    -------
    int
        Entries for :func:`state`'s ``capacity`` (0 without a delay).
    """
    if not position_delay > 0.0:
        return 0
    span = 2.0 * (position_delay + HISTORY_MARGIN)
    return max(PRUNE_AFTER + 1, math.ceil(span * imu_rate) + 2) + SPARE_ENTRIES


def _filter_values(saved: tuple) -> list[float]:
    """The FILTER values of one ``Estimator._save()`` tuple, None as NaN."""
    (q, p, v, bias, accel_bias, rates, f_ned, time, last_imu, last_fix, correction, p_rate,
     v_rate) = saved
    nan = math.nan
    return [*q, *p, *v, *bias, *accel_bias, *rates, *f_ned, time,
            nan if last_imu is None else last_imu, nan if last_fix is None else last_fix,
            *correction, *p_rate, *v_rate]


def state(estimator: Estimator, capacity: int) -> np.ndarray:
    """A state vector holding the Python estimator's present state, history included.

    Parameters
    ----------
    estimator : Estimator
        Copied, not changed.
    capacity : int
        History entries to make room for (:func:`history_capacity`; 0 without a delay).

    Returns
    -------
    ndarray, shape (HISTORY + capacity * ENTRY,)
        The state vector (module docstring).

    Raises
    ------
    ValueError
        When the estimator's history holds more than ``capacity`` entries.
    """
    history = estimator._history
    if len(history) > capacity:
        raise ValueError(f"the estimator holds {len(history)} history entries, more than the "
                         f"capacity of {capacity}")
    s = np.zeros(HISTORY + capacity * ENTRY)
    s[:FILTER] = _filter_values(estimator._save())
    s[OUT_P:OUT_P + 3], s[OUT_V:OUT_V + 3] = estimator._out_p, estimator._out_v
    s[BLENDING], s[STARTED] = float(estimator._blending), float(estimator.started)
    s[FIELD_HEADING], s[REPLAYED] = estimator.field_heading, estimator.replayed
    s[HEAD], s[COUNT], s[CAPACITY], s[DROPPED] = 0.0, len(history), capacity, 0.0
    for k, (t, imu, saved) in enumerate(history):
        e = HISTORY + k * ENTRY
        s[e + ENTRY_TIME] = t
        s[e + ENTRY_IMU:e + ENTRY_STATE] = (*imu.gyro, *imu.accel, *imu.mag)
        s[e + ENTRY_STATE:e + ENTRY] = _filter_values(saved)
    return s


def history(s: np.ndarray) -> np.ndarray:
    """The history entries of a state vector, oldest first (a copy, for tests and logs).

    Parameters
    ----------
    s : ndarray, shape (HISTORY + capacity * ENTRY,)
        State vector.

    Returns
    -------
    ndarray, shape (count, ENTRY)
        One row per entry: IMU time, gyro, accel, mag, filter state (module docstring).
    """
    head, count, capacity = int(s[HEAD]), int(s[COUNT]), int(s[CAPACITY])
    ring = s[HISTORY:HISTORY + capacity * ENTRY].reshape(capacity, ENTRY)
    return ring[(head + np.arange(count)) % max(capacity, 1)].copy()


# -- starting -----------------------------------------------------------------------------------


@numba.njit(cache=True)
def _forget(s):
    """A new start: no history, no output offset (Estimator._forget)."""
    s[HEAD] = s[COUNT] = 0.0
    for i in range(3):
        s[OUT_P + i] = 0.0
        s[OUT_V + i] = 0.0
    s[BLENDING] = 0.0


@numba.njit(cache=True)
def start_at(s, p, time, qw, qx, qy, qz, pn, pe, pd, vn, ve, vd):
    """Start from a known state, a vehicle already in flight (:meth:`Estimator.start_at`).

    Parameters
    ----------
    s : ndarray, shape (HISTORY + capacity * ENTRY,)
        State vector, changed in place.
    p : ndarray, shape (PARAM_COLUMNS,)
        Params vector.
    time : float
        s, the time of the state.
    qw, qx, qy, qz : float
        Attitude, body FRD to NED (normalized here).
    pn, pe, pd : float
        Position, m, NED.
    vn, ve, vd : float
        Velocity, m/s, NED.
    """
    q = _normalize((qw, qx, qy, qz))
    for i in range(4):
        s[Q + i] = q[i]
    s[P], s[P + 1], s[P + 2] = pn, pe, pd
    s[V], s[V + 1], s[V + 2] = vn, ve, vd
    s[TIME] = s[LAST_IMU_TIME] = time
    s[STARTED] = 1.0
    _forget(s)


@numba.njit(cache=True)
def start_at_rest(s, p, imu_time, imu, pn, pe, pd):
    """Start at rest: tilt from the accelerometer, heading from the magnetometer
    (:meth:`Estimator.start_at_rest`).

    Parameters
    ----------
    s : ndarray, shape (HISTORY + capacity * ENTRY,)
        State vector, changed in place.
    p : ndarray, shape (PARAM_COLUMNS,)
        Params vector.
    imu_time : float
        s, the time of the sample.
    imu : ndarray, shape (10,)
        IMU sample: gyro (rad/s), accel (m/s²), mag (gauss), body FRD, pressure altitude (m).
    pn, pe, pd : float
        Position, m, NED.
    """
    down_body = (-imu[3], -imu[4], -imu[5])  # gravity direction, body
    tilt = _from_two_vectors(down_body, (0.0, 0.0, 1.0))  # body -> level frame
    m = _rotate(tilt, (imu[6], imu[7], imu[8]))
    heading = math.atan2(m[1], m[0]) - s[FIELD_HEADING]
    q = _normalize(_mul(_from_yaw(-heading), tilt))
    for i in range(4):
        s[Q + i] = q[i]
    s[P], s[P + 1], s[P + 2] = pn, pe, pd
    s[V] = s[V + 1] = s[V + 2] = 0.0
    s[TIME] = s[LAST_IMU_TIME] = imu_time
    s[STARTED] = 1.0
    _forget(s)


@numba.njit(cache=True)
def set_declination(s, declination):
    """Refer the magnetometer's heading to true north from now on.

    Parameters
    ----------
    s : ndarray, shape (HISTORY + capacity * ENTRY,)
        State vector, changed in place.
    declination : float
        rad, east positive (:meth:`Estimator.set_declination`).
    """
    s[FIELD_HEADING] = declination


@numba.njit(cache=True)
def started(s):
    """Whether the estimator has started (from a known state or at rest).

    Parameters
    ----------
    s : ndarray, shape (HISTORY + capacity * ENTRY,)
        State vector.

    Returns
    -------
    bool
        Started.
    """
    return s[STARTED] != 0.0


# -- prediction ---------------------------------------------------------------------------------


@numba.njit(cache=True)
def _correct(s, p, dx, dy, dz):
    """Rotate the estimate by a small NED rotation vector and feed the bias integrator
    (Estimator._correct)."""
    delta = (dx, dy, dz)
    q = _normalize(_mul(_from_rotation_vector(delta), (s[Q], s[Q + 1], s[Q + 2], s[Q + 3])))
    for i in range(4):
        s[Q + i] = q[i]
    body = _rotate_inverse(q, delta)
    k = p[INV_BIAS_TIME]
    for i in range(3):
        s[BIAS + i] -= k * body[i]


@numba.njit(cache=True)
def _propagate(s, p, t, src, k):
    """One IMU step (Estimator._propagate) with the sample at ``src[k:k + 9]`` (gyro, accel,
    mag) taken at time ``t`` (s)."""
    last = s[LAST_IMU_TIME]
    dt = t - last if not math.isnan(last) else 0.0
    s[LAST_IMU_TIME] = t
    s[TIME] = t
    w0, w1, w2 = src[k] - s[BIAS], src[k + 1] - s[BIAS + 1], src[k + 2] - s[BIAS + 2]
    s[RATES], s[RATES + 1], s[RATES + 2] = w0, w1, w2
    if not 0.0 < dt < 0.1:
        return  # first sample or a gap: nothing to integrate over
    q = _normalize(_mul((s[Q], s[Q + 1], s[Q + 2], s[Q + 3]),
                        _from_rotation_vector((w0 * dt, w1 * dt, w2 * dt))))
    for i in range(4):
        s[Q + i] = q[i]
    f = _rotate(q, (src[k + 3] - s[ACCEL_BIAS], src[k + 4] - s[ACCEL_BIAS + 1],
                    src[k + 5] - s[ACCEL_BIAS + 2]))
    s[F_NED], s[F_NED + 1], s[F_NED + 2] = f
    a = (f[0], f[1], f[2] + p[GRAVITY])
    for i in range(3):
        s[P + i] += (s[V + i] + 0.5 * a[i] * dt + s[P_RATE + i]) * dt
        s[V + i] += (a[i] + s[V_RATE + i]) * dt
    # Aiding (tilt, as a rate) and heading corrections, applied as one small rotation.
    m = _rotate(q, (src[k + 6], src[k + 7], src[k + 8]))
    heading = _remainder(math.atan2(m[1], m[0]) - s[FIELD_HEADING], 2.0 * math.pi)
    _correct(s, p, s[CORRECTION] * dt, s[CORRECTION + 1] * dt,
             s[CORRECTION + 2] * dt - heading * dt / p[HEADING_TIME])


@numba.njit(cache=True)
def _blend(s, p, dt):
    """Let the output offsets decay with time constant output_time (Estimator._blend)."""
    if not 0.0 < dt < 0.1:
        return
    k = math.exp(-dt / p[OUTPUT_TIME])
    for i in range(3):
        s[OUT_P + i] *= k
        s[OUT_V + i] *= k


@numba.njit(cache=True)
def _entry(s, j):
    """Index in ``s`` of the history entry ``j`` (0 <= j < capacity) places after the oldest."""
    k = int(s[HEAD]) + j
    capacity = int(s[CAPACITY])
    if k >= capacity:  # no modulo: this is on every IMU step
        k -= capacity
    return HISTORY + k * ENTRY


@numba.njit(cache=True)
def _bisect_right(s, x):
    """How many history entries have a time at or before ``x`` (s): Python's
    ``bisect_right(h, x, key=_entry_time)``, the same probes."""
    lo, hi = 0, int(s[COUNT])
    while lo < hi:
        mid = (lo + hi) // 2
        if x < s[_entry(s, mid) + ENTRY_TIME]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@numba.njit(cache=True)
def _save(s, e):
    """Copy the filter state into the entry at ``e``."""
    for i in range(FILTER):
        s[e + ENTRY_STATE + i] = s[i]


@numba.njit(cache=True)
def _remember(s, p, imu_time, imu):
    """Append the sample and the state after it to the history, and prune it as the Python
    does; a full ring drops its oldest entry and counts it in DROPPED."""
    capacity = int(s[CAPACITY])
    if capacity == 0:
        s[DROPPED] += 1.0
        return
    if int(s[COUNT]) == capacity:
        s[HEAD] = (int(s[HEAD]) + 1) % capacity
        s[COUNT] -= 1.0
        s[DROPPED] += 1.0
    e = _entry(s, int(s[COUNT]))
    s[e + ENTRY_TIME] = imu_time
    for i in range(9):
        s[e + ENTRY_IMU + i] = imu[i]
    _save(s, e)
    s[COUNT] += 1.0
    if s[COUNT] > PRUNE_AFTER and s[_entry(s, 0) + ENTRY_TIME] < imu_time - p[HISTORY_SPAN]:
        oldest = imu_time - p[POSITION_DELAY] - p[MARGIN]
        gone = _bisect_right(s, oldest)
        s[HEAD] = (int(s[HEAD]) + gone) % capacity
        s[COUNT] -= gone


@numba.njit(cache=True)
def predict(s, p, imu_time, imu):
    """Propagate with one IMU sample (:meth:`Estimator.predict`).

    Parameters
    ----------
    s : ndarray, shape (HISTORY + capacity * ENTRY,)
        State vector, changed in place.
    p : ndarray, shape (PARAM_COLUMNS,)
        Params vector.
    imu_time : float
        s, the time of the sample.
    imu : ndarray, shape (10,)
        IMU sample: gyro (rad/s), accel (m/s²), mag (gauss), body FRD, pressure altitude (m).
    """
    last = s[LAST_IMU_TIME]
    _propagate(s, p, imu_time, imu, 0)
    if s[BLENDING] != 0.0 and not math.isnan(last):
        _blend(s, p, imu_time - last)
    if p[POSITION_DELAY] > 0.0:
        _remember(s, p, imu_time, imu)


# -- corrections --------------------------------------------------------------------------------


@numba.njit(cache=True)
def _fuse(s, p, fix, time):
    """The correction of one fix measured at ``time`` (s), against the present state
    (Estimator._fuse)."""
    last = s[LAST_POSITION_TIME]
    dt = time - last if not math.isnan(last) else 0.0
    s[LAST_POSITION_TIME] = time
    np0, np1, np2 = fix[0] - s[P], fix[1] - s[P + 1], fix[2] - s[P + 2]
    nv = (fix[3] - s[V], fix[4] - s[V + 1], fix[5] - s[V + 2])
    if not 0.0 < dt < 0.5:
        return
    kp, kv = 1.0 / max(dt, p[POSITION_TIME]), 1.0 / max(dt, p[VELOCITY_TIME])
    s[P_RATE], s[P_RATE + 1], s[P_RATE + 2] = kp * np0, kp * np1, kp * np2
    s[V_RATE], s[V_RATE + 1], s[V_RATE + 2] = kv * nv[0], kv * nv[1], kv * nv[2]
    kb = dt / p[VELOCITY_ACCEL_BIAS_TIME]
    body = _rotate_inverse((s[Q], s[Q + 1], s[Q + 2], s[Q + 3]), nv)
    for i in range(3):
        s[ACCEL_BIAS + i] -= kb * body[i]
    f0, f1, f2 = s[F_NED], s[F_NED + 1], s[F_NED + 2]
    ff = _pow(f0, 2.0) + _pow(f1, 2.0) + _pow(f2, 2.0)
    if ff < 1.0:
        return  # near free fall the velocity says nothing about tilt
    k = 1.0 / (ff * p[VELOCITY_TIME] * p[TILT_TIME])
    s[CORRECTION] = (f1 * nv[2] - f2 * nv[1]) * k
    s[CORRECTION + 1] = (f2 * nv[0] - f0 * nv[2]) * k
    s[CORRECTION + 2] = (f0 * nv[1] - f1 * nv[0]) * k


@numba.njit(cache=True)
def correct_position(s, p, fix_time, fix):
    """Correct with one position fix (:meth:`Estimator.correct_position`): fused against the
    state of its measurement time (``fix_time`` minus the delay), the history replayed to now.

    Parameters
    ----------
    s : ndarray, shape (HISTORY + capacity * ENTRY,)
        State vector, changed in place.
    p : ndarray, shape (PARAM_COLUMNS,)
        Params vector.
    fix_time : float
        s, when the fix arrived (``sample.time`` of the Python).
    fix : ndarray, shape (6,)
        Position (m) and velocity (m/s), NED.
    """
    measured = fix_time - p[POSITION_DELAY]
    n = int(s[COUNT])
    if p[POSITION_DELAY] <= 0.0 or n == 0 or measured >= s[_entry(s, n - 1) + ENTRY_TIME]:
        _fuse(s, p, fix, measured)
        return
    i = max(0, _bisect_right(s, measured) - 1)  # last state at or before it
    pb0, pb1, pb2 = s[P], s[P + 1], s[P + 2]
    vb0, vb1, vb2 = s[V], s[V + 1], s[V + 2]
    e = _entry(s, i)
    for k in range(FILTER):
        s[k] = s[e + ENTRY_STATE + k]
    _fuse(s, p, fix, measured)
    for j in range(i + 1, n):
        e = _entry(s, j)
        _propagate(s, p, s[e + ENTRY_TIME], s, e + ENTRY_IMU)
        _save(s, e)
    s[REPLAYED] += n - i - 1
    # The replay moves the present state by a step; the output keeps where it was and follows.
    s[OUT_P] += pb0 - s[P]
    s[OUT_P + 1] += pb1 - s[P + 1]
    s[OUT_P + 2] += pb2 - s[P + 2]
    s[OUT_V] += vb0 - s[V]
    s[OUT_V + 1] += vb1 - s[V + 1]
    s[OUT_V + 2] += vb2 - s[V + 2]
    s[BLENDING] = 1.0


# -- output -------------------------------------------------------------------------------------


@numba.njit(cache=True)
def output(s, out):
    """The estimate the controller reads (:meth:`Estimator.estimate`), into ``out``.

    Parameters
    ----------
    s : ndarray, shape (HISTORY + capacity * ENTRY,)
        State vector.
    out : ndarray, shape (OUTPUT_COLUMNS,)
        Receives attitude w, x, y, z; rates (rad/s, body); position (m, NED); velocity (m/s,
        NED), the filter state plus the fading offset of replayed corrections.
    """
    for i in range(4):
        out[i] = s[Q + i]
    for i in range(3):
        out[4 + i] = s[RATES + i]
    if s[BLENDING] != 0.0:
        for i in range(3):
            out[7 + i] = s[P + i] + s[OUT_P + i]
            out[10 + i] = s[V + i] + s[OUT_V + i]
    else:
        for i in range(3):
            out[7 + i] = s[P + i]
            out[10 + i] = s[V + i]
