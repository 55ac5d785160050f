"""The ``eigenquad`` command: one entry point, a subcommand per job.

Every subcommand registers itself through a ``add_parser(subparsers)`` function that sets
``func``; errors a user can fix (bad files, bad values) end as one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import sys

from eigenquad_core.config import ConfigError, UsageError
from eigenquad_core.options import add_flight_options, positive_float  # noqa: F401 (re-exported)

EXIT_USAGE = 2

class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (what is wrong, where to look), exit 2.

    Its subcommands' parsers are of the same class (argparse makes them with ``type(self)``).
    """

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _sim_parser(sub) -> None:
    p = sub.add_parser("sim", help="fly a scenario in-process (plant, controller and mixer)",
                       description="Fly a scenario with plant, estimator, controller and mixer in "
                                   "one process at full speed, and print a result table.")
    add_flight_options(p)
    p.add_argument("--log", metavar="FILE.tlog", help="write a MAVLink telemetry log")
    p.add_argument("--composition", default="tilt_yaw", choices=("tilt_yaw", "yaw_tilt"),
                   help="product of (24): Q_t*Q_y (NED commands, default) or Q_y*Q_t (heading)")
    p.add_argument("--thrust-law", default="norm", choices=("norm", "vertical"),
                   help="collective thrust: (25) m|v| (default) or (26) vertical over cos(beta)")
    p.add_argument("--rate", type=positive_float, default=1000.0, metavar="HZ",
                   help="physics (RK4) rate, Hz (default 1000)")
    p.add_argument("--control-rate", type=positive_float, metavar="HZ",
                   help="controller rate, Hz, dividing the physics rate (default: every step)")
    p.add_argument("--no-noise", action="store_true", help="noise-free sensors")
    p.set_defaults(func=_run_sim)


def _run_sim(args) -> int:
    from companion.controller import ControllerConfig
    from eigenquad.metrics import evaluate, format_table
    from eigenquad.sim import NoFix, fly
    from eigenquad_core.scenario import load_scenario
    from mixer.airframe import load_airframe

    scenario = load_scenario(args.scenario)
    airframe = load_airframe(args.airframe)
    config = ControllerConfig(kind=args.controller, composition=args.composition,
                              thrust_law=args.thrust_law)
    control_rate = args.control_rate or args.rate
    every = round(args.rate / control_rate)
    if every < 1 or abs(every * control_rate - args.rate) > 1e-6 * args.rate:
        raise UsageError(f"--control-rate {control_rate:g} must divide --rate {args.rate:g}")
    try:
        flight = fly(scenario, airframe, seed=args.seed, log=args.log, noise=not args.no_noise,
                     config=config, rate=args.rate, control_every=every)
    except NoFix as exc:
        print(f"eigenquad sim: {exc}: not taking off", file=sys.stderr)
        return 1
    if flight.fix_wait:
        print(f"eigenquad sim: waited {flight.fix_wait:.2f} s on the ground for a 3D position "
              "fix; scenario time starts with the flight", file=sys.stderr)
    print(format_table([evaluate(flight)]))
    return 1 if flight.crashed else 0


def _replay_parser(sub) -> None:
    p = sub.add_parser("replay", help="inspect, plot, export or re-broadcast a flight log",
                       description="Read a MAVLink tlog, PX4 ULog or ArduPilot DataFlash log into "
                                   "one time series and inspect, plot, export or stream it.")
    p.add_argument("log", metavar="LOG", help=".tlog, .ulg or .bin file (recognized by content)")
    p.add_argument("--mode", default="inspect",
                   choices=("inspect", "controller", "plant", "stream"),
                   help="inspect (default): what is in the log; controller: what the eigenaxis "
                        "controller would have commanded beside the autopilot; plant: how far "
                        "the plant driven by the recorded motors drifts from the record; "
                        "stream: re-broadcast it")
    p.add_argument("--airframe", default="default", metavar="NAME|PATH",
                   help="controller, plant: the airframe file (default: default; "
                        "px4-fmuv6c-example for the shared PX4 log)")
    p.add_argument("--window", type=positive_float, default=1.0, metavar="S",
                   help="plant: length of each restarted window, s (default 1)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw attitude, rates, position, motors")
    p.add_argument("--export", metavar="FILE.npz|FILE.csv", help="write the unified time series")
    p.add_argument("--from", dest="start", type=float, metavar="S",
                   help="window start, s on the log's time axis (export, plot, stream)")
    p.add_argument("--to", dest="end", type=float, metavar="S", help="window end, s")
    p.add_argument("--connect", metavar="URL", help="stream: udpout:/udpin:/tcp:/tcpin:HOST:PORT")
    p.add_argument("--speed", type=positive_float, default=1.0, metavar="X",
                   help="stream: X times real time (default 1)")
    p.set_defaults(func=_run_replay)


