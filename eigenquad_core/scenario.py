"""Scenarios: where a flight starts and which set-points it follows.

A scenario TOML file holds the initial state of the vehicle and a list of set-points, each held from
its time ``t`` until the next one.  :func:`load_scenario` reads and checks it; everything else takes
the frozen :class:`Scenario` it returns.  Angles are degrees in the file and radians (or unit
quaternions, scalar first) inside.  See ``eigenquad_core/scenarios/*.toml`` for every key with its
unit.  The optional ``home = [lat, lon, alt]`` (degrees, degrees, metres MSL) places the NED origin
on the Earth: the magnetic field (and so the declination) both processes assume is the world
magnetic model's there (:mod:`eigenquad_core.environment`); without it, PX4 SITL's default home.
The optional
``declination`` (degrees, east positive, -180..180) turns that field to another declination, for
both processes (the companion then takes it instead of the model's, as PX4 takes EKF2_MAG_DECL).
Optional ``[[event]]`` tables (a motor losing thrust, wind, an impulse, a sensor fault, a link
fault) are read by :mod:`eigenquad_core.events`.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy

from eigenquad_core import quaternion
from eigenquad_core.config import ConfigError, Table, read_toml, resolve
from eigenquad_core.environment import DEFAULT_HOME
from eigenquad_core.events import Event, read_events

Quat = quaternion.Quat
Vec3 = quaternion.Vec3

MOTOR_STATES = ("hover", "stopped")
GROUND_TOLERANCE = 1e-6  # m, how close "on the ground" must be


@dataclass(frozen=True)
class InitialState:
    """The vehicle's state at t = 0, possibly with random parts drawn by :meth:`realize`."""

    position: Vec3  # m, NED
    velocity: Vec3  # m/s, NED
    attitude: Quat | None  # unit quaternion (w, x, y, z), body FRD to NED; None: uniformly random
    body_rates: Vec3 | None  # rad/s, body FRD; None: random direction with rate_magnitude
    rate_magnitude: float  # rad/s, |body_rates| (the magnitude drawn when body_rates is None)
    motors: str  # "hover" (spinning at hover speed) or "stopped" (on the ground)

    def realize_for(self, seed: int) -> tuple[Quat, Vec3]:
        """:meth:`realize` from a flight's seed: ``default_rng([seed, 1])``, the one generator the
        plant places the vehicle with and a warm estimator starts from.

        Parameters
        ----------
        seed : int
            The flight's seed.
        """
        return self.realize(numpy.random.default_rng([seed, 1]))

    def realize(self, rng: numpy.random.Generator) -> tuple[Quat, Vec3]:
        """Concrete attitude and body rates.

        Draws from ``rng`` only for the random parts, attitude first: a uniformly random rotation
        as a normalized 4-D gaussian, a random rate direction as a normalized 3-D gaussian.

        Parameters
        ----------
        rng : numpy.random.Generator
            The source of randomness; the same seed gives the same state.

        Returns
        -------
        attitude : tuple of 4 float
            Unit quaternion (w, x, y, z).
        body_rates : tuple of 3 float
            rad/s, body FRD.
        """
        attitude = self.attitude if self.attitude is not None else _random_unit(rng, 4)
        if self.body_rates is not None:
            rates = self.body_rates
        else:
            direction = _random_unit(rng, 3)
            rates = tuple(self.rate_magnitude * c for c in direction)
        return attitude, rates


@dataclass(frozen=True)
class Setpoint:
    """One set-point, held from ``t`` until the next set-point's ``t``.

    A position set-point has ``position`` (and ``yaw``); an attitude set-point has ``attitude`` and
    ``thrust`` (its ``yaw`` is the yaw angle of ``attitude``, for display).
    """

    t: float  # s, when it starts to apply
    position: Vec3 | None  # m, NED; None for an attitude set-point
    yaw: float  # rad, heading (ZYX yaw)
    attitude: Quat | None  # unit quaternion (w, x, y, z) for an attitude set-point, else None
    thrust: float | None  # N, total thrust of an attitude set-point; None: hover thrust
    land: bool  # position set-point that ends in landing: descend to the ground and disarm


