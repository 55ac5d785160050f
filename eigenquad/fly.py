"""``eigenquad fly``: the plant and the companion as two processes talking MAVLink over UDP.

The plant (``eigenquad plant``) binds ``udpin:127.0.0.1:P`` on a free port P (chosen by binding
port 0, so two runs at once do not collide); the companion (``eigenquad companion``) connects
``udpout:127.0.0.1:P``.  When the companion exits (it disarms at the scenario's end or once
landed), the plant is stopped with SIGTERM and writes its result file (.npz: time, position,
velocity, attitude, rates, commands, and crashed / landed_disarmed / bad_packets ...), from which
the result table, the real-time factor and the optional plot are made.

Exit status 0 only if the companion exited 0, the vehicle did not crash and, for a scenario ending
in a landing, it landed and was disarmed.  On any failure both children are killed (no orphans)
and the log written so far is kept.
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from eigenquad_core import quaternion as quat
from eigenquad_core.config import UsageError

ROOT = Path(__file__).resolve().parent.parent
PLANT_STOP_TIMEOUT = 10.0  # s for the plant to write its result after SIGTERM



def add_parser(subparsers) -> None:
    """Add the ``fly`` subcommand."""
    from eigenquad_core.options import add_flight_options

    p = subparsers.add_parser(
        "fly", help="fly a scenario with plant and companion as two MAVLink processes",
        description="Start a SITL plant and a companion as two processes over UDP loopback, fly "
                    "the scenario, stop both, print a result table and the real-time factor.")
    add_flight_options(p, scenario_default="mission")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="physics advances only on each tick's motor command (default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_false",
                      help="physics on the wall clock")
    p.add_argument("--control-rate", type=float, default=250.0, metavar="HZ",
                   help="control ticks per second (default 250)")
    p.add_argument("--log", metavar="FILE.tlog",
                   help="the companion's telemetry log: every message both ways, the plant's "
                        "true state (50 Hz), the companion's estimate and set-points")
    p.add_argument("--result", metavar="FILE.npz",
                   help="keep the plant's record of the flight (true state at 100 Hz, motor "
                        "commands, counters; numpy npz)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="plot attitude, position and motor commands against time")
    p.add_argument("--gcs", metavar="URL",
                   help="forward the vehicle's telemetry to a ground station "
                        "(e.g. udpout:127.0.0.1:14550)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing between plant and companion (FILE: 64 hex digits or a "
                        "passphrase, as MAVProxy's signing setup)")
    p.add_argument("--cpu", default="auto", metavar="auto|none|N",
                   help="CPU both processes run on (default auto: one CPU in lockstep, where "
                        "they take turns and a wake-up on another CPU costs more than it "
                        "overlaps; none in real time)")
    p.add_argument("--timeout", type=float, metavar="S",
                   help="wall-clock limit of the flight (default 60 s + 3x the scenario)")
    p.set_defaults(func=run_fly)


def free_udp_port() -> int:
    """A UDP port on loopback that nobody holds now (the kernel picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "")
                                                       .split(os.pathsep) if p])
    env.setdefault("MAVLINK20", "1")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _die_with_parent() -> None:
    """In the child: get SIGTERM if fly itself dies (Linux), so no child outlives it."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def choose_cpu(option: str, lockstep: bool) -> int | None:
    """The CPU for both children, or None (no pinning)."""
    if option == "none" or not hasattr(os, "sched_getaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    if option == "auto":
        return cpus[os.getpid() % len(cpus)] if lockstep and len(cpus) > 1 else None
    try:
        cpu = int(option)
    except ValueError:
        raise UsageError(f"--cpu must be auto, none or a CPU number, not {option!r}") from None
    if cpu not in cpus:
        raise UsageError(f"--cpu {cpu}: not one of this process's CPUs {cpus}")
    return cpu


class Child:
    """A child process whose stderr is passed through line by line (and kept for parsing)."""

    def __init__(self, name: str, argv: list[str], cpu: int | None = None):
        self.name, self.argv, self.cpu = name, argv, cpu
        self.lines: list[str] = []
        self.proc = subprocess.Popen(argv, env=_child_env(), stdin=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True, bufsize=1,
                                     preexec_fn=_die_with_parent if os.name == "posix" else None)
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def _pump(self) -> None:
        for line in self.proc.stderr:
            if not self.lines and self.cpu is not None:
                # Its first line comes after the imports (which did run on every CPU).
                try:
                    os.sched_setaffinity(self.proc.pid, {self.cpu})
                except OSError:
                    pass
            self.lines.append(line.rstrip("\n"))
            sys.stderr.write(line)
            sys.stderr.flush()

    def stop(self, timeout: float) -> int | None:
        """SIGTERM, wait, then SIGKILL."""
        if self.proc.poll() is None:
            try:
                self.proc.terminate()
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self.thread.join(2.0)
        return self.proc.returncode


def run_fly(args) -> int:
    """Fly plant and companion as two processes from parsed arguments; the exit status."""
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe

    scenario = load_scenario(args.scenario)
    airframe = load_airframe(args.airframe)
    if not (math.isfinite(args.control_rate) and args.control_rate > 0):
        raise UsageError(f"--control-rate must be positive, got {args.control_rate:g}")
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError as exc:
            raise UsageError(f"--plot needs matplotlib ({exc})") from None
    cpu = choose_cpu(args.cpu, args.lockstep)
    timeout = args.timeout if args.timeout else 60.0 + 3.0 * scenario.duration
    port = free_udp_port()
    tmp = tempfile.TemporaryDirectory(prefix="eigenquad-fly-")
    result_path = (os.path.abspath(args.result) if args.result
                   else os.path.join(tmp.name, "result.npz"))
    py = [sys.executable, "-m", "eigenquad.cli"]
    common = ["--scenario", args.scenario, "--airframe", args.airframe, "--seed", str(args.seed),
              "--control-rate", f"{args.control_rate:g}"]
    plant_argv = py + ["plant", "--connect", f"udpin:127.0.0.1:{port}", *common,
                       "--lockstep" if args.lockstep else "--realtime", "--result", result_path]
    companion_argv = py + ["companion", "--connect", f"udpout:127.0.0.1:{port}", *common,
                           "--controller", args.controller]
    if args.log:
        companion_argv += ["--log", args.log]
    if args.gcs:
        companion_argv += ["--gcs", args.gcs]
    if args.signing_key:
        from eigenquad_core.signing import load_key

        load_key(args.signing_key)  # a bad file is one line here, not one from each child
        key = ["--signing-key", os.path.abspath(args.signing_key)]
        plant_argv += key
        companion_argv += key

    plant = companion = None
    stopping = []

    def on_term(signum, _frame):
        stopping.append(signum)
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term)
    wall0 = time.monotonic()
    try:
        plant = Child("plant", plant_argv, cpu)
        companion = Child("companion", companion_argv, cpu)
        if cpu is not None:  # (after the spawns: children inherit the affinity)
            others = os.sched_getaffinity(0) - {cpu}
            if others:
                os.sched_setaffinity(0, others)  # fly itself keeps out of the children's way
        rc = None
        preloaded = False
        while rc is None:
            if not preloaded and companion.lines and plant.lines:
                # Both started (their imports done): import what the result table needs while
                # they fly (in lockstep on one CPU, this one has another to itself), in a thread:
                # this loop must stop the plant the moment the companion is done.
                threading.Thread(target=_preload, daemon=True).start()
                preloaded = True
            try:
                rc = companion.proc.wait(0.02)
            except subprocess.TimeoutExpired:
                pass
            if plant.proc.poll() is not None and rc is None:
                # The plant died first: give the companion no more than its link-loss report.
                print(f"eigenquad fly: the plant exited early (status {plant.proc.returncode})",
                      file=sys.stderr)
                companion.stop(3.0)
                return 1
            if time.monotonic() - wall0 > timeout:
                print(f"eigenquad fly: no end of flight after {timeout:g} s wall: stopping",
                      file=sys.stderr)
                return 1
        wall = time.monotonic() - wall0
        plant_rc = plant.stop(PLANT_STOP_TIMEOUT)
        companion.thread.join(2.0)
        if not os.path.exists(result_path):
            print(f"eigenquad fly: the plant wrote no result file (status {plant_rc})",
                  file=sys.stderr)
            return 1
        return _report(args, scenario, airframe, result_path, rc, wall, companion.lines)
    except KeyboardInterrupt:
        print("eigenquad fly: interrupted: stopping both processes", file=sys.stderr)
        return 128 + stopping[0] if stopping else 130
    finally:
        signal.signal(signal.SIGTERM, old_term)
        for child in (companion, plant):
            if child is not None:
                child.stop(3.0)
        tmp.cleanup()


def _preload() -> None:
    try:
        import eigenquad.metrics  # noqa: F401
        import eigenquad.sim  # noqa: F401
    except ImportError:
        pass


def _scalar(res, key, default=None):
    if key not in res:
        return default
    v = np.asarray(res[key])
    return v.item() if v.size == 1 else v


def _report(args, scenario, airframe, result_path, companion_rc, wall, companion_lines) -> int:
    from eigenquad.sim import Flight

    with np.load(result_path, allow_pickle=False) as res:
        data = {k: np.asarray(res[k], dtype=float) for k in
                ("time", "position", "velocity", "attitude", "rates", "commands") if k in res}
        scalars = {k: _scalar(res, k) for k in res.files if np.asarray(res[k]).size == 1}
    if "time" not in data or len(data["time"]) == 0:
        print("eigenquad fly: the plant's result holds no samples", file=sys.stderr)
        return 1
    crashed = bool(scalars.get("crashed", False))
    landed = bool(scalars.get("landed_disarmed", False))
    flown, flight_rtf = _companion_summary(companion_lines)
    if flown is not None:
        # The flight is what the companion flew: not the plant's wait (and, stopped only after
        # the companion exits, its real-time failsafe) until SIGTERM.
        keep = data["time"] <= data["time"][0] + flown + 0.005
        if keep.any():
            data = {k: v[keep] for k, v in data.items()}
    flight = Flight(scenario, airframe, args.controller, data=data, crashed=crashed,
                    landed=landed, steps=len(data["time"]) - 1)
    try:
        from eigenquad.metrics import evaluate, format_table

        print(format_table([evaluate(flight)]))
    except ImportError:
        p = data["position"][-1]
        print(f"scenario {scenario.name}: final position {p[0]:.3f} {p[1]:.3f} {p[2]:.3f} m, "
              f"crashed {crashed}")
    sim = float(data["time"][-1] - data["time"][0])
    mode = "lockstep" if args.lockstep else "real time"
    extra = (f"; flight loop alone (first sensor to disarm) {flight_rtf}x" if flight_rtf
             else "")
    print(f"{mode}: {sim:.2f} s simulated in {wall:.2f} s wall (process start to exit): "
          f"real-time factor {sim / wall:.2f}{extra}")
    lands = scenario.setpoints[-1].land
    print(f"companion exit {companion_rc}, crashed {crashed}, landed and disarmed {landed}"
          + ("" if lands else " (no landing in this scenario)")
          + "".join(f", {k} {v}" for k, v in sorted(scalars.items())
                    if k not in ("crashed", "landed_disarmed")))
    if args.plot:
        plot(data, args.plot, f"{scenario.name} ({args.controller}, {mode})")
    ok = companion_rc == 0 and not crashed and (landed or not lands)
    return 0 if ok else 1


def _companion_summary(lines) -> tuple[float | None, str | None]:
    """Simulated seconds flown and the loop's real-time factor from the companion's summary."""
    for line in reversed(lines):
        m = re.search(r"summary:.*; sim ([0-9.]+) s in [0-9.]+ s wall \(([0-9.]+)x real time",
                      line)
        if m:
            return float(m.group(1)), m.group(2)
    return None, None


def plot(data: dict, path: str, title: str) -> None:
    """Attitude (ZYX Euler, deg), position (m) and motor commands against time, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = data["time"]
    roll, pitch, yaw = np.degrees(quat.as_euler_array(data["attitude"])).T
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 8))
    for series, label in ((roll, "roll"), (pitch, "pitch"), (yaw, "yaw")):
        axes[0].plot(t, series, label=label)
    axes[0].set_ylabel("attitude, deg")
    pos = data["position"]
    for k, label in enumerate(("north", "east", "down")):
        axes[1].plot(t, pos[:, k], label=label)
    axes[1].set_ylabel("position NED, m")
    commands = data.get("commands")
    if commands is not None and commands.ndim == 2:
        for k in range(commands.shape[1]):
            axes[2].plot(t, commands[:, k], label=f"motor {k + 1}")
    axes[2].set_ylabel("motor command")
    axes[2].set_xlabel("time, s")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
