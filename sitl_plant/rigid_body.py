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

The equations are computed by the numba-compiled :mod:`sitl_plant.kernel` (their one home, shared
with the batched many-vehicle path); :class:`Dynamics` holds an airframe's constants for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eigenquad_core import quaternion as quat
from mixer.airframe import Airframe
from mixer.motor import DUTY, MotorModel
from sitl_plant import kernel
from sitl_plant.kernel import N_BODY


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
    ``−(c_y + k_r Σω_j) v_by``, ``−c_z v_bz`` (computed by
    :func:`sitl_plant.kernel.external_force`, at every RK4 stage).  ``drag`` None: no drag (an
    impulse alone).  The values live in :attr:`array`, the kernel's ``load`` row.
    """

    def __init__(self, drag: tuple[float, float, float, float] | None):
        self.array = np.zeros(kernel.LOAD_COLUMNS)
        self.drag = drag  # (c_x, c_y, c_z in N/(m/s), k_r in N/(m/s) per rad/s) or None

    @property
    def drag(self) -> tuple[float, float, float, float] | None:
        """(c_x, c_y, c_z in N/(m/s), k_r in N/(m/s) per rad/s), or None for no drag."""
        if self.array[0] != kernel.WITH_DRAG:
            return None
        return tuple(self.array[1:5].tolist())

    @drag.setter
    def drag(self, value) -> None:
        self.array[0] = kernel.FORCE_ONLY if value is None else kernel.WITH_DRAG
        self.array[1:5] = 0.0 if value is None else value

    @property
    def wind(self) -> tuple[float, float, float]:
        """m/s, NED, the air's velocity."""
        return tuple(self.array[5:8].tolist())

    @wind.setter
    def wind(self, value) -> None:
        self.array[5:8] = value

    @property
    def force(self) -> tuple[float, float, float]:
        """N, NED, the applied force."""
        return tuple(self.array[8:11].tolist())

    @force.setter
    def force(self, value) -> None:
        self.array[8:11] = value

    @property
    def torque(self) -> tuple[float, float, float]:
        """N m, body FRD, the applied torque."""
        return tuple(self.array[11:14].tolist())

    @torque.setter
    def torque(self, value) -> None:
        self.array[11:14] = value


NO_LOAD = np.zeros(kernel.LOAD_COLUMNS)  # the kernel's load of a body without External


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
        # The compiled kernel's constants (sitl_plant.kernel): one row per rotor, and the body.
        self.rotor_table = np.array(self._rotors, dtype=float).reshape(self.n, kernel.ROTOR_COLUMNS)
        self._healthy = self.rotor_table.copy()
        self.external: External | None = None
        ix, iy, iz = self.inertia
        self.body = np.array([self.mass, ix, iy, iz, self.gravity,
                              float(options.aerodynamic_torques), float(options.thrust)])

    @property
    def load(self) -> np.ndarray:
        """The kernel's external-load row (:data:`NO_LOAD` without :attr:`external`)."""
        return NO_LOAD if self.external is None else self.external.array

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
        self.rotor_table[j, 3] = self._healthy[j, 3] * efficiency
        self.rotor_table[j, 4] = self._healthy[j, 4] * efficiency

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

    def derivative(self, s, u) -> list[float]:
        """Time derivative of the state s for motor commands u (each in 0..1), by the compiled
        :func:`sitl_plant.kernel.derivative`."""
        out = np.empty(len(s))
        kernel.derivative(np.asarray(s, dtype=float), np.asarray(u, dtype=float), self.rotor_table,
                          self.body, self.load, out)
        return out.tolist()

    def acceleration(self, s) -> tuple[float, float, float]:
        """NED acceleration (m/s²) of state s: the translational part of :meth:`derivative`
        (thrust, gravity and external loads), which depends on the rotor speeds, not on the
        commands."""
        out = np.empty(3)
        kernel.acceleration(np.asarray(s, dtype=float), self.rotor_table, self.body, self.load,
                            out)
        return (float(out[0]), float(out[1]), float(out[2]))

    def step(self, s, u, dt: float) -> list[float]:
        """One classical RK4 step of length dt (s) with commands held; q renormalized (the
        compiled :func:`sitl_plant.kernel.rk4_step`)."""
        out = np.empty(len(s))
        kernel.rk4_step(np.asarray(s, dtype=float), np.asarray(u, dtype=float), dt,
                        self.rotor_table, self.body, self.load, out, np.empty((5, len(s))))
        return out.tolist()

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