@dataclass(frozen=True)
class Scenario:
    """One flight: initial state and set-points, as read from its TOML file."""

    name: str
    duration: float  # s of simulated time
    ground: float  # m, NED z of the ground plane
    initial: InitialState
    setpoints: tuple[Setpoint, ...]  # times non-decreasing, the first at t <= 0
    source: str  # the file it was read from
    home: tuple[float, float, float] = DEFAULT_HOME  # deg lat, deg lon, m MSL of the NED origin
    declination: float | None = None  # rad, east positive; None: the magnetic model's
    events: tuple[Event, ...] = ()  # what goes wrong in flight (:mod:`eigenquad_core.events`)

    def setpoint_at(self, t: float) -> Setpoint:
        """The set-point in force at time ``t`` (s).

        The last set-point with ``sp.t <= t``; the first one for a ``t`` before it starts.
        """
        i = bisect.bisect_right([sp.t for sp in self.setpoints], t)
        return self.setpoints[max(i - 1, 0)]

    def positions_at(self, times) -> numpy.ndarray:
        """The position of the set-point in force at each time, as :meth:`setpoint_at` picks it.

        Parameters
        ----------
        times : array_like, shape (k,)
            s, in any order.

        Returns
        -------
        ndarray, shape (k, 3)
            m, NED; nan rows where an attitude set-point is in force.
        """
        starts = numpy.array([sp.t for sp in self.setpoints])
        table = numpy.array([sp.position if sp.position is not None else (math.nan,) * 3
                             for sp in self.setpoints], dtype=float)
        i = numpy.searchsorted(starts, numpy.asarray(times, dtype=float), side="right") - 1
        return table[numpy.maximum(i, 0)]


def load_scenario(name_or_path: str) -> Scenario:
    """Read and check a scenario by shipped name (``"hover"``) or by path.

    Raises
    ------
    ConfigError
        Naming the file, the key and the problem, for a missing, mistyped, out-of-range,
        contradictory or unknown key, and for a file that is not valid TOML.
    """
    path = resolve(name_or_path, "eigenquad_core", "scenarios", "scenario")
    top = Table(read_toml(path), str(path))
    name = top.string("name")
    if not name.strip():
        raise top.error("name", "must not be empty")
    duration = top.number("duration", positive=True)
    ground = top.number("ground", 0.0)
    home = _home(top)
    declination = None
    if top.has("declination"):
        declination = top.number("declination")
        if not -180.0 <= declination <= 180.0:
            raise top.error("declination", f"{declination:g} deg is outside -180..180")
        declination = math.radians(declination)
    initial_table = top.table("initial")
    initial = _initial(initial_table, ground)
    initial_table.done()
    setpoints = []
    for i, table in enumerate(top.tables("setpoint")):
        setpoints.append(_setpoint(table, ground))
        table.done()
        _check_time(table, setpoints, i, duration)
    events = read_events(top, duration)
    top.done()
    return Scenario(name, duration, ground, initial, tuple(setpoints), str(path), home,
                    declination, events)


def _home(top: Table) -> tuple[float, float, float]:
    """``home = [lat, lon, alt]``: degrees north, degrees east, metres MSL."""
    lat, lon, alt = top.vector("home", 3, DEFAULT_HOME)
    if not -90.0 <= lat <= 90.0:
        raise top.error("home", f"latitude {lat:g} deg is outside -90..90")
    if not -180.0 <= lon <= 180.0:
        raise top.error("home", f"longitude {lon:g} deg is outside -180..180")
    if not -1000.0 <= alt <= 850e3:
        raise top.error("home", f"altitude {alt:g} m is outside the magnetic model's "
                                "-1000 m..850 km")
    return lat, lon, alt


def _initial(table: Table, ground: float) -> InitialState:
    position = table.vector("position", 3)
    if position[2] > ground + GROUND_TOLERANCE:
        raise table.error("position", f"z = {position[2]:g} m is below the ground at "
                                      f"z = {ground:g} m (NED: z down)")
    velocity = table.vector("velocity", 3, (0.0, 0.0, 0.0))
    attitude = _attitude(table, allow_random=True, default=quaternion.IDENTITY)
    zero = (0.0, 0.0, 0.0)
    rates_value = table.raw("body_rates", zero)
    if isinstance(rates_value, int | float) and not isinstance(rates_value, bool):
        body_rates = None
        rate_magnitude = table.number("body_rates", minimum=0.0)
    else:
        body_rates = table.vector("body_rates", 3, zero)
        rate_magnitude = math.sqrt(sum(c * c for c in body_rates))
    motors = table.string("motors", choices=MOTOR_STATES)
    if motors == "stopped":
        if abs(position[2] - ground) > GROUND_TOLERANCE:
            raise table.error("position", f'motors = "stopped" needs the vehicle on the ground '
                                          f"(z = {ground:g} m), got z = {position[2]:g} m")
        if any(velocity):
            raise table.error("velocity", 'motors = "stopped" needs zero velocity')
        if rate_magnitude != 0.0:
            raise table.error("body_rates", 'motors = "stopped" needs zero body rates')
    return InitialState(position, velocity, attitude, body_rates, rate_magnitude, motors)


