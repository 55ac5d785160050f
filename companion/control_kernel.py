"""The flight controller's tick, compiled: :meth:`companion.controller.FlightController.update`
and :meth:`companion.mission.Mission.target` for the batched closed loop.

The tick is the one of :mod:`companion.controller`, operation for operation, over the compiled
parts: the position loop (:mod:`companion.position_kernel`), the heading reference and the
recovery law (:mod:`companion.recovery_kernel`), the attitude controller
(:mod:`companion.attitude_kernel`), (21)-(26) of :mod:`companion.eigenaxis` compiled from the same
source, and the mixer (:mod:`mixer.kernel`).  A vehicle's controller is a set of float64 arrays,
its constants (``p*``) and its state (``s*``), built from a constructed
:class:`~companion.controller.FlightController` by :func:`build`, so the gains are those
python-control designed for it (from the gain cache).  Flights are bit-for-bit those of the Python
controller: ``tests/test_closed_loop_batch.py`` flies both.

``cp``, the controller's own constants
    priority thrust first (1.0) or one eigenaxis (0.0), composition and thrust law
    (:data:`companion.eigenaxis_kernel.COMPOSITION_CODES`, ``THRUST_LAW_CODES``), gravity
    (m/s²), mass (kg), hover thrust (N), I_x, I_y, I_z (kg m²), n, the cosine of the tilt within
    which the way back after an upset is flown (``return_start``); then per rotor its spin
    inertia ``s_j I_r`` (kg m², signed) and kT (N/(rad/s)²).
``cs``, the controller's own state
    the last tick's rotor thrusts (n, N), the gyroscopic feed-forward (3, N m), the collective
    (N) and the moment (3, N m) asked for.

A target is an array of :data:`TARGET_COLUMNS`: mode (0 position, 1 attitude), position N, E, D
(m), yaw (rad), attitude w, x, y, z, thrust (N; nan for hover), velocity N, E, D (m/s).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion import attitude_kernel as ak
from companion import eigenaxis_kernel as ek
from companion import position_kernel as pk
from companion import recovery_kernel as rk
from eigenquad_core import quaternion as quat
from eigenquad_core.compiled import remainder
from mixer import kernel as mk

TARGET_COLUMNS = 14
POSITION_MODE, ATTITUDE_MODE = 0.0, 1.0
_PRIORITY, _COMPOSITION, _LAW, _G, _MASS, _HOVER, _IX, _IY, _IZ, _N, _UPRIGHT = range(11)
_ROTORS = 11  # per rotor: spin inertia, kT
_THRUSTS = 0  # cs: n thrusts, then ff (3), collective, moment (3)

_as_euler, _body_z = quat.as_euler, quat.body_z  # compiled: eigenquad_core.compiled


class Compiled:
    """One vehicle's compiled controller: its constant and state arrays.

    Parameters
    ----------
    fc : companion.controller.FlightController
        The controller to mirror, as constructed (gains designed, references unset).
    """

    def __init__(self, fc):
        n = len(fc.thrusts)
        cfg = fc.config
        af = fc.airframe
        cp = [1.0 if cfg.priority == "thrust_first" else 0.0,
              float(ek.COMPOSITION_CODES[cfg.composition]),
              float(ek.THRUST_LAW_CODES[cfg.thrust_law]),
              af.gravity, af.mass, af.hover_thrust, *fc.inertia, float(n), fc._upright_cos]
        for si, kt in zip(fc._spin_inertia, fc._kt):
            cp += [si, kt]
        self.cp = np.array(cp, dtype=float)
        self.cs = np.zeros(n + 7)
        self.cs[:n] = fc.thrusts
        self.ap, self.as_ = ak.params(fc), ak.state(fc.attitude)
        self.rp, self.rs = rk.params(fc), rk.state(fc)
        self.pp, self.ps = pk.params(fc.position), pk.state(fc.position)
        self.mp = mk.params(fc.mixer)


@numba.njit(cache=True, error_model="numpy")
def _spin(cs, cp):
    """h: the rotors' angular momentum about body z (N m s), from the last thrusts."""
    n = int(cp[_N])
    h = 0.0
    for j in range(n):
        h += cp[_ROTORS + 2 * j] * math.sqrt(max(cs[_THRUSTS + j], 0.0) / cp[_ROTORS + 2 * j + 1])
    return h


