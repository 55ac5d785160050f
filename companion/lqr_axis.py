"""Per-axis LQR/LQI attitude control on the axis models (34)-(35), re-derived with units.

Erratum 6: the paper's (34) drops the arm and inertia from its second row and reads the output
from the integral state.  Re-derived for one body axis, linearized at hover (7)-(8): a commanded
moment ``M_c`` (what the mixer is asked for) becomes the rotor-speed differences that produce it
through the motors' first-order lag τ, so the produced moment ``M`` follows ``Ṁ = (M_c − M)/τ``.
Written per unit inertia (``a = M/I``, ``v = M_c/I``, both rad/s²) the roll and pitch models are::

    ȧ = (v − a)/τ          a: angular acceleration from the rotors     [rad/s²]
    ω̇ = a                  ω: body rate about the axis                 [rad/s]
    θ̇ = ω                  θ: angle about the axis, −(eigenaxis error) [rad]
    ζ̇ = θ                  ζ: integral of the angle (LQI)              [rad s]

which is (34) with its first state scaled by ``la n / I`` (``n = 2 kT ω_h``): the paper's state
is the rotor-speed difference.  For yaw (35) the moment is the propeller drag ``a`` plus the
reaction of the rotors' own acceleration ``I_r ω̇_j``; with ``m = 2 kQ ω_h`` that adds a direct
term ``ρ = I_r / (m τ)``::

    ω̇ = (1 − ρ) a + ρ v

All axes share one weighting on this per-unit-inertia form, so that roll, pitch and yaw answer an
eigenaxis error with nearly equal dynamics, which is what keeps the rotation on the eigenaxis (32).
The gains are designed with python-control's ``dlqr`` on the zero-order-hold discretization at the
control rate, from the airframe; each design is kept in :mod:`companion.gain_cache`, so that a
start with the same airframe, period and weights imports neither python-control nor scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion import gain_cache
from mixer.airframe import Airframe
from mixer.motor import MotorModel


@dataclass(frozen=True)
class AxisWeights:
    """LQR weights of the per-unit-inertia axis model (Bryson's rule: the size of each term
    that costs one unit)."""

    angle: float = 0.02  # rad
    rate: float = 0.5  # rad/s
    integral: float = 0.2  # rad s
    accel: float = 20.0  # rad/s², commanded angular acceleration


def axis_model(time_constant: float, direct: float = 0.0):
    """Continuous axis model, states ``[a, ω, θ, ζ]``, input v (rad/s²), output θ (rad).

    Parameters
    ----------
    time_constant : float
        Motor small-signal time constant τ, s.
    direct : float
        ρ, the share of the commanded moment that acts at once (yaw: rotor reaction torque).

    Returns
    -------
    control.StateSpace
    """
    import control  # slow to import: only where a design is made

    tau = time_constant
    a = np.array([[-1.0 / tau, 0, 0, 0],
                  [1.0 - direct, 0, 0, 0],
                  [0, 1.0, 0, 0],
                  [0, 0, 1.0, 0]])
    b = np.array([[1.0 / tau], [direct], [0], [0]])
    c = np.array([[0, 0, 1.0, 0]])
    return control.ss(a, b, c, 0)


def yaw_direct_share(motor: MotorModel) -> float:
    """ρ = I_r / (2 kQ ω_h τ) of the yaw model (35)."""
    p = motor.params
    return p.rotor_inertia / (2.0 * p.drag_coefficient * motor.hover_speed * motor.time_constant)


@dataclass(frozen=True)
class AxisGains:
    """Discrete LQR gains of one axis: ``v = −K [a, ω, θ, ζ]``."""

    gains: tuple[float, float, float, float]
    poles: tuple[complex, ...]  # closed-loop discrete poles
    time_constant: float  # s, τ of the model
    direct: float  # ρ of the model
    dt: float  # s, the control period of the discretization

    @property
    def model(self):
        """The discrete model (control.StateSpace) the gains were designed on."""
        import control

        return control.c2d(axis_model(self.time_constant, self.direct), self.dt, method="zoh")


def lqr_weights(weights: AxisWeights) -> tuple[np.ndarray, np.ndarray]:
    """State and input weight matrices Q (4×4) and R (1×1) from the Bryson scales."""
    q = np.diag([0.0, 1.0 / weights.rate**2, 1.0 / weights.angle**2, 1.0 / weights.integral**2])
    return q, np.array([[1.0 / weights.accel**2]])


def design_axis(time_constant: float, direct: float, dt: float,
                weights: AxisWeights = AxisWeights()) -> AxisGains:
    """LQR gains for one axis model, discretized with zero-order hold at dt (s); from the gain
    cache when this design was made before (identical floats)."""
    inputs = {"time_constant": time_constant, "direct": direct, "dt": dt,
              "weights": [weights.angle, weights.rate, weights.integral, weights.accel]}
    result = gain_cache.cached("axis", inputs, lambda: _dlqr(time_constant, direct, dt, weights))
    return AxisGains(tuple(result["gains"]), tuple(complex(re, im) for re, im in result["poles"]),
                     time_constant, direct, dt)


def _dlqr(time_constant: float, direct: float, dt: float, weights: AxisWeights) -> dict:
    """python-control's dlqr on the discretized axis model: gains and poles as JSON floats."""
    import control

    sysd = control.c2d(axis_model(time_constant, direct), dt, method="zoh")
    q, r = lqr_weights(weights)
    k, _, poles = control.dlqr(sysd, q, r)
    return {"gains": [float(v) for v in np.ravel(k)],
            "poles": [[float(complex(p).real), float(complex(p).imag)] for p in poles]}


def design_attitude(airframe: Airframe, dt: float, weights: AxisWeights = AxisWeights()
                    ) -> tuple[AxisGains, AxisGains, AxisGains]:
    """Roll, pitch and yaw gains for an airframe at control period dt (s)."""
    motor = MotorModel.from_airframe(airframe, 0)
    tau = motor.time_constant
    roll_pitch = design_axis(tau, 0.0, dt, weights)
    yaw = design_axis(tau, yaw_direct_share(motor), dt, weights)
    return roll_pitch, roll_pitch, yaw
