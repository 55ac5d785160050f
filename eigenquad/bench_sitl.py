"""SITL benchmark: the plant and the companion as two processes over loopback UDP.

``eigenquad bench sitl`` (or ``python tools/bench_sitl.py``) measures, in one run:

- lockstep real-time factor (simulated seconds per wall second of the flight loop) with physics and
  IMU at 1 kHz and control at 250 Hz, and at 1 kHz;
- real time: latency from a control tick's HIL_SENSOR leaving the plant to its motor command
  arriving back (median, p99), and the jitter of the 1 kHz IMU stream;
- the bare transport bound: a pymavlink ping-pong of one HIL_SENSOR and one HIL_ACTUATOR_CONTROLS
  over loopback UDP (:mod:`eigenquad.transport_bound`), and the ratios against it;
- the companion's start-up, process start to first motor command (warm and cold gain cache),
  against a bare ``python -c "import numpy, pymavlink.dialects.v20.common"``
  (:mod:`eigenquad.startup_bound`), and the ratio.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from eigenquad.cli import OneLineParser
from eigenquad.fly import free_udp_port
from eigenquad.startup_bound import startup_figures
from eigenquad.transport_bound import ping_pong

ROOT = Path(__file__).resolve().parent.parent


def _child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(ROOT), env.get("PYTHONPATH"))))
    return env


def run_pair(scenario: str, duration: float, control_rate: float, lockstep: bool) -> dict:
    """Fly plant + companion for duration s of simulated time; the plant's result arrays."""
    port = free_udp_port()
    mode = "--lockstep" if lockstep else "--realtime"
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "result.npz"
        cli = [sys.executable, "-m", "eigenquad.cli"]
        plant = subprocess.Popen(
            cli + ["plant", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", scenario, mode,
                   "--control-rate", f"{control_rate:g}", "--duration", f"{duration:g}",
                   "--result", str(result)],
            env=_child_env(), stderr=subprocess.DEVNULL)
        companion = subprocess.Popen(
            cli + ["companion", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", scenario,
                   "--control-rate", f"{control_rate:g}"],
            env=_child_env(), stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        if lockstep and hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) > 1:
            # As eigenquad fly does: a lockstep pair takes turns, and on one CPU each hand-over
            # is a cheaper wake-up than across CPUs.
            cpu = min(os.sched_getaffinity(0))
            for child in (plant, companion):
                os.sched_setaffinity(child.pid, {cpu})
        try:
            plant.wait(timeout=60 + 10 * duration)
        finally:
            companion.kill()
            companion.wait()
            if plant.poll() is None:
                plant.kill()
                plant.wait()
        with np.load(result) as data:
            return {k: data[k] for k in data.files}


def lockstep_factor(control_rate: float, duration: float) -> float:
    """Lockstep real-time factor: simulated s per wall s of the plant's loop, hover scenario."""
    r = run_pair("hover", duration, control_rate, lockstep=True)
    return float(r["steps"]) / 1000.0 / float(r["wall_time"])


def realtime_timing(duration: float) -> dict[str, float]:
    """Real-time tick latency (median, p99) and IMU stream period statistics, in µs."""
    r = run_pair("hover", duration, 250.0, lockstep=False)
    latency = np.sort(r["latency"]) * 1e6
    gaps = np.diff(r["imu_sent"]) * 1e6
    return {"latency_median_us": float(np.median(latency)),
            "latency_p99_us": float(np.percentile(latency, 99)),
            "latency_samples": float(len(latency)),
            "imu_period_mean_us": float(gaps.mean()),
            "imu_jitter_std_us": float(gaps.std()),
            "imu_jitter_p99_us": float(np.percentile(np.abs(gaps - 1000.0), 99))}


def main(argv: list[str] | None = None) -> int:
    """Run the SITL benchmark and print its figures; exit status 0."""
    p = OneLineParser(prog="eigenquad bench sitl", description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=9.0,
                   help="simulated s per flight (the hover scenario lasts 10 s)")
    p.add_argument("--startup-repeats", type=int, default=5,
                   help="companion and bare starts measured (medians printed)")
    args = p.parse_args(argv)
    start = startup_figures(max(1, args.startup_repeats))
    bound = ping_pong(5000)
    lock250 = lockstep_factor(250.0, args.duration)
    lock1k = lockstep_factor(1000.0, args.duration / 2)
    rt = realtime_timing(args.duration)
    # A lockstep control tick is one sensor/actuator round trip; at 250 Hz there are 250 a
    # simulated second (plus three one-way HIL_SENSORs), at 1 kHz 1000.
    print("bare transport (pymavlink HIL_SENSOR -> HIL_ACTUATOR_CONTROLS ping-pong, UDP loopback):")
    print(f"  {bound['round_trips_per_s']:,.0f} round trips/s; round trip median "
          f"{bound['median_us']:.0f} us, p99 {bound['p99_us']:.0f} us")
    print("lockstep (physics + IMU 1 kHz):")
    for rate, factor in ((250, lock250), (1000, lock1k)):
        bound_factor = bound["round_trips_per_s"] / rate
        print(f"  control {rate:4d} Hz: {factor:5.1f}x real time (transport alone would allow "
              f"{bound_factor:5.1f}x; ratio {factor / bound_factor:.2f})")
    print("real time (control 250 Hz):")
    print(f"  HIL_SENSOR -> motor command latency: median {rt['latency_median_us']:.0f} us, "
          f"p99 {rt['latency_p99_us']:.0f} us over {rt['latency_samples']:.0f} ticks")
    print(f"  ratio to the bare round trip: median "
          f"{rt['latency_median_us'] / bound['median_us']:.2f}, "
          f"p99 {rt['latency_p99_us'] / bound['p99_us']:.2f}")
    print(f"  IMU stream: mean period {rt['imu_period_mean_us']:.1f} us, jitter std "
          f"{rt['imu_jitter_std_us']:.1f} us, p99 |period - 1 ms| "
          f"{rt['imu_jitter_p99_us']:.0f} us")
    print(f"companion start-up (process start to first motor command, median of "
          f"{max(1, args.startup_repeats)}):")
    print(f"  warm gain cache {start['companion_s'] * 1e3:.0f} ms; bare python -c \"import numpy, "
          f"pymavlink.dialects.v20.common\" {start['bare_s'] * 1e3:.0f} ms; ratio "
          f"{start['companion_s'] / start['bare_s']:.2f} (target <= 2)")
    print(f"  cold gain cache (python-control imported, gains designed): "
          f"{start['cold_s'] * 1e3:.0f} ms")
    return 0
