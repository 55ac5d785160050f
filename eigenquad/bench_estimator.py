"""Estimator benchmark: the compiled estimator's calls against the Python class's, in one run.

``eigenquad bench estimator`` (or ``python tools/bench_estimator.py``) feeds one sequence of IMU
samples (a seeded noisy hover of the plant at 1 kHz, ``--seconds`` long) and position fixes
(5 Hz) to :class:`companion.estimator.Estimator` and to :mod:`companion.estimator_kernel`,
without a fix delay and with 0.2 s (each fix then replays the ~200 IMU samples since its
measurement).  The kernel is called from a compiled loop, as the batched campaign loop calls it;
the Python from a Python loop, as the single flight does.

Per call: ``predict`` is the whole sequence without fixes divided by its samples;
``correct_position`` with a delay is what the fixes add to it, divided by the fixes (the fusion
and its replay); without one (a few hundred ns, lost in such a difference) fixes alone are timed,
one every 20 ms so that each is fused in full.  The best of ``--repeats`` runs (CPU time of this
process); on a shared machine the figures are noisy.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from companion import estimator_kernel as ek
from companion.estimator import Estimator
from eigenquad.cli import OneLineParser
from eigenquad_core.samples import ImuSample, PositionSample

RATE = 1000.0  # Hz, IMU
FIX_EVERY = 200  # IMU samples per fix (5 Hz)


def hover_samples(seconds: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plant hovering open-loop at 10 m, noisy IMU at 1 kHz.

    Parameters
    ----------
    seconds : float
        Simulated time, s.
    seed : int
        The plant's noise seed.

    Returns
    -------
    times : ndarray, shape (n,)
        s.
    imu : ndarray, shape (n, 10)
        Gyro, accel, mag, pressure altitude (:data:`sitl_plant.kernel.IMU_COLUMNS`).
    truth : ndarray, shape (n, 6)
        True position (m) and velocity (m/s), NED, at each sample: the fixes measure it.
    """
    from mixer.airframe import load_airframe
    from sitl_plant.plant import Plant

    plant = Plant(load_airframe("default"), noise=True, seed=seed)
    plant.reset((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    n = round(seconds * RATE)
    times, imu, truth = np.empty(n), np.empty((n, 10)), np.empty((n, 6))
    for k in range(n):
        s = plant.sample_imu()
        times[k] = s.time
        imu[k] = (*s.gyro, *s.accel, *s.mag, s.pressure_alt)
        truth[k] = plant.state[:6]
        plant.step()
    return times, imu, truth


def fixes(times: np.ndarray, truth: np.ndarray, delay: float) -> np.ndarray:
    """One fix every FIX_EVERY samples, arriving ``delay`` s after it was measured.

    Parameters
    ----------
    times : ndarray, shape (n,)
        Sample times, s.
    truth : ndarray, shape (n, 6)
        True position and velocity at each sample.
    delay : float
        s.

    Returns
    -------
    ndarray, shape (n, 6)
        The fix arriving at each sample, NaN where none does.
    """
    out = np.full(truth.shape, np.nan)
    lag = round(delay * RATE)
    for k in range(FIX_EVERY - 1 + lag, len(times), FIX_EVERY):
        out[k] = truth[k - lag]
    return out


@numba.njit(cache=True)
def run_kernel(s, p, times, imu, fix, with_fixes):
    """Feed every sample (and, ``with_fixes``, every fix) to the compiled estimator.

    Parameters
    ----------
    s : ndarray
        State vector (:mod:`companion.estimator_kernel`), advanced in place.
    p : ndarray
        Params vector.
    times : ndarray, shape (n,)
        Sample times, s.
    imu : ndarray, shape (n, 10)
        IMU samples.
    fix : ndarray, shape (n, 6)
        The fix arriving at each sample, NaN where none does.
    with_fixes : bool
        Fuse the fixes too.

    Returns
    -------
    int
        Fixes fused.
    """
    fused = 0
    for k in range(times.shape[0]):
        ek.predict(s, p, times[k], imu[k])
        if with_fixes and not np.isnan(fix[k, 0]):
            ek.correct_position(s, p, times[k], fix[k])
            fused += 1
    return fused


@numba.njit(cache=True)
def run_kernel_fixes(s, p, times, fix):
    """Fuse every fix (each arriving at its own time) into the compiled estimator, no IMU.

    Parameters
    ----------
    s : ndarray
        State vector, advanced in place.
    p : ndarray
        Params vector.
    times : ndarray, shape (m,)
        Arrival times, s.
    fix : ndarray, shape (m, 6)
        Position (m) and velocity (m/s), NED.
    """
    for k in range(times.shape[0]):
        ek.correct_position(s, p, times[k], fix[k])


def run_python(est: Estimator, samples: list, fix_samples: list, with_fixes: bool) -> int:
    """:func:`run_kernel` for the Python class.

    Parameters
    ----------
    est : Estimator
        Started.
    samples : list of ImuSample
        The IMU samples.
    fix_samples : list of PositionSample or None
        The fix arriving with each sample.
    with_fixes : bool
        Fuse the fixes too.

    Returns
    -------
    int
        Fixes fused.
    """
    fused = 0
    for imu, fix in zip(samples, fix_samples):
        est.predict(imu)
        if with_fixes and fix is not None:
            est.correct_position(fix)
            fused += 1
    return fused


def measure(delay: float, times, imu, truth, repeats: int) -> dict:
    """ns per call, kernel and Python, at one fix delay.

    Parameters
    ----------
    delay : float
        s, the fixes' delay and the estimator's.
    times, imu, truth : ndarray
        :func:`hover_samples`.
    repeats : int
        Runs of each measurement; the best counts.

    Returns
    -------
    dict
        ``predict`` and ``correct`` as (kernel ns, Python ns) per call, ``fixes`` fused.
    """
    fix = fixes(times, truth, delay)
    samples = [ImuSample(float(t), tuple(r[0:3]), tuple(r[3:6]), tuple(r[6:9]), float(r[9]))
               for t, r in zip(times.tolist(), imu.tolist())]
    fix_samples = [None if np.isnan(f[0]) else PositionSample(t, tuple(f[:3]), tuple(f[3:]))
                   for t, f in zip(times.tolist(), fix.tolist())]
    n = len(times)

    def fresh() -> Estimator:
        est = Estimator(9.80665, position_delay=delay)
        est.start_at(times[0] - 1e-3, (1.0, 0.0, 0.0, 0.0), tuple(truth[0, :3]),
                     tuple(truth[0, 3:]))
        return est

    def kernel(with_fixes: bool) -> tuple[float, int]:
        est = fresh()
        p, s0 = ek.params(est), ek.state(est, ek.history_capacity(delay, RATE))
        best, count = np.inf, 0
        for _ in range(repeats):
            s = s0.copy()
            c0 = time.process_time()
            count = run_kernel(s, p, times, imu, fix, with_fixes)
            best = min(best, time.process_time() - c0)
        return best, count

    def python(with_fixes: bool) -> tuple[float, int]:
        best, count = np.inf, 0
        for _ in range(repeats):
            est = fresh()
            c0 = time.process_time()
            count = run_python(est, samples, fix_samples, with_fixes)
            best = min(best, time.process_time() - c0)
        return best, count

    kernel(True)  # warm: compiled code loaded before the clock
    k_plain, _ = kernel(False)
    k_fixed, count = kernel(True)
    p_plain, _ = python(False)
    p_fixed, _ = python(True)
    if delay > 0.0:  # the fix's cost is its replay: what the fixes add to the run
        correct = (1e9 * max(k_fixed - k_plain, 0.0) / count,
                   1e9 * max(p_fixed - p_plain, 0.0) / count)
    else:  # a few hundred ns: too little to see in a difference, timed alone
        correct = only_fixes(times, truth, repeats)
    return {"predict": (1e9 * k_plain / n, 1e9 * p_plain / n), "correct": correct,
            "fixes": count}


def only_fixes(times, truth, repeats: int) -> tuple[float, float]:
    """ns per undelayed correct_position, kernel and Python, fixes alone 20 ms apart (each one
    fused in full: rates, accelerometer bias, tilt).

    Parameters
    ----------
    times, truth : ndarray
        :func:`hover_samples`.
    repeats : int
        Runs; the best counts.
    """
    m = len(times)
    arrival = times[0] + 0.02 * np.arange(m)
    rows = truth + 0.01  # off the estimate a little: innovations to fuse
    fix_samples = [PositionSample(t, tuple(r[:3]), tuple(r[3:]))
                   for t, r in zip(arrival.tolist(), rows.tolist())]
    est = Estimator(9.80665)
    est.start_at(times[0], (1.0, 0.0, 0.0, 0.0), tuple(truth[0, :3]), tuple(truth[0, 3:]))
    est.f_ned = (0.0, 0.0, -9.80665)
    p, s0 = ek.params(est), ek.state(est, 0)
    run_kernel_fixes(s0.copy(), p, arrival[:2], rows[:2])  # warm
    k_best = p_best = np.inf
    for _ in range(repeats):
        s = s0.copy()
        c0 = time.process_time()
        run_kernel_fixes(s, p, arrival, rows)
        k_best = min(k_best, time.process_time() - c0)
        py = Estimator(9.80665)
        py.start_at(times[0], (1.0, 0.0, 0.0, 0.0), tuple(truth[0, :3]), tuple(truth[0, 3:]))
        c0 = time.process_time()
        for fix in fix_samples:
            py.correct_position(fix)
        p_best = min(p_best, time.process_time() - c0)
    return 1e9 * k_best / m, 1e9 * p_best / m


def main(argv: list[str] | None = None) -> int:
    """Run the estimator benchmark and print its figures; exit status 0.

    Parameters
    ----------
    argv : list of str, optional
        Command-line options (``--seconds``, ``--repeats``); by default sys.argv's.
    """
    p = OneLineParser(prog="eigenquad bench estimator", description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=10.0,
                   help="simulated s of IMU samples (default 10)")
    p.add_argument("--repeats", type=int, default=3, help="runs, best counts (default 3)")
    args = p.parse_args(argv)
    if not args.seconds >= 1.0:
        p.error("--seconds must be at least 1")
    if args.repeats < 1:
        p.error("--repeats must be at least 1")
    times, imu, truth = hover_samples(args.seconds)
    print(f"{len(times)} IMU samples at {RATE:g} Hz, fixes at {RATE / FIX_EVERY:g} Hz; "
          "CPU time per call, best of runs; the kernel from a compiled loop")
    for delay in (0.0, 0.2):
        r = measure(delay, times, imu, truth, args.repeats)
        for name, (k_ns, p_ns) in (("predict", r["predict"]), ("correct_position",
                                                                r["correct"])):
            print(f"  delay {delay:g} s, {name:16s}: kernel {k_ns:9.0f} ns, Python "
                  f"{p_ns / 1e3:8.2f} us ({p_ns / max(k_ns, 1e-9):5.0f}x)")
    print("  one core; timings on a shared machine are noisy")
    return 0
