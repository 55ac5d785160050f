"""Benchmark of the controller's compiled parts against their Python classes, in one run.

``eigenquad bench parts`` (or ``python tools/bench_parts.py``) takes the true states of a
``tumble`` flight (default airframe, control at 250 Hz) as the inputs of a control tick, and
times, for each part, the Python call (what ``sim`` runs, µs a call) against the compiled function
called from a compiled loop over ``--vehicles`` vehicles, as the batched campaign loop calls it
(ns a call), and prints the ratio:

- the position loop (:mod:`companion.position_kernel`) toward the start point;
- the desired thrust and attitude (:mod:`companion.eigenaxis_kernel`);
- the heading reference and the recovery law (:mod:`companion.recovery_kernel`), the law's
  ``engaged`` every tick and ``update`` on each;
- the mixer (:mod:`mixer.kernel`): allocation of seeded wrench requests, half of them beyond the
  rotors' limits, then the forward map and the motor-model inverse.

Figures are CPU time of this process (steadier than the wall clock on a shared machine; they are
noisy there all the same).
"""

from __future__ import annotations

import time

import numba
import numpy as np

from companion import eigenaxis_kernel as ek
from companion import position_kernel as pk
from companion import recovery_kernel as rk
from eigenquad.cli import OneLineParser
from mixer import kernel as mk


