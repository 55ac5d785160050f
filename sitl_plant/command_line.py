"""``eigenquad plant``: the subcommand's options, its checks, and the run with SIGTERM/SIGINT as a
clean stop (the result file and the summary written in any case)."""

from __future__ import annotations

import math
import os
import signal
import sys
from typing import TYPE_CHECKING

import numpy as np

from eigenquad_core.config import UsageError
from eigenquad_core.environment import DEFAULT_HOME
from eigenquad_core.signing import load_key
from eigenquad_core.transport import open_link
from sitl_plant.clock import DEFAULT_CONTROL_RATE

if TYPE_CHECKING:
    from sitl_plant.server import PlantServer

DEFAULT_CONNECT = {"mavlink": "udpin:127.0.0.1:14560", "px4-sim": "tcpin:0.0.0.0:4560"}


def write_result(path: str, data: dict) -> None:
    """numpy savez to ``path`` atomically (a temporary file in the same folder, then rename)."""
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **data)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def add_parser(sub) -> None:
    """Add the ``plant`` subcommand."""
    p = sub.add_parser(
        "plant", help="run the SITL plant as a MAVLink vehicle (or PX4 simulator)",
        description="A simulated quadrotor (physics and IMU at 1 kHz) on a MAVLink 2 link: streams "
                    "HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION and telemetry, takes motor commands "
                    "as HIL_ACTUATOR_CONTROLS or SET_ACTUATOR_CONTROL_TARGET. Runs until SIGTERM/"
                    "SIGINT or --duration, then prints a summary on stderr.")
    p.add_argument("--connect", metavar="URL",
                   help="pymavlink connection string (default udpin:127.0.0.1:14560; px4-sim: "
                        "tcpin:0.0.0.0:4560)")
    p.add_argument("--protocol", choices=("mavlink", "px4-sim"), default="mavlink",
                   help="a MAVLink vehicle (default) or the simulator side of PX4's protocol")
    p.add_argument("--airframe", default="default", metavar="NAME|PATH",
                   help="airframe description (default: default)")
    p.add_argument("--scenario", default="mission", metavar="NAME|PATH",
                   help="the scenario's initial state places the vehicle (default: mission)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_const", const=True,
                      help="simulated time advances only with motor commands (default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_const", const=False,
                      help="physics follows the wall clock")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--control-rate", type=float, metavar="HZ",
                   help=f"lockstep control ticks per second (default {DEFAULT_CONTROL_RATE:g}; "
                        "px4-sim: the IMU rate)")
    p.add_argument("--actuator-timeout", type=float, default=0.5, metavar="S",
                   help="failsafe after this long without a motor command (default 0.5 s)")
    p.add_argument("--baud", type=int, default=921600,
                   help="serial baud rate (default 921600)")
    p.add_argument("--home", metavar="LAT,LON,ALT",
                   help="home position, deg, deg, m MSL; the magnetometer measures the world "
                        "magnetic model's field there (default: the scenario's home, else "
                        "{:g},{:g},{:g})".format(*DEFAULT_HOME))
    p.add_argument("--result", metavar="FILE.npz", help="write the true state (100 Hz) at exit")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: FILE holds the 32-byte key as 64 hex digits, or a "
                        "passphrase (SHA-256, as MAVProxy's signing setup); sign what is sent, "
                        "refuse (and count) what is unsigned or wrongly signed")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="stop after S s of simulated time (default: run until signalled)")
    p.add_argument("--noise", type=float, default=1.0, metavar="SCALE",
                   help="sensor noise scale, SIM_NOISE (default 1; 0 for noise-free sensors)")
    p.add_argument("--mag-rate", type=float, metavar="HZ",
                   help="magnetometer samples per second, SIM_MAG_RATE (default: in every "
                        "HIL_SENSOR); the others leave its fields_updated bits clear")
    p.add_argument("--state-rates", choices=("frd", "flu"), default="frd",
                   help="test aid: body axes of HIL_STATE_QUATERNION's rates (default frd; flu "
                        "emulates a simulator with another body convention)")
    p.add_argument("--emulate", choices=("none", "px4", "ardupilot"), default="none",
                   help="stand in for a PX4 or ArduPilot autopilot: its HEARTBEAT, "
                        "AUTOPILOT_VERSION, modes and parameters; SET_ATTITUDE_TARGET in "
                        "OFFBOARD / GUIDED flown by its own rate loop and mixer, with its "
                        "failsafes (default none: the generic plant)")
    p.set_defaults(func=run_plant)


def _positive(value, option: str) -> float:
    if value is None or not math.isfinite(value) or value <= 0:
        raise UsageError(f"{option} {value}: must be a positive number")
    return value


