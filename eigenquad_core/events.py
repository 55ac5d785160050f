"""Scenario events: what goes wrong during a flight, read from a scenario's ``[[event]]`` tables.

Each event has a time ``t`` (s of scenario time), for some kinds an end ``t_end`` (s; without
one the event lasts to the end of the flight) and a ``kind``.  Every quantity is SI in the file
as inside (no degrees: rates are rad/s, as the scenario's ``body_rates``), so a campaign writes a
realized event back exactly.  The plant applies events; the companion learns of them only
through what it measures.

======== ============================================================================ =========
kind     keys (unit)                                                                  t_end
======== ============================================================================ =========
motor    ``motor`` (1..n, the airframe's ``[[rotor]]`` order) and one of             optional:
         ``efficiency`` (0..1, scales the rotor's thrust and drag torque) or          restores
         ``stuck`` (0..1, the command the motor holds whatever it is sent)
wind     ``velocity`` [m/s, NED, the air's velocity], and/or ``turbulence``           optional
         (σ_w, m/s: Dryden turbulence, MIL-HDBK-1797 low-altitude form) with
         ``altitude`` (m, sets the length scales and σ_u = σ_v; default 10) and
         ``airspeed`` (m/s, the nominal airspeed of the frozen field; default 5)
impulse  ``force`` [N, NED] and/or ``torque`` [N m, body FRD]                          required
sensor   one of ``gyro_bias`` [rad/s, body], ``accel_bias`` [m/s², body] (steps     optional
         added to the IMU's biases), ``gyro_limit`` (rad/s, the gyro saturates),     (dropout:
         ``fix = "dropout"`` (no position fix delivered), ``fix_delay`` (s, the fix   required)
         delay from now on)
link     networked runs only: ``loss`` (%, 0..100), ``latency`` (s, wall time),      optional
         ``jitter`` (s, wall time, uniform 0..jitter added), ``cut = true``; with
         ``direction`` = "up" (companion to plant), "down" or "both" (default)
======== ============================================================================ =========

:func:`read_events` reads them (errors name the file and the key); :func:`check_events` checks
them against an airframe (motor numbers); :func:`event_table` writes one back as a TOML table.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from eigenquad_core.config import ConfigError, Table

KINDS = ("motor", "wind", "impulse", "sensor", "link")
DIRECTIONS = ("up", "down", "both")
DRYDEN_ALTITUDE = 10.0  # m, default height that sets the Dryden length scales
DRYDEN_AIRSPEED = 5.0  # m/s, default nominal airspeed of the frozen turbulence field

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Event:
    """One scenario event; the fields its kind does not use are None."""

    kind: str  # one of KINDS
    t: float  # s, scenario time it starts
    t_end: float | None = None  # s, when it ends; None: at the end of the flight
    motor: int | None = None  # 1..n, the airframe's [[rotor]] order
    efficiency: float | None = None  # 0..1, factor on that rotor's thrust and drag torque
    stuck: float | None = None  # 0..1, the command the motor holds
    velocity: Vec3 | None = None  # m/s, NED, the air's velocity (wind towards +velocity)
    turbulence: float | None = None  # m/s, Dryden σ_w
    altitude: float | None = None  # m, height of the Dryden length scales
    airspeed: float | None = None  # m/s, nominal airspeed of the frozen field
    force: Vec3 | None = None  # N, NED, at the centre of mass
    torque: Vec3 | None = None  # N m, body FRD
    gyro_bias: Vec3 | None = None  # rad/s, body FRD, added to the gyro's bias
    accel_bias: Vec3 | None = None  # m/s², body FRD, added to the accelerometer's bias
    gyro_limit: float | None = None  # rad/s, each gyro axis saturates there
    fix: str | None = None  # "dropout": no position fix is delivered
    fix_delay: float | None = None  # s, fix delay from t on
    loss: float | None = None  # %, packets lost
    latency: float | None = None  # s wall time added to every packet
    jitter: float | None = None  # s wall time, uniform 0..jitter more
    cut: bool | None = None  # True: nothing gets through
    direction: str | None = None  # "up" (companion to plant), "down" or "both"

    def describe(self) -> str:
        """What it does, short enough for a STATUSTEXT (with the word "event" in front)."""
        if self.kind == "motor":
            what = (f"efficiency {self.efficiency:g}" if self.efficiency is not None
                    else f"stuck at {self.stuck:g}")
            return f"motor {self.motor} {what}"
        parts = []
        for name in _KEYS[self.kind]:
            value = getattr(self, name)
            if value is None or name in ("altitude", "airspeed", "direction"):
                continue
            if isinstance(value, tuple):
                value = "[" + ",".join(f"{c:g}" for c in value) + "]"
            elif isinstance(value, float):
                value = f"{value:g}"
            parts.append(f"{name} {value}" if name != "cut" else "cut")
        head = self.kind if self.kind != "link" else f"link {self.direction or 'both'}"
        return f"{head} " + " ".join(parts)


# Keys each kind takes, besides kind, t and t_end.
_KEYS = {
    "motor": ("motor", "efficiency", "stuck"),
    "wind": ("velocity", "turbulence", "altitude", "airspeed"),
    "impulse": ("force", "torque"),
    "sensor": ("gyro_bias", "accel_bias", "gyro_limit", "fix", "fix_delay"),
    "link": ("loss", "latency", "jitter", "cut", "direction"),
}
_VECTORS = ("velocity", "force", "torque", "gyro_bias", "accel_bias")
_SENSOR_ONE_OF = ("gyro_bias", "accel_bias", "gyro_limit", "fix", "fix_delay")


def read_events(top: Table, duration: float) -> tuple[Event, ...]:
    """The ``[[event]]`` tables of a scenario (none: an empty tuple).

    Parameters
    ----------
    top : Table
        The scenario's top table.
    duration : float
        s, the scenario's duration: events must start within it.

    Raises
    ------
    ConfigError
        Naming the file and the key, for an unknown kind or key, a missing or mistyped key, a
        value out of range, or ``t_end`` not after ``t``.
    """
    if not top.has("event"):
        return ()
    events = []
    for table in top.tables("event"):
        events.append(_event(table, duration))
        table.done()
    return tuple(events)


def _event(table: Table, duration: float) -> Event:
    kind = table.string("kind", choices=KINDS)
    t = table.number("t", minimum=0.0)
    if t > duration:
        raise table.error("t", f"{t:g} s is after the end of the scenario ({duration:g} s)")
    t_end = None
    if table.has("t_end"):
        t_end = table.number("t_end")
        if t_end <= t:
            raise table.error("t_end", f"{t_end:g} s is not after t = {t:g} s")
    for key in table.data:
        if key not in ("kind", "t", "t_end") and key not in _KEYS[kind]:
            raise table.error(key, f"not a key of a {kind} event "
                                   f"(it takes {', '.join(_KEYS[kind])})")
    values = _READERS[kind](table)
    if kind in ("impulse",) and t_end is None:
        raise table.error("t_end", "missing: an impulse lasts from t to t_end")
    if values.get("fix") == "dropout" and t_end is None:
        raise table.error("t_end", "missing: a fix dropout lasts from t to t_end")
    return Event(kind, t, t_end, **values)


def _one_of(table: Table, keys: tuple[str, ...], *, at_most_one: bool) -> list[str]:
    given = [k for k in keys if table.has(k)]
    if not given:
        raise table.error(keys[0], f"missing: give {' or '.join(keys)}")
    if at_most_one and len(given) > 1:
        raise table.error(given[1], f"give only one of {', '.join(keys)} in one event")
    return given


def _fraction(table: Table, key: str, high: float = 1.0) -> float:
    value = table.number(key)
    if not 0.0 <= value <= high:
        raise table.error(key, f"{value:g} is outside 0..{high:g}")
    return value


def _motor(table: Table) -> dict:
    motor = table.integer("motor", minimum=1)
    key = _one_of(table, ("efficiency", "stuck"), at_most_one=True)[0]
    return {"motor": motor, key: _fraction(table, key)}


def _wind(table: Table) -> dict:
    given = _one_of(table, ("velocity", "turbulence"), at_most_one=False)
    out = {}
    if "velocity" in given:
        out["velocity"] = table.vector("velocity", 3)
    if "turbulence" in given:
        out["turbulence"] = table.number("turbulence", positive=True)
        out["altitude"] = table.number("altitude", DRYDEN_ALTITUDE, positive=True)
        if out["altitude"] > 300.0:
            raise table.error("altitude", f"{out['altitude']:g} m is above the low-altitude "
                                          "form's 1000 ft (305 m)")
        out["airspeed"] = table.number("airspeed", DRYDEN_AIRSPEED, positive=True)
    else:
        for key in ("altitude", "airspeed"):
            if table.has(key):
                raise table.error(key, "only with turbulence")
    return out


def _impulse(table: Table) -> dict:
    given = _one_of(table, ("force", "torque"), at_most_one=False)
    return {k: table.vector(k, 3) for k in given}


def _sensor(table: Table) -> dict:
    key = _one_of(table, _SENSOR_ONE_OF, at_most_one=True)[0]
    if key in _VECTORS:
        return {key: table.vector(key, 3)}
    if key == "fix":
        return {"fix": table.string("fix", choices=("dropout",))}
    if key == "gyro_limit":
        return {key: table.number(key, positive=True)}
    return {key: table.number(key, minimum=0.0)}


def _link(table: Table) -> dict:
    given = _one_of(table, ("loss", "latency", "jitter", "cut"), at_most_one=False)
    out = {"direction": table.string("direction", "both", choices=DIRECTIONS)}
    if "loss" in given:
        out["loss"] = _fraction(table, "loss", 100.0)
    for key in ("latency", "jitter"):
        if key in given:
            out[key] = table.number(key, minimum=0.0)
    if "cut" in given:
        cut = table.raw("cut")
        if cut is not True:
            raise table.error("cut", "must be true (leave it out for no cut)")
        out["cut"] = True
    return out


_READERS = {"motor": _motor, "wind": _wind, "impulse": _impulse, "sensor": _sensor,
            "link": _link}


def check_events(events: tuple[Event, ...], rotors: int, source: str, airframe: str) -> None:
    """Check events against an airframe: every motor number names one of its rotors.

    Parameters
    ----------
    events : tuple of Event
        A scenario's events.
    rotors : int
        The airframe's number of rotors.
    source : str
        The scenario's file, for the message.
    airframe : str
        The airframe's name, for the message.

    Raises
    ------
    ConfigError
        ``FILE: event[i].motor: ...`` for a motor number out of range.
    """
    for i, e in enumerate(events):
        if e.motor is not None and not 1 <= e.motor <= rotors:
            raise ConfigError(source, f"event[{i}].motor",
                              f"motor {e.motor} is out of range 1..{rotors} "
                              f"(airframe {airframe} has {rotors} rotors)")


def refuse_link(events: tuple[Event, ...], source: str, where: str) -> None:
    """Refuse link events where there is no link (``sim``, campaigns).

    Parameters
    ----------
    events : tuple of Event
        A scenario's events.
    source : str
        The scenario's file, for the message.
    where : str
        What refuses them (``"eigenquad sim"``), for the message.

    Raises
    ------
    ConfigError
        ``FILE: event[i].kind: ...`` for the first link event.
    """
    for i, e in enumerate(events):
        if e.kind == "link":
            raise ConfigError(source, f"event[{i}].kind",
                              f'"link" events need the networked pair (eigenquad fly, or '
                              f"eigenquad plant with a companion); {where} has no link")


def event_table(event: Event) -> dict:
    """The TOML table of an event, as :func:`read_events` reads it back to the same Event.

    Parameters
    ----------
    event : Event
        Any event.
    """
    out = {}
    for f in fields(Event):
        value = getattr(event, f.name)
        if value is None:
            continue
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


__all__ = ["ConfigError", "DIRECTIONS", "Event", "KINDS", "check_events", "event_table",
           "read_events", "refuse_link"]
