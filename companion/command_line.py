"""``eigenquad companion``: the subcommand's options and its start (checks, then the Node's
loop with SIGTERM as a clean stop)."""

from __future__ import annotations

import math
import signal
import sys

from eigenquad_core.config import UsageError

DEFAULT_CONNECT = {"mavlink": "udpout:127.0.0.1:14560", "px4-sim": "tcp:127.0.0.1:4560"}


def add_parser(subparsers) -> None:
    """Add the ``companion`` subcommand."""
    from eigenquad_core.options import add_flight_options

    p = subparsers.add_parser(
        "companion", help="run the controller against a MAVLink vehicle (plant or PX4 simulator)",
        description="Fly a scenario with the eigenaxis controller over a MAVLink link: "
                    "estimator on HIL_SENSOR/HIL_GPS, one motor command per control tick.")
    p.add_argument("--connect", metavar="URL",
                   help="link: udpout:H:P, udpin:H:P, tcp:H:P, tcpin:H:P or a serial device "
                        "(default udpout:127.0.0.1:14560; px4-sim: tcp:127.0.0.1:4560)")
    p.add_argument("--protocol", choices=("mavlink", "px4-sim"), default="mavlink",
                   help="mavlink (companion of the eigenquad plant) or px4-sim (flight-stack "
                        "side of PX4's simulator protocol)")
    p.add_argument("--estimator", choices=("onboard", "truth", "autopilot"), default=None,
                   help="onboard (HIL_SENSOR + HIL_GPS), truth (HIL_STATE_QUATERNION's attitude, "
                        "position, velocity; the HIL_SENSOR gyro's rates) or autopilot (its "
                        "ATTITUDE_QUATERNION, LOCAL_POSITION_NED or ODOMETRY, HIGHRES_IMU); "
                        "default autopilot on PX4 and ArduPilot, onboard on a generic vehicle")
    add_flight_options(p, scenario_default="mission")
    p.add_argument("--control-rate", type=float, default=250.0, metavar="HZ",
                   help="control ticks per second (default 250, up to the IMU rate)")
    p.add_argument("--output", choices=("motors", "rates", "attitude"), default=None,
                   help="motors (HIL_ACTUATOR_CONTROLS; on PX4 <= 1.13 SET_ACTUATOR_CONTROL_TARGET "
                        "group 0, normalized moments and thrust) or rates (SET_ATTITUDE_TARGET "
                        "body rates and thrust in PX4 OFFBOARD / ArduPilot GUIDED) or attitude "
                        "(SET_ATTITUDE_TARGET with the slew reference's attitude); default "
                        "attitude on PX4 and ArduPilot, motors on a generic vehicle")
    p.add_argument("--arm", action="store_true",
                   help="allow the companion to arm a vehicle that is not a SITL plant (without "
                        "it, a real vehicle must be armed by its pilot)")
    p.add_argument("--engage", action="store_true",
                   help="let the companion switch a vehicle that is not a SITL into GUIDED / "
                        "OFFBOARD itself (without it the pilot selects the mode)")
    p.add_argument("--real-vehicle-rules", action="store_true",
                   help="apply the real-vehicle rules to a SITL too: no mode change without "
                        "--engage, no arming without --arm (the pilot does both)")
    p.add_argument("--hold", choices=("brake", "loiter"), default="brake",
                   help="ArduPilot: the mode a flight is handed back to (default BRAKE; LOITER "
                        "only when RC_CHANNELS shows the throttle centred, else BRAKE); PX4 "
                        "always AUTO.LOITER; LAND where the hold mode is refused")
    p.add_argument("--log", metavar="FILE.tlog",
                   help="write every message received and sent, the vehicle's true state "
                        "(asked for at 50 Hz) and the companion's estimate and set-points")
    p.add_argument("--gcs", metavar="URL",
                   help="ground-station link: vehicle messages forwarded there, its messages "
                        "forwarded to the vehicle (the companion's own handled here)")
    p.add_argument("--baud", type=int, default=921600,
                   help="serial baud rate (default 921600); a link too slow for the command "
                        "stream lowers the control rate, and says so")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing on the vehicle link: FILE holds the 32-byte key as 64 "
                        "hex digits, or a passphrase (SHA-256, as MAVProxy's signing setup); sign "
                        "what is sent, refuse (and count) what is unsigned or wrongly signed")
    p.set_defaults(func=run_companion)


