"""Desired attitude and thrust from a desired acceleration, and the eigenaxis attitude error.

Paper section III-C/D, re-derived in NED/FRD (errata 3-5).

Desired thrust direction (21)-(22): the rotor thrust ``−T z_b`` must supply the specific force
``a_des − g e3``, so body +z must point along ``g e3 − a_des``.  The tilt ``Q_t`` is the shortest
rotation taking ``e3`` onto that direction (axis ``e3 × z_des``, angle ``acos(e3 · z_des)``); the
yaw ``Q_y`` (23) is a rotation by ψ about NED down.  The two compositions of (24):

``"tilt_yaw"``  ``Q_d = Q_t ⊗ Q_y``
    the acceleration is given in NED (absolute commands).
``"yaw_tilt"``  ``Q_d = Q_y ⊗ Q_t``
    the acceleration is given in the heading frame (a helicopter pilot's forward/right/down) and
    the tilt it asks for is turned to heading ψ afterwards.

The two are the same attitude once the acceleration is expressed in the frame each expects:
``Q_y ⊗ Q_t(R_yᵀ a) = Q_t(a) ⊗ Q_y``, because a tilt about a horizontal axis, conjugated by a yaw,
is the tilt about the yawed axis.  So the choice is the frame of the acceleration command, which is
what the paper's remark on (24) describes; :class:`companion.controller.FlightController` converts
its NED acceleration for ``"yaw_tilt"``, and both fly the same.

Thrust (25)-(26), in newtons (erratum 4): ``T = m |g e3 − a_des|`` ("norm"), or ``T = m (g − a_z) /
cos β`` ("vertical") with β the current angle between body z and NED down, which keeps the vertical
thrust during a correction manoeuvre.

The norm law is gated by how far the current thrust axis is from the desired one, by the
projection on the axis the body has now: the thrust ``T ẑ`` that best supplies the wanted force
``F`` (least squares, ``T ≥ 0`` since a rotor cannot pull) is ``T = max(0, F · ẑ)``, i.e. the law's
thrust times ``cos θ`` for an axis error θ (PX4 projects its thrust set-point the same way).  It is
full thrust when aligned, half at 60°, none from 90° on: a vehicle that points up-ish is lifted,
one that points sideways or down is not driven toward the ground while it turns.  The vertical
law (26) is a projection already (on the vertical): its ``1/cos β`` is capped at ``1/min_cos`` and
ramped to zero as the thrust axis reaches the horizon, and no thrust is given beyond.

Eigenaxis error (27), (32) with erratum 5: ``Q_e = Q^-1 ⊗ Q_d`` (body frame) and
``r α = 2 ln(±Q_e)`` for the shorter of ``±Q_e``; the sign is kept until the angle passes 180° by a
hysteresis band, so a target near 180° away does not make the vehicle chatter between turning left
and right.
"""

from __future__ import annotations

import math

from eigenquad_core import quaternion as quat
from eigenquad_core.quaternion import _square

COMPOSITIONS = ("tilt_yaw", "yaw_tilt")
THRUST_LAWS = ("norm", "vertical")
_E3 = (0.0, 0.0, 1.0)


def desired_attitude(accel, yaw: float, gravity: float,
                     composition: str = "tilt_yaw") -> quat.Quat:
    """Attitude ``Q_d`` (w, x, y, z) that points the thrust for acceleration accel (m/s²).

    Parameters
    ----------
    accel : sequence of 3 float
        Desired acceleration, m/s²: NED for "tilt_yaw", heading frame for "yaw_tilt".
    yaw : float
        Desired heading ψ, rad.
    gravity : float
        g, m/s².
    composition : {"tilt_yaw", "yaw_tilt"}
        Which product of (24); see the module docstring.
    """
    z_des = (-accel[0], -accel[1], gravity - accel[2])
    if _square(z_des[0]) + _square(z_des[1]) + _square(z_des[2]) < 1e-12:
        z_des = _E3  # free fall commanded: any direction serves, keep level
    q_yaw = quat.from_yaw(yaw)
    q_tilt = quat.from_two_vectors(_E3, z_des)
    if composition == "tilt_yaw":
        return quat.mul(q_tilt, q_yaw)
    return quat.mul(q_yaw, q_tilt)


