"""The in-process loop: plant, estimator, controller and mixer in one process, no network.

A scenario that starts on the ground waits for the first 3D position fix when the airframe's
position sensor has a time to first fix or a delay (motors stopped, as the companion does), and its
time starts with the flight: set-points keep their meaning, ``Flight.fix_wait`` says how long the
wait was.  The estimator assumes the airframe's fix delay unless told another (``position_delay``).

Each physics step: the plant's due sensors feed the estimator, the controller (every
``control_every`` steps) turns the estimate and the scenario's target into motor commands, and the
plant integrates one step with them.  Simulated time is the only clock.

The flight is recorded as a dict of numpy arrays (:class:`Flight`), and optionally written as a
MAVLink telemetry log whose record timestamps and message times are simulated time.  A
scenario's events start with the flight (after any wait for a fix); each one is a STATUSTEXT in
the log at its time.  Link events are refused: there is no link here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.controller import ControllerConfig, FlightController
from companion.estimator import Estimator
from companion.mission import Mission
from eigenquad_core import link
from eigenquad_core.environment import DeclinationCache
from eigenquad_core.events import refuse_link
from eigenquad_core.scenario import Scenario
from mixer.airframe import Airframe
from sitl_plant.plant import Plant

LOG_STATE_EVERY = 10  # physics steps between true-state records in the tlog (100 Hz at 1 kHz)


@dataclass
class Flight:
    """A recorded flight: ``data`` maps names to arrays with one row per physics step."""

    scenario: Scenario
    airframe: Airframe
    controller: str
    data: dict[str, np.ndarray] = field(default_factory=dict)
    crashed: bool = False
    landed: bool = False
    bad_commands: int = 0
    steps: int = 0
    fix_wait: float = 0.0  # s of plant time spent waiting for the first fix before the flight
    events: list = field(default_factory=list)  # (s of flight time, text) of each event action


class NoFix(RuntimeError):
    """No 3D position fix within the wait allowed before a ground start."""


FIX_WAIT_LIMIT = 600.0  # s of simulated time a ground start waits for its first fix


def fly(scenario: Scenario, airframe: Airframe, *, controller: str = "eigenaxis", seed: int = 0,
        log: str | None = None, rate: float = 1000.0, control_every: int = 1,
        noise: bool = True, config: ControllerConfig | None = None,
        position_delay: float | None = None) -> Flight:
    """Fly a scenario in-process and return the recorded flight.

    Parameters
    ----------
    scenario, airframe
        What to fly, and with which vehicle.
    controller : {"eigenaxis", "euler"}
    seed : int
        One seed, one flight: sensor noise and random initial states come from it.
    log : str, optional
        Path of a .tlog to write.
    rate : float
        Physics rate, Hz.
    control_every : int
        Physics steps per control tick.
    noise : bool
        Sensor noise on (default) or off.
    config : ControllerConfig, optional
        The controller's configuration; by default ``ControllerConfig(kind=controller)``.
    position_delay : float, optional
        s, the fix delay the estimator assumes (EQ_POS_DELAY); by default the airframe's
        ``[position_sensor] delay``.

    Raises
    ------
    NoFix
        A ground start saw no position fix within :data:`FIX_WAIT_LIMIT`.
    ConfigError
        The scenario has a link event (there is no link here), or an event names a motor the
        airframe does not have.
    """
    config = config or ControllerConfig(kind=controller)
    refuse_link(scenario.events, scenario.source, "eigenquad sim")
    plant = Plant.from_scenario(scenario, airframe, seed, rate, noise, events=False)
    dt_control = control_every / rate
    fc = FlightController(airframe, dt_control, config)
    if position_delay is None:
        position_delay = airframe.position_sensor.delay
    estimator = Estimator(airframe.gravity, position_delay=position_delay)
    # The model at the fix (the scenario's home + the NED fix), or the scenario's declination.
    declination = DeclinationCache(scenario.declination)
    mission = Mission(scenario)
    flight = Flight(scenario, airframe, config.kind)
    writer = _LogWriter(log) if log else None
    rec: dict[str, list] = {k: [] for k in ("time", "position", "velocity", "attitude", "rates",
                                            "commands", "est_attitude", "est_position",
                                            "target_attitude")}
    total = round(scenario.duration * rate)
    commands = list(plant.commands)
    target_q = None
    in_air = scenario.initial.motors != "stopped"
    first_fix = None
    if not in_air and (plant.first_fix_steps or plant.position_delay_steps):
        first_fix = _wait_for_fix(plant)
        flight.fix_wait = plant.time
    t0 = plant.time
    if scenario.events:  # scenario time starts with the flight, after any wait for a fix
        plant.set_events(scenario.events, seed)
    try:
        for step in range(total + 1):
            now = plant.time
            t = now - t0
            if writer and plant.events is not None:
                for text in plant.take_event_messages():
                    writer.statustext(t, text)
            imu = plant.sample_imu() if plant.imu_due else None
            if first_fix is not None:
                pos, first_fix = first_fix, None
            else:
                pos = plant.sample_position() if plant.position_due else None
            if pos is not None:
                pos.time = now  # a fix carries the time it arrived, as on the link
                estimator.set_declination(declination.at(
                    *link.ned_to_geodetic(pos.position, *scenario.home)))
            if not estimator.started and imu is not None and (pos is not None or in_air):
                estimator.start_for(scenario, seed, imu,
                                    pos.position if pos else scenario.initial.position)
                fc.reset(estimator.estimate())
            if estimator.started:
                if imu is not None:
                    estimator.predict(imu)
                if pos is not None:
                    estimator.correct_position(pos)
            if estimator.started and step % control_every == 0:
                est = estimator.estimate()
                target = mission.target(t, est)
                if target is None:
                    commands = [0.0] * plant.n
                else:
                    commands = fc.update(est, target)
                    target_q = fc.attitude.reference
                if writer:
                    writer.actuators(t, commands, armed=target is not None)
            if writer:
                writer.state(step, t, plant, imu)
            _record(rec, t, plant, commands, estimator, target_q)
            if step == total:
                break
            plant.set_commands(commands)
            plant.step()
    finally:
        if writer:
            writer.close()
    flight.data = {k: np.array(v, dtype=float) for k, v in rec.items()}
    flight.crashed, flight.landed = plant.crashed, mission.landed
    flight.bad_commands, flight.steps = plant.bad_commands, total
    flight.events = [(t - t0, text) for t, text in plant.event_log]
    return flight


def _wait_for_fix(plant):
    """Step the plant, motors stopped, until a fix is delivered; that fix (delivered now)."""
    limit = round(FIX_WAIT_LIMIT * plant.rate)
    while plant.steps < limit:
        if plant.position_due:
            fix = plant.sample_position()
            if fix is not None:
                return fix
        if plant.imu_due:
            plant.sample_imu()  # the IMU runs meanwhile: its biases wander
        plant.step()
    raise NoFix(f"no position fix within {FIX_WAIT_LIMIT:g} s")


def _record(rec, t, plant, commands, estimator, target_q) -> None:
    rec["time"].append(t)
    rec["position"].append(plant.position)
    rec["velocity"].append(plant.velocity)
    rec["attitude"].append(plant.attitude)
    rec["rates"].append(plant.body_rates)
    rec["commands"].append(list(commands))
    rec["est_attitude"].append(estimator.q)
    rec["est_position"].append(tuple(estimator.p))
    rec["target_attitude"].append(target_q or estimator.q)


class _LogWriter:
    """The tlog of an in-process flight: true state, IMU and every motor command."""

    def __init__(self, path: str):
        self.mav = link.make_mav(1, 1)
        self.tlog = link.TlogWriter(path, self.mav)

    def actuators(self, t, commands, armed) -> None:
        self.tlog.write(t, link.hil_actuator_controls(t, commands, armed))

    def state(self, step, t, plant, imu) -> None:
        if imu is not None:
            alt = imu.pressure_alt
            self.tlog.write(t, link.hil_sensor(t, imu.gyro, imu.accel, imu.mag,
                                               link.pressure_from_altitude(alt), alt, 20.0))
        if step % LOG_STATE_EVERY == 0:
            self.tlog.write(t, link.attitude_quaternion(t, plant.attitude, plant.body_rates))
            self.tlog.write(t, link.local_position_ned(t, plant.position, plant.velocity))

    def statustext(self, t, text) -> None:
        self.tlog.write(t, link.mavlink.MAVLink_statustext_message(
            link.mavlink.MAV_SEVERITY_WARNING, text.encode("ascii", "replace")[:50]))

    def close(self) -> None:
        self.tlog.close()
