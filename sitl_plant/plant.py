"""The simulated vehicle: rigid body and rotors, ground contact, sensors, on one fixed-step clock.

:class:`Plant` is what both the in-process simulator and the MAVLink plant process drive: set the
motor commands, :meth:`Plant.step`, read the sensors when they are due.  Time is simulated time,
counted in whole physics steps so that sensor schedules never drift.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from eigenquad_core import environment
from eigenquad_core import quaternion as quat
from eigenquad_core.events import Event, check_events
from eigenquad_core.samples import ImuSample, PositionSample
from mixer.airframe import Airframe, drag_coefficients
from sitl_plant import kernel
from sitl_plant.events import EventRunner
from sitl_plant.rigid_body import N_BODY, Dynamics, DynamicsOptions, External, initial_state
from sitl_plant.sensors import NO_DEVIATES, GaussianStream, Imu, PositionSensor

CRASH_SPEED = 2.0  # m/s: touching the ground faster than this is a crash


@dataclass(frozen=True)
class Touchdown:
    """A ground contact event."""

    time: float  # s
    speed: float  # m/s, vertical speed at contact
    crash: bool


class Plant:
    """Quadrotor physics at a fixed rate with IMU and position sensor.

    Parameters
    ----------
    airframe : Airframe
        The vehicle.
    rate : float
        Physics rate, Hz (RK4 steps per second).
    seed : int
        Seed of the one generator all sensor noise comes from.
    noise : bool
        False for noise-free sensors (tests of equilibria).
    ground : float
        NED z of the ground plane, m.
    options : DynamicsOptions
        Physics switches for tests (aerodynamic torques, thrust, gravity); flight uses the defaults.
    home : tuple of 3 float
        Latitude (deg), longitude (deg), altitude (m MSL) of the NED origin: the magnetometer
        measures the world magnetic model's field there.
    declination : float, optional
        rad, east positive: that field turned to this declination (None: the model's own).
    """

    def __init__(self, airframe: Airframe, *, rate: float = 1000.0, seed: int = 0,
                 noise: bool = True, ground: float = 0.0,
                 options: DynamicsOptions = DynamicsOptions(),
                 home: tuple[float, float, float] = environment.DEFAULT_HOME,
                 declination: float | None = None):
        self.airframe = airframe
        self.home = tuple(home)
        self.dynamics = Dynamics(airframe, options)
        if airframe.drag is not None:  # an airframe with a [drag] table always feels drag
            self.dynamics.external = External(drag_coefficients(airframe))
        self.n = self.dynamics.n
        self.rate = rate
        self.dt = 1.0 / rate
        self.ground = ground
        stream = GaussianStream(np.random.default_rng(seed)) if noise else None
        self.imu = Imu(airframe.imu, stream, environment.field_ned(*home, declination))
        self.position_sensor = PositionSensor(airframe.position_sensor, stream)
        self.imu_every = max(1, round(rate / airframe.imu.rate))
        ps = airframe.position_sensor
        self.position_every = 1
        self.position_delay_steps = 0
        self.first_fix_steps = 0
        # Measured fixes on their way, as (delivery step, sample or None for "no fix").
        self._fixes: deque[tuple[int, PositionSample | None]] = deque()
        self.set_position_timing(ps.rate, ps.delay, ps.first_fix)
        self.steps = 0
        self._commands = np.zeros(self.n)  # applied, 0..1: what the compiled step reads
        self.bad_commands = 0  # non-finite motor commands received (applied as 0)
        self.touchdowns: list[Touchdown] = []
        self.events: EventRunner | None = None  # a scenario's events (set_events)
        self.event_log: list[tuple[float, str]] = []  # (s, what) of every event action so far
        self.dropouts = 0  # fix dropouts in force (no fix is delivered while > 0)
        self.on_ground = False
        # The state (rigid_body's layout) as a float64 array: the compiled step's own form.
        self.state = np.array(initial_state((0, 0, ground), (0, 0, 0), quat.IDENTITY, (0, 0, 0),
                                            [0.0] * self.n))
        self._next = np.empty_like(self.state)
        self._work = np.empty((5, self.state.size))  # the compiled step's scratch space
        self._accel = np.empty(3)
        self.on_ground = True
        self._warm_kernel()
        self._measure_position()

    def _warm_kernel(self) -> None:
        """Load (or compile) the kernel's code now, before any clock runs: its first call takes
        0.5 s from numba's cache and seconds without, a stall a real-time plant must not have.
        The calls write scratch arrays only and draw no noise."""
        d, scratch = self.dynamics, np.empty_like(self.state)
        kernel.plant_step(self.state, self._commands, self.dt, d.rotor_table, d.body, d.load,
                          self.ground, True, scratch, self._work)
        kernel.acceleration(self.state, d.rotor_table, d.body, d.load, self._accel)
        kernel.clip_commands(self._commands, scratch[: self.n])
        kernel.imu_sample(self.state, self._accel, d.gravity, self.imu.field, self.imu.sigma,
                          np.zeros(6), False, NO_DEVIATES, 0, np.empty(kernel.IMU_COLUMNS))
        kernel.position_sample(self.state, self.position_sensor.sigma, np.zeros(3), False,
                               NO_DEVIATES, 0, np.empty(6))

    @classmethod
    def from_scenario(cls, scenario, airframe: Airframe, seed: int, rate: float = 1000.0,
                      noise: bool = True, home=None, events: bool = True) -> Plant:
        """A plant placed at a scenario's initial state, its random parts drawn from the seed
        (``default_rng([seed, 1])``; the sensor noise has its own generator from the seed), at
        ``home`` (lat deg, lon deg, alt m MSL; default: the scenario's home) and with the
        scenario's declination if it sets one; with its events from t = 0 unless ``events`` is
        False (the caller then starts them with :meth:`set_events`).

        Raises
        ------
        ConfigError
            An event names a motor the airframe does not have.
        """
        plant = cls(airframe, rate=rate, seed=seed, noise=noise, ground=scenario.ground,
                    home=home or scenario.home, declination=scenario.declination)
        attitude, rates = scenario.initial.realize_for(seed)
        init = scenario.initial
        plant.reset(init.position, init.velocity, attitude, rates, init.motors)
        check_events(scenario.events, plant.n, scenario.source, airframe.name)
        if events and scenario.events:
            plant.set_events(scenario.events, seed)
        return plant

    def set_events(self, events: tuple[Event, ...], seed: int) -> None:
        """Apply scenario events from now on: event time 0 is the present step.

        Parameters
        ----------
        events : tuple of Event
            Checked against the airframe (:func:`eigenquad_core.events.check_events`).
        seed : int
            The flight's seed (turbulence has its own generators from it).
        """
        self.events = EventRunner(self, events, seed, self.steps)
        self.events.fire()

    def take_event_messages(self) -> list[str]:
        """What events did since the last call (texts for a STATUSTEXT each), and forget it."""
        ev = self.events
        if ev is None or not ev.said:
            return []
        said, ev.said = ev.said, []
        return said

    # -- set-up -------------------------------------------------------------------------------

    def reset(self, position, velocity, attitude, body_rates, motors: str = "hover") -> None:
        """Place the vehicle; motors "hover" spin at hover speed with hover commands."""
        if motors == "hover":
            speeds = [m.hover_speed for m in self.dynamics.motors]
            self.commands = [m.command_for_speed(w) for m, w in zip(self.dynamics.motors, speeds)]
        else:
            speeds = [0.0] * self.n
            self.commands = [0.0] * self.n
        self.state = np.array(initial_state(position, velocity, attitude, body_rates, speeds))
        self.on_ground = position[2] >= self.ground - 1e-9 and motors != "hover"
        self.steps = 0
        self._fixes.clear()
        self._measure_position()

    # -- the loop ------------------------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulated time since reset, s."""
        return self.steps * self.dt

    @property
    def crashed(self) -> bool:
        return any(t.crash for t in self.touchdowns)

    @property
    def commands(self) -> list[float]:
        """The motor commands applied, 0..1."""
        return self._commands.tolist()

    @commands.setter
    def commands(self, commands) -> None:
        self._commands = np.array(commands, dtype=float)

    def set_commands(self, commands) -> None:
        """Apply motor commands (0..1, clipped); a non-finite command counts and applies as 0."""
        raw = np.zeros(self.n)
        given = [float(u) for u in commands[: self.n]]
        raw[: len(given)] = given
        self.bad_commands += kernel.clip_commands(raw, self._commands)

    def hold_commands(self, held: dict[int, float]) -> None:
        """Overwrite some applied commands in place (stuck motors: scenario events).

        Parameters
        ----------
        held : dict of int to float
            0-based rotor index to its command, 0..1.
        """
        for j, u in held.items():
            self._commands[j] = u

    def step(self) -> None:
        """Advance one physics step, with ground contact (:func:`sitl_plant.kernel.plant_step`);
        then apply the events due."""
        ev = self.events
        if ev is not None:
            ev.before_step()
        d = self.dynamics
        self.on_ground, touchdown = kernel.plant_step(
            self.state, self._commands, self.dt, d.rotor_table, d.body, d.load, self.ground,
            self.on_ground, self._next, self._work)
        # A fresh array for the next step: a state someone kept (plant.state) never changes.
        self.state, self._next = self._next, np.empty_like(self._next)
        self.steps += 1
        if not math.isnan(touchdown):
            self.touchdowns.append(Touchdown(self.time, touchdown, touchdown > CRASH_SPEED))
        if ev is not None and self.steps >= ev.next:
            ev.fire()
        self._measure_position()

    # -- what the vehicle knows about itself ----------------------------------------------------

    @property
    def attitude(self) -> quat.Quat:
        return tuple(self.state[6:10].tolist())

    @property
    def position(self) -> tuple[float, float, float]:
        return tuple(self.state[0:3].tolist())

    @property
    def velocity(self) -> tuple[float, float, float]:
        return tuple(self.state[3:6].tolist())

    @property
    def body_rates(self) -> tuple[float, float, float]:
        return tuple(self.state[10:13].tolist())

    @property
    def rotor_speeds(self) -> list[float]:
        return self.state[N_BODY:].tolist()

    def acceleration(self) -> tuple[float, float, float]:
        """True NED acceleration now, m/s² (zero while resting on the ground)."""
        return tuple(self._acceleration().tolist())

    def _acceleration(self) -> np.ndarray:
        """:meth:`acceleration` as the kernel's array (reused: copy to keep)."""
        if self.on_ground:
            self._accel[:] = 0.0
        else:
            d = self.dynamics
            kernel.acceleration(self.state, d.rotor_table, d.body, d.load, self._accel)
        return self._accel

    # -- sensors --------------------------------------------------------------------------------

    @property
    def imu_due(self) -> bool:
        return self.steps % self.imu_every == 0

    def set_position_timing(self, rate: float, delay: float, first_fix: float) -> None:
        """When position fixes are measured and delivered.

        Parameters
        ----------
        rate : float
            Fixes per second, Hz (> 0); rounded to whole physics steps.
        delay : float
            s from measurement to delivery (≥ 0); rounded to whole physics steps.
        first_fix : float
            s of simulated time before the first fix is measured; until then each delivery is
            "no fix" (:meth:`sample_position` returns None).
        """
        self.position_every = max(1, round(self.rate / rate))
        self.position_delay_steps = max(0, round(delay * self.rate))
        self.first_fix_steps = max(0, round(first_fix * self.rate))
        if self.position_delay_steps == 0:
            self._fixes.clear()

    @property
    def position_delay(self) -> float:
        """s from the measurement of a fix to its delivery."""
        return self.position_delay_steps * self.dt

    @property
    def first_fix(self) -> float:
        """s of simulated time before the first fix is measured."""
        return self.first_fix_steps * self.dt

    def _measure_position(self) -> None:
        """With a delay, measure a due fix now and queue it for delivery (without one, a fix is
        measured when it is read, which keeps the noise stream of a sensor without delay)."""
        k = self.steps
        if self.position_delay_steps == 0 or k % self.position_every:
            return
        fixes = self._fixes
        while fixes and fixes[0][0] < k:
            fixes.popleft()  # never read: a stale fix is no fix
        sample = (self.position_sensor.measure(self.time, self.state)
                  if k >= self.first_fix_steps else None)
        fixes.append((k + self.position_delay_steps, sample))

    @property
    def position_due(self) -> bool:
        """A position message (a fix or "no fix") is to be delivered at this step."""
        if self.position_delay_steps == 0:
            return self.steps % self.position_every == 0
        return bool(self._fixes) and self._fixes[0][0] <= self.steps

    def sample_imu(self) -> ImuSample:
        return self.imu.measure(self.time, self.state, self._acceleration(),
                                self.dynamics.gravity)

    def sample_position(self) -> PositionSample | None:
        """The fix delivered now, None for "no fix" (none yet, or a dropout event in force).

        The sample's ``time`` is when it was measured (``position_delay`` before now); a receiver
        does not say that on the link, where only the delivery time travels.
        """
        if self.position_delay_steps == 0:
            if self.steps < self.first_fix_steps or self.dropouts:
                return None
            return self.position_sensor.measure(self.time, self.state)
        if not self.position_due:
            return None
        fix = self._fixes.popleft()[1]
        return None if self.dropouts else fix
