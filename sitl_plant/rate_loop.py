"""The emulated autopilot's inner loops: body-rate control and attitude control, as PX4's
multicopter rate and attitude controllers (mc_rate_control, mc_att_control) and ArduPilot's
AC_AttitudeControl do, in SI units, and the mapping of PX4's normalized actuator controls.

Rate loop (:class:`RateLoop`, at the emulation's 250 Hz): a PI on the body-rate error with the rigid
body's gyroscopic term fed forward, giving the body moment in N m that the airframe's mixer
(:class:`mixer.allocation.Mixer`) turns into motor commands::

    e = ω_sp − ω                       (rad/s, body FRD)
    M = I (Kp e + Ki ∫e dt) + ω × (I ω)  (N m)

with ``∫e`` clamped to ±``integral_limit`` (rad) against wind-up, and reset while the vehicle
rests on the ground.  PX4 writes the same law in normalized torque units
(MC_ROLLRATE_P/I/D with MC_ROLLRATE_K); here the gains are the closed loop's own (1/s, 1/s²),
independent of the airframe: ``Kp`` 20 / 20 / 10 1/s (roll, pitch, yaw; the rate loop's
bandwidth, well inside the motors' 12-25 ms lag), ``Ki`` 20 / 20 / 10 1/s² (a 1 rad/s step:
90 % in 0.084 s, 7 % overshoot on the default airframe, 14 % on heavy-x whose motors are slower;
``eigenquad bench emulation``).  No D term: the motor lag is the only fast pole.

Attitude loop (:func:`attitude_rates`): the rate set-point along the body-frame error
quaternion ``q_e = q⁻¹ ⊗ q_sp`` (shortest of ±q_e), ``ω_sp = K ⊙ 2 sgn(w_e) v_e``, with PX4's
default gains MC_ROLL_P = MC_PITCH_P = 6.5, MC_YAW_P = 2.8 (1/s) and rate limits MC_ROLLRATE_MAX =
MC_PITCHRATE_MAX = 220 °/s, MC_YAWRATE_MAX = 200 °/s.

Normalized actuator controls (:class:`Normalization`, PX4 ≤ 1.13 actuator_controls group 0, as
SET_ACTUATOR_CONTROL_TARGET carries them): roll, pitch and yaw in −1..1 are fractions of the
airframe's largest moment about each axis (every rotor that pushes that way at full thrust, the
others at zero: ``Mx_max = Σ max(−y_i, 0) T_max,i``, ``My_max = Σ max(x_i, 0) T_max,i``,
``Mz_max = Σ max(−s_i c_i, 0) T_max,i``), thrust in 0..1 a fraction of the collective at full
thrust ``Σ T_max,i``.  The same collective scale maps SET_ATTITUDE_TARGET's thrust, so the hover
thrust is ``m g / Σ T_max,i`` (MPC_THR_HOVER, MOT_THST_HOVER).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from eigenquad_core import quaternion as quat
from mixer.airframe import Airframe
from mixer.allocation import Allocation


@dataclass(frozen=True)
class RateGains:
    """Body-rate PI gains (roll, pitch, yaw about body x, y, z)."""

    kp: tuple[float, float, float] = (20.0, 20.0, 10.0)  # 1/s, rate error to angular acceleration
    ki: tuple[float, float, float] = (20.0, 20.0, 10.0)  # 1/s², integral of the error
    integral_limit: float = 0.3  # rad, |∫e dt| per axis


@dataclass(frozen=True)
class AttitudeGains:
    """Attitude P gains and rate limits (PX4's defaults)."""

    k: tuple[float, float, float] = (6.5, 6.5, 2.8)  # 1/s, MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    rate_max: tuple[float, float, float] = (math.radians(220.0), math.radians(220.0),
                                            math.radians(200.0))  # rad/s


