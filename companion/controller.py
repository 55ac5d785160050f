"""The flight controller: set-point and estimate in, motor commands out (paper Fig. 5).

One tick: position loop → desired acceleration → desired attitude and thrust (21)-(26) → attitude
controller (eigenaxis slew + per-axis LQR, or the Euler baseline) → body moments with gyroscopic
feed-forward → mixer (allocation with saturation, motor-model inverse) → commands in 0..1.

While a position is held, ``priority = "thrust_first"`` (the default) puts the thrust axis first:
the tilt is commanded at once and the heading follows at the pace the yaw allows
(:mod:`companion.heading`), and an upset (thrust axis over 60° from where it should be) is flown by
the reduced-attitude law of :mod:`companion.recovery` until the thrust axis is back.
``priority = "eigenaxis"`` is the paper's single eigenaxis for the whole error.  Attitude set-points
are always the paper's single eigenaxis.

Everything about the vehicle comes from the airframe file: gains are designed at start-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from companion.attitude import AttitudeController, SlewLimits, slew_lag_margin
from companion.authority import authority as _authority
from companion.authority import authority_rows
from companion.eigenaxis import (
    COMPOSITIONS,
    THRUST_LAWS,
    desired_attitude,
    desired_thrust,
    heading_frame,
)
from companion.heading import HeadingLimits, HeadingReference
from companion.lqr_axis import AxisWeights, design_attitude
from companion.position import PositionController, PositionLimits
from companion.recovery import Recovery, RecoveryLimits
from eigenquad_core import quaternion as quat
from mixer.airframe import Airframe
from mixer.allocation import Mixer

CONTROLLERS = ("eigenaxis", "euler")
PRIORITIES = ("thrust_first", "eigenaxis")


@dataclass(frozen=True)
class ControllerConfig:
    """Everything tunable about the controller (gains are derived from it and the airframe)."""

    kind: str = "eigenaxis"  # "eigenaxis" or "euler"
    composition: str = "tilt_yaw"  # (24): "tilt_yaw" (Q_t ⊗ Q_y) or "yaw_tilt" (Q_y ⊗ Q_t)
    thrust_law: str = "norm"  # (25) "norm" or (26) "vertical"
    # Position mode: "thrust_first", or one "eigenaxis" for the whole error (the paper's loop).
    # None: thrust_first for the eigenaxis controller; the Euler baseline flies the paper's one
    # loop on its Euler error, so that comparing the two compares the errors, not two structures.
    priority: str | None = None
    axis: AxisWeights = field(default_factory=AxisWeights)
    slew: SlewLimits = field(default_factory=SlewLimits)
    position: PositionLimits = field(default_factory=PositionLimits)
    heading: HeadingLimits = field(default_factory=HeadingLimits)
    recovery: RecoveryLimits = field(default_factory=RecoveryLimits)

    def __post_init__(self):
        if self.priority is None:
            object.__setattr__(self, "priority",
                               "thrust_first" if self.kind == "eigenaxis" else "eigenaxis")
        for name, value, allowed in (("kind", self.kind, CONTROLLERS),
                                     ("composition", self.composition, COMPOSITIONS),
                                     ("thrust_law", self.thrust_law, THRUST_LAWS),
                                     ("priority", self.priority, PRIORITIES)):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}, not {value!r}")


@dataclass(frozen=True)
class Target:
    """What the controller is asked to do this tick."""

    position: tuple[float, float, float] | None = None  # m NED (position mode)
    yaw: float = 0.0  # rad (position mode)
    attitude: tuple[float, float, float, float] | None = None  # (w,x,y,z) (attitude mode)
    thrust: float | None = None  # N (attitude mode); None = hover
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s NED feed-forward


# What a re-configuration carries over, per part (FlightController.configure): the state, not
# what the gains and limits derive.
ATTITUDE_STATE = ("reference", "target", "reference_rate", "reference_accel", "command",
                  "_rates", "_ref_accel_state", "_ref_command", "accel_state", "integral")
RECOVERY_STATE = ("active", "axis", "yaw_rate")
PATH_STATE = ("active", "drift_accel", "position", "velocity", "target", "_relative")


def _carry(old, new, names) -> None:
    """Copy the state attributes ``names`` of ``old`` onto ``new`` (lists copied)."""
    for name in names:
        value = getattr(old, name)
        setattr(new, name, list(value) if isinstance(value, list) else value)


class FlightController:
    """Eigenaxis (or Euler baseline) flight controller for one airframe.

    Parameters
    ----------
    airframe : Airframe
    dt : float
        Control period, s.
    config : ControllerConfig
    """

    def __init__(self, airframe: Airframe, dt: float,
                 config: ControllerConfig = ControllerConfig()):
        self.airframe, self.dt = airframe, dt
        self.mixer = Mixer(airframe)
        self.inertia = airframe.inertia
        self._hover_thrusts = self.mixer.allocation.thrusts(airframe.hover_thrust, 0.0, 0.0, 0.0)
        self._spin_inertia = [r.spin * r.motor.rotor_inertia for r in airframe.rotors]
        self._kt = [r.motor.thrust_coefficient for r in airframe.rotors]
        self.thrusts = list(self._hover_thrusts)
        self.collective = airframe.hover_thrust  # N, the last tick's collective thrust
        self.moment = (0.0, 0.0, 0.0)  # N m, the last tick's body moment
        self.accel_command = (0.0, 0.0, 0.0)  # rad/s², the last tick's angular acceleration
        # Per rotor: thrust per unit moment about x, y, z, and the room above and below hover.
        self.authority_rows = authority_rows(self.mixer.allocation.inverse, self._hover_thrusts,
                                             self.mixer.allocation.max_thrust)
        self._authority_table = tuple(tuple(float(c) for c in row) for row in self.authority_rows)
        self.yaw_accel_cap: float | None = None  # rad/s²: an autopilot's own yaw limit
        self.configure(config)

    def configure(self, config: ControllerConfig) -> None:
        """Apply a new configuration (gains re-designed); takes effect on the next tick.

        A re-configuration in flight (a PARAM_SET) keeps the state: the slew reference, the
        rotor-acceleration model and the integrators of the attitude loop, a recovery in
        progress, the heading reference, the position integral and the way back; only the gains
        and limits change.  (Re-started, the reference's acceleration state and the integrators
        jumped to zero and a recovery was dropped mid-flip.)
        """
        self.config = config
        self.axis_gains = design_attitude(self.airframe, self.dt, config.axis)
        old = getattr(self, "attitude", None)
        self.attitude = AttitudeController(self.axis_gains, self.dt, self.authority, config.slew,
                                           euler=config.kind == "euler", inertia=self.inertia,
                                           lag_margin=slew_lag_margin(self.airframe))
        if old is not None:
            _carry(old, self.attitude, ATTITUDE_STATE)
        old_heading = getattr(self, "heading", None)
        # The heading reference may use what the slew reference may about yaw at rest: the
        # authority less the slew's derived margin (companion.attitude), times the pilot's share.
        yaw_accel = config.heading.authority_share * self.attitude.available((0.0, 0.0, 1.0))
        if self.yaw_accel_cap is not None:
            yaw_accel = min(yaw_accel, self.yaw_accel_cap)
        self.heading = HeadingReference(yaw_accel, self.dt, config.heading)
        if old_heading is not None and old_heading.yaw is not None:
            self.heading.reset(old_heading.yaw, old_heading.rate)
        lag = max(max(r.motor.time_constant_up, r.motor.time_constant_down)
                  for r in self.airframe.rotors)
        old_recovery = getattr(self, "recovery", None)
        self.recovery = Recovery(self.axis_gains, self.dt, self.authority, self.inertia, lag,
                                 config.recovery)
        if old_recovery is not None:  # a recovery in progress carries on under the new gains
            _carry(old_recovery, self.recovery, RECOVERY_STATE)
        old_pos = getattr(self, "position", None)
        af = self.airframe
        margin = sum(self.mixer.allocation.max_thrust) / af.mass - af.gravity
        self.position = PositionController(self.dt, af.gravity, config.position,
                                           config.recovery.arrest_share * margin)
        self._upright_cos = math.cos(config.position.return_start)
        if old_pos is not None:
            self.position.integral = list(old_pos.integral)
            _carry(old_pos.path, self.position.path, PATH_STATE)

    def cap_yaw_accel(self, accel: float) -> None:
        """Keep the heading reference's acceleration within ``accel`` (rad/s²): an autopilot that
        shapes the companion's rates with its own limit (ArduPilot ``ATC_ACCEL_Y_MAX``) would lag
        a faster reference, and the turn would overshoot."""
        self.yaw_accel_cap = accel
        self.heading.accel = min(self.heading.accel, accel)

    def reconfigured(self, **changes) -> None:
        """configure(replace(config, **changes))."""
        self.configure(replace(self.config, **changes))

    def authority(self, axis) -> float:
        """Largest angular acceleration (rad/s²) about a unit body axis, from hover thrust
        (:func:`companion.authority.authority`)."""
        ix, iy, iz = self.inertia
        return _authority(self._authority_table, ix, iy, iz, axis[0], axis[1], axis[2])

    def reset(self, estimate) -> None:
        """Start from the vehicle's current state (no jump in the references)."""
        self.resume(estimate)
        self.position.reset()

    def resume(self, estimate) -> None:
        """Fly on from the vehicle's current state after a gap (a link back after a short loss):
        the references start there, the position loop's integral (the trim it has learnt, still
        acting) stays; zeroing it, as :meth:`reset` does, kicked the vehicle on the real SITL."""
        self.attitude.reset(estimate.attitude, estimate.rates)
        self.heading.reset(quat.as_euler(estimate.attitude)[2], estimate.rates[2])
        self.recovery.active = False
        self.position.path.active = False

    def update(self, estimate, target: Target) -> list[float]:
        """Motor commands (0..1 each) for one tick."""
        af = self.airframe
        h = self._spin()  # of the last tick's thrusts: the recovery law and the moment read it
        if target.attitude is None:
            # While the recovery law flies the way back starts at the vehicle's state, and once
            # upright the law flies toward it.
            upset = self.recovery.active and self.config.priority == "thrust_first"
            upright = not upset or quat.body_z(estimate.attitude)[2] >= self._upright_cos
            accel = self.position.update(estimate.position, estimate.velocity, target.position,
                                         target.velocity, upset=upset, upright=upright)
            thrust = desired_thrust(accel, af.gravity, af.mass, estimate.attitude,
                                    self.config.thrust_law)
            if self.config.priority == "thrust_first":
                v = self._thrust_first(estimate, accel, target.yaw, h)
            else:
                v = self.attitude.update(estimate.attitude, estimate.rates,
                                         self._attitude_for(accel, target.yaw))
        else:
            thrust = af.hover_thrust if target.thrust is None else target.thrust
            v = self.attitude.update(estimate.attitude, estimate.rates, target.attitude)
        self.accel_command = v  # rad/s², body: what the rate form (companion.rate_output) reads
        moment = self._moment(v, estimate.rates, h)
        self.collective, self.moment = thrust, moment  # N and N m: what this tick asked for
        self.thrusts = self.mixer.allocation.thrusts(thrust, *moment)
        achieved = self.mixer.allocation.forward(self.thrusts)
        self.attitude.achieved(tuple((achieved[k + 1] - self._ff[k]) / self.inertia[k]
                                     for k in range(3)))
        return self.mixer.commands_for(self.thrusts)

    def _attitude_for(self, accel, yaw: float) -> quat.Quat:
        """Q_d of (24) for NED acceleration accel (m/s²) and heading yaw (rad)."""
        composition = self.config.composition
        command = heading_frame(accel, yaw) if composition == "yaw_tilt" else accel
        return desired_attitude(command, yaw, self.airframe.gravity, composition)

    def _thrust_first(self, estimate, accel, yaw: float, h: float) -> quat.Vec3:
        """Angular acceleration (rad/s²) putting the thrust axis first: the recovery law while
        upset (``h``: the rotors' angular momentum, N m s), else the attitude loop toward the tilt
        at once and the heading at yaw's pace."""
        direction = (-accel[0], -accel[1], self.airframe.gravity - accel[2])
        was_active = self.recovery.active
        if self.recovery.engaged(estimate.attitude, direction, estimate.rates):
            return self.recovery.update(estimate.attitude, direction, estimate.rates,
                                        self.attitude.accel_state,
                                        self.inertia[2] * estimate.rates[2] + h)
        if was_active:  # hand back without a jump: the loop starts from the vehicle's state
            state = list(self.attitude.accel_state)
            self.attitude.reset(estimate.attitude, estimate.rates)
            self.attitude.accel_state = state
            self.heading.reset(quat.as_euler(estimate.attitude)[2], estimate.rates[2])
        before = self.heading.yaw
        psi = self.heading.update(yaw)
        turn = 0.0 if psi == before else math.remainder(psi - before, 2.0 * math.pi)
        if turn != 0.0 and self.attitude.reference is not None:
            # The target turns about its own z axis, Q_t ⊗ Q_y(ψ) ⊗ Q_z(δψ): so does the reference,
            # which keeps its thrust axis where it is instead of slewing the turn about an
            # eigenaxis with a yaw part (the heading reference has already shaped it).
            self.attitude.reference = quat.mul(self.attitude.reference, quat.from_yaw(turn))
        return self.attitude.update(estimate.attitude, estimate.rates,
                                    self._attitude_for(accel, psi))

    def _spin(self) -> float:
        """h: the rotors' angular momentum about body z (N m s), from the last thrusts."""
        return sum(si * math.sqrt(max(t, 0.0) / kt)
                   for si, t, kt in zip(self._spin_inertia, self.thrusts, self._kt))

    def _moment(self, accel, rates, h: float) -> tuple[float, float, float]:
        """Body moment: I v plus feed-forward of ω × (I ω + h), the gyroscopic moments (12), with
        h the rotors' angular momentum about body z (N m s, :meth:`_spin`)."""
        ix, iy, iz = self.inertia
        p, q, r = rates
        hx, hy, hz = ix * p, iy * q, iz * r + h
        self._ff = (q * hz - r * hy, r * hx - p * hz, p * hy - q * hx)
        return (ix * accel[0] + self._ff[0], iy * accel[1] + self._ff[1],
                iz * accel[2] + self._ff[2])