def heading_frame(accel_ned, yaw: float) -> quat.Vec3:
    """An NED vector expressed in the heading frame (NED turned by ψ about down)."""
    return quat.rotate_inverse(quat.from_yaw(yaw), accel_ned)


def desired_thrust(accel, gravity: float, mass: float, attitude: quat.Quat,
                   law: str = "norm", min_cos: float = 0.3) -> float:
    """Collective thrust (N) for NED acceleration accel: (25) "norm" or (26) "vertical"."""
    zb = quat.body_z(attitude)
    want = (-accel[0], -accel[1], gravity - accel[2])
    if law == "vertical":
        # (26) is itself a projection, on the vertical: T cos β = m (g − a_z), its 1/cos β capped
        # at 1/min_cos and then ramped to zero as the axis reaches the horizon (no push downward).
        lift = mass * max(want[2], 0.0)
        if zb[2] >= min_cos:
            return lift / zb[2]
        return lift * max(zb[2], 0.0) / _square(min_cos)
    norm = math.sqrt(_square(want[0]) + _square(want[1]) + _square(want[2]))
    if norm < 1e-9:
        return 0.0
    return mass * norm * thrust_gate((zb[0] * want[0] + zb[1] * want[1] + zb[2] * want[2]) / norm)


def thrust_gate(alignment: float) -> float:
    """Share of the thrust law's thrust to give: the projection ``max(0, cos θ)``, clipped to 1.

    Parameters
    ----------
    alignment : float
        cos θ, θ the angle between the body's thrust axis and the wanted one.
    """
    return min(1.0, max(0.0, alignment))


class EigenaxisError:
    """The eigenaxis error ``r α`` of (32), with hysteresis on the choice of ``±Q_e``.

    Parameters
    ----------
    hysteresis : float
        Band beyond 180° (rad) the error angle may reach before the other way round is taken.
    """

    def __init__(self, hysteresis: float = math.radians(10.0)):
        self._w_switch = -math.sin(0.5 * hysteresis)  # w of the error at 180° + band
        self.sign = 1.0

    def __call__(self, attitude: quat.Quat, target: quat.Quat) -> quat.Vec3:
        """Rotation vector (body FRD, rad) that takes attitude to target about the eigenaxis."""
        error, self.sign = signed_error(attitude, target, self.sign, self._w_switch)
        return error


def signed_error(attitude: quat.Quat, target: quat.Quat, sign: float,
                 w_switch: float) -> tuple[quat.Vec3, float]:
    """One step of :class:`EigenaxisError` on plain floats: the error and the sign kept.

    The state is passed in and out, so that compiled code (:mod:`companion.attitude_kernel`)
    runs this very function.

    Parameters
    ----------
    attitude, target : tuple of 4 float
        Unit quaternions (w, x, y, z).
    sign : float
        ±1, the choice of ``±Q_e`` so far.
    w_switch : float
        ``−sin(band/2)``: w of the error at 180° plus the hysteresis band.

    Returns
    -------
    error : tuple of 3 float
        Rotation vector, body FRD, rad.
    sign : float
        The choice of ``±Q_e`` now.
    """
    qe = quat.mul(quat.conj(attitude), target)
    if sign * qe[0] < w_switch:
        sign = -sign
    s = sign
    return quat.as_rotation_vector((s * qe[0], s * qe[1], s * qe[2], s * qe[3])), sign


def shortest_error(attitude: quat.Quat, target: quat.Quat) -> quat.Vec3:
    """Eigenaxis error without memory: always the shorter of ``±Q_e`` (angle ≤ π)."""
    qe = quat.mul(quat.conj(attitude), target)
    if qe[0] < 0.0:
        qe = (-qe[0], -qe[1], -qe[2], -qe[3])
    return quat.as_rotation_vector(qe)