class RateLoop:
    """The body-rate PI with gyroscopic feed-forward (see the module docstring).

    Parameters
    ----------
    inertia : tuple of 3 float
        Principal moments of inertia about body x, y, z, kg m².
    gains : RateGains
        The PI gains.
    """

    def __init__(self, inertia, gains: RateGains = RateGains()):
        self.inertia = tuple(float(v) for v in inertia)
        self.gains = gains
        self.integral = [0.0, 0.0, 0.0]  # rad

    def reset(self) -> None:
        """Forget the integral (on the ground, at a mode change)."""
        self.integral = [0.0, 0.0, 0.0]

    def moments(self, rate_sp, rates, dt: float) -> tuple[float, float, float]:
        """Body moments for a rate set-point, advancing the integral by ``dt``.

        Parameters
        ----------
        rate_sp : tuple of 3 float
            Body-rate set-point p, q, r, rad/s.
        rates : tuple of 3 float
            Measured body rates, rad/s.
        dt : float
            Time since the last call, s.

        Returns
        -------
        tuple of 3 float
            Mx, My, Mz, N m (body FRD).
        """
        kp, ki, lim = self.gains.kp, self.gains.ki, self.gains.integral_limit
        ix, iy, iz = self.inertia
        p, q, r = rates
        acc = []
        for k in range(3):
            e = rate_sp[k] - rates[k]
            i = self.integral[k] + e * dt
            i = lim if i > lim else (-lim if i < -lim else i)
            self.integral[k] = i
            acc.append(kp[k] * e + ki[k] * i)
        # ω × (I ω): what it takes to turn a spinning body about other axes
        return (ix * acc[0] + (iz - iy) * q * r,
                iy * acc[1] + (ix - iz) * p * r,
                iz * acc[2] + (iy - ix) * p * q)


def attitude_rates(q, q_sp, gains: AttitudeGains = AttitudeGains()) -> tuple[float, float, float]:
    """Body-rate set-point that turns attitude ``q`` towards ``q_sp`` (P on the error quaternion).

    Parameters
    ----------
    q : tuple of 4 float
        Attitude, body FRD to NED, scalar first.
    q_sp : tuple of 4 float
        Attitude set-point, same convention.
    gains : AttitudeGains
        P gains (1/s) and rate limits (rad/s).

    Returns
    -------
    tuple of 3 float
        p, q, r set-point, rad/s, each inside its limit.
    """
    w, x, y, z = quat.mul(quat.conj(q), q_sp)
    s = 2.0 if w >= 0.0 else -2.0  # the shorter way round
    out = []
    for k, v in zip(gains.k, (x, y, z)):
        out.append(k * s * v)
    return tuple(max(-m, min(m, v)) for m, v in zip(gains.rate_max, out))


@dataclass(frozen=True)
class Normalization:
    """Scales of normalized actuator controls and thrust for one airframe (module docstring)."""

    max_thrust: float  # N, collective with every rotor at full thrust
    max_moment: tuple[float, float, float]  # N m, largest Mx, My, Mz

    @classmethod
    def from_airframe(cls, airframe: Airframe) -> Normalization:
        """The scales of ``airframe``: its full collective and
        :meth:`mixer.allocation.Allocation.max_moments`, the one home of that sum (the companion
        normalizes its group-0 commands with the same).

        Parameters
        ----------
        airframe : Airframe
            Rotor positions, spins and motor data.

        Returns
        -------
        Normalization
            Its collective and moment scales.
        """
        allocation = Allocation.from_airframe(airframe)
        return cls(float(sum(allocation.max_thrust)), allocation.max_moments())

    def hover_thrust(self, airframe: Airframe) -> float:
        """Normalized thrust that balances the weight (MPC_THR_HOVER, MOT_THST_HOVER).

        Parameters
        ----------
        airframe : Airframe
            Its mass and gravity.

        Returns
        -------
        float
            ``m g / max_thrust``, 0..1.
        """
        return airframe.hover_thrust / self.max_thrust
