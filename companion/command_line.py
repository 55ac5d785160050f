"""``eigenquad companion``: the subcommand's options and its start (checks, then the Node's
loop with SIGTERM as a clean stop)."""

from __future__ import annotations

import math
import signal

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
    p.add_argument("--estimator", choices=("onboard", "truth"), default="onboard",
                   help="onboard (HIL_SENSOR + HIL_GPS) or truth (HIL_STATE_QUATERNION's attitude, "
                        "position, velocity; the HIL_SENSOR gyro's rates)")
    add_flight_options(p, scenario_default="mission")
    p.add_argument("--control-rate", type=float, default=250.0, metavar="HZ",
                   help="control ticks per second (default 250, up to the IMU rate)")
    p.add_argument("--actuator-message", default="hil_actuator_controls",
                   choices=("hil_actuator_controls", "set_actuator_control_target"),
                   help="motor command message (default hil_actuator_controls)")
    p.add_argument("--log", metavar="FILE.tlog",
                   help="write every message received and sent, the vehicle's true state "
                        "(asked for at 50 Hz) and the companion's estimate and set-points")
    p.add_argument("--gcs", metavar="URL",
                   help="ground-station link: vehicle messages forwarded there, its messages "
                        "forwarded to the vehicle (the companion's own handled here)")
    p.add_argument("--baud", type=int, default=57600, help="serial baud rate (default 57600)")
    p.set_defaults(func=run_companion)


def run_companion(args) -> int:
    """Run the companion node from parsed arguments; its exit status."""
    from companion.controller import ControllerConfig
    from companion.node import Node
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe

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
    if len(airframe.rotors) > (8 if args.actuator_message == "set_actuator_control_target"
                               else 16):
        raise UsageError(f"{args.actuator_message} cannot carry {len(airframe.rotors)} motors")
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