@numba.njit(cache=True, error_model="numpy")
def reset(cs, cp, as_, ap, rs, rp, ps, pp, est):
    """:meth:`FlightController.reset` from an estimate (array of 13: attitude, rates, position,
    velocity).

    Parameters
    ----------
    cs, cp, as_, ap, rs, rp, ps, pp : ndarray
        The vehicle's controller, attitude, recovery/heading and position arrays.
    est : ndarray, shape (13,)
        Estimate: attitude (w, x, y, z), body rates (rad/s), position (m), velocity (m/s), NED.
    """
    ak.reset(as_, ap, est[0], est[1], est[2], est[3], est[4], est[5], est[6])
    yaw = _as_euler((est[0], est[1], est[2], est[3]))[2]
    rk.heading_reset(rs, rp, yaw, est[6])
    rs[rk.ACTIVE] = 0.0
    pk.reset(ps)


@numba.njit(cache=True, error_model="numpy")
def _thrust_first(cs, cp, as_, ap, rs, rp, est, a0, a1, a2, yaw, h):
    """:meth:`FlightController._thrust_first`: angular acceleration, rad/s², body."""
    q = (est[0], est[1], est[2], est[3])
    d0, d1, d2 = -a0, -a1, cp[_G] - a2
    was_active = rs[rk.ACTIVE] == 1.0
    if rk.recovery_engaged(rs, rp, q[0], q[1], q[2], q[3], d0, d1, d2, est[4], est[5], est[6]):
        x = as_[ak.ACCEL_STATE:ak.ACCEL_STATE + 3]
        return rk.recovery_update(rs, rp, q[0], q[1], q[2], q[3], d0, d1, d2, est[4], est[5],
                                  est[6], x[0], x[1], x[2],
                                  cp[_IZ] * est[6] + h)
    if was_active:  # hand back without a jump: the loop starts from the vehicle's state
        k = ak.ACCEL_STATE
        x0, x1, x2 = as_[k], as_[k + 1], as_[k + 2]
        ak.reset(as_, ap, q[0], q[1], q[2], q[3], est[4], est[5], est[6])
        as_[k], as_[k + 1], as_[k + 2] = x0, x1, x2
        rk.heading_reset(rs, rp, _as_euler(q)[2], est[6])
    before = rs[rk.YAW]  # reset gives every flying controller a heading
    psi = rk.heading_update(rs, rp, yaw)
    turn = 0.0 if psi == before else remainder(psi - before, 2.0 * math.pi)
    if turn != 0.0:
        ak.turn_reference(as_, turn)
    t = ek.attitude_for(int(cp[_COMPOSITION]), a0, a1, a2, psi, cp[_G])
    return ak.update(as_, ap, q[0], q[1], q[2], q[3], est[4], est[5], est[6],
                     t[0], t[1], t[2], t[3])