def _run_replay(args) -> int:
    from eigenquad.replay import run  # lazy: other subcommands do not pay for numpy framing

    return run(args)


# eigenquad.bench_<name>
BENCHES = ("control", "recovery", "fixes", "sitl", "campaign", "replay", "events",
           "emulation", "output", "kernel", "estimator", "attitude", "parts")


def _bench_parser(sub) -> None:
    p = sub.add_parser("bench", help=f"benchmarks ({', '.join(BENCHES)})",
                       description="Run a benchmark and print its figures.")
    p.add_argument("which", choices=BENCHES,
                   help="which benchmark")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark")
    p.set_defaults(func=_run_bench)


def _run_bench(args) -> int:
    import importlib

    module = importlib.import_module(f"eigenquad.bench_{args.which}")
    return module.main(args.rest)


def _campaign_parser(sub) -> None:
    p = sub.add_parser("campaign", help="Monte Carlo campaign on Dask (a LocalCluster or a "
                                        "scheduler)",
                       description="Fly a campaign of sampled flights on Dask distributed into a "
                                   "Parquet dataset DIR/flights/ (resumes where it stopped), "
                                   "then report pass rate, worst cases and plots.")
    p.add_argument("spec", metavar="SPEC", help="campaign spec: shipped NAME (tumble, smoke) "
                                                "or PATH.toml")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="LocalCluster worker processes, 1 thread each (default 2)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="use this running Dask cluster instead")
    p.add_argument("--out", metavar="DIR", help="campaign directory (default campaign-NAME)")
    p.add_argument("--flights", type=int, metavar="N", help="number of flights (the spec's)")
    p.add_argument("--airframe", metavar="NAME|PATH", help="base airframe (the spec's)")
    p.add_argument("--seed", type=int, metavar="BASE", help="base seed (the spec's)")
    p.add_argument("--controller", metavar="eigenaxis,euler",
                   help="controllers, comma-separated: each flight flown with each")
    p.add_argument("--fresh", action="store_true", help="discard DIR's results and start over")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=_run_campaign)


def _run_campaign(args) -> int:
    from eigenquad.campaign_run import command

    return command(args)


_PARSERS = [_sim_parser, _replay_parser, _bench_parser, _campaign_parser]
_BUILTIN = ("sim", "replay", "bench", "campaign")  # defined here: import no networked module


def register(parser_function) -> None:
    """Add a subcommand (used by the networked jobs' modules)."""
    _PARSERS.append(parser_function)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    parser = OneLineParser(
        prog="eigenquad",
        description="Eigenaxis quadrotor control: SITL plant, companion controller, tools.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in _PARSERS:
        add(sub)
    return parser


NETWORKED = {"fly": "eigenquad.fly", "plant": "sitl_plant.server", "companion": "companion.node"}


def _load_networked(argv: list[str]) -> None:
    """Import the modules that register the networked subcommands, where they exist: only the
    one named on the command line when there is one (a companion process imports neither the
    plant nor the ``fly`` launcher, and starts faster)."""
    import importlib

    named = next((a for a in argv if not a.startswith("-")), None)
    names = [NETWORKED[named]] if named in NETWORKED else list(NETWORKED.values())
    for name in names:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        if hasattr(module, "add_parser") and module.add_parser not in _PARSERS:
            _PARSERS.append(module.add_parser)


def main(argv: list[str] | None = None) -> int:
    """Run ``eigenquad``; the exit status (2 for a one-line user error)."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in _BUILTIN:  # a built-in job needs none of the networked ones
        _load_networked(argv)
    args = build_parser().parse_args(argv)
    try:
        return args.func(args) or 0
    except (ConfigError, UsageError) as exc:
        print(f"eigenquad {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"eigenquad {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
