"""Many closed-loop flights at once: plant, sensors, estimator, controller and mixer of N vehicles
advanced by one compiled loop.

:func:`fly_batch` flies N in-process flights (what :func:`eigenquad.sim.fly` flies one at a time)
and returns the same :class:`~eigenquad.sim.Flight` records.  Each vehicle runs the compiled
functions the single-flight path runs or mirrors bit for bit: the plant's step and sensors
(:mod:`sitl_plant.kernel`, its noise from its own seeded stream:
:class:`sitl_plant.batch.PlantBatch`),
the estimator (:mod:`companion.estimator_kernel`) and the controller
(:mod:`companion.control_kernel`).  So a flight is the same whatever batch it flies in, and the
same as ``eigenquad sim`` with its seed; ``tests/test_closed_loop_batch.py`` asserts ``==`` on
whole flights.

The loop is a vehicle loop inside a step loop, compiled; Python only refills the noise buffers
every :data:`CHUNK` steps and evaluates the world magnetic model (:mod:`pygeomag`) where a vehicle's
first fix arrives (the estimator takes the declination at its own fix, as the single flight does;
:class:`eigenquad_core.environment.DeclinationCache` re-evaluates only after 10 km, which no
campaign flight moves).

The loop and the controller's glue compile with numpy's error model: a division by zero gives inf
instead of raising, which spares the reference counting a raise path keeps (15 % of the step);
for every finite input the floats are the same.

Compiled here: flights that start in the air (upsets, flips, steps from hover) without scenario
events and without a landing; :func:`batchable` says which, and the campaign runner flies the rest
one at a time.  Records: the true state at every physics step (the figures of
:mod:`eigenquad.metrics` and the campaign's criteria read nothing else).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from companion import control_kernel as ck
from companion import estimator_kernel as xk
from companion.controller import ControllerConfig, FlightController
from companion.estimator import Estimator
from eigenquad_core import link
from eigenquad_core.environment import DeclinationCache
from sitl_plant import kernel as pk
from sitl_plant.batch import PlantBatch
from sitl_plant.plant import CRASH_SPEED, Plant

CHUNK = 256  # physics steps between noise refills (each step draws at most 16 + 9 deviates)
RECORD_COLUMNS = 13  # position 3 (m), velocity 3 (m/s), attitude 4, body rates 3 (rad/s)
_QUEUE = 64  # delayed fixes in flight per vehicle, at most


def batchable(scenario) -> str | None:
    """Why a scenario cannot fly in the compiled batch, or None when it can.

    Parameters
    ----------
    scenario : eigenquad_core.scenario.Scenario
        The scenario.
    """
    if scenario.events:
        return "it has events"
    if scenario.initial.motors == "stopped":
        return "it starts on the ground"
    if any(sp.land for sp in scenario.setpoints):
        return "it lands"
    return None


class _Vehicles:
    """The per-vehicle arrays of a batch, stacked (one row per vehicle)."""

    def __init__(self, flights, rate: float, control_every: int, noise: bool):
        plants, ests, ctls, tables, starts = [], [], [], [], []
        dt_control = control_every / rate
        for scenario, airframe, controller, seed in flights:
            why = batchable(scenario)
            if why:
                raise ValueError(f"{scenario.name} cannot fly in a batch: {why}")
            plant = Plant.from_scenario(scenario, airframe, seed, rate, noise, events=False)
            plants.append(plant)
            est = Estimator(airframe.gravity, position_delay=airframe.position_sensor.delay)
            ests.append(est)
            ctls.append(ck.Compiled(FlightController(airframe, dt_control,
                                                     ControllerConfig(kind=controller))))
            tables.append(ck.mission_table(scenario))
            attitude, _ = scenario.initial.realize_for(seed)  # as Estimator.start_for
            init = scenario.initial
            starts.append((*attitude, *init.position, *init.velocity))
        self.plant = PlantBatch(plants, buffer=CHUNK * 32)
        capacity = max(xk.history_capacity(e.position_delay, p.airframe.imu.rate)
                       for e, p in zip(ests, plants))
        self.xp = np.array([xk.params(e) for e in ests])
        self.xs = np.array([xk.state(e, capacity) for e in ests])
        for name in ("cp", "cs", "ap", "as_", "rp", "rs", "pp", "ps", "mp"):
            setattr(self, name, np.array([getattr(c, name) for c in ctls]))
        rows = max(len(t) for t in tables)
        self.mission = np.full((len(flights), rows, 1 + ck.TARGET_COLUMNS), math.inf)
        for v, t in enumerate(tables):
            self.mission[v, : len(t)] = t  # unused rows start at t = inf: never in force
        self.start = np.array(starts, dtype=float)  # (N, 10): attitude, position, velocity
        self.timing = np.array([(p.imu_every, p.position_every, p.position_delay_steps,
                                 p.first_fix_steps) for p in plants], dtype=np.int64)
        self.queue_step = np.full((len(flights), _QUEUE), -1, dtype=np.int64)
        self.queue_fix = np.full((len(flights), _QUEUE, 6), math.nan)
        self.queue_head = np.zeros(len(flights), dtype=np.int64)
        self.queue_len = np.zeros(len(flights), dtype=np.int64)
        for v, p in enumerate(plants):  # the fix measured where the plant was placed
            for k, sample in p._fixes:
                self._push(v, k, sample)
        self.homes = [s.home for s, *_ in flights]
        self.fixed = [s.declination for s, *_ in flights]
        self.declination = np.full(len(flights), math.nan)  # rad, once known

    def _push(self, v, step, sample) -> None:
        i = (self.queue_head[v] + self.queue_len[v]) % _QUEUE
        self.queue_step[v, i] = step
        self.queue_fix[v, i] = (*sample.position, *sample.velocity) if sample else math.nan
        self.queue_len[v] += 1


class Workspace:
    """Memory a process reuses from batch to batch: the records of a batch of 100 ten-second
    flights are 104 MB, and touching fresh pages costs 0.33 s of CPU here (0.33 µs a
    vehicle-step, a sixth of the flying), against 13 ms to overwrite pages already mapped."""

    def __init__(self):
        self._record = np.empty(0)

    def record(self, vehicles: int, rows: int) -> np.ndarray:
        """An uninitialized (vehicles, rows, :data:`RECORD_COLUMNS`) array, reused.

        Parameters
        ----------
        vehicles, rows : int
            Its shape's first two sizes.
        """
        size = vehicles * rows * RECORD_COLUMNS
        if self._record.size < size:
            self._record = np.empty(size)
        return self._record[:size].reshape(vehicles, rows, RECORD_COLUMNS)


def fly_batch(flights, *, rate: float = 1000.0, control_every: int = 4, noise: bool = True,
              workspace: Workspace | None = None) -> list:
    """Fly N scenarios at once: one :class:`~eigenquad.sim.Flight` each, as
    :func:`~eigenquad.sim.fly` flies it.

    Parameters
    ----------
    flights : sequence of (Scenario, Airframe, str, int)
        Each flight's scenario, airframe, controller ("eigenaxis" or "euler") and seed; all
        airframes with the same number of rotors, every scenario :func:`batchable`.
    rate : float
        Physics rate, Hz.
    control_every : int
        Physics steps per control tick.
    noise : bool
        Sensor noise on (default) or off.
    workspace : Workspace, optional
        Memory to record into, reused: the flights' data are then views into it, valid until
        its next use.  By default the records are the flights' own.

    Returns
    -------
    list of Flight
        ``data`` holds ``time``, ``position``, ``velocity``, ``attitude`` and ``rates`` of the
        true state at every physics step.
    """
    from eigenquad.sim import Flight

    veh = _Vehicles(flights, rate, control_every, noise)
    batch = veh.plant
    total = max(round(s.duration * rate) for s, *_ in flights)
    steps = np.array([round(s.duration * rate) for s, *_ in flights], dtype=np.int64)
    record = (workspace or Workspace()).record(len(flights), total + 1)
    n_v = len(flights)
    imu = np.empty((n_v, pk.IMU_COLUMNS))
    fix = np.empty((n_v, 6))
    flags = np.zeros((n_v, 3), dtype=np.int64)  # has IMU, fix state (0 none, 1 no fix, 2 fix), need
    crashed = np.zeros(n_v, dtype=np.bool_)
    position = np.zeros(n_v, dtype=np.int64)  # each vehicle's next step
    resume = np.zeros(n_v, dtype=np.bool_)  # its sensors at that step are sampled already
    step = 0
    while step <= total:
        batch.reserve(CHUNK * (pk.IMU_DRAWS + 9) + 16)
        end = min(step + CHUNK, total + 1)
        while _advance(end, position, resume, batch.dt, control_every, steps,
                       batch.states, batch.commands, batch.rotors, batch.body, batch.load,
                       batch.ground, batch.on_ground, batch.field, batch.imu_sigma,
                       batch.imu_bias, batch.position_sigma, batch.drift, batch.noise,
                       batch.deviates, batch.index, batch.bad_commands, veh.timing,
                       veh.queue_step, veh.queue_fix, veh.queue_head, veh.queue_len, veh.xs,
                       veh.xp, veh.declination, veh.start, veh.cs, veh.cp, veh.as_, veh.ap,
                       veh.rs, veh.rp, veh.ps, veh.pp, veh.mp, veh.mission, imu, fix, flags,
                       crashed, record):
            # Some vehicles' first fix: the model at the fix, then on from that step.
            for v in np.flatnonzero(flags[:, 2]):
                _first_declination(veh, v, fix[v])
                flags[v, 2] = 0
        batch.top_from_index()
        step = end
    if veh.xs[:, xk.DROPPED].any():  # sized from the delays: a full history is a bug here
        raise RuntimeError("an estimator's fix history overflowed in the batch")
    out = []
    dt = batch.dt
    for v, (scenario, airframe, controller, _seed) in enumerate(flights):
        k = int(steps[v]) + 1
        r = record[v, :k]
        flight = Flight(scenario, airframe, controller)
        flight.data = {"time": np.arange(k) * dt, "position": r[:, 0:3], "velocity": r[:, 3:6],
                       "attitude": r[:, 6:10], "rates": r[:, 10:13]}
        flight.crashed, flight.steps = bool(crashed[v]), int(steps[v])
        flight.bad_commands = int(batch.bad_commands[v])
        out.append(flight)
    return out


def _first_declination(veh: _Vehicles, v: int, fix) -> None:
    """The declination of vehicle v at its first fix (rad), as the single flight evaluates it."""
    cache = DeclinationCache(veh.fixed[v])
    veh.declination[v] = cache.at(*link.ned_to_geodetic(tuple(fix[:3]), *veh.homes[v]))


@numba.njit(cache=True, error_model="numpy")
def _advance(end, position, resume, dt, control_every, steps, states, commands, rotors, body,
             load, ground, on_ground, field, imu_sigma, imu_bias, position_sigma, drift, noise,
             deviates, index, bad_commands, timing, queue_step, queue_fix, queue_head, queue_len,
             xs, xp, declination, start, cs, cp, as_, ap, rs, rp, ps, pp, mp, mission, imu, fix,
             flags, crashed, record):
    """Every vehicle from its step ``position[v]`` up to ``end`` (see :func:`fly_batch`), one
    vehicle after another (its rows read once for all its steps).  A vehicle whose fix needs a
    declination first stops there, sensors sampled (``flags[v, 2]``, ``resume[v]``); returns how
    many did (call again once their declination is known)."""
    n_v = states.shape[0]
    accel = np.empty(3)
    est = np.empty(xk.OUTPUT_COLUMNS)
    cmd = np.empty(commands.shape[1])
    out, work = np.empty(states.shape[1]), np.empty((5, states.shape[1]))
    stopped = 0
    for v in range(n_v):
        k, last = position[v], min(end, steps[v] + 1)
        if k >= last:
            continue
        s, u, x, xpv = states[v], commands[v], xs[v], xp[v]
        rot, bod, lod = rotors[v], body[v], load[v]
        csv, cpv, asv, apv = cs[v], cp[v], as_[v], ap[v]
        rsv, rpv, psv, ppv, mpv = rs[v], rp[v], ps[v], pp[v], mp[v]
        table, imu_v, fix_v, rec = mission[v], imu[v], fix[v], record[v]
        while k < last:
            now = k * dt
            if not resume[v] and _sense(v, k, accel, states, rotors, body, load, on_ground,
                                        field, imu_sigma, imu_bias, position_sigma, drift,
                                        noise, deviates, index, timing, queue_step, queue_fix,
                                        queue_head, queue_len, declination, imu, fix, flags):
                resume[v] = True
                stopped += 1
                break
            resume[v] = False
            has_imu, has_fix = flags[v, 0] == 1, flags[v, 1] == 2
            if has_fix:
                xk.set_declination(x, declination[v])
            if not xk.started(x) and has_imu:  # a flight in the air: warm from its start
                st = start[v]
                xk.start_at(x, xpv, now, st[0], st[1], st[2], st[3], st[4], st[5], st[6],
                            st[7], st[8], st[9])
                xk.output(x, est)
                ck.reset(csv, cpv, asv, apv, rsv, rpv, psv, ppv, est)
            if xk.started(x):
                if has_imu:
                    xk.predict(x, xpv, now, imu_v)
                if has_fix:
                    xk.correct_position(x, xpv, now, fix_v)
                if k % control_every == 0:
                    xk.output(x, est)
                    target = ck.target_at(table, now)
                    ck.update(csv, cpv, asv, apv, rsv, rpv, psv, ppv, mpv, est, target, cmd)
                    bad_commands[v] += pk.clip_commands(cmd, u)
            r = rec[k]
            for j in range(RECORD_COLUMNS):
                r[j] = s[j]
            if k < steps[v]:
                on, landing = pk.plant_step(s, u, dt, rot, bod, lod, ground[v], on_ground[v],
                                            out, work)
                on_ground[v] = on
                s[:] = out
                if not math.isnan(landing) and landing > CRASH_SPEED:
                    crashed[v] = True
                if timing[v, 2]:
                    _measure_delayed(v, k + 1, states, position_sigma, drift, noise, deviates,
                                     index, timing, queue_step, queue_fix, queue_head, queue_len)
            k += 1
        position[v] = k
    return stopped


# inlined: a call with 25 arrays costs their reference counts
@numba.njit(cache=True, inline="always", error_model="numpy")
def _sense(v, k, accel, states, rotors, body, load, on_ground, field, imu_sigma, imu_bias,
           position_sigma, drift, noise, deviates, index, timing, queue_step, queue_fix,
           queue_head, queue_len, declination, imu, fix, flags):
    """Vehicle v's sensors at step k (:meth:`Plant.sample_imu`, :meth:`Plant.sample_position`
    as :func:`eigenquad.sim.fly` calls them); True when its fix needs a declination first."""
    s = states[v]
    imu_every, position_every, delay, first_fix = (timing[v, 0], timing[v, 1], timing[v, 2],
                                                   timing[v, 3])
    flags[v, 0] = 0
    flags[v, 1] = 0
    if k % imu_every == 0:
        accel[0] = accel[1] = accel[2] = 0.0
        if not on_ground[v]:
            pk.acceleration(s, rotors[v], body[v], load[v], accel)
        index[v] = pk.imu_sample(s, accel, body[v, 4], field[v], imu_sigma[v], imu_bias[v],
                                 noise[v], deviates[v], index[v], imu[v])
        flags[v, 0] = 1
    if delay == 0:
        if k % position_every == 0:
            flags[v, 1] = 1
            if k >= first_fix:
                index[v] = pk.position_sample(s, position_sigma[v], drift[v], noise[v],
                                              deviates[v], index[v], fix[v])
                flags[v, 1] = 2
    elif queue_len[v] > 0 and queue_step[v, queue_head[v]] <= k:
        h = queue_head[v]
        flags[v, 1] = 1
        if not math.isnan(queue_fix[v, h, 0]):
            fix[v, :] = queue_fix[v, h]
            flags[v, 1] = 2
        queue_head[v] = (h + 1) % queue_step.shape[1]
        queue_len[v] -= 1
    if flags[v, 1] == 2 and math.isnan(declination[v]):
        flags[v, 2] = 1
        return True
    return False


@numba.njit(cache=True, inline="always", error_model="numpy")
def _measure_delayed(v, k, states, position_sigma, drift, noise, deviates, index, timing,
                     queue_step, queue_fix, queue_head, queue_len):
    """After a step: with a fix delay, measure a due fix and queue it
    (:meth:`Plant._measure_position`)."""
    position_every, delay, first_fix = timing[v, 1], timing[v, 2], timing[v, 3]
    if delay == 0 or k % position_every:
        return
    size = queue_step.shape[1]
    while queue_len[v] > 0 and queue_step[v, queue_head[v]] < k:
        queue_head[v] = (queue_head[v] + 1) % size  # never read: a stale fix is no fix
        queue_len[v] -= 1
    i = (queue_head[v] + queue_len[v]) % size
    queue_step[v, i] = k + delay
    if k >= first_fix:
        index[v] = pk.position_sample(states[v], position_sigma[v], drift[v], noise[v],
                                      deviates[v], index[v], queue_fix[v, i])
    else:
        queue_fix[v, i, 0] = math.nan
    queue_len[v] += 1