@numba.njit(cache=True, error_model="numpy")
def update(cs, cp, as_, ap, rs, rp, ps, pp, mp, est, target, out):
    """:meth:`FlightController.update`: motor commands (0..1 each) for one tick into ``out``.

    Parameters
    ----------
    cs, cp, as_, ap, rs, rp, ps, pp : ndarray
        The vehicle's controller, attitude, recovery/heading and position arrays.
    mp : ndarray
        The mixer's constants (:func:`mixer.kernel.params`).
    est : ndarray, shape (13,)
        Estimate (see :func:`reset`).
    target : ndarray, shape (14,)
        The target (module docstring).
    out : ndarray, shape (n,)
        Receives the motor commands.
    """
    q = (est[0], est[1], est[2], est[3])
    h = _spin(cs, cp)  # of the last tick's thrusts: the recovery law and the moment read it
    if target[0] == POSITION_MODE:
        # While the recovery law flies the way back starts at the vehicle's state, and once
        # upright the law flies toward it.
        upset = rs[rk.ACTIVE] == 1.0 and cp[_PRIORITY] == 1.0
        upright = not upset or _body_z(q)[2] >= cp[_UPRIGHT]
        a0, a1, a2 = pk.update(ps, pp, est[7], est[8], est[9], est[10], est[11], est[12],
                               target[1], target[2], target[3], target[11], target[12],
                               target[13], True, upset, upright)
        thrust = ek.thrust_for(int(cp[_LAW]), a0, a1, a2, cp[_G], cp[_MASS], q[0], q[1], q[2],
                               q[3])
        if cp[_PRIORITY] == 1.0:
            v0, v1, v2 = _thrust_first(cs, cp, as_, ap, rs, rp, est, a0, a1, a2, target[4], h)
        else:
            t = ek.attitude_for(int(cp[_COMPOSITION]), a0, a1, a2, target[4], cp[_G])
            v0, v1, v2 = ak.update(as_, ap, q[0], q[1], q[2], q[3], est[4], est[5], est[6],
                                   t[0], t[1], t[2], t[3])
    else:
        thrust = cp[_HOVER] if math.isnan(target[9]) else target[9]
        v0, v1, v2 = ak.update(as_, ap, q[0], q[1], q[2], q[3], est[4], est[5], est[6],
                               target[5], target[6], target[7], target[8])
    n = int(cp[_N])
    # The moment: I v plus feed-forward of ω × (I ω + h), the gyroscopic moments (12).
    ix, iy, iz = cp[_IX], cp[_IY], cp[_IZ]
    p, qr, r = est[4], est[5], est[6]
    hx, hy, hz = ix * p, iy * qr, iz * r + h
    f0, f1, f2 = qr * hz - r * hy, r * hx - p * hz, p * hy - qr * hx
    m0, m1, m2 = ix * v0 + f0, iy * v1 + f1, iz * v2 + f2
    cs[n], cs[n + 1], cs[n + 2] = f0, f1, f2
    cs[n + 3], cs[n + 4], cs[n + 5], cs[n + 6] = thrust, m0, m1, m2
    thrusts = cs[_THRUSTS:_THRUSTS + n]
    mk.thrusts(mp, thrust, m0, m1, m2, thrusts)
    achieved = mk.forward(mp, thrusts)
    ak.achieved(as_, ap, (achieved[1] - f0) / ix, (achieved[2] - f1) / iy,
                (achieved[3] - f2) / iz)
    mk.commands_for(mp, thrusts, out)


def mission_table(scenario) -> np.ndarray:
    """The scenario's set-points as rows for :func:`target_at`: t (s), then a target
    (:data:`TARGET_COLUMNS`); landing set-points are not compiled (``ValueError``).

    Parameters
    ----------
    scenario : eigenquad_core.scenario.Scenario
        The scenario flown.
    """
    rows = []
    for sp in scenario.setpoints:
        if sp.land:
            raise ValueError("a landing set-point is flown by the Python mission, not compiled")
        row = [sp.t] + [math.nan] * TARGET_COLUMNS
        if sp.attitude is not None:
            row[1] = ATTITUDE_MODE
            row[6:10] = sp.attitude
            row[10] = math.nan if sp.thrust is None else sp.thrust
        else:
            row[1] = POSITION_MODE
            row[2:5] = sp.position
            row[5] = sp.yaw
        row[12:15] = (0.0, 0.0, 0.0)
        rows.append(row)
    return np.array(rows, dtype=float)


@numba.njit(cache=True, error_model="numpy")
def target_at(table, t):
    """The target row in force at time ``t`` (s): :meth:`Scenario.setpoint_at` (the last set-point
    with ``sp.t <= t``, the first before it starts) as :meth:`Mission.target` makes it.

    Parameters
    ----------
    table : ndarray, shape (S, 15)
        :func:`mission_table`.
    t : float
        s of flight time.
    """
    i = 0
    for k in range(table.shape[0]):
        if table[k, 0] <= t:
            i = k
    return table[i, 1:]