def _attitude(table: Table, *, allow_random: bool, default: Quat | None) -> Quat | None:
    """``attitude = [roll, pitch, yaw]`` (deg) or ``quaternion = [w, x, y, z]``; or the default.

    Returns None for ``attitude = "random"`` (only where allow_random).
    """
    if table.has("attitude") and table.has("quaternion"):
        raise table.error("quaternion", "give attitude (angles) or quaternion, not both")
    if table.has("quaternion"):
        q = table.vector("quaternion", 4)
        norm = math.sqrt(sum(c * c for c in q))
        if norm == 0.0:
            raise table.error("quaternion", "must have a nonzero norm")
        return quaternion.normalize(q)
    if not table.has("attitude"):
        return default
    value = table.raw("attitude")
    if isinstance(value, str):
        if not allow_random or value != "random":
            expected = '[roll, pitch, yaw] in degrees or "random"' if allow_random \
                else "[roll, pitch, yaw] in degrees"
            raise table.error("attitude", f"must be {expected}, got {value!r}")
        return None
    roll, pitch, yaw = table.vector("attitude", 3)
    return quaternion.from_euler(math.radians(roll), math.radians(pitch), math.radians(yaw))


def _setpoint(table: Table, ground: float) -> Setpoint:
    t = table.number("t")
    has_position = table.has("position")
    has_attitude = table.has("attitude") or table.has("quaternion")
    if has_position == has_attitude:
        problem = "give only one of" if has_position else "missing: give one of"
        raise table.error("position", f"{problem} position or attitude")
    if has_position:
        if table.has("thrust"):
            raise table.error("thrust", "only with an attitude set-point")
        position = table.vector("position", 3)
        if position[2] > ground + GROUND_TOLERANCE:
            raise table.error("position", f"z = {position[2]:g} m is below the ground at "
                                          f"z = {ground:g} m (NED: z down)")
        yaw = math.radians(table.number("yaw", 0.0))
        land = table.raw("land", False)
        if not isinstance(land, bool):
            raise table.error("land", f"must be true or false, not {type(land).__name__}")
        return Setpoint(t, position, yaw, None, None, land)
    for key, problem in (("yaw", "only with a position set-point (the attitude holds the yaw)"),
                         ("land", "only with a position set-point")):
        if table.has(key):
            raise table.error(key, problem)
    attitude = _attitude(table, allow_random=False, default=None)
    thrust_value = table.raw("thrust", "hover")
    if isinstance(thrust_value, str):
        if thrust_value != "hover":
            raise table.error("thrust", f'must be "hover" or a positive number of newtons, '
                                        f"got {thrust_value!r}")
        thrust = None
    else:
        thrust = table.number("thrust", positive=True)
    return Setpoint(t, None, quaternion.as_euler(attitude)[2], attitude, thrust, False)


def _check_time(table: Table, setpoints: list[Setpoint], i: int, duration: float) -> None:
    t = setpoints[i].t
    if i == 0 and t > 0.0:
        raise table.error("t", f"the first set-point must start at t = 0, got {t:g} s")
    if i > 0 and t < setpoints[i - 1].t:
        raise table.error("t", f"set-point times must not decrease: {t:g} s after "
                               f"{setpoints[i - 1].t:g} s")
    if t > duration:
        raise table.error("t", f"{t:g} s is after the end of the scenario ({duration:g} s)")


def _random_unit(rng: numpy.random.Generator, n: int) -> tuple[float, ...]:
    """A uniformly distributed unit vector in n dimensions (normalized gaussian)."""
    while True:
        v = rng.standard_normal(n)
        norm = float(numpy.linalg.norm(v))
        if norm > 1e-9:
            return tuple(float(c) / norm for c in v)


__all__ = ["ConfigError", "InitialState", "Scenario", "Setpoint", "load_scenario"]
