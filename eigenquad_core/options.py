"""Command-line options shared by the flying programs (``sim``, ``fly``, ``companion``).

Layer 0 (shared ground): the processes define their own subcommands with these, without
importing the command line (:mod:`eigenquad.cli`), which imports both processes.
"""

from __future__ import annotations

import argparse


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0.

    Parameters
    ----------
    text : str
        The option's value as typed.

    Returns
    -------
    float
        The number.
    """
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0.0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a positive finite number: {text!r}")
    return value


def add_flight_options(p, scenario_default: str = "mission") -> None:
    """--scenario, --airframe, --controller, --seed: shared by the flying subcommands.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    scenario_default : str
        The scenario flown without ``--scenario``.
    """
    p.add_argument("--scenario", default=scenario_default, metavar="NAME|PATH",
                   help=f"scenario to fly (default {scenario_default})")
    p.add_argument("--airframe", default="default", metavar="NAME|PATH",
                   help="airframe description (default: default)")
    p.add_argument("--controller", default="eigenaxis", choices=("eigenaxis", "euler"),
                   help="attitude controller (default eigenaxis)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