def _parse_home(text: str | None, default):
    if text is None:
        return default
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"--home {text}: expected LAT,LON,ALT (degrees, degrees, metres)") \
            from None
    if not (all(map(math.isfinite, (lat, lon, alt))) and -90 < lat < 90 and -180 <= lon <= 180):
        raise UsageError(f"--home {text}: out of range")
    return lat, lon, alt


def _link_report(text: str) -> None:
    """Link events (a serial device waited for, lost, back) on stderr."""
    print(f"eigenquad plant: {text}", file=sys.stderr, flush=True)


def run_plant(args) -> int:
    """Run the plant from parsed arguments; its exit status."""
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe
    from sitl_plant.plant import Plant
    from sitl_plant.server import PlantServer

    if args.emulate != "none" and args.protocol != "mavlink":
        raise UsageError(f"--emulate {args.emulate}: needs --protocol mavlink (an autopilot's "
                         f"link), not {args.protocol}")
    lockstep = True if args.lockstep is None else args.lockstep
    timeout = _positive(args.actuator_timeout, "--actuator-timeout")
    if args.control_rate is not None:
        _positive(args.control_rate, "--control-rate")
    if args.duration is not None:
        _positive(args.duration, "--duration")
    if not 1 <= args.sysid <= 255:
        raise UsageError(f"--sysid {args.sysid}: must be 1..255")
    if not (math.isfinite(args.noise) and 0 <= args.noise <= 100):
        raise UsageError(f"--noise {args.noise}: must be 0..100")
    if args.result:
        folder = os.path.dirname(os.path.abspath(args.result))
        if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
            raise UsageError(f"--result {args.result}: folder {folder} is not writable")
    key = load_key(args.signing_key) if args.signing_key else None
    airframe = load_airframe(args.airframe)
    scenario = load_scenario(args.scenario)
    home = _parse_home(args.home, scenario.home)
    if airframe.imu.rate > 1000.0 or len(airframe.rotors) > 8:
        raise UsageError(f"airframe {args.airframe}: at most 8 rotors and a 1 kHz IMU")
    imu_hz = airframe.imu.rate
    if args.mag_rate is not None and not (math.isfinite(args.mag_rate)
                                          and 1.0 <= args.mag_rate <= imu_hz):
        raise UsageError(f"--mag-rate {args.mag_rate:g}: must be 1..{imu_hz:g} Hz (the IMU's)")
    plant = Plant.from_scenario(scenario, airframe, args.seed, home=home, events=False)
    # A ground start waits for its first fix when fixes come late (the companion's scenario clock
    # starts with it, as sim's does): the events start with that fix, else at t = 0.
    waits = scenario.initial.motors == "stopped" and (plant.first_fix_steps
                                                      or plant.position_delay_steps)
    if scenario.events and not waits:
        plant.set_events(scenario.events, args.seed)
    if args.protocol == "px4-sim" and args.control_rate is not None:
        imu_rate = plant.rate / plant.imu_every
        if abs(args.control_rate - imu_rate) > 1e-9:
            raise UsageError(f"--control-rate {args.control_rate:g}: px4-sim answers every "
                             f"HIL_SENSOR ({imu_rate:g} Hz)")
    url = args.connect or DEFAULT_CONNECT[args.protocol]
    if args.baud <= 0:
        raise UsageError(f"--baud {args.baud}: must be a positive number of bits per second")
    transport = open_link(url, baud=args.baud, peers="heartbeat", blocking_send=True,
                          connect_tries=3, report=_link_report)
    server = PlantServer(plant, transport, sysid=args.sysid, protocol=args.protocol,
                         lockstep=lockstep, control_rate=args.control_rate,
                         actuator_timeout=timeout, home=home, duration=args.duration,
                         armed=scenario.initial.motors == "hover", noise_scale=args.noise,
                         mag_rate=args.mag_rate,
                         seed=args.seed, state_rates=args.state_rates, emulate=args.emulate,
                         signing_key=key,
                         events_at_fix=scenario.events if waits and scenario.events else None)
    return serve(server, url, args.result)


def serve(server: PlantServer, url: str, result: str | None) -> int:
    """Run with SIGTERM/SIGINT as a clean stop; write the result and the summary in any case."""
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    server._wake_r = wake_r
    old_wakeup = signal.set_wakeup_fd(wake_w)

    def stop(signum, frame):
        server.stop = True

    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGINT)}
    mode = "lockstep" if server.lockstep else "real time"
    emulating = f", emulating {server.emulate}" if server.emulation is not None else ""
    print(f"eigenquad plant: {server.protocol}{emulating} on {url}, {mode}, control "
          f"{server.control_rate:g} Hz; waiting for a heartbeat", file=server.out, flush=True)
    try:
        server.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        signal.set_wakeup_fd(old_wakeup)
        os.close(wake_r)
        os.close(wake_w)
        try:
            if result:
                write_result(result, server.result())
        finally:
            print(server.summary(), file=server.out, flush=True)
            server.link.close()
    return 0
