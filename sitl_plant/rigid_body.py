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

External loads (scenario events: wind through the drag model, impulses) enter through
:class:`External`: a force ``F`` (NED) added to ``m v̇`` and a torque (body) added to ``I ω̇``.
Without one (``Dynamics.external is None``) the equations above are all there is.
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


class External:
    """External loads on the body: wind through the drag model, and an applied force and torque.

    The drag force (coefficients of :func:`mixer.airframe.drag_coefficients`) acts on the
    air-relative velocity ``v − wind`` in body axes: ``−(c_x + k_r Σω_j) v_bx``,
    ``−(c_y + k_r Σω_j) v_by``, ``−c_z v_bz``.  ``drag`` None: no drag (an impulse alone).
    """

    def __init__(self, drag: tuple[float, float, float, float] | None):
        self.drag = drag  # (c_x, c_y, c_z in N/(m/s), k_r in N/(m/s) per rad/s) or None
        self.wind = (0.0, 0.0, 0.0)  # m/s, NED, the air's velocity
        self.force = (0.0, 0.0, 0.0)  # N, NED
        self.torque = (0.0, 0.0, 0.0)  # N m, body FRD

    def load(self, s: list[float]) -> tuple[float, float, float]:
        """Force on state s, N, NED (drag plus the applied force); the torque is ``torque``."""
        fx, fy, fz = self.force
        if self.drag is None:
            return fx, fy, fz
        cx, cy, cz, kr = self.drag
        wx, wy, wz = self.wind
        ux, uy, uz = s[3] - wx, s[4] - wy, s[5] - wz  # air-relative velocity, NED
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        # R(q) written out once (body to NED): v_b = Rᵀ u, then F = R F_b.  Inline because this
        # runs four times a step (RK4); quaternion.rotate is the same rotation.
        r00, r11, r22 = 1.0 - 2.0 * (qy * qy + qz * qz), 1.0 - 2.0 * (qx * qx + qz * qz), \
            1.0 - 2.0 * (qx * qx + qy * qy)
        r01, r10 = 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qy + qw * qz)
        r02, r20 = 2.0 * (qx * qz + qw * qy), 2.0 * (qx * qz - qw * qy)
        r12, r21 = 2.0 * (qy * qz - qw * qx), 2.0 * (qy * qz + qw * qx)
        spin = kr * sum(s[N_BODY:])
        bx = -(cx + spin) * (r00 * ux + r10 * uy + r20 * uz)
        by = -(cy + spin) * (r01 * ux + r11 * uy + r21 * uz)
        bz = -cz * (r02 * ux + r12 * uy + r22 * uz)
        return (fx + r00 * bx + r01 * by + r02 * bz, fy + r10 * bx + r11 * by + r12 * bz,
                fz + r20 * bx + r21 * by + r22 * bz)


class Dynamics:
    """Equations of motion of one airframe; :meth:`step` advances the state by RK4.

    ``external`` (None, or an :class:`External`) adds drag, wind and applied loads;
    :meth:`set_efficiency` scales one rotor's thrust and drag torque (a damaged rotor).
    """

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
        self._healthy = self._rotors
        self.external: External | None = None

    def set_efficiency(self, j: int, efficiency: float) -> None:
        """Scale rotor j's thrust and drag torque (kT, kQ) by ``efficiency``.

        Parameters
        ----------
        j : int
            0-based rotor index.
        efficiency : float
            0..1; 1 restores the rotor.  Its motor (speed dynamics) is unchanged: the propeller,
            not the motor, lost its grip on the air.
        """
        c = self._healthy[j]
        rotors = list(self._rotors)
        rotors[j] = c[:3] + (c[3] * efficiency, c[4] * efficiency) + c[5:]
        self._rotors = tuple(rotors)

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
        ext = self.external
        if ext is not None:
            ex, ey, ez = ext.load(s)
            tx, ty, tz = ext.torque
            mx += tx
            my += ty
            mz += tz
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
        if ext is not None:
            m = self.mass
            ax, ay, az = ax + ex / m, ay + ey / m, az + ez / m
        return [s[3], s[4], s[5], ax, ay, az,
                0.5 * (-qx * p - qy * q - qz * r), 0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q + qz * p - qx * r), 0.5 * (qw * r + qx * q - qy * p),
                pd, qd, rd] + speeds_dot

    def acceleration(self, s: list[float]) -> tuple[float, float, float]:
        """NED acceleration (m/s²) of state s: the translational part of :meth:`derivative`
        (thrust, gravity and external loads), which depends on the rotor speeds, not on the
        commands."""
        ext = (0.0, 0.0, 0.0) if self.external is None else self.external.load(s)
        m = self.mass
        if not self.options.thrust:
            return (ext[0] / m, ext[1] / m, self.gravity + ext[2] / m)
        thrust = sum(c[3] * s[N_BODY + j] ** 2 for j, c in enumerate(self._rotors))
        f = -thrust / m
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        return (2.0 * (qx * qz + qw * qy) * f + ext[0] / m,
                2.0 * (qy * qz - qw * qx) * f + ext[1] / m,
                (1.0 - 2.0 * (qx * qx + qy * qy)) * f + self.gravity + ext[2] / m)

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
