"""Airframe descriptions: the one file both the plant and the companion read.

An airframe TOML file holds the mass, inertia, motor and rotor data of one vehicle, plus optional
sensor settings.  :func:`load_airframe` reads and checks it; everything else takes the frozen
:class:`Airframe` it returns.  See ``mixer/airframes/default.toml`` for every key with its unit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from eigenquad_core.config import ConfigError, Table, read_toml, resolve

STANDARD_GRAVITY = 9.80665  # m/s^2
COMMAND_KINDS = ("duty", "speed", "thrust")


@dataclass(frozen=True)
class MotorParams:
    """ESC + motor + propeller data of one rotor (paper section II-B)."""

    thrust_coefficient: float  # N/(rad/s)^2, T = kT ω² (f3)
    drag_coefficient: float  # N m/(rad/s)^2, δ = kQ ω² (f4)
    time_constant_up: float  # s, small-signal spin-up time constant at hover (G1)
    time_constant_down: float  # s, small-signal spin-down time constant at hover (G2)
    max_speed: float  # rad/s, steady speed at command 1.0
    rotor_inertia: float  # kg m^2, rotor + propeller about the spin axis (I_r)
    command: str  # "duty", "speed" or "thrust": what a 0..1 command means

    @property
    def max_thrust(self) -> float:
        """Thrust at max_speed, N."""
        return self.thrust_coefficient * self.max_speed**2


@dataclass(frozen=True)
class Rotor:
    """One rotor: where it is and which way it turns."""

    position: tuple[float, float, float]  # m, body FRD, from the centre of mass
    # +1: clockwise seen from above (spin vector along +z body, down); -1: counter-clockwise
    spin: int
    motor: MotorParams


@dataclass(frozen=True)
class ImuParams:
    """Gyro, accelerometer and magnetometer noise (continuous-time densities)."""

    rate: float = 1000.0  # Hz
    gyro_noise_density: float = 8.7e-5  # rad/s/√Hz (0.005 °/s/√Hz)
    gyro_bias_random_walk: float = 4.0e-6  # rad/s²/√Hz
    gyro_turn_on_bias: float = 0.005  # rad/s, standard deviation per axis
    accel_noise_density: float = 1.5e-3  # m/s²/√Hz (150 µg/√Hz)
    accel_bias_random_walk: float = 6.0e-5  # m/s³/√Hz
    accel_turn_on_bias: float = 0.05  # m/s², standard deviation per axis
    mag_noise: float = 0.003  # gauss, standard deviation per sample
    baro_noise: float = 0.1  # m, standard deviation per sample


@dataclass(frozen=True)
class PositionSensorParams:
    """A mocap- or GPS-like position and velocity sensor.

    A fix is measured at time t and delivered at t + ``delay``, ``rate`` times a second; before
    ``first_fix`` (s after power-up) the receiver reports "no fix", as a GNSS receiver does in its
    first seconds.  The defaults are a mocap-like sensor: 50 Hz, no delay, a fix from t = 0.
    GNSS-like: ``rate = 5``, ``delay = 0.1``..``0.25``, ``first_fix`` a few seconds, and a slowly
    wandering position error (``position_drift`` with ``drift_time``) on top of the white noise.
    """

    rate: float = 50.0  # Hz
    position_noise: float = 0.02  # m, standard deviation per axis per sample
    velocity_noise: float = 0.03  # m/s, standard deviation per axis per sample
    delay: float = 0.0  # s, from the time a fix is measured to the time it is delivered
    first_fix: float = 0.0  # s after start: time to first fix ("no fix" messages until then)
    position_drift: float = 0.0  # m, standard deviation per axis of a Gauss-Markov wander
    drift_time: float = 30.0  # s, correlation time of that wander


# Drag defaults (used for the keys a [drag] table leaves out, and for the whole model when an
# airframe without [drag] flies through wind): per kg of mass, the order of what is identified on
# small quadrotors (mass-normalized rotor drag 0.3-0.45 s⁻¹ horizontally, Faessler et al. 2018).
DEFAULT_LINEAR_DRAG = 0.1  # N/(m/s) per kg, each body axis: the frame's parasitic drag
DEFAULT_ROTOR_DRAG = 0.25  # N/(m/s) per kg at hover speed: all rotors' induced drag together


@dataclass(frozen=True)
class DragParams:
    """The optional ``[drag]`` table: aerodynamic drag on the air-relative velocity.

    The force in body FRD axes on the air-relative velocity ``v_b`` (m/s) is
    ``F_x = −(linear_x + rotor Σω_j) v_bx``, ``F_y = −(linear_y + rotor Σω_j) v_by``,
    ``F_z = −linear_z v_bz``: a linear parasitic drag per axis plus the rotor-induced (blade
    flapping) drag of each rotor, proportional to its speed ω_j and to the velocity in the rotor
    plane.  A key left out (None) takes its default from :func:`drag_coefficients`.
    """

    linear: tuple[float, float, float] | None = None  # N/(m/s), body FRD x, y, z
    rotor: float | None = None  # N/(m/s) per rad/s of one rotor's speed


@dataclass(frozen=True)
class Airframe:
    """One vehicle, as read from its TOML file."""

    name: str
    mass: float  # kg
    inertia: tuple[float, float, float]  # kg m^2, principal moments about body x, y, z (FRD)
    rotors: tuple[Rotor, ...]
    gravity: float = STANDARD_GRAVITY  # m/s^2
    imu: ImuParams = field(default_factory=ImuParams)
    position_sensor: PositionSensorParams = field(default_factory=PositionSensorParams)
    source: str = ""  # the file it was read from
    drag: DragParams | None = None  # the [drag] table; None: the file has none

    @property
    def hover_thrust(self) -> float:
        """Total thrust that balances weight, N."""
        return self.mass * self.gravity


_MOTOR_KEYS = ("thrust_coefficient", "drag_coefficient", "time_constant_up", "time_constant_down",
               "max_speed", "rotor_inertia")


def _motor(table: Table, base: dict | None) -> MotorParams:
    """Read a [motor] table, or a rotor's overrides of it (base holds the shared values)."""
    values = {}
    for key in _MOTOR_KEYS:
        default = base[key] if base else ...
        values[key] = (table.number(key, positive=True) if default is ...
                       else table.number(key, default, positive=True))
    command_default = base["command"] if base else "duty"
    values["command"] = table.string("command", command_default, choices=COMMAND_KINDS)
    return MotorParams(**values)


