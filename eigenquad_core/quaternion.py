"""Quaternion algebra: the one home for rotations in eigenquad.

Conventions (DESIGN.md): Hamilton unit quaternions, scalar first ``(w, x, y, z)``, rotating body FRD
vectors into NED: ``v_ned = q ⊗ v_body ⊗ q*``.  Euler angles are ZYX (yaw, pitch, roll), radians.

Quaternions and vectors are plain tuples of floats: these functions run in the physics step and the
control tick, where a 4-element numpy array costs microseconds per operation and a tuple does not.
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a ⊗ b`` (paper's ``×``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def conj(q: Quat) -> Quat:
    """Conjugate, the inverse of a unit quaternion (paper's ``Q^-1``)."""
    return (q[0], -q[1], -q[2], -q[3])


def norm(q: Quat) -> float:
    """Euclidean norm |q| (1 for a rotation)."""
    return math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])


def normalize(q: Quat) -> Quat:
    """Scale to unit norm; the identity for a zero or non-finite quaternion."""
    n = norm(q)
    if not n > 0.0 or not math.isfinite(n):
        return IDENTITY
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate a body vector into NED: ``q ⊗ v ⊗ q*``."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec × v); v' = v + w t + q_vec × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + y * tz - z * ty,
        vy + w * ty + z * tx - x * tz,
        vz + w * tz + x * ty - y * tx,
    )


def rotate_inverse(q: Quat, v: Vec3) -> Vec3:
    """Rotate an NED vector into body axes: ``q* ⊗ v ⊗ q``."""
    return rotate((q[0], -q[1], -q[2], -q[3]), v)


def derivative(q: Quat, omega: Vec3) -> Quat:
    """Quaternion kinematics ``q̇ = ½ q ⊗ (0, ω)``, paper (28)-(29), ω body rates in rad/s."""
    w, x, y, z = q
    p, qq, r = omega
    return (
        0.5 * (-x * p - y * qq - z * r),
        0.5 * (w * p + y * r - z * qq),
        0.5 * (w * qq + z * p - x * r),
        0.5 * (w * r + x * qq - y * p),
    )


def from_rotation_vector(rv: Vec3) -> Quat:
    """Exponential map: rotation by ``|rv|`` rad about ``rv/|rv|``, paper (19)."""
    angle = math.sqrt(rv[0] * rv[0] + rv[1] * rv[1] + rv[2] * rv[2])
    if angle < 1e-12:
        return normalize((1.0, 0.5 * rv[0], 0.5 * rv[1], 0.5 * rv[2]))
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), rv[0] * s, rv[1] * s, rv[2] * s)


def as_rotation_vector(q: Quat) -> Vec3:
    """Logarithm map ``2 ln q = r·α``, paper (20), for the rotation q itself (α in [0, 2π)).

    The sign of ``w`` is kept: a quaternion with ``w < 0`` maps to an angle above π.  Choosing the
    shorter of ``±q`` is the caller's decision (see :func:`companion.eigenaxis.eigenaxis_error`).
    """
    w, x, y, z = q
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def from_yaw(yaw: float) -> Quat:
    """Rotation by yaw (rad) about NED down: ``from_euler(0, 0, yaw)`` at a third of the cost."""
    return (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))


