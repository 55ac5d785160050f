"""The plant's side of scenario events: each event applied at its physics step, undone at t_end.

:class:`EventRunner` turns a scenario's :class:`~eigenquad_core.events.Event` list into actions on
whole physics steps (``start + round(t · rate)``), fired by the plant after the step that reaches
them, and keeps what lasts between steps: stuck motor commands and the turbulence sample of each
step.  Every action is said (``said``: the plant's caller turns it into a line and a STATUSTEXT at
that time).  Without events the plant holds no runner and pays nothing; with events it pays one
check a step until the first event and a few float operations a step while wind or a stuck motor
is active.

What each kind does (see :mod:`eigenquad_core.events` for the keys and units): ``motor`` scales one
rotor's kT and kQ (:meth:`~sitl_plant.rigid_body.Dynamics.set_efficiency`) or holds its command;
``wind`` sets the air's velocity (constant plus Dryden gusts, :mod:`sitl_plant.wind`) that the
drag model acts on; ``impulse`` adds a force (NED) and a torque (body); ``sensor`` steps the IMU
biases, saturates the gyro, drops position fixes or changes the fix delay; ``link`` changes
:class:`LinkFaults`, which only the networked plant server reads.
"""

from __future__ import annotations

import math

import numpy as np

from eigenquad_core.events import Event
from mixer.airframe import drag_coefficients
from sitl_plant.rigid_body import External
from sitl_plant.sensors import ImuFaults

NEVER = 1 << 62  # a step no flight reaches
GUST_STREAM = 3  # the Dryden generators' seed: default_rng([seed, GUST_STREAM, event index])


class LinkFaults:
    """Link events in force, per direction ("up": companion to plant, "down": plant to companion):
    loss %, latency and jitter (s, wall time), cut."""

    def __init__(self):
        self.up = {"loss": 0.0, "latency": 0.0, "jitter": 0.0, "cut": False}
        self.down = dict(self.up)
        self.active = False

    def apply(self, event: Event, on: bool) -> None:
        """Start (on) or end an event's faults.

        Parameters
        ----------
        event : Event
            A link event.
        on : bool
            True at t, False at t_end.
        """
        sides = (self.up, self.down) if event.direction in (None, "both") else \
            ((self.up,) if event.direction == "up" else (self.down,))
        for side in sides:
            for key in ("loss", "latency", "jitter"):
                value = getattr(event, key)
                if value is not None:
                    side[key] = value if on else 0.0
            if event.cut:
                side["cut"] = on
        self.active = any(v for side in (self.up, self.down) for v in side.values())


