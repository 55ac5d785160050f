"""Attitude-controller benchmark: the compiled tick (:mod:`companion.attitude_kernel`) against the
Python class, on the same inputs, in one run.

``eigenquad bench attitude`` (or ``python tools/bench_attitude.py``) records the attitudes and body
rates of a ``tumble`` flight (default airframe, 250 Hz) and seeded targets (a new random attitude
every 40 ticks), then times one control tick, ``update`` followed by ``achieved``, for each kind
(eigenaxis, euler):

- the Python :class:`companion.attitude.AttitudeController` (what ``sim`` runs), µs a tick;
- the kernel called from Python once a tick (numba's dispatch included), µs a tick;
- the kernel called from a compiled loop over N vehicles' state rows (``--sizes``), as the
  batched campaign loop calls it: ns a vehicle-tick, and the ratio to the Python class.

The compiled figures are CPU time of this process (steadier than the wall clock on a shared
machine, which these figures are noisy on anyway).
"""

from __future__ import annotations

import time

import numba
import numpy as np

from companion import attitude_kernel as kernel
from eigenquad.cli import OneLineParser
from eigenquad_core import quaternion as quat

SEGMENT = 40  # ticks between target changes


def inputs(seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(attitudes (T, 4), rates (T, 3) rad/s, targets (T, 4)) of a tumble flight at 250 Hz.

    Parameters
    ----------
    seed : int
        The flight's seed; the targets' too.
    """
    from eigenquad.sim import fly
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe

    flight = fly(load_scenario("tumble"), load_airframe("default"), seed=seed, control_every=4)
    attitudes, rates = flight.data["attitude"][::4], flight.data["rates"][::4]
    rng = np.random.default_rng(seed)
    targets = np.repeat(quat.normalize_array(rng.normal(size=(len(attitudes) // SEGMENT + 1, 4))),
                        SEGMENT, axis=0)[:len(attitudes)]
    return np.ascontiguousarray(attitudes), np.ascontiguousarray(rates), targets


def controller(kind: str):
    """A FlightController of the default airframe at 250 Hz with the given attitude error.

    Parameters
    ----------
    kind : {"eigenaxis", "euler"}
    """
    from companion.controller import ControllerConfig, FlightController
    from mixer.airframe import load_airframe

    return FlightController(load_airframe("default"), 0.004, ControllerConfig(kind=kind))


def python_ticks(kind: str, attitudes, rates, targets) -> tuple[int, float]:
    """The Python class over the inputs; (ticks, CPU s).

    Parameters
    ----------
    kind : {"eigenaxis", "euler"}
    attitudes, rates, targets : ndarray
        :func:`inputs`.
    """
    ac = controller(kind).attitude
    rows = list(zip(map(tuple, attitudes.tolist()), map(tuple, rates.tolist()),
                    map(tuple, targets.tolist())))
    c0 = time.process_time()
    for q, w, t in rows:
        ac.achieved(ac.update(q, w, t))
    return len(rows), time.process_time() - c0


def dispatched_ticks(kind: str, attitudes, rates, targets) -> tuple[int, float]:
    """The kernel called from Python once a tick; (ticks, CPU s).

    Parameters
    ----------
    kind : {"eigenaxis", "euler"}
    attitudes, rates, targets : ndarray
        :func:`inputs`.
    """
    fc = controller(kind)
    p, s = kernel.params(fc), kernel.state(fc.attitude)
    rows = list(zip(attitudes.tolist(), rates.tolist(), targets.tolist()))
    kernel.achieved(s, p, *kernel.update(s, p, *rows[0][0], *rows[0][1], *rows[0][2]))  # warm
    s[:] = kernel.state(fc.attitude)
    c0 = time.process_time()
    for q, w, t in rows:
        kernel.achieved(s, p, *kernel.update(s, p, *q, *w, *t))
    return len(rows), time.process_time() - c0


@numba.njit(cache=True)
def fleet(states, p, attitudes, rates, targets):
    """N vehicles' ticks over the inputs in one compiled loop (vehicle j's row of ``states``).

    Parameters
    ----------
    states : ndarray, shape (N, STATE_SIZE)
        The vehicles' controller states, changed in place.
    p : ndarray
        :func:`companion.attitude_kernel.params`.
    attitudes, rates, targets : ndarray, shapes (T, 4), (T, 3), (T, 4)
        The inputs, the same for every vehicle.

    Returns
    -------
    float
        Sum of the commands (rad/s²), so that no tick is optimized away.
    """
    total = 0.0
    for k in range(attitudes.shape[0]):
        q, w, t = attitudes[k], rates[k], targets[k]
        for j in range(states.shape[0]):
            s = states[j]
            v0, v1, v2 = kernel.update(s, p, q[0], q[1], q[2], q[3], w[0], w[1], w[2],
                                       t[0], t[1], t[2], t[3])
            kernel.achieved(s, p, v0, v1, v2)
            total += v0 + v1 + v2
    return total


def compiled_ticks(kind: str, n: int, attitudes, rates, targets) -> tuple[int, float]:
    """N vehicles through :func:`fleet`; (vehicle-ticks, CPU s).

    Parameters
    ----------
    kind : {"eigenaxis", "euler"}
    n : int
        Vehicles.
    attitudes, rates, targets : ndarray
        :func:`inputs`.
    """
    fc = controller(kind)
    p = kernel.params(fc)
    fresh = kernel.state(fc.attitude)
    states = np.tile(fresh, (n, 1))
    fleet(states, p, attitudes[:2], rates[:2], targets[:2])  # warm: compiled before the clock
    states[:] = fresh
    c0 = time.process_time()
    fleet(states, p, attitudes, rates, targets)
    return n * len(attitudes), time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    """Run the attitude-controller benchmark and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench attitude", description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="1,100", help="fleet sizes of the compiled loop (1,100)")
    p.add_argument("--repeat", type=int, default=3,
                   help="passes over the flight's inputs per figure; the best is kept (3)")
    args = p.parse_args(argv)
    try:
        sizes = [int(s) for s in args.sizes.split(",")]
    except ValueError:
        p.error(f"--sizes {args.sizes!r}: give fleet sizes such as 1,100")
    if not sizes or min(sizes) < 1:
        p.error("--sizes: sizes must be at least 1")
    if args.repeat < 1:
        p.error("--repeat must be at least 1")
    data = inputs()
    print(f"one control tick (update + achieved), {len(data[0])} ticks of a tumble flight with "
          "random targets; CPU time of this process, best of --repeat")
    for kind in ("eigenaxis", "euler"):
        ticks, cpu = min((python_ticks(kind, *data) for _ in range(args.repeat)),
                         key=lambda r: r[1])
        base = cpu / ticks
        print(f"{kind}:\n  Python AttitudeController     {1e6 * base:8.2f} us a tick")
        ticks, cpu = min((dispatched_ticks(kind, *data) for _ in range(args.repeat)),
                         key=lambda r: r[1])
        print(f"  kernel called from Python     {1e6 * cpu / ticks:8.2f} us a tick "
              f"({base * ticks / cpu:6.1f}x)")
        for n in sizes:
            ticks, cpu = min((compiled_ticks(kind, n, *data) for _ in range(args.repeat)),
                             key=lambda r: r[1])
            print(f"  kernel in a compiled loop, N = {n:<5d} {1e9 * cpu / ticks:8.0f} ns a "
                  f"vehicle-tick ({base * ticks / cpu:6.1f}x)")
    print("  one core; timings on a shared machine are noisy")
    return 0
