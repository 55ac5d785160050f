"""The eigenaxis law in rate form: body rates and normalized collective thrust for an autopilot's
own rate loop (SET_ATTITUDE_TARGET in PX4 OFFBOARD or ArduPilot GUIDED).

Rates.  The attitude controller's reference turns about the eigenaxis, ``ω_r = c(t) r̂`` (paper
(30)-(32), :mod:`companion.attitude`); the vehicle is ``e = 2 ln(Q⁻¹ ⊗ Q_r)`` (body rotation
vector, :func:`companion.eigenaxis.shortest_error`) away from it.  The commanded body rate is

    ω_cmd = ω_r + τ α_r + k e

the reference's rate, led by the autopilot's rate-loop lag τ times the reference's angular
acceleration (so the rate loop is where the reference will be), plus the attitude error closed
with gain k (1/s, PX4's MC_ROLL_P plays this part in its own attitude loop).  While the upset
recovery law flies (:mod:`companion.recovery`, no eigenaxis reference), its angular acceleration
``v`` becomes a rate through the same rate loop: ``ω_cmd = ω + τ v``.  Each component is clipped to
``±max_rate``.

Thrust.  SET_ATTITUDE_TARGET's thrust is 0..1 of the autopilot's throttle, which neither PX4
(MPC_THR_HOVER) nor ArduPilot (MOT_THST_HOVER) relates to newtons but through hover: the companion
sends ``u = h T / (m g)`` (T the collective the controller asks, N) with ``h`` the hover-thrust
parameter read at the handshake (else the airframe's own hover share ``m g / Σ T_max``).  In flight
``h`` is refined by a slow integrator on the vertical specific-force error: the accelerometer
(HIGHRES_IMU, body z) measures ``f = −a_z`` = thrust / m; the expected ``T/m`` and the measured
``f``, both low-passed over :attr:`RateLimits.filter_time` (the motors' lag), drive
``ḣ = h (T/m − f) / (g τ_h)``, only while armed, airborne (T above half the weight), within 30°
of level and not clipped.  ``h`` stays within 0.5x..2x of where it started and 0.05..0.95.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.eigenaxis import shortest_error
from eigenquad_core import quaternion as quat

IGNORE_ATTITUDE = 128  # SET_ATTITUDE_TARGET type_mask: the attitude quaternion is not used
IGNORE_RATES = 1 | 2 | 4  # type_mask: body roll, pitch and yaw rates not used
IGNORE_ROLL_PITCH_RATES = 1 | 2  # PX4 beside an attitude: only the yaw rate is used
FEED_FORWARD_LIMIT = math.radians(5.0)  # rad an unrefreshed rate may turn ArduPilot's target
TARGET_LEAD = math.radians(5.0)  # rad: the most the attitude sent leads the slew reference
TILT_COS = math.cos(math.radians(30.0))  # thrust learning only this close to level


@dataclass(frozen=True)
class RateLimits:
    """The rate form's gains and bounds."""

    attitude_gain: float = 6.0  # 1/s, k: attitude error to rate
    rate_lag: float = 0.05  # s, τ: the autopilot's rate loop (PX4-like P of 20 1/s)
    max_rate: float = 12.0  # rad/s, per axis
    hover_time: float = 3.0  # s, τ_h: the hover-thrust integrator
    filter_time: float = 0.1  # s, low-pass of expected and measured specific force