class EventRunner:
    """A scenario's events on one plant.

    Parameters
    ----------
    plant : sitl_plant.plant.Plant
        The plant they act on.
    events : tuple of Event
        Checked against the plant's airframe already.
    seed : int
        The flight's seed; each turbulence event has its own generator from it.
    start : int
        Physics step of scenario time 0.
    """

    def __init__(self, plant, events: tuple[Event, ...], seed: int, start: int):
        self.plant = plant
        self.events = events
        self.seed = seed
        self.said: list[str] = []  # what fired since the caller last took it
        self.stuck: dict[int, float] = {}  # rotor index -> held command
        self.gusts: dict[int, object] = {}  # event index -> DrydenGust
        self.winds: dict[int, tuple[float, float, float]] = {}  # event index -> mean wind
        self.loads: dict[int, tuple[tuple, tuple]] = {}  # event index -> (force, torque)
        self.link = LinkFaults()
        self._mean = (0.0, 0.0, 0.0)  # m/s, NED, the constant winds in force together
        self._saved_delay: dict[int, float] = {}
        actions = []
        for i, e in enumerate(events):
            actions.append((start + round(e.t * plant.rate), i, True))
            if e.t_end is not None:
                actions.append((start + round(e.t_end * plant.rate), i, False))
        self.actions = sorted(actions)
        self._k = 0
        self.next = self.actions[0][0] if self.actions else NEVER
        if any(e.kind in ("wind", "impulse") for e in events):
            dyn = plant.dynamics
            if dyn.external is None:
                dyn.external = External(None)
            if any(e.kind == "wind" for e in events) and dyn.external.drag is None:
                dyn.external.drag = drag_coefficients(plant.airframe)
        if any(e.kind == "sensor" and e.fix is None and e.fix_delay is None for e in events):
            plant.imu.faults = ImuFaults()

    # -- every step ---------------------------------------------------------------------------

    def before_step(self) -> None:
        """Hold the stuck commands and set this step's gust (the commands are the caller's)."""
        p = self.plant
        if self.stuck:
            p.hold_commands(self.stuck)
        if self.gusts:
            wx, wy, wz = self._mean
            for g in self.gusts.values():
                gx, gy, gz = g.next()
                wx, wy, wz = wx + gx, wy + gy, wz + gz
            p.dynamics.external.wind = (wx, wy, wz)

    def fire(self) -> None:
        """Apply every action due at the plant's step."""
        k = self.plant.steps
        while self._k < len(self.actions) and self.actions[self._k][0] <= k:
            _, i, on = self.actions[self._k]
            self._k += 1
            self._apply(i, on)
        self.next = self.actions[self._k][0] if self._k < len(self.actions) else NEVER

    # -- the actions --------------------------------------------------------------------------

    def _apply(self, i: int, on: bool) -> None:
        e = self.events[i]
        getattr(self, f"_{e.kind}")(i, e, on)
        text = f"event {i + 1}: {e.describe()}" if on else f"event {i + 1} ends: {e.kind}"
        self.said.append(text)
        self.plant.event_log.append((self.plant.time, text))

    def _motor(self, i: int, e: Event, on: bool) -> None:
        j = e.motor - 1
        if e.efficiency is not None:
            self.plant.dynamics.set_efficiency(j, e.efficiency if on else 1.0)
        elif on:
            self.stuck[j] = e.stuck
        else:
            self.stuck.pop(j, None)

    def _wind(self, i: int, e: Event, on: bool) -> None:
        if not on:
            self.winds.pop(i, None)
            self.gusts.pop(i, None)
        else:
            if e.velocity is not None:
                self.winds[i] = e.velocity
            if e.turbulence is not None:
                from sitl_plant.wind import DrydenGust

                v = e.velocity or (0.0, 0.0, 0.0)
                heading = math.atan2(v[1], v[0]) if v[0] or v[1] else 0.0
                rng = np.random.default_rng([self.seed, GUST_STREAM, i])
                self.gusts[i] = DrydenGust(e.turbulence, e.altitude, e.airspeed, self.plant.dt,
                                           rng, heading)
        w = self.winds.values()
        self._mean = (sum(v[0] for v in w), sum(v[1] for v in w), sum(v[2] for v in w))
        self.plant.dynamics.external.wind = self._mean

    def _impulse(self, i: int, e: Event, on: bool) -> None:
        zero = (0.0, 0.0, 0.0)
        if on:
            self.loads[i] = (e.force or zero, e.torque or zero)
        else:
            self.loads.pop(i, None)
        ext = self.plant.dynamics.external
        forces = [f for f, _ in self.loads.values()]
        torques = [t for _, t in self.loads.values()]
        ext.force = tuple(sum(f[a] for f in forces) for a in range(3))
        ext.torque = tuple(sum(t[a] for t in torques) for a in range(3))

    def _sensor(self, i: int, e: Event, on: bool) -> None:
        p = self.plant
        sign = 1.0 if on else -1.0
        faults = p.imu.faults
        if e.gyro_bias is not None:
            faults.gyro_bias = tuple(b + sign * d for b, d in zip(faults.gyro_bias, e.gyro_bias))
        elif e.accel_bias is not None:
            faults.accel_bias = tuple(b + sign * d
                                      for b, d in zip(faults.accel_bias, e.accel_bias))
        elif e.gyro_limit is not None:
            faults.gyro_limit = e.gyro_limit if on else math.inf
        elif e.fix == "dropout":
            p.dropouts += 1 if on else -1
        else:
            if on:
                self._saved_delay[i] = p.position_delay
            delay = e.fix_delay if on else self._saved_delay.pop(i)
            p.set_position_timing(p.rate / p.position_every, delay, p.first_fix)

    def _link(self, i: int, e: Event, on: bool) -> None:
        self.link.apply(e, on)
