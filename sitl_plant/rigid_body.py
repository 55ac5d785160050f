"""Rigid body plus rotors: the equations of motion, re-derived in NED/FRD, and an RK4 step.

State vector (plain list of floats, length 13 + n):

====== ============================================= =========
index  quantity                                      unit
====== ============================================= =========
0..2   position, NED                                 m
3..5   velocity, NED                                 m/s
6..9   attitude q = (w, x, y, z), body FRD to NED    1
10..12 body rates ω = (p, q, r), FRD                 rad/s
13..   rotor speeds ω_j ≥ 0 (spin magnitude)         rad/s
====== ============================================= =========

Rotational dynamics (paper (1), (2), (9)-(12), (15), (17), re-derived).  The body inertia I
includes the rotors as rigid parts; rotor j adds the relative angular momentum
``s_j I_r ω_j e_z`` (``s_j`` = +1 clockwise seen from above, spin vector along +z).  With
``h = Σ s_j I_r ω_j e_z`` the angular momentum about the centre of mass is ``H = I ω + h`` and
Euler's law ``dH/dt = M_ext`` in body axes gives::

    I ω̇ = M_thrust + M_drag − ḣ − ω × (I ω + h)

``−ω × h = (−I_r ω_R q, I_r ω_R p, 0)`` with ``ω_R = Σ s_j ω_j`` is the rotor gyroscopic moment
(12); ``−ḣ_z = −Σ s_j I_r ω̇_j`` together with the drag ``M_drag,z = −Σ s_j kQ ω_j²`` is the
reaction ``−Σ s_j Q_j``, ``Q_j = I_r ω̇_j + δ_j`` of (6).  ``M_thrust = Σ r_j × (0, 0, −T_j)``.

Translational dynamics (paper (3)-(4), (13)-(14), (18) with erratum 2) are written for the NED
velocity, which is equivalent to (4) and needs no ``Ω × V`` term::

    v̇ = q ⊗ (0, 0, −T/m) ⊗ q* + (0, 0, g)

Quaternion kinematics (28)-(29): ``q̇ = ½ q ⊗ (0, ω)``, renormalized after every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from eigenquad_core import quaternion as quat
from mixer.airframe import Airframe
from mixer.motor import DUTY, SPEED, MotorModel

N_BODY = 13  # states before the rotor speeds


@dataclass(frozen=True)
class DynamicsOptions:
    """Switches for physics tests; flight always uses the defaults."""

    aerodynamic_torques: bool = True  # thrust moments and propeller drag torque
    thrust: bool = True  # rotor thrust force
    gravity: bool = True


class Dynamics:
    """Equations of motion of one airframe; :meth:`step` advances the state by RK4."""

    def __init__(self, airframe: Airframe, options: DynamicsOptions = DynamicsOptions()):
        self.airframe = airframe
        self.options = options
        self.n = len(airframe.rotors)
        self.motors = tuple(MotorModel.from_airframe(airframe, i) for i in range(self.n))
        self.mass = airframe.mass
        self.inertia = airframe.inertia
        self.gravity = airframe.gravity if options.gravity else 0.0
        self._rotors = tuple(self._rotor_constants(r, m)
                             for r, m in zip(airframe.rotors, self.motors))

    @staticmethod
    def _rotor_constants(rotor, motor: MotorModel) -> tuple:
        p = motor.params
        if motor.kind == DUTY:
            law = (motor.back_emf, p.drag_coefficient / motor.gain_up,
                   motor.gain_up / p.rotor_inertia, motor.gain_down / p.rotor_inertia)
        else:
            law = (p.max_speed, 1.0 / p.time_constant_up, 1.0 / p.time_constant_down, 0.0)
        x, y, _ = rotor.position
        return (x, y, float(rotor.spin), p.thrust_coefficient, p.drag_coefficient,
                p.rotor_inertia, motor.kind) + law

    def derivative(self, s: list[float], u: list[float]) -> list[float]:
        """Time derivative of the state s for motor commands u (each in 0..1)."""
        aero, use_thrust = self.options.aerodynamic_torques, self.options.thrust
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        p, q, r = s[10], s[11], s[12]
        thrust = mx = my = mz = h = 0.0
        speeds_dot = []
        for j, (x, y, spin, kt, kq, ir, kind, a, b, c, d) in enumerate(self._rotors):
            w = s[N_BODY + j]
            if kind == DUTY:
                err = u[j] - (a * w + b * w * w)
                wd = (c if err >= 0.0 else d) * err
            else:
                target = a * (u[j] if kind == SPEED else math.sqrt(u[j]))
                wd = (target - w) * (b if target >= w else c)
            t = kt * w * w
            thrust += t
            if aero:
                mx -= y * t
                my += x * t
                mz -= spin * kq * w * w
            mz -= spin * ir * wd
            h += spin * ir * w
            speeds_dot.append(wd)
        ix, iy, iz = self.inertia
        hx, hy, hz = ix * p, iy * q, iz * r + h
        pd = (mx - (q * hz - r * hy)) / ix
        qd = (my - (r * hx - p * hz)) / iy
        rd = (mz - (p * hy - q * hx)) / iz
        f = -thrust / self.mass if use_thrust else 0.0
        # q ⊗ (0, 0, f) ⊗ q*: the third column of R times f.
        ax = 2.0 * (qx * qz + qw * qy) * f
        ay = 2.0 * (qy * qz - qw * qx) * f
        az = (1.0 - 2.0 * (qx * qx + qy * qy)) * f + self.gravity
        return [s[3], s[4], s[5], ax, ay, az,
                0.5 * (-qx * p - qy * q - qz * r), 0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q + qz * p - qx * r), 0.5 * (qw * r + qx * q - qy * p),
                pd, qd, rd] + speeds_dot

    def acceleration(self, s: list[float]) -> tuple[float, float, float]:
        """NED acceleration (m/s²) of state s: the translational part of :meth:`derivative`,
        which depends on the rotor speeds, not on the commands."""
        if not self.options.thrust:
            return (0.0, 0.0, self.gravity)
        thrust = sum(c[3] * s[N_BODY + j] ** 2 for j, c in enumerate(self._rotors))
        f = -thrust / self.mass
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        return (2.0 * (qx * qz + qw * qy) * f, 2.0 * (qy * qz - qw * qx) * f,
                (1.0 - 2.0 * (qx * qx + qy * qy)) * f + self.gravity)

    def step(self, s: list[float], u: list[float], dt: float) -> list[float]:
        """One classical RK4 step of length dt (s) with commands held; q renormalized."""
        f = self.derivative
        h2 = 0.5 * dt
        k1 = f(s, u)
        k2 = f([a + h2 * b for a, b in zip(s, k1)], u)
        k3 = f([a + h2 * b for a, b in zip(s, k2)], u)
        k4 = f([a + dt * b for a, b in zip(s, k3)], u)
        h6 = dt / 6.0
        out = [a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
               for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        n = math.sqrt(out[6] ** 2 + out[7] ** 2 + out[8] ** 2 + out[9] ** 2)
        out[6] /= n
        out[7] /= n
        out[8] /= n
        out[9] /= n
        for j in range(N_BODY, len(out)):
            if out[j] < 0.0:
                out[j] = 0.0
        return out

    # -- invariants -----------------------------------------------------------------------------

    def rotor_momentum(self, s: list[float]) -> float:
        """z component (body) of the rotors' relative angular momentum h, kg m²/s."""
        return sum(c[2] * c[5] * s[N_BODY + j] for j, c in enumerate(self._rotors))

    def angular_momentum(self, s: list[float]) -> tuple[float, float, float]:
        """Total angular momentum of body plus rotors about the centre of mass, NED, kg m²/s."""
        ix, iy, iz = self.inertia
        body = (ix * s[10], iy * s[11], iz * s[12] + self.rotor_momentum(s))
        return quat.rotate((s[6], s[7], s[8], s[9]), body)

    def rotational_energy(self, s: list[float]) -> float:
        """Kinetic energy of the body's rotation ½ ωᵀ I ω, J."""
        ix, iy, iz = self.inertia
        return 0.5 * (ix * s[10] ** 2 + iy * s[11] ** 2 + iz * s[12] ** 2)


def initial_state(position, velocity, attitude, body_rates, rotor_speeds) -> list[float]:
    """Assemble a state vector from its parts (attitude as a (w, x, y, z) quaternion)."""
    return (list(map(float, position)) + list(map(float, velocity))
            + list(quat.normalize(tuple(attitude))) + list(map(float, body_rates))
            + list(map(float, rotor_speeds)))
