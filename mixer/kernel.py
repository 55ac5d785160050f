"""The mixer compiled: allocation with saturation, its forward map, and the motor-model inverse.

The same arithmetic as :class:`mixer.allocation.Allocation` (``thrusts``, ``forward``) and
:meth:`mixer.allocation.Mixer.commands_for` (:meth:`mixer.motor.MotorModel.command_for_thrust`),
operation for operation and in the same order, so that a batched campaign's vehicles and the
single-flight controller give the same floats (``==``): the Python classes stay the reference
(the MAVLink companion flies them), these functions are their compiled twins.  The allocation's
Python already works on plain floats (the inverse's columns as tuples), so nothing here depends
on how numpy would sum a matrix product.

Everything about one mixer is one float64 array, :func:`params`, of a length that depends on the
number of rotors n only (so that the parameters of vehicles with different airframes of the same
rotor count stack into an (N, P) array).  Slots, with ``R = 2 + ROTOR_COLUMNS * j`` the start of
rotor j's row::

    p[0]          n, the number of rotors
    p[1]          m, the number of vertex pairs in use (Allocation._vertex_pairs)
    p[R + 0..3]   the inverse's row j: thrust (N) per unit collective (N), Mx, My, Mz (N m)
                  (d_j, cx_j, cy_j, cz_j of Allocation._cols)
    p[R + 4..7]   the matrix's column j: T, Mx, My, Mz per N of rotor j's thrust (1, −y, x, −s c)
    p[R + 8]      T_max,j, N
    p[R + 9]      motor law (mixer.motor's DUTY 0, SPEED 1, THRUST 2)
    p[R + 10]     kT, N/(rad/s)²
    p[R + 11]     ω_max, rad/s
    p[R + 12]     K, back-EMF per rad/s (duty law only)
    p[R + 13]     kQ, N m/(rad/s)²
    p[R + 14]     G1, N m per unit duty (duty law only)
    p[V + 3 k ..] vertex pair k: i, j (rotor indices as floats), det (N/m), V = 2 + 15 n;
                  n (n − 1) / 2 pairs are reserved, the first m in use.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from eigenquad_core.compiled import pow as _pow
from mixer.allocation import _LARGEST, Mixer

HEADER = 2
ROTOR_COLUMNS = 15
PAIR_COLUMNS = 3
DUTY, SPEED = 0.0, 1.0  # mixer.motor's DUTY and SPEED as stored in p[R + 9]


def size(n: int) -> int:
    """Length of :func:`params` for n rotors.

    Parameters
    ----------
    n : int
        Number of rotors.
    """
    return HEADER + ROTOR_COLUMNS * n + PAIR_COLUMNS * (n * (n - 1) // 2)


def params(mixer: Mixer) -> np.ndarray:
    """The compiled functions' constants of one mixer (module docstring).

    Parameters
    ----------
    mixer : Mixer
        The companion's mixer of the airframe.

    Returns
    -------
    ndarray, shape (size(n),)
        float64.
    """
    alloc = mixer.allocation
    d, cx, cy, cz = alloc._cols
    n = len(d)
    p = np.zeros(size(n))
    p[0], p[1] = n, len(alloc._vertex_pairs)
    for j, motor in enumerate(mixer.motors):
        r = HEADER + ROTOR_COLUMNS * j
        p[r:r + 4] = d[j], cx[j], cy[j], cz[j]
        p[r + 4:r + 8] = [alloc._rows[k][j] for k in range(4)]
        p[r + 8] = alloc.max_thrust[j]
        mp = motor.params
        p[r + 9:r + 15] = (motor.kind, mp.thrust_coefficient, mp.max_speed, motor.back_emf,
                           mp.drag_coefficient, motor.gain_up)
    v = HEADER + ROTOR_COLUMNS * n
    for k, (i, j, det) in enumerate(alloc._vertex_pairs):
        p[v + PAIR_COLUMNS * k:v + PAIR_COLUMNS * (k + 1)] = i, j, det
    return p


@numba.njit(cache=True)
def _sane(v):
    """A request component clipped to ±_LARGEST, non-finite as zero (allocation._sane)."""
    if -_LARGEST <= v <= _LARGEST:
        return v
    if v != v:  # NaN
        return 0.0
    return _LARGEST if v > 0.0 else -_LARGEST


@numba.njit(cache=True)
def thrusts(p, thrust, mx, my, mz, out):
    """Rotor thrusts (N) for a wrench request, with saturation: :meth:`Allocation.thrusts`.

    Parameters
    ----------
    p : ndarray, shape (size(n),)
        :func:`params`.
    thrust : float
        Collective thrust asked for, N.
    mx, my, mz : float
        Body moments asked for, N m, FRD.
    out : ndarray, shape (n,)
        Written with the rotor thrusts, N, each in ``0..T_max``.
    """
    thrust, mx, my, mz = _sane(thrust), _sane(mx), _sane(my), _sane(mz)
    n = int(p[0])
    fits = True
    for i in range(n):
        r = HEADER + ROTOR_COLUMNS * i
        t = p[r] * thrust + p[r + 1] * mx + p[r + 2] * my + p[r + 3] * mz
        out[i] = t
        if not 0.0 <= t <= p[r + 8]:
            fits = False
    if not fits:
        _saturated(p, thrust, mx, my, mz, out)


@numba.njit(cache=True)
def _saturated(p, thrust, mx, my, mz, out):
    """:meth:`Allocation._saturated`; ``out`` holds the roll/pitch thrusts meanwhile."""
    n = int(p[0])
    # rp_i (roll/pitch thrusts) live in out until the end, their ratios are recomputed.
    for i in range(n):
        r = HEADER + ROTOR_COLUMNS * i
        out[i] = p[r + 1] * mx + p[r + 2] * my
    scale = 1.0
    for i in range(n):
        ri = HEADER + ROTOR_COLUMNS * i
        ratio_i = out[i] / p[ri]
        for j in range(n):
            rj = HEADER + ROTOR_COLUMNS * j
            spread = out[j] / p[rj] - ratio_i
            if spread > 0.0:
                room = p[rj + 8] / p[rj] / spread
                if room < scale:
                    scale = room
    for i in range(n):
        out[i] = scale * out[i]
    lo = hi = 0.0
    for i in range(n):
        r = HEADER + ROTOR_COLUMNS * i
        a = -out[i] / p[r]
        b = (p[r + 8] - out[i]) / p[r]
        if i == 0:
            lo, hi = a, b
        else:
            lo, hi = max(lo, a), min(hi, b)
    if lo <= thrust <= hi:
        collective = min(max(thrust, lo), max(lo, hi))
    else:  # only a yaw moment lets the collective come closer: yaw gives way
        least, most = _collective_range(p, out)
        least, most = min(least, lo), max(most, hi, lo)
        collective = min(max(thrust, least), most)
    # base_i = collective d_i + rp_i, kept in out from here on.
    ylo, yhi = -_LARGEST, _LARGEST
    for i in range(n):
        r = HEADER + ROTOR_COLUMNS * i
        base = collective * p[r] + out[i]
        out[i] = base
        cz, tmax = p[r + 3], p[r + 8]
        if cz > 0.0:
            ylo, yhi = max(ylo, -base / cz), min(yhi, (tmax - base) / cz)
        elif cz < 0.0:
            ylo, yhi = max(ylo, (tmax - base) / cz), min(yhi, -base / cz)
    yaw = min(max(mz, ylo), yhi) if ylo <= yhi else 0.5 * (ylo + yhi)
    for i in range(n):
        r = HEADER + ROTOR_COLUMNS * i
        out[i] = min(max(out[i] + yaw * p[r + 3], 0.0), p[r + 8])


@numba.njit(cache=True)
def _collective_range(p, rp):
    """:meth:`Allocation._collective_range`: least and most collective (N) any yaw allows."""
    n = int(p[0])
    v = HEADER + ROTOR_COLUMNS * n
    least, most = _LARGEST, -_LARGEST
    for k in range(int(p[1])):
        i, j, det = int(p[v + 3 * k]), int(p[v + 3 * k + 1]), p[v + 3 * k + 2]
        ri, rj = HEADER + ROTOR_COLUMNS * i, HEADER + ROTOR_COLUMNS * j
        di, czi, tmi = p[ri], p[ri + 3], p[ri + 8]
        dj, czj, tmj = p[rj], p[rj + 3], p[rj + 8]
        for a in range(2):
            bi = -rp[i] if a == 0 else tmi - rp[i]
            for b in range(2):
                bj = -rp[j] if b == 0 else tmj - rp[j]
                c = (bi * czj - bj * czi) / det
                y = (di * bj - dj * bi) / det
                if c >= least and c <= most:
                    continue  # inside the range found so far: no need to check it
                inside = True
                for m in range(n):
                    r = HEADER + ROTOR_COLUMNS * m
                    t = p[r] * c + rp[m] + p[r + 3] * y
                    if t < -1e-9 or t > p[r + 8] + 1e-9:
                        inside = False
                        break
                if inside:
                    least, most = min(least, c), max(most, c)
    return least, most


@numba.njit(cache=True)
def forward(p, thrusts):
    """Rotor thrusts (N) to ``(T, Mx, My, Mz)``: :meth:`Allocation.forward`, (16).

    Parameters
    ----------
    p : ndarray, shape (size(n),)
        :func:`params`.
    thrusts : ndarray, shape (n,)
        Rotor thrusts, N.

    Returns
    -------
    tuple of 4 float
        Collective thrust (N) and body moments (N m, FRD).
    """
    t = mx = my = mz = 0.0
    for j in range(int(p[0])):
        r = HEADER + ROTOR_COLUMNS * j
        f = thrusts[j]
        t += p[r + 4] * f
        mx += p[r + 5] * f
        my += p[r + 6] * f
        mz += p[r + 7] * f
    return t, mx, my, mz


@numba.njit(cache=True)
def _command(kind, kt, top, back_emf, kq, gain_up, thrust):
    """MotorModel.command_for_thrust on scalars (the constants of :func:`params`)."""
    s = min(max(math.sqrt(max(thrust, 0.0) / kt), 0.0), top)
    if kind == SPEED:
        return s / top
    if kind != DUTY:  # thrust law
        return _pow(s / top, 2.0)
    return back_emf * s + kq * s * s / gain_up


@numba.njit(cache=True)
def command_for_thrust(p, j, thrust):
    """Command in 0..1 that holds thrust T (N) on rotor j: :meth:`MotorModel.command_for_thrust`.

    Parameters
    ----------
    p : ndarray, shape (size(n),)
        :func:`params`.
    j : int
        Rotor index, 0-based.
    thrust : float
        N.
    """
    r = HEADER + ROTOR_COLUMNS * j
    return _command(p[r + 9], p[r + 10], p[r + 11], p[r + 12], p[r + 13], p[r + 14], thrust)


@numba.njit(cache=True)
def commands_for(p, thrusts, out):
    """Motor commands in 0..1 that hold the rotor thrusts at steady state: Mixer.commands_for.

    Parameters
    ----------
    p : ndarray, shape (size(n),)
        :func:`params`.
    thrusts : ndarray, shape (n,)
        Rotor thrusts, N.
    out : ndarray, shape (n,)
        Written with the commands, 0..1 (may be ``thrusts`` itself).
    """
    for j in range(int(p[0])):
        r = HEADER + ROTOR_COLUMNS * j
        c = _command(p[r + 9], p[r + 10], p[r + 11], p[r + 12], p[r + 13], p[r + 14], thrusts[j])
        out[j] = min(max(c, 0.0), 1.0)
