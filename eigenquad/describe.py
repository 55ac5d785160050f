"""Scenarios and airframes written back as the TOML files their loaders read.

A campaign's worst flights are replayed with ``eigenquad sim --scenario FILE --airframe FILE``: the
files written here must load back to the very dataclasses that flew (every float written as its
shortest round-trip repr by tomli-w).  A scenario is written from the raw table of the file it was
read from with ``[initial]`` (and ``duration``) replaced, so that the set-points, home and
declination, held in radians inside, are read from the same degrees as before and stay exact.
"""

from __future__ import annotations

import math
from pathlib import Path

import tomli_w

from eigenquad_core.config import read_toml
from eigenquad_core.events import event_table
from eigenquad_core.scenario import Scenario
from mixer.airframe import Airframe, MotorParams

_MOTOR_FIELDS = tuple(MotorParams.__dataclass_fields__)


def scenario_table(scenario: Scenario) -> dict:
    """The TOML table of a scenario whose initial state is concrete.

    Parameters
    ----------
    scenario : Scenario
        Read from a file (``scenario.source``) and then changed only in ``duration`` and
        ``initial`` (position, velocity, attitude, body rates) and event values, as a campaign
        realizes it.
    """
    init = scenario.initial
    if init.attitude is None or init.body_rates is None:
        raise ValueError("only a scenario with a concrete attitude and body rates can be written")
    table = read_toml(Path(scenario.source))
    table["duration"] = scenario.duration
    initial = {k: v for k, v in table.get("initial", {}).items()
               if k not in ("attitude", "quaternion", "body_rates", "velocity", "position")}
    initial.update(position=list(init.position), velocity=list(init.velocity),
                   quaternion=list(init.attitude), body_rates=list(init.body_rates))
    table["initial"] = initial
    if scenario.events:  # as realized (a campaign may have sampled their values)
        table["event"] = [event_table(e) for e in scenario.events]
    return table


def airframe_table(airframe: Airframe) -> dict:
    """The TOML table of an airframe: every rotor with its own motor keys.

    Parameters
    ----------
    airframe : Airframe
        Any airframe (its rotors may differ from one another).
    """
    def motor(m: MotorParams) -> dict:
        return {k: getattr(m, k) for k in _MOTOR_FIELDS}

    return {
        "name": airframe.name, "mass": airframe.mass, "inertia": list(airframe.inertia),
        "gravity": airframe.gravity, "motor": motor(airframe.rotors[0].motor),
        "rotor": [{"position": list(r.position), "spin": "cw" if r.spin > 0 else "ccw",
                   **motor(r.motor)} for r in airframe.rotors],
        "imu": {k: getattr(airframe.imu, k) for k in airframe.imu.__dataclass_fields__},
        "position_sensor": {k: getattr(airframe.position_sensor, k)
                            for k in airframe.position_sensor.__dataclass_fields__},
    } | _drag_table(airframe)


def _drag_table(airframe: Airframe) -> dict:
    """``[drag]`` as the file had it: the keys it gave (the others default from the airframe
    that reads it, as they did in the one that flew)."""
    drag = airframe.drag
    if drag is None:
        return {}
    table = {"linear": list(drag.linear)} if drag.linear is not None else {}
    if drag.rotor is not None:
        table["rotor"] = drag.rotor
    return {"drag": table}


def write_toml(path: Path, table: dict, comment: str = "") -> None:
    """Write a table as a TOML file, with ``comment`` lines on top.

    Parameters
    ----------
    path : Path
        The file to write.
    table : dict
        TOML-able values (floats must be finite).
    comment : str
        Text put before the table, each line as a ``#`` comment.
    """
    for value in _floats(table):
        if not math.isfinite(value):
            raise ValueError(f"{path}: a value is not finite")
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    Path(path).write_text(head + tomli_w.dumps(table))


def _floats(value):
    if isinstance(value, float):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _floats(v)
    elif isinstance(value, list):
        for v in value:
            yield from _floats(v)
