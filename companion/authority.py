"""The rotors' angular-acceleration authority about a body axis: one home for the single-flight
controller (plain Python over a tuple of rows) and the batched campaign kernels (the same function
compiled by numba over an array of rows, :mod:`companion.attitude_kernel`).

About a unit body axis ``n`` the moment ``I a n`` needs rotor thrust changes ``B⁺ (0, I a n)``
(``B⁺`` the allocation's inverse, :mod:`mixer.allocation`); each rotor has room above its hover
thrust up to its maximum and below it down to zero, and the smallest ratio of room to need is the
largest ``a`` every rotor can give.  ``rows`` holds per rotor the need per unit moment about x, y
and z and the two rooms, so that a call is a loop over plain floats.  This module does not import
numba: the MAVLink companion uses it, and a warm companion starts without numba (or the scipy that
numba imports).
"""

from __future__ import annotations

import math

import numpy as np

ROW_COLUMNS = 5  # per rotor: thrust per unit moment about x, y, z (1/m), room up, room down (N)


def authority_rows(inverse, hover_thrusts, max_thrusts) -> np.ndarray:
    """The (n, 5) table :func:`authority` reads.

    Parameters
    ----------
    inverse : ndarray, shape (n, 4)
        The allocation's inverse: rotor thrusts (N) per unit collective (N) and moment (N m).
    hover_thrusts, max_thrusts : sequence of n float
        Each rotor's thrust at hover and its largest thrust, N.
    """
    return np.array([(float(inverse[j, 1]), float(inverse[j, 2]), float(inverse[j, 3]),
                      tmax - base, base)
                     for j, (base, tmax) in enumerate(zip(hover_thrusts, max_thrusts))],
                    dtype=float).reshape(-1, ROW_COLUMNS)


def authority(rows, ix, iy, iz, x, y, z):
    """Largest angular acceleration (rad/s²) about the unit body axis (x, y, z).

    Parameters
    ----------
    rows : sequence of n rows of 5 float
        :func:`authority_rows` (an array, compiled; a tuple of tuples, fast in Python).
    ix, iy, iz : float
        Principal moments of inertia, kg m².
    x, y, z : float
        The axis, body FRD, unit length.
    """
    ax, ay, az = x * ix, y * iy, z * iz
    best = math.inf
    for row in rows:
        d = row[0] * ax + row[1] * ay + row[2] * az
        if d > 1e-12:
            best = min(best, row[3] / d)
        elif d < -1e-12:
            best = min(best, row[4] / -d)
    return best
