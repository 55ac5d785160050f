"""The desired thrust and attitude of :mod:`companion.eigenaxis`, compiled from the same source.

:func:`desired_thrust`, :func:`desired_attitude`, :func:`heading_frame` and :func:`thrust_gate` are
the Python functions of :mod:`companion.eigenaxis` themselves, compiled by numba (no copy to drift
apart), with the quaternion functions they call compiled from :mod:`eigenquad_core.quaternion`.
Their squares go through ``quaternion._square``, which compiled code gets as the C library's
``pow`` (:mod:`eigenquad_core.compiled`), as CPython's ``x ** 2``: the floats are the Python's.
They take the same arguments, tuples for vectors, and the same strings ("tilt_yaw" / "yaw_tilt",
"norm" / "vertical"), which numba compiles as string constants.

A batched loop holds its configuration as numbers: :func:`attitude_for` and :func:`thrust_for`
take the composition and the thrust law as the integer codes :data:`COMPOSITION_CODES` and
:data:`THRUST_LAW_CODES` give, and call the functions above with the string each stands for
(``attitude_for`` is :meth:`companion.controller.FlightController._attitude_for`: the
acceleration is turned into the heading frame first for "yaw_tilt").
"""

from __future__ import annotations

import numba
from numba.extending import register_jitable

import eigenquad_core.compiled  # noqa: F401 - the overload of quaternion._square
from companion import eigenaxis

COMPOSITION_CODES = {name: code for code, name in enumerate(eigenaxis.COMPOSITIONS)}
THRUST_LAW_CODES = {name: code for code, name in enumerate(eigenaxis.THRUST_LAWS)}
TILT_YAW, YAW_TILT = COMPOSITION_CODES["tilt_yaw"], COMPOSITION_CODES["yaw_tilt"]
NORM, VERTICAL = THRUST_LAW_CODES["norm"], THRUST_LAW_CODES["vertical"]

register_jitable(eigenaxis.thrust_gate)  # the quaternion functions: eigenquad_core.compiled

desired_thrust = numba.njit(cache=True)(eigenaxis.desired_thrust)
desired_attitude = numba.njit(cache=True)(eigenaxis.desired_attitude)
heading_frame = numba.njit(cache=True)(eigenaxis.heading_frame)
thrust_gate = numba.njit(cache=True)(eigenaxis.thrust_gate)


@numba.njit(cache=True)
def attitude_for(composition, an, ae, ad, yaw, gravity):
    """Q_d of (24) for an NED acceleration and a heading: FlightController._attitude_for.

    Parameters
    ----------
    composition : int
        :data:`COMPOSITION_CODES`: ``TILT_YAW`` or ``YAW_TILT``.
    an, ae, ad : float
        Desired acceleration, m/s², NED.
    yaw : float
        Heading ψ, rad.
    gravity : float
        g, m/s².

    Returns
    -------
    tuple of 4 float
        Unit quaternion (w, x, y, z), body FRD to NED.
    """
    if composition == YAW_TILT:
        return desired_attitude(heading_frame((an, ae, ad), yaw), yaw, gravity, "yaw_tilt")
    return desired_attitude((an, ae, ad), yaw, gravity, "tilt_yaw")


@numba.njit(cache=True)
def thrust_for(law, an, ae, ad, gravity, mass, qw, qx, qy, qz, min_cos=0.3):
    """Collective thrust (N) for an NED acceleration: desired_thrust with the law as a code.

    Parameters
    ----------
    law : int
        :data:`THRUST_LAW_CODES`: ``NORM`` (25) or ``VERTICAL`` (26).
    an, ae, ad : float
        Desired acceleration, m/s², NED.
    gravity : float
        g, m/s².
    mass : float
        kg.
    qw, qx, qy, qz : float
        Attitude, unit quaternion, body FRD to NED.
    min_cos : float
        The vertical law's smallest cos β before its ramp to zero.

    Returns
    -------
    float
        N.
    """
    if law == VERTICAL:
        return desired_thrust((an, ae, ad), gravity, mass, (qw, qx, qy, qz), "vertical", min_cos)
    return desired_thrust((an, ae, ad), gravity, mass, (qw, qx, qy, qz), "norm", min_cos)
