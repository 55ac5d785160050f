"""Many vehicles' physics at once: N states as one (N, 13 + n) array, stepped by the kernel.

Each vehicle may have its own airframe (campaigns sample mass, inertia and motor constants), as
long as all have the same number of rotors.  A vehicle is stepped by
:func:`sitl_plant.kernel.plant_step`, the function :class:`sitl_plant.plant.Plant` calls, so its
trajectory is bit-for-bit its single-flight one and does not depend on the batch it is in.

Sensors, estimator and controller are not batched here: this is the rigid body, rotors and
ground contact (issue 9, stage A).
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
        the same number of rotors and the same physics rate.  Their state is copied: the batch
        does not drive these objects.
    """

    def __init__(self, plants: list[Plant]):
        if not plants:
            raise ValueError("a batch needs at least one vehicle")
        n, rate = plants[0].n, plants[0].rate
        for p in plants:
            if p.n != n or p.rate != rate:
                raise ValueError(f"every vehicle of a batch needs {n} rotors at {rate:g} Hz, "
                                 f"{p.airframe.name} has {p.n} at {p.rate:g} Hz")
        self.n, self.rate, self.dt = n, rate, 1.0 / rate
        self.states = np.array([p.state for p in plants])  # (N, 13 + n)
        self.commands = np.array([p.commands for p in plants])  # (N, n), applied, 0..1
        self.rotors = np.array([p.dynamics.rotor_table for p in plants])  # (N, n, 11)
        self.body = np.array([p.dynamics.body for p in plants])  # (N, 7)
        self.ground = np.array([p.ground for p in plants], dtype=float)  # (N,) m, NED z
        self.on_ground = np.array([p.on_ground for p in plants], dtype=bool)
        self.bad_commands = np.zeros(len(plants), dtype=int)
        self.touchdowns: list[list[Touchdown]] = [[] for _ in plants]
        self.steps = 0
        self._touch = np.full(len(plants), np.nan)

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
        self._touch[:] = np.nan
        kernel.step_batch(self.states, self.commands, self.dt, self.rotors, self.body,
                          self.ground, self.on_ground, self._touch, steps)
        self.steps += steps
        for i in np.flatnonzero(~np.isnan(self._touch)):
            speed = float(self._touch[i])
            self.touchdowns[i].append(Touchdown(self.time, speed, speed > CRASH_SPEED))
