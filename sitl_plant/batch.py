"""Many vehicles' physics at once: N states as one (N, 13 + n) array, stepped by the kernel.

Each vehicle may have its own airframe (campaigns sample mass, inertia and motor constants), as
long as all have the same number of rotors.  A vehicle is stepped by
:func:`sitl_plant.kernel.plant_step`, the function :class:`sitl_plant.plant.Plant` calls, so its
trajectory is bit-for-bit its single-flight one and does not depend on the batch it is in.

The IMU and the position sensor are measured by the plant's compiled functions too, each vehicle
drawing from its own stream: the batch takes over each plant's generator and unread deviates and
refills a vehicle's row from that generator only, so its noise is the single plant's, deviate for
deviate.  When fixes are delivered (rate, delay, first fix) stays with the caller here.  The
estimator and the controller are not batched, nor are scenario events (a vehicle keeps the
external load its plant had when the batch took it over: the drag of a ``[drag]`` table).
"""

from __future__ import annotations

import numpy as np

from sitl_plant import kernel
from sitl_plant.plant import CRASH_SPEED, Plant, Touchdown


class PlantBatch:
    """The physics of N vehicles on one fixed-step clock.

    Parameters
    ----------
    plants : sequence of Plant
        The vehicles, each placed where it starts (state, commands, ground, contact); all with
        the same number of rotors and the same physics rate.  Their state is copied and their
        noise generators taken over: fly the batch, not these objects, from then on.
    buffer : int
        Deviates held per vehicle row, at least: enough for what one call between refills
        (:meth:`reserve`) draws.
    """

    BUFFER = 1024  # deviates per vehicle row by default: 8 kB a vehicle, 64 IMU samples a refill

    def __init__(self, plants: list[Plant], buffer: int = BUFFER):
        if not plants:
            raise ValueError("a batch needs at least one vehicle")
        n, rate = plants[0].n, plants[0].rate
        for p in plants:
            if p.n != n or p.rate != rate:
                raise ValueError(f"every vehicle of a batch needs {n} rotors at {rate:g} Hz, "
                                 f"{p.airframe.name} has {p.n} at {p.rate:g} Hz")
            if p.events is not None:
                raise ValueError("scenario events are flown by a single Plant, not in a batch")
        self.n, self.rate, self.dt = n, rate, 1.0 / rate
        self.states = np.array([p.state for p in plants])  # (N, 13 + n)
        self.commands = np.array([p.commands for p in plants])  # (N, n), applied, 0..1
        self.rotors = np.array([p.dynamics.rotor_table for p in plants])  # (N, n, 11)
        self.body = np.array([p.dynamics.body for p in plants])  # (N, 7)
        self.load = np.array([p.dynamics.load for p in plants])  # (N, 14): drag of a [drag] table
        self.ground = np.array([p.ground for p in plants], dtype=float)  # (N,) m, NED z
        self.on_ground = np.array([p.on_ground for p in plants], dtype=bool)
        self.bad_commands = np.zeros(len(plants), dtype=int)
        self.touchdowns: list[list[Touchdown]] = [[] for _ in plants]
        self.steps = 0
        self._touch = np.full(len(plants), np.nan)
        self._sensors(plants, buffer)

    def _sensors(self, plants, buffer: int) -> None:
        """Take over each plant's sensor constants, biases and noise stream."""
        self.imu_sigma = np.array([p.imu.sigma for p in plants])  # (N, 6)
        self.imu_bias = np.array([p.imu.bias for p in plants])  # (N, 6), walked in place
        self.field = np.array([p.imu.field for p in plants])  # (N, 3) gauss, NED
        self.position_sigma = np.array([p.position_sensor.sigma for p in plants])  # (N, 5)
        self.drift = np.array([p.position_sensor._drift for p in plants])  # (N, 3) m
        streams = [p.imu.noise for p in plants]
        for p, stream in zip(plants, streams):
            if p.position_sensor.noise is not stream:
                raise ValueError("a batch needs each vehicle's IMU and position sensor on one "
                                 "noise stream, as a Plant has them")
        self.noise = np.array([n is not None for n in streams])
        self._rngs = [n.rng if n is not None else None for n in streams]
        # (N, B): each vehicle's own deviates, its plant's unread ones first (B holds them all).
        self.width = max([buffer] + [n.buf.size - n.i for n in streams if n is not None])
        self.deviates = np.zeros((len(plants), self.width))
        self.index = np.full(len(plants), self.width, dtype=np.int64)  # next unread, per row
        for v, n in enumerate(streams):
            if n is not None:
                unread = n.buf[n.i:]
                self.deviates[v, : unread.size] = unread
                self.deviates[v, unread.size:] = n.rng.standard_normal(self.width - unread.size)
                self.index[v] = 0
        self._top = 0  # the largest index of a noisy vehicle: refills are due past width - 16
        self.imu = np.empty((len(plants), kernel.IMU_COLUMNS))
        self.positions = np.empty((len(plants), 6))

    def reserve(self, count: int) -> None:
        """At least ``count`` unread deviates in every noisy vehicle's row, each refilled from
        its own generator only (the order of its stream kept).  Compiled code that draws from
        the rows (:mod:`eigenquad.closed_loop`) calls this before it runs, and
        :meth:`top_from_index` after.

        Parameters
        ----------
        count : int
            Deviates a vehicle may draw before the next call, at most the buffer.
        """
        if self._top <= self.width - count:
            return
        for v in np.flatnonzero(self.noise & (self.index > self.width - count)):
            k = int(self.index[v])
            row, unread = self.deviates[v], self.width - k
            row[:unread] = row[k:]
            self._rngs[v].standard_normal(out=row[unread:])  # in place: no array made
            self.index[v] = 0
        self._top = int(self.index[self.noise].max())

    def top_from_index(self) -> None:
        """Note how far the rows were read by compiled code that advanced :attr:`index`."""
        self._top = int(self.index[self.noise].max()) if self.noise.any() else 0

    def sample_imu(self) -> np.ndarray:
        """Measure every vehicle's IMU now: shape (N, 10), gyro (rad/s), specific force (m/s²),
        magnetic field (gauss), body FRD, and pressure altitude (m); the array is reused."""
        self.reserve(kernel.IMU_DRAWS)
        self._top = kernel.imu_batch(self.states, self.on_ground, self.rotors, self.body,
                                     self.load, self.field, self.imu_sigma, self.imu_bias,
                                     self.noise, self.deviates, self.index, self.imu)
        return self.imu

    def measure_positions(self) -> np.ndarray:
        """Measure every vehicle's position (m) and velocity (m/s), NED, now: shape (N, 6); the
        array is reused.  Whether a fix is due or delivered is the caller's schedule."""
        self.reserve(9)
        self._top = kernel.position_batch(self.states, self.position_sigma, self.drift,
                                          self.noise, self.deviates, self.index, self.positions)
        return self.positions

    def __len__(self) -> int:
        return self.states.shape[0]

    @property
    def time(self) -> float:
        """Simulated time since the vehicles were placed, s."""
        return self.steps * self.dt

    def set_commands(self, commands) -> None:
        """Apply motor commands, shape (N, n), each clipped to 0..1; a non-finite one counts in
        :attr:`bad_commands` and applies as 0 (as :meth:`Plant.set_commands`)."""
        raw = np.asarray(commands, dtype=float)
        if raw.shape != self.commands.shape:
            raise ValueError(f"commands of shape {raw.shape}, the batch needs "
                             f"{self.commands.shape}")
        self.bad_commands += kernel.clip_batch(raw, self.commands)

    def step(self, steps: int = 1) -> None:
        """Advance every vehicle ``steps`` physics steps with the commands held.

        A touchdown is recorded with the time of the end of the call: step one at a time where
        its exact time matters (as :class:`Plant` does).
        """
        touched = kernel.step_batch(self.states, self.commands, self.dt, self.rotors, self.body,
                                    self.load, self.ground, self.on_ground, self._touch, steps)
        self.steps += steps
        if touched:
            for i in np.flatnonzero(~np.isnan(self._touch)):
                speed = float(self._touch[i])
                self.touchdowns[i].append(Touchdown(self.time, speed, speed > CRASH_SPEED))
            self._touch[:] = np.nan
