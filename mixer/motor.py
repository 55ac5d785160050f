"""ESC + BLDC motor + propeller model, paper (5)-(8), and its static inverse.

The plant integrates :meth:`MotorModel.acceleration`; the companion uses :meth:`command_for_thrust`
(the static inverse) and :attr:`MotorModel.time_constant` (the linearization (7)) and never the
dynamics themselves.  Both build the model from the airframe file alone.

Rotor speed ω ≥ 0 is the magnitude of the spin, rad/s; thrust ``T = kT ω²`` (f3), drag torque
``δ = kQ ω²`` (f4).  What a 0..1 command means depends on ``motor.command``:

``"duty"``  (paper (5), ESC voltage)
    ``I_r ω̇ = f1(u − Kω) − f4(ω)`` with ``B = 0`` (friction lumped into f4).  Spinning up, the drive
    is ``f1(x) = G1 x``, so ``I_r ω̇ = G1 (u − u*(ω))`` with the holding duty
    ``u*(ω) = Kω + kQ ω²/G1``.  Spinning down (u < u*(ω)) the ESC's braking has the smaller gain
    G2 about the same holding point: ``I_r ω̇ = G2 (u − u*(ω))``.  K, G1 and G2 follow from the
    airframe: ``u*(max_speed) = 1`` and the small-signal time constants at hover,
    ``τ = I_r / (G (K + 2 kQ ω_h / G1))``, equal ``time_constant_up`` / ``time_constant_down``.
``"speed"``  (normalized speed set-point, as PX4's Gazebo motor model)
    ``ω̇ = (u ω_max − ω)/τ``, τ the up or down time constant.
``"thrust"``  (normalized thrust, linear in the command at steady state)
    ``ω̇ = (ω_max √u − ω)/τ``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mixer.airframe import Airframe, MotorParams

DUTY, SPEED, THRUST = 0, 1, 2
_KIND = {"duty": DUTY, "speed": SPEED, "thrust": THRUST}


@dataclass(frozen=True)
class MotorModel:
    """One rotor's actuator model with its derived constants."""

    params: MotorParams
    kind: int  # DUTY, SPEED or THRUST
    hover_speed: float  # rad/s, ω_h: this rotor's share of the weight
    gain_up: float  # N m per unit duty, G1 (duty model only)
    gain_down: float  # N m per unit duty, G2 (duty model only)
    back_emf: float  # per rad/s, K (duty model only)

    @classmethod
    def from_airframe(cls, airframe: Airframe, index: int) -> MotorModel:
        """Derive the constants for rotor ``index``; ValueError if the data are inconsistent."""
        p = airframe.rotors[index].motor
        share = airframe.hover_thrust / len(airframe.rotors)
        hover_speed = math.sqrt(share / p.thrust_coefficient)
        if hover_speed >= p.max_speed:
            raise ValueError(f"hover needs {hover_speed:.0f} rad/s, above max_speed")
        kind = _KIND[p.command]
        gain_up = gain_down = back_emf = 0.0
        if kind == DUTY:
            damping = p.rotor_inertia / p.time_constant_up  # N m s: G1 K + 2 kQ ω_h
            emf_part = damping - 2.0 * p.drag_coefficient * hover_speed  # G1 K
            if emf_part <= 0.0:
                raise ValueError(
                    "time_constant_up is longer than the propeller drag alone allows "
                    f"(at most {p.rotor_inertia / (2 * p.drag_coefficient * hover_speed):.4f} s)")
            gain_up = p.max_speed * (emf_part + p.drag_coefficient * p.max_speed)
            back_emf = emf_part / gain_up
            gain_down = gain_up * p.time_constant_up / p.time_constant_down
        return cls(p, kind, hover_speed, gain_up, gain_down, back_emf)

    # -- dynamics (the plant) -------------------------------------------------------------------

    def acceleration(self, command: float, speed: float) -> float:
        """Rotor angular acceleration ω̇, rad/s², for a command in 0..1 at speed ω ≥ 0."""
        p = self.params
        if self.kind == DUTY:
            holding = self.back_emf * speed + p.drag_coefficient * speed * speed / self.gain_up
            error = command - holding
            gain = self.gain_up if error >= 0.0 else self.gain_down
            return gain * error / p.rotor_inertia
        target = p.max_speed * (command if self.kind == SPEED else math.sqrt(command))
        tau = p.time_constant_up if target >= speed else p.time_constant_down
        return (target - speed) / tau

    # -- static inverse and linearization (the companion) ---------------------------------------

    def speed_for_command(self, command: float) -> float:
        """Steady rotor speed, rad/s, for a command in 0..1."""
        p = self.params
        if self.kind == SPEED:
            return p.max_speed * command
        if self.kind == THRUST:
            return p.max_speed * math.sqrt(command)
        # Solve kQ/G1 ω² + K ω − u = 0 for ω ≥ 0.
        a, b = p.drag_coefficient / self.gain_up, self.back_emf
        return (-b + math.sqrt(b * b + 4.0 * a * command)) / (2.0 * a)

    def command_for_speed(self, speed: float) -> float:
        """Command in 0..1 that holds rotor speed ω (rad/s) at steady state."""
        p = self.params
        s = min(max(speed, 0.0), p.max_speed)
        if self.kind == SPEED:
            return s / p.max_speed
        if self.kind == THRUST:
            return (s / p.max_speed) ** 2
        return self.back_emf * s + p.drag_coefficient * s * s / self.gain_up

    def command_for_thrust(self, thrust: float) -> float:
        """Command in 0..1 that holds thrust T (N) at steady state."""
        return self.command_for_speed(math.sqrt(max(thrust, 0.0) / self.params.thrust_coefficient))

    @property
    def time_constant(self) -> float:
        """Small-signal time constant at hover, s: the mean of spin-up and spin-down rates, (7)."""
        p = self.params
        return 2.0 / (1.0 / p.time_constant_up + 1.0 / p.time_constant_down)