def inputs(seed: int = 3) -> dict[str, np.ndarray]:
    """Per tick: position, velocity (m, m/s NED), attitude, rates (rad/s), wrench request
    (N, N m), target yaw (rad), of a tumble flight at 250 Hz.

    Parameters
    ----------
    seed : int
        The flight's seed; the requests' and yaws' too.
    """
    from eigenquad.sim import fly
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe

    af = load_airframe("default")
    flight = fly(load_scenario("tumble"), af, seed=seed, control_every=4)
    d = {k: np.ascontiguousarray(flight.data[k][::4]) for k in
         ("position", "velocity", "attitude", "rates")}
    ticks = len(d["position"])
    rng = np.random.default_rng(seed)
    scale = np.where(rng.random(ticks) < 0.5, 0.05, 1.0)[:, None]  # half beyond the limits
    d["wrench"] = np.column_stack([rng.uniform(0.2, 1.2, ticks) * af.hover_thrust * 2.0,
                                   rng.normal(size=(ticks, 3)) * scale])
    d["yaw"] = np.repeat(rng.uniform(-3.0, 3.0, ticks // 50 + 1), 50)[:ticks]
    return d


@numba.njit(cache=True)
def _clock():
    """CPU seconds of this process, from compiled code."""
    with numba.objmode(t="float64"):
        t = time.process_time()
    return t


@numba.njit(cache=True)
def _fleet(n, pos_p, rec_p, mix_p, position, velocity, attitude, rates, wrench, yaw, gravity,
           mass):
    """n vehicles over the inputs, each part in its own loop; CPU s of each (the clock is read
    between loops) and a checksum."""
    ticks = position.shape[0]
    total = 0.0
    times = np.zeros(6)
    thrusts = np.empty(int(mix_p[0]))
    commands = np.empty(int(mix_p[0]))
    s_pos = np.zeros(3)
    s_rec = np.zeros(rk.STATE)
    for v in range(n):  # noqa: B007 - the same inputs for each vehicle
        s_pos[:] = 0.0
        t0 = _clock()
        for k in range(ticks):
            a = pk.update(s_pos, pos_p, position[k, 0], position[k, 1], position[k, 2],
                          velocity[k, 0], velocity[k, 1], velocity[k, 2], 0.0, 0.0, -50.0,
                          0.0, 0.0, 0.0)
            total += a[0] + a[1] + a[2]
        t1 = _clock()
        for k in range(ticks):
            q = attitude[k]
            total += ek.thrust_for(ek.NORM, 0.3, -0.2, 0.5, gravity, mass, q[0], q[1], q[2], q[3])
            qd = ek.attitude_for(ek.TILT_YAW, 0.3, -0.2, 0.5, yaw[k], gravity)
            total += qd[0]
        t2 = _clock()
        s_rec[:] = 0.0
        for k in range(ticks):
            total += rk.heading_update(s_rec, rec_p, yaw[k])
        t3 = _clock()
        for k in range(ticks):
            q, w = attitude[k], rates[k]
            if rk.recovery_engaged(s_rec, rec_p, q[0], q[1], q[2], q[3], 0.0, 0.0, 1.0,
                                   w[0], w[1], w[2]):
                r = rk.recovery_update(s_rec, rec_p, q[0], q[1], q[2], q[3], 0.0, 0.0, 1.0,
                                       w[0], w[1], w[2], 0.0, 0.0, 0.0, 0.05 * w[2])
                total += r[0] + r[1] + r[2]
        t4 = _clock()
        for k in range(ticks):
            mk.thrusts(mix_p, wrench[k, 0], wrench[k, 1], wrench[k, 2], wrench[k, 3], thrusts)
            f = mk.forward(mix_p, thrusts)
            mk.commands_for(mix_p, thrusts, commands)
            total += f[0] + commands[0]
        t5 = _clock()
        times[0] += t1 - t0
        times[1] += t2 - t1
        times[2] += t3 - t2
        times[3] += t4 - t3
        times[4] += t5 - t4
    times[5] = total
    return times


@numba.njit
def __clock():
    """CPU seconds of this process, from compiled code."""
    with numba.objmode(t="float64"):
        t = time.process_time()
    return t


def _python(fc, d) -> np.ndarray:
    """The Python parts over the inputs; CPU s of each, as _fleet's first five."""
    from companion.eigenaxis import desired_attitude, desired_thrust

    g, m = fc.airframe.gravity, fc.airframe.mass
    rows = {k: [tuple(r) for r in v.tolist()] if v.ndim == 2 else v.tolist()
            for k, v in d.items()}
    times = np.zeros(5)
    pc = fc.position
    pc.reset()
    t0 = time.process_time()
    for p, v in zip(rows["position"], rows["velocity"]):
        pc.update(p, v, (0.0, 0.0, -50.0), (0.0, 0.0, 0.0))
    t1 = time.process_time()
    for q, y in zip(rows["attitude"], rows["yaw"]):
        desired_thrust((0.3, -0.2, 0.5), g, m, q)
        desired_attitude((0.3, -0.2, 0.5), y, g)
    t2 = time.process_time()
    fc.heading.yaw = None
    for y in rows["yaw"]:
        fc.heading.update(y)
    t3 = time.process_time()
    rec = fc.recovery
    rec.active = False
    for q, w in zip(rows["attitude"], rows["rates"]):
        if rec.engaged(q, (0.0, 0.0, 1.0), w):
            rec.update(q, (0.0, 0.0, 1.0), w, (0.0, 0.0, 0.0), 0.05 * w[2])
    t4 = time.process_time()
    alloc, mixer = fc.mixer.allocation, fc.mixer
    for request in rows["wrench"]:
        t = alloc.thrusts(*request)
        alloc.forward(t)
        mixer.commands_for(t)
    t5 = time.process_time()
    times[:] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    return times


PARTS = ("position loop", "desired thrust + attitude", "heading reference",
         "recovery engaged (+update)", "mixer: thrusts + forward + commands")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its figures.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (``--vehicles N``, ``--repeat N``).
    """
    from companion.controller import ControllerConfig, FlightController
    from mixer.airframe import load_airframe

    parser = OneLineParser(prog="eigenquad bench parts", description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=200, help="compiled loop's vehicles")
    parser.add_argument("--repeat", type=int, default=3, help="Python passes over the flight")
    args = parser.parse_args(argv)
    if args.vehicles < 1 or args.repeat < 1:
        parser.error("--vehicles and --repeat must be at least 1")
    d = inputs()
    ticks = len(d["position"])
    fc = FlightController(load_airframe("default"), 0.004, ControllerConfig())
    fc.heading.reset(0.0)
    g, m = fc.airframe.gravity, fc.airframe.mass
    p = (pk.params(fc.position), rk.params(fc), mk.params(fc.mixer))
    arrays = [d[k] for k in ("position", "velocity", "attitude", "rates", "wrench", "yaw")]
    _fleet(1, *p, *arrays, g, m)  # compile (or load from the cache)
    compiled = _fleet(args.vehicles, *p, *arrays, g, m)[:5] / (args.vehicles * ticks)
    python = sum(_python(fc, d) for _ in range(args.repeat)) / (args.repeat * ticks)
    engaged = _engaged_ticks(fc, d)
    print(f"inputs: {ticks} ticks of a tumble flight (default airframe, 250 Hz); recovery "
          f"engaged on {engaged}; compiled: {args.vehicles} vehicles in one loop")
    print(f"{'part':38s} {'Python us/call':>15s} {'compiled ns/call':>17s} {'ratio':>8s}")
    for name, py, co in zip(PARTS, python, compiled):
        print(f"{name:38s} {py * 1e6:15.2f} {co * 1e9:17.1f} {py / co:8.0f}x")
    print(f"{'sum':38s} {python.sum() * 1e6:15.2f} {compiled.sum() * 1e9:17.1f} "
          f"{python.sum() / compiled.sum():8.0f}x")
    return 0


def _engaged_ticks(fc, d) -> int:
    """How many ticks of the inputs the recovery law flies (from a fresh start)."""
    rec = fc.recovery
    rec.active = False
    return sum(rec.engaged(tuple(q), (0.0, 0.0, 1.0), tuple(w))
               for q, w in zip(d["attitude"].tolist(), d["rates"].tolist()))