class RateOutput:
    """Rates and thrust from the flight controller's tick (see the module docstring).

    Parameters
    ----------
    mass : float
        kg.
    gravity : float
        m/s².
    hover : float
        Normalized hover thrust h (0..1) to start from.
    dt : float
        Control period, s.
    limits : RateLimits
    """

    def __init__(self, mass: float, gravity: float, hover: float, dt: float,
                 limits: RateLimits = RateLimits()):
        self.mass, self.gravity, self.dt, self.limits = mass, gravity, dt, limits
        # rad/s² per body axis the autopilot shapes rate commands with (ArduPilot
        # ATC_ACCEL_R/P/Y_MAX), or None: the error term then follows a square-root law there.
        self.accel_limits: tuple[float, float, float] | None = None
        self.hover = self.hover0 = hover
        self._expected = self._measured = None
        self.rates = (0.0, 0.0, 0.0)
        self.thrust = 0.0

    def update(self, fc, estimate) -> tuple[tuple[float, float, float], float]:
        """Body rates (rad/s, FRD) and thrust (0..1) for the tick the controller just ran.

        Parameters
        ----------
        fc : companion.controller.FlightController
            After its ``update`` of this tick.
        estimate : companion.estimator.Estimate
            The estimate that tick used.
        """
        lim = self.limits
        att = fc.attitude
        if fc.recovery.active or att.reference is None:
            v, w = fc.accel_command, estimate.rates
            raw = [w[k] + lim.rate_lag * v[k] for k in range(3)]
        else:
            # update() advanced the reference one tick: step back to now along its rate.
            e = shortest_error(estimate.attitude, att.reference)
            wr, ar = att.reference_rate, att.reference_accel
            raw = [wr[k] - ar[k] * fc.dt + lim.rate_lag * ar[k]
                   + self._correction(k, e[k] - wr[k] * fc.dt) for k in range(3)]
        m = lim.max_rate
        self.rates = tuple(min(max(r, -m), m) if math.isfinite(r) else 0.0 for r in raw)
        u = self.hover * fc.collective / (self.mass * self.gravity)
        self.thrust = min(max(u, 0.0), 1.0) if math.isfinite(u) else 0.0
        return self.rates, self.thrust

    def _correction(self, k: int, error: float) -> float:
        """The attitude error's rate term about body axis k: ``kₐ e``, bounded beyond the linear
        region by ``√(2 a (|e| − a / 2kₐ²))`` with a half the autopilot's acceleration limit there
        (ArduPilot's own sqrt_controller, AP_Math/control.cpp): a rate that can be stopped within
        the error, so a large error is closed without overshoot."""
        gain = self.limits.attitude_gain
        if self.accel_limits is None:
            return gain * error
        a = 0.5 * self.accel_limits[k]
        linear = a / (gain * gain)
        if abs(error) <= linear:
            return gain * error
        return math.copysign(math.sqrt(2.0 * a * (abs(error) - 0.5 * linear)), error)

    def attitude_target(self, fc, px4: bool, hold_time: float):
        """SET_ATTITUDE_TARGET for ``--output attitude``: the slew reference's attitude, its rates
        where the autopilot may take them, and the collective thrust; None while no reference
        flies (the recovery law: the rate form then).

        ArduPilot (GCS_Mavlink.cpp ``handle_message_set_attitude_target``, mode_guided.cpp
        ``set_angle``) drops, silently, a target whose three rate-ignore bits differ or whose
        quaternion is not of unit length, and advances an attitude target by its body rates every
        loop until the next message or ``GUID_TIMEOUT``: so the rates go only while the
        reference's rate times ``hold_time`` stays under :data:`FEED_FORWARD_LIMIT` (a lost link
        then turns the target at most 5°), else all three bits are set.  PX4
        (mavlink_receiver.cpp ``handle_message_set_attitude_target``) takes the yaw rate only
        beside an attitude.

        Parameters
        ----------
        fc : companion.controller.FlightController
            After its ``update`` of this tick (and :meth:`update`, whose thrust this is).
        px4 : bool
            The autopilot is PX4 (else ArduPilot).
        hold_time : float
            s the autopilot flies one target without a new one (ArduPilot ``GUID_TIMEOUT``).

        Returns
        -------
        (type_mask, q, rates, thrust) or None
            q (w, x, y, z) unit, body FRD to NED (:func:`lead_reference`); rates rad/s body FRD;
            thrust 0..1.
        """
        att = fc.attitude
        if fc.recovery.active or att.reference is None:
            return None
        if not 0.0 < quat.norm(att.reference) < math.inf:
            return None
        q = lead_reference(quat.normalize(att.reference), att.target)
        m = self.limits.max_rate
        rates = tuple(min(max(r, -m), m) if math.isfinite(r) else 0.0
                      for r in att.reference_rate)
        if px4:
            mask = IGNORE_ROLL_PITCH_RATES
        elif math.sqrt(sum(r * r for r in rates)) * hold_time < FEED_FORWARD_LIMIT:
            mask = 0
        else:
            mask, rates = IGNORE_RATES, (0.0, 0.0, 0.0)
        return mask, q, rates, self.thrust

    def learn(self, collective: float, specific_force_z: float, attitude, dt: float) -> None:
        """One step of the hover-thrust integrator (module docstring).

        Parameters
        ----------
        collective : float
            The thrust the controller asked for, N.
        specific_force_z : float
            Accelerometer z (body FRD, m/s²; −g level at rest).
        attitude : tuple of 4 float
            (w, x, y, z): only its tilt is used.
        dt : float
            s since the last call.
        """
        lim, g = self.limits, self.gravity
        expected, measured = collective / self.mass, -specific_force_z
        if not (math.isfinite(expected) and math.isfinite(measured)) or dt <= 0.0:
            return
        k = min(dt / lim.filter_time, 1.0)
        if self._expected is None:
            self._expected, self._measured = expected, measured
        self._expected += (expected - self._expected) * k
        self._measured += (measured - self._measured) * k
        x, y = attitude[1], attitude[2]
        cos_tilt = 1.0 - 2.0 * (x * x + y * y)
        if expected < 0.5 * g or cos_tilt < TILT_COS or not 0.0 < self.thrust < 1.0:
            return
        h = self.hover * (1.0 + (self._expected - self._measured) / g * dt / lim.hover_time)
        self.hover = min(max(h, 0.5 * self.hover0, 0.05), 2.0 * self.hover0, 0.95)


def lead_reference(reference: quat.Quat, target: quat.Quat | None) -> quat.Quat:
    """The attitude an autopilot's attitude loop is sent: the slew reference moved toward the
    tick's target by at most :data:`TARGET_LEAD` about their eigenaxis.

    The autopilot shapes an attitude target itself (ArduPilot's input shaping, ATC_INPUT_TC 0.15 s;
    PX4's attitude P loop, MC_ROLL_P 6.5/s): the vehicle follows the target 0.16 s late on
    ArduPilot's SITL.  The companion's own reference (bandwidth 12/s) in front of that added
    0.1 s more, which left the position loop's velocity feedback (k_v 3.7/s) about 12° of phase
    margin: after a 2 s link cut the hover rang at 0.9 Hz, up to 16.6° of tilt.  Within 5° the
    target itself is sent (one shaper, the autopilot's); a larger slew still follows the eigenaxis
    path, the target leading the reference by 5° along it, continuously.

    Parameters
    ----------
    reference : tuple of 4 float
        (w, x, y, z) unit, the slew reference (body FRD to NED).
    target : tuple of 4 float or None
        (w, x, y, z), the attitude the reference slews toward; None sends the reference.

    Returns
    -------
    tuple of 4 float
        (w, x, y, z) unit.
    """
    if target is None or not 0.0 < quat.norm(target) < math.inf:
        return reference
    e = shortest_error(reference, quat.normalize(target))
    size = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    if size > TARGET_LEAD:
        k = TARGET_LEAD / size
        e = (e[0] * k, e[1] * k, e[2] * k)
    return quat.normalize(quat.mul(reference, quat.from_rotation_vector(e)))