def from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX Euler angles (rad) to a quaternion: ``q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll)``."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def as_euler(q: Quat) -> Vec3:
    """Quaternion to ZYX Euler angles ``(roll, pitch, yaw)`` in rad."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def body_z(q: Quat) -> Vec3:
    """Body +z in NED: the third column of the rotation matrix, ``rotate(q, (0, 0, 1))``."""
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def body_rates_from_euler_rates(roll: float, pitch: float, euler_rates: Vec3) -> Vec3:
    """Body rates ``ω = W(φ, θ) [φ̇, θ̇, ψ̇]`` from ZYX Euler-angle rates (rad/s), at roll φ, pitch θ.

    The kinematic matrix of the ZYX convention (``q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)``)::

        p = φ̇ − sin θ ψ̇
        q = cos φ θ̇ + sin φ cos θ ψ̇
        r = −sin φ θ̇ + cos φ cos θ ψ̇

    W loses rank at θ = ±90° (gimbal lock: φ̇ and ψ̇ act about the same axis); its determinant is
    cos θ.

    Parameters
    ----------
    roll, pitch : float
        φ and θ, rad.
    euler_rates : sequence of 3 float
        ``(φ̇, θ̇, ψ̇)``, rad/s, or any small Euler-angle increment (rad) to map to a body rotation.
    """
    dr, dp, dy = euler_rates
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy)


def as_matrix(q: Quat) -> list[list[float]]:
    """Rotation matrix R (body to NED), rows as lists: ``v_ned = R v_body``."""
    w, x, y, z = q
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def angle_between(a: Quat, b: Quat) -> float:
    """Shortest rotation angle (rad, 0..π) taking attitude a to attitude b."""
    # atan2 of the relative rotation's parts: acos of the dot product loses half the digits near 0.
    w, x, y, z = mul(conj(a), b)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def _square(x: float) -> float:
    """``x ** 2`` as CPython computes it (the C library's ``pow``).  Compiled code calling a
    function of this module gets the same through :mod:`eigenquad_core.compiled`'s overload,
    where numba would compile ``x ** 2`` to ``x * x``, an ulp off about once in a thousand."""
    return x ** 2


def from_two_vectors(u: Vec3, v: Vec3) -> Quat:
    """Shortest rotation taking direction u onto direction v (both non-zero)."""
    nu = math.sqrt(_square(u[0]) + _square(u[1]) + _square(u[2]))
    nv = math.sqrt(_square(v[0]) + _square(v[1]) + _square(v[2]))
    ux, uy, uz = u[0] / nu, u[1] / nu, u[2] / nu
    vx, vy, vz = v[0] / nv, v[1] / nv, v[2] / nv
    d = ux * vx + uy * vy + uz * vz
    if d < -1.0 + 1e-12:
        # Opposite: any axis perpendicular to u serves; pick the one least aligned with u.
        ax = (0.0, -uz, uy) if abs(ux) < 0.9 else (-uz, 0.0, ux)
        return normalize((0.0, ax[0], ax[1], ax[2]))
    cx, cy, cz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    return normalize((1.0 + d, cx, cy, cz))


# Vectorized forms for whole logs (numpy arrays, one row per sample): the same formulas as
# from_euler / as_euler above, so that a log's quaternions and a tick's agree to rounding.


def from_euler_array(roll, pitch, yaw):
    """ZYX Euler angles (rad, arrays of shape (N,)) to quaternions ``(N, 4)`` scalar first.

    Parameters
    ----------
    roll, pitch, yaw : array_like
        Angles in rad, shape (N,).

    Returns
    -------
    numpy.ndarray
        ``(N, 4)`` float64, rows ``(w, x, y, z)``: the same as :func:`from_euler` per row.
    """
    import numpy as np

    cr, sr = np.cos(0.5 * np.asarray(roll, float)), np.sin(0.5 * np.asarray(roll, float))
    cp, sp = np.cos(0.5 * np.asarray(pitch, float)), np.sin(0.5 * np.asarray(pitch, float))
    cy, sy = np.cos(0.5 * np.asarray(yaw, float)), np.sin(0.5 * np.asarray(yaw, float))
    return np.stack((cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy), axis=-1)


def as_euler_array(q):
    """Quaternions ``(N, 4)`` scalar first to ZYX Euler angles ``(N, 3)`` (roll, pitch, yaw), rad.

    Parameters
    ----------
    q : array_like
        ``(N, 4)`` rows ``(w, x, y, z)``.

    Returns
    -------
    numpy.ndarray
        ``(N, 3)`` float64: the same as :func:`as_euler` per row.
    """
    import numpy as np

    q = np.asarray(q, float)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack((roll, pitch, yaw), axis=-1)


def normalize_array(q):
    """Rows of ``q`` (N, 4) scaled to unit norm; the identity for a zero or non-finite row.

    Parameters
    ----------
    q : array_like
        ``(N, 4)`` quaternions, scalar first.

    Returns
    -------
    numpy.ndarray
        ``(N, 4)`` float64 unit quaternions.
    """
    import numpy as np

    q = np.asarray(q, float)
    n = np.linalg.norm(q, axis=1)
    bad = ~(np.isfinite(n) & (n > 0.0))
    out = q / np.where(bad, 1.0, n)[:, None]
    out[bad] = IDENTITY
    return out