def _fit_serial_link(args, imu_rate: float, n_motors: int) -> None:
    """On a serial link, lower ``args.control_rate`` to what the baud rate carries; say so."""
    from companion.link_budget import BITS_PER_BYTE, COMMAND_SHARE, command_bytes, command_rate
    from eigenquad_core.transport import parse_url, serial_device

    if parse_url(args.connect)[0] != "serial":
        return
    baud = serial_device(args.connect)[1] or args.baud
    # motors: HIL_ACTUATOR_CONTROLS or, on PX4, SET_ACTUATOR_CONTROL_TARGET (known only after
    # the handshake): budget for the longer one
    message = ("set_attitude_target" if args.output in ("rates", "attitude")
               else "hil_actuator_controls")
    nbytes = command_bytes(message, n_motors, args.signing_key is not None)
    rate = command_rate(baud, args.control_rate, imu_rate, nbytes)
    if rate < args.control_rate:
        print(f"companion: {baud} baud carries {baud // BITS_PER_BYTE} bytes/s; "
              f"{message.upper()} is {nbytes} bytes, so {args.control_rate:g} Hz needs "
              f"{nbytes * args.control_rate * BITS_PER_BYTE / 1000:.1f} kbit/s of the "
              f"{COMMAND_SHARE * baud / 1000:.1f} the commands may use: control rate lowered to "
              f"{rate:.4g} Hz", file=sys.stderr, flush=True)
        args.control_rate = rate


def run_companion(args) -> int:
    """Run the companion node from parsed arguments; its exit status."""
    from companion.controller import ControllerConfig
    from companion.node import Node
    from eigenquad_core.scenario import load_scenario
    from eigenquad_core.signing import load_key
    from mixer.airframe import load_airframe

    args.signing_key = load_key(args.signing_key) if args.signing_key else None
    if args.baud <= 0:
        raise UsageError(f"--baud {args.baud}: must be a positive number of bits per second")
    scenario = load_scenario(args.scenario)
    airframe = load_airframe(args.airframe)
    args.connect = args.connect or DEFAULT_CONNECT[args.protocol]
    rate, imu_rate = args.control_rate, airframe.imu.rate
    if not (math.isfinite(rate) and 0.0 < rate <= imu_rate * (1 + 1e-9)):
        raise UsageError(f"--control-rate must be in (0, {imu_rate:g}] Hz (the IMU rate), "
                        f"got {rate:g}")
    period_us, imu_us = 1e6 / rate, round(1e6 / imu_rate)
    if abs(period_us - round(period_us)) > 1e-6 or round(period_us) % imu_us:
        raise UsageError(f"--control-rate {rate:g} Hz: the period must be a whole number of IMU "
                        f"periods ({imu_us} µs)")
    _fit_serial_link(args, imu_rate, len(airframe.rotors))
    if len(airframe.rotors) > 16:
        raise UsageError(f"HIL_ACTUATOR_CONTROLS cannot carry {len(airframe.rotors)} motors")
    if args.protocol == "px4-sim" and (args.output in ("rates", "attitude")
                                       or args.estimator == "autopilot"):
        raise UsageError("--protocol px4-sim: the companion is the flight stack there (motors, "
                         "onboard or truth estimator)")
    try:
        node = Node(args, scenario, airframe, ControllerConfig(kind=args.controller))
    except (ValueError, OSError) as exc:
        raise UsageError(f"{exc}") from None

    def stop(signum, _frame):
        node.stop_signal = signum

    old = signal.signal(signal.SIGTERM, stop)
    try:
        return node.run()
    finally:
        signal.signal(signal.SIGTERM, old)