def _sensor_table(top: Table, key: str, cls):
    table = top.table(key, {})
    defaults = cls()
    positive = ("rate", "drift_time")
    values = {name: table.number(name, getattr(defaults, name), positive=name in positive,
                                 minimum=0.0)
              for name in cls.__dataclass_fields__}
    table.done()
    return cls(**values)


def _drag(top: Table) -> DragParams | None:
    if not top.has("drag"):
        return None
    table = top.table("drag")
    linear = table.vector("linear", 3, minimum=0.0) if table.has("linear") else None
    rotor = table.number("rotor", minimum=0.0) if table.has("rotor") else None
    table.done()
    return DragParams(linear, rotor)


def drag_coefficients(airframe: Airframe) -> tuple[float, float, float, float]:
    """The drag model's coefficients, defaults filled in.

    Defaults: ``linear`` = :data:`DEFAULT_LINEAR_DRAG` · mass on each axis; ``rotor`` such that
    the rotors at hover speed (each ``ω_h = √(m g / (n kT))``) give :data:`DEFAULT_ROTOR_DRAG` ·
    mass together: ``rotor = 0.25 m / Σ ω_h``.

    Parameters
    ----------
    airframe : Airframe
        The vehicle (its ``drag`` may be None or leave keys out).

    Returns
    -------
    tuple of 4 float
        linear x, y, z (N/(m/s), body FRD) and rotor (N/(m/s) per rad/s).
    """
    drag = airframe.drag or DragParams()
    m = airframe.mass
    linear = drag.linear or (DEFAULT_LINEAR_DRAG * m,) * 3
    rotor = drag.rotor
    if rotor is None:
        n = len(airframe.rotors)
        hover = sum((airframe.hover_thrust / (n * r.motor.thrust_coefficient)) ** 0.5
                    for r in airframe.rotors)
        rotor = DEFAULT_ROTOR_DRAG * m / hover
    return (*linear, rotor)


def load_airframe(name_or_path: str) -> Airframe:
    """Read and check an airframe by shipped name or by path.

    Raises
    ------
    ConfigError
        Naming the file, the key and the problem, for a missing, mistyped, out-of-range or unknown
        key, and for a rotor layout that cannot produce thrust, roll, pitch and yaw independently.
    """
    path = resolve(name_or_path, "mixer", "airframes", "airframe")
    top = Table(read_toml(path), str(path))
    name = top.string("name")
    mass = top.number("mass", positive=True)
    inertia = top.vector("inertia", 3, positive=True)
    gravity = top.number("gravity", STANDARD_GRAVITY, positive=True)
    motor_table = top.table("motor")
    shared = _motor(motor_table, None)
    motor_table.done()
    rotors = []
    for table in top.tables("rotor"):
        position = table.vector("position", 3)
        spin = table.string("spin", choices=("cw", "ccw"))
        motor = _motor(table, shared.__dict__)
        table.done()
        rotors.append(Rotor(position, 1 if spin == "cw" else -1, motor))
    imu = _sensor_table(top, "imu", ImuParams)
    position_sensor = _sensor_table(top, "position_sensor", PositionSensorParams)
    drag = _drag(top)
    top.done()
    airframe = Airframe(name, mass, inertia, tuple(rotors), gravity, imu, position_sensor,
                        str(path), drag)
    _check_authority(airframe)
    return airframe


def _check_authority(airframe: Airframe) -> None:
    # Imported here: allocation depends on this module's dataclasses.
    from mixer.allocation import Allocation, AllocationError
    from mixer.motor import MotorModel

    where = airframe.source
    max_total = sum(r.motor.max_thrust for r in airframe.rotors)
    if max_total <= airframe.hover_thrust:
        raise ConfigError(where, "motor.max_speed",
                          f"full thrust {max_total:.2f} N cannot lift the weight "
                          f"{airframe.hover_thrust:.2f} N")
    try:
        Allocation.from_airframe(airframe)
    except AllocationError as exc:
        raise ConfigError(where, "rotor", str(exc)) from None
    for i in range(len(airframe.rotors)):
        try:
            MotorModel.from_airframe(airframe, i)
        except ValueError as exc:
            raise ConfigError(where, f"rotor[{i}]", str(exc)) from None
