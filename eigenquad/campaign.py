"""Monte Carlo campaigns: the spec, the sampling of each flight, and the flight function.

A campaign SPEC (``eigenquad/campaigns/*.toml``, or a path) names a base scenario and airframe,
distributions for the parameters that vary, the number of flights and the pass criteria.  Flight
``i`` of a campaign with base seed ``s`` flies with seed ``s + i``; its sampled parameters come from
generators seeded ``[s, i, crc32(parameter name)]``, one per parameter, so that a flight depends on
(base seed, index) alone, never on its batch, its worker or on which other parameters vary.

Distributions in the ``[vary]`` table: a number (fixed), ``{uniform = [low, high]}``, or
``{normal = [mean, std], bounds = [low, high]}`` (a normal truncated to its bounds, by drawing
again).  ``attitude = "uniform"`` draws the initial attitude uniformly on SO(3) (a normalized
4-D gaussian); ``body_rates`` and ``velocity`` draw each axis from the one distribution.
``event<N>_<key>`` draws a scalar value of the base scenario's N-th ``[[event]]`` (1-based; keys
``t``, ``t_end``, ``efficiency``, ``stuck``, ``turbulence``, ``gyro_limit``, ``fix_delay``, in their
own units, within the ranges a scenario file allows); the realized scenario file holds the drawn
value.  A base scenario with a ``link`` event is refused: campaigns fly in-process.

The flight function :func:`fly_flight` (realized scenario, realized airframe, controller, seed,
settings) -> metrics dict is what a worker runs; a batched many-vehicle path may replace it.
The controller is designed for the realized airframe (the same file the plant reads), as
``eigenquad sim`` does; that is what makes a flight replayable from its two files.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from eigenquad_core import quaternion
from eigenquad_core.config import ConfigError, Table, read_toml, resolve
from eigenquad_core.events import check_events, refuse_link
from eigenquad_core.scenario import Scenario, load_scenario
from mixer.airframe import Airframe, load_airframe
from sitl_plant.plant import CRASH_SPEED

CONTROLLERS = ("eigenaxis", "euler")
# Scalar parameters: what each scales or sets in the airframe.
SCALES = ("mass_scale", "inertia_scale", "thrust_coefficient_scale", "drag_coefficient_scale",
          "time_constant_scale", "imu_noise_scale", "position_noise_scale")
SCALARS = (*SCALES, "fix_delay")
VECTORS = {"body_rates": ("p0", "q0", "r0"), "velocity": ("vn0", "ve0", "vd0")}
ATTITUDE_COLUMNS = ("qw0", "qx0", "qy0", "qz0", "tilt0_deg")
# Event values a campaign may sample: ``event<N>_<key>`` (N: 1-based index of the base
# scenario's [[event]]), in the key's own unit, with the range the scenario file allows.
EVENT_KEY = re.compile(r"event([0-9]+)_([a-z_]+)")
EVENT_RANGES = {"t": (0.0, math.inf), "t_end": (0.0, math.inf), "efficiency": (0.0, 1.0),
                "stuck": (0.0, 1.0), "turbulence": (1e-12, math.inf),
                "gyro_limit": (1e-12, math.inf), "fix_delay": (0.0, math.inf)}
CRITERIA = ("ground", "attitude", "position")  # the order of severity: a crash is the worst
_IMU_NOISE = ("gyro_noise_density", "gyro_bias_random_walk", "accel_noise_density",
              "accel_bias_random_walk", "mag_noise", "baro_noise")


@dataclass(frozen=True)
class Distribution:
    """One parameter's distribution: fixed, uniform or a normal truncated to bounds."""

    kind: str  # "fixed", "uniform" or "normal"
    a: float  # the value (fixed), low (uniform) or mean (normal); unit of the parameter
    b: float = 0.0  # high (uniform) or standard deviation (normal)
    low: float = -math.inf  # bounds of a normal
    high: float = math.inf

    def draw(self, rng: np.random.Generator) -> float:
        """One value.

        Parameters
        ----------
        rng : numpy.random.Generator
            This parameter's own generator.
        """
        if self.kind == "fixed":
            return self.a
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        for _ in range(10000):  # the spec checks the bounds hold a good part of the mass
            value = float(rng.normal(self.a, self.b))
            if self.low <= value <= self.high:
                return value
        raise RuntimeError("truncated normal: no draw within bounds")

    @property
    def extremes(self) -> tuple[float, float]:
        """The least and greatest values it can draw."""
        if self.kind == "fixed":
            return self.a, self.a
        if self.kind == "uniform":
            return self.a, self.b
        return self.low, self.high


@dataclass(frozen=True)
class Criteria:
    """What a flight must do to pass."""

    attitude_deg: float  # deg: the attitude error (tilt from level under a position set-point)
    attitude_by: float  # s: ... stays within attitude_deg from this time on
    position_m: float  # m: the position error stays within this ...
    position_after: float  # s: ... from this time on
    ground_contact: bool  # False: touching the ground fails the flight


@dataclass(frozen=True)
class FlightSettings:
    """How every flight of a campaign is flown and judged."""

    criteria: Criteria
    rate: float = 1000.0  # Hz, physics
    control_every: int = 4  # physics steps per control tick (250 Hz at 1 kHz)
    noise: bool = True


@dataclass(frozen=True)
class CampaignSpec:
    """A campaign, as read from its TOML file and the command line's overrides."""

    name: str
    scenario: Scenario  # the base scenario (duration already overridden if the spec says)
    airframe: Airframe  # the base airframe
    flights: int
    seed: int  # base seed: flight i flies with seed + i
    batch: int  # flights per task
    controllers: tuple[str, ...]
    vary: tuple[tuple[str, Distribution], ...]  # parameter name, distribution
    attitude_uniform: bool  # initial attitude uniform on SO(3)
    settings: FlightSettings
    source: str
    digest: str  # sha256 of everything that decides the flights and their judgement

    @property
    def batches(self) -> int:
        """Number of batches (tasks)."""
        return -(-self.flights // self.batch)

    def batch_indices(self, b: int) -> range:
        """The flight indices of batch ``b``.

        Parameters
        ----------
        b : int
            Batch id, 0-based.
        """
        return range(b * self.batch, min((b + 1) * self.batch, self.flights))


def load_campaign(name_or_path: str, *, flights: int | None = None, airframe: str | None = None,
                  seed: int | None = None, controllers: tuple[str, ...] | None = None
                  ) -> CampaignSpec:
    """Read and check a campaign spec, with the command line's overrides.

    Parameters
    ----------
    name_or_path : str
        A shipped campaign's name (``"tumble"``) or a path.
    flights, airframe, seed, controllers
        Overrides of the file's ``flights``, ``airframe``, ``seed`` and ``controllers``.

    Raises
    ------
    ConfigError
        Naming the file and the key, for anything missing, mistyped, out of range or unknown.
    """
    path = resolve(name_or_path, "eigenquad", "campaigns", "campaign")
    top = Table(read_toml(path), str(path))
    name = top.string("name")
    scenario_name = top.string("scenario")
    scenario = _load_named(top, "scenario", scenario_name, load_scenario, path)
    airframe_name = airframe or top.string("airframe", "default")
    if airframe is not None:
        top.raw("airframe", None)
    base_airframe = _load_named(top, "airframe", airframe_name, load_airframe, path)
    try:
        refuse_link(scenario.events, scenario.source, "a campaign")
        check_events(scenario.events, len(base_airframe.rotors), scenario.source,
                     base_airframe.name)
    except ConfigError as exc:
        raise top.error("scenario", str(exc)) from None
    if top.has("duration"):
        scenario = replace(scenario, duration=top.number("duration", positive=True))
        late = [sp.t for sp in scenario.setpoints if sp.t > scenario.duration]
        if late:
            raise top.error("duration", f"{scenario.duration:g} s ends before the scenario's "
                                        f"set-point at {late[0]:g} s")
    n = top.integer("flights", minimum=1)
    n = flights if flights is not None else n
    base_seed = top.integer("seed", 0, minimum=0)
    base_seed = seed if seed is not None else base_seed
    batch = top.integer("batch", 50, minimum=1)
    file_controllers = top.raw("controllers", ["eigenaxis"])
    if (not isinstance(file_controllers, list) or not file_controllers
            or any(c not in CONTROLLERS for c in file_controllers)
            or len(set(file_controllers)) != len(file_controllers)):
        raise top.error("controllers", f"must be a list of distinct {', '.join(CONTROLLERS)}")
    chosen = tuple(controllers or file_controllers)
    rate = top.number("rate", 1000.0, positive=True)
    control_rate = top.number("control_rate", 250.0, positive=True)
    every = round(rate / control_rate)
    if every < 1 or abs(every * control_rate - rate) > 1e-6 * rate:
        raise top.error("control_rate", f"{control_rate:g} Hz must divide rate {rate:g} Hz")
    noise = top.raw("noise", True)
    if not isinstance(noise, bool):
        raise top.error("noise", "must be true or false")
    vary_table = top.table("vary", {})
    vary, attitude_uniform = _vary(vary_table, scenario)
    vary_table.done()
    criteria_table = top.table("pass")
    criteria = _criteria(criteria_table, scenario.duration)
    criteria_table.done()
    top.done()
    settings = FlightSettings(criteria, rate, every, noise)
    spec = CampaignSpec(name, scenario, base_airframe, n, base_seed, batch, chosen, vary,
                        attitude_uniform, settings, str(path), "")
    _check_corners(spec, top)
    return replace(spec, digest=_digest(spec, path))


def _load_named(top: Table, key: str, value: str, loader, spec_path: Path):
    """A scenario or airframe named in the spec: a path relative to the spec, or a shipped name."""
    relative = spec_path.parent / value
    try:
        return loader(str(relative) if value.endswith(".toml") and relative.is_file() else value)
    except ConfigError as exc:
        raise top.error(key, str(exc)) from None


def _distribution(table: Table, key: str) -> Distribution:
    value = table.raw(key)
    if isinstance(value, int | float) and not isinstance(value, bool):
        return Distribution("fixed", table.number(key))
    sub = table.table(key)
    kinds = [k for k in ("fixed", "uniform", "normal") if sub.has(k)]
    if len(kinds) != 1:
        raise table.error(key, "give one of fixed = x, uniform = [low, high], "
                               "normal = [mean, std] with bounds = [low, high]")
    kind = kinds[0]
    if kind == "fixed":
        dist = Distribution("fixed", sub.number("fixed"))
    elif kind == "uniform":
        low, high = sub.vector("uniform", 2)
        if not low < high:
            raise sub.error("uniform", f"low {low:g} must be below high {high:g}")
        dist = Distribution("uniform", low, high)
    else:
        mean, std = sub.vector("normal", 2)
        low, high = sub.vector("bounds", 2)
        if not std > 0.0:
            raise sub.error("normal", f"the standard deviation must be positive, got {std:g}")
        if not low <= mean <= high:
            raise sub.error("bounds", f"the mean {mean:g} must lie within [{low:g}, {high:g}]")
        if high - low < 0.2 * std:
            raise sub.error("bounds", "must span at least 0.2 standard deviations")
        dist = Distribution("normal", mean, std, low, high)
    sub.done()
    return dist


def _vary(table: Table, scenario: Scenario) -> tuple[tuple[tuple[str, Distribution], ...], bool]:
    vary = []
    for key in sorted(table.data):
        match = EVENT_KEY.fullmatch(key)
        if match:
            vary.append((key, _event_distribution(table, key, match, scenario)))
    _check_event_times(table, dict(vary), scenario)
    for key in (*SCALARS, *VECTORS):
        if table.has(key):
            dist = _distribution(table, key)
            lo, _ = dist.extremes
            if key in SCALES and lo <= 0.0:
                raise table.error(key, f"a scale must stay positive, can draw {lo:g}")
            if key == "fix_delay" and lo < 0.0:
                raise table.error(key, f"a delay must not be negative, can draw {lo:g}")
            vary.append((key, dist))
    attitude = table.string("attitude", "scenario", choices=("scenario", "uniform"))
    return tuple(vary), attitude == "uniform"


def _event_distribution(table: Table, key: str, match, scenario: Scenario) -> Distribution:
    """The distribution of one event value, checked against what the scenario file allows."""
    n, name = int(match.group(1)), match.group(2)
    if not 1 <= n <= len(scenario.events):
        raise table.error(key, f"the scenario has {len(scenario.events)} events; no event {n}")
    event = scenario.events[n - 1]
    if name not in EVENT_RANGES or getattr(event, name) is None and name != "t_end":
        usable = [k for k in EVENT_RANGES if getattr(event, k) is not None]
        raise table.error(key, f"event {n} ({event.kind}) has no value {name!r} to vary "
                               f"(it has {', '.join(usable)})")
    dist = _distribution(table, key)
    lo, hi = dist.extremes
    low, high = EVENT_RANGES[name]
    if name in ("t", "t_end"):
        high = scenario.duration
    if lo < low or hi > high:
        raise table.error(key, f"can draw {lo:g}..{hi:g}, outside {low:g}..{high:g}")
    return dist


def _check_event_times(table: Table, dists: dict, scenario: Scenario) -> None:
    """Every draw of an event's end must come after every draw of its start."""
    for n, event in enumerate(scenario.events, 1):
        start = dists[f"event{n}_t"].extremes[1] if f"event{n}_t" in dists else event.t
        if f"event{n}_t_end" in dists:
            end = dists[f"event{n}_t_end"].extremes[0]
        elif event.t_end is not None:
            end = event.t_end
        else:
            continue
        if end <= start:
            key = f"event{n}_t_end" if f"event{n}_t_end" in dists else f"event{n}_t"
            raise table.error(key, f"event {n} can end ({end:g} s) before it starts "
                                   f"({start:g} s)")


def _criteria(table: Table, duration: float) -> Criteria:
    c = Criteria(table.number("attitude_deg", 180.0, positive=True),
                 table.number("attitude_by", 0.0, minimum=0.0),
                 table.number("position_m", positive=True) if table.has("position_m")
                 else math.inf,
                 table.number("position_after", 0.0, minimum=0.0),
                 _boolean(table, "ground_contact", False))
    for key, t in (("attitude_by", c.attitude_by), ("position_after", c.position_after)):
        if t > duration:
            raise table.error(key, f"{t:g} s is after the end of the flights ({duration:g} s)")
    return c


def _boolean(table: Table, key: str, default: bool) -> bool:
    value = table.raw(key, default)
    if not isinstance(value, bool):
        raise table.error(key, "must be true or false")
    return value


def _check_corners(spec: CampaignSpec, top: Table) -> None:
    """Every airframe the spec can draw must fly: check the two extreme corners (heaviest on the
    weakest, slowest motors; lightest on the strongest, fastest)."""
    from mixer.airframe import _check_authority

    dists = dict(spec.vary)
    for corner in (1, 0):
        values = {}
        for key in SCALES:
            lo, hi = dists[key].extremes if key in dists else (1.0, 1.0)
            heavy = key in ("mass_scale", "inertia_scale", "drag_coefficient_scale",
                            "time_constant_scale")
            values[key] = (hi if heavy else lo) if corner else (lo if heavy else hi)
        try:
            _check_authority(realize_airframe(spec.airframe, values))
        except ConfigError as exc:
            raise top.error("vary", f"an airframe it can draw does not fly: {exc.problem}") \
                from None


def _digest(spec: CampaignSpec, path: Path) -> str:
    """A hash of the spec's file, the base files and the overrides: what decides the flights."""
    h = hashlib.sha256()
    for file in (path, Path(spec.scenario.source), Path(spec.airframe.source)):
        h.update(Path(file).read_bytes())
    h.update(json.dumps([spec.flights, spec.seed, spec.batch, list(spec.controllers),
                         spec.scenario.duration]).encode())
    return h.hexdigest()


# -- sampling -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sample:
    """One flight of a campaign, realized."""

    index: int
    seed: int  # the seed it flies with (sensor noise), as ``eigenquad sim --seed``
    params: dict  # column name -> value of every sampled parameter
    scenario: Scenario
    airframe: Airframe


def _rng(spec: CampaignSpec, index: int, key: str) -> np.random.Generator:
    return np.random.default_rng([spec.seed, index, zlib.crc32(key.encode())])


def sample_flight(spec: CampaignSpec, index: int) -> Sample:
    """Realize flight ``index``: from the spec's base seed and the index alone.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    index : int
        0-based flight index.
    """
    params: dict[str, float] = {}
    values = {}
    for key, dist in spec.vary:
        rng = _rng(spec, index, key)
        if key in VECTORS:
            vec = tuple(dist.draw(rng) for _ in range(3))
            values[key] = vec
            params.update(zip(VECTORS[key], vec))
        else:
            values[key] = params[key] = dist.draw(rng)
    scenario = spec.scenario
    init = scenario.initial
    attitude = init.attitude
    if spec.attitude_uniform:
        attitude = uniform_rotation(_rng(spec, index, "attitude"))
    if attitude is None:  # the scenario's own random attitude: drawn here so it can be written
        attitude = uniform_rotation(_rng(spec, index, "attitude"))
    rates = values.get("body_rates", init.body_rates)
    if rates is None:
        v = _rng(spec, index, "rate_direction").standard_normal(3)
        norm = float(np.linalg.norm(v))
        rates = tuple(init.rate_magnitude * float(c) / norm for c in v)
    velocity = values.get("velocity", init.velocity)
    events = _realize_events(scenario.events, values)
    params.update(zip(ATTITUDE_COLUMNS, (*attitude, math.degrees(_tilt(attitude)))))
    initial = replace(init, attitude=attitude, body_rates=tuple(rates), velocity=tuple(velocity),
                      rate_magnitude=math.sqrt(sum(c * c for c in rates)))
    return Sample(index, spec.seed + index, params,
                  replace(scenario, initial=initial, events=events),
                  realize_airframe(spec.airframe, values))


def _realize_events(events, values: dict) -> tuple:
    """The base scenario's events with the sampled ``event<N>_<key>`` values put in."""
    out = list(events)
    for key, value in values.items():
        match = EVENT_KEY.fullmatch(key)
        if match:
            i = int(match.group(1)) - 1
            out[i] = replace(out[i], **{match.group(2): value})
    return tuple(out)


def uniform_rotation(rng: np.random.Generator) -> quaternion.Quat:
    """A rotation uniform on SO(3): a normalized 4-D gaussian, normalized until it is a fixed
    point of :func:`eigenquad_core.quaternion.normalize` (so a file holding it loads back exactly).

    Parameters
    ----------
    rng : numpy.random.Generator
        The attitude's own generator.
    """
    q = tuple(float(c) for c in rng.standard_normal(4))
    for _ in range(4):
        nq = quaternion.normalize(q)
        if nq == q:
            break
        q = nq
    return q


def _tilt(q) -> float:
    """rad, the angle between body z and NED z."""
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]))))


def realize_airframe(airframe: Airframe, values: dict) -> Airframe:
    """The base airframe with sampled scales and fix delay applied.

    Parameters
    ----------
    airframe : Airframe
        The base.
    values : dict
        Parameter name -> value (scales are factors; ``fix_delay`` is s); absent ones keep the
        base's values.
    """
    s = {k: values.get(k, 1.0) for k in SCALES}
    tau = s["time_constant_scale"]
    rotors = tuple(replace(r, motor=replace(
        r.motor, thrust_coefficient=r.motor.thrust_coefficient * s["thrust_coefficient_scale"],
        drag_coefficient=r.motor.drag_coefficient * s["drag_coefficient_scale"],
        time_constant_up=r.motor.time_constant_up * tau,
        time_constant_down=r.motor.time_constant_down * tau)) for r in airframe.rotors)
    imu = replace(airframe.imu, **{k: getattr(airframe.imu, k) * s["imu_noise_scale"]
                                   for k in _IMU_NOISE})
    ps = airframe.position_sensor
    ps = replace(ps, position_noise=ps.position_noise * s["position_noise_scale"],
                 velocity_noise=ps.velocity_noise * s["position_noise_scale"],
                 delay=values.get("fix_delay", ps.delay))
    return replace(airframe, mass=airframe.mass * s["mass_scale"],
                   inertia=tuple(i * s["inertia_scale"] for i in airframe.inertia),
                   rotors=rotors, imu=imu, position_sensor=ps)


# -- flying -------------------------------------------------------------------------------------

METRICS = ("altitude_loss", "settle_time", "level_time", "position_rms", "final_position_error",
           "final_attitude_error", "path_ratio", "attitude_error_after", "attitude_time",
           "position_error_after", "clearance", "impact_speed")


def fly_flight(scenario: Scenario, airframe: Airframe, controller: str, seed: int,
               settings: FlightSettings) -> dict:
    """Fly one realized flight and judge it.

    Parameters
    ----------
    scenario, airframe
        The realized flight.
    controller : {"eigenaxis", "euler"}
    seed : int
        The flight's seed (sensor noise), as ``eigenquad sim --seed``.
    settings : FlightSettings
        Rates, noise and the pass criteria.

    Returns
    -------
    dict
        :data:`METRICS` (floats; nan where one does not apply), ``crashed`` (bool), ``steps``
        (physics steps flown), ``passed`` (bool), ``failed`` (the first failing criterion of
        :data:`CRITERIA`, "" when passed) and ``margin`` (that criterion's margin, or the least
        relative margin of a passed flight; see :func:`judge`).
    """
    from eigenquad.sim import NoFix, fly

    try:
        flight = fly(scenario, airframe, controller=controller, seed=seed, rate=settings.rate,
                     control_every=settings.control_every, noise=settings.noise)
    except NoFix:
        return dict.fromkeys(METRICS, math.nan) | {"crashed": True, "steps": 0,
                                                   "passed": False, "failed": "ground",
                                                   "margin": -1.0}
    return judge_flight(flight, settings.criteria)


def judge_flight(flight, criteria: Criteria) -> dict:
    """The row of a flown flight: its metrics and its judgement (see :func:`fly_flight`).

    Parameters
    ----------
    flight : eigenquad.sim.Flight
        The flight, with at least time, position, velocity, attitude and rates recorded.
    criteria : Criteria
        The pass criteria.
    """
    from eigenquad.metrics import evaluate

    row = evaluate(flight)
    out = {k: float(row.get(k, math.nan)) for k in METRICS[:7]}
    out.update(_criteria_metrics(flight, criteria))
    out["crashed"] = bool(flight.crashed)
    out["steps"] = int(flight.steps)
    return out | judge(out, criteria)


def _criteria_metrics(flight, c: Criteria) -> dict:
    from eigenquad.metrics import _angles, _stays_within, _tilt

    sc, d = flight.scenario, flight.data
    t, pos, att = d["time"], d["position"], d["attitude"]
    last = sc.setpoints[-1]
    ang = _angles(att, last.attitude) if last.attitude is not None else _tilt(att)
    after = t >= c.attitude_by - 1e-9
    target = sc.positions_at(t)
    perr = np.linalg.norm(pos - target, axis=1)
    pafter = t >= c.position_after - 1e-9
    height = sc.ground - pos[:, 2]
    airborne = np.nonzero(height > 0.05)[0]  # a ground start counts from its lift-off
    clearance = float(height[airborne[0]:].min()) if len(airborne) else 0.0
    impact = math.nan
    if len(airborne):
        contact = np.nonzero(height[airborne[0]:] <= 0.0)[0]
        if len(contact):  # the step before the plant rests the body: its sink rate
            impact = float(d["velocity"][airborne[0] + contact[0] - 1, 2])
    return {"attitude_error_after": math.degrees(float(ang[after].max())),
            "attitude_time": _stays_within(t, ang, math.radians(c.attitude_deg), 0.0),
            "position_error_after": float(perr[pafter].max()) if pafter.any() else math.nan,
            "clearance": clearance, "impact_speed": impact}


def judge(metrics: dict, c: Criteria) -> dict:
    """Pass or fail, the first failing criterion and its margin.

    Margins are relative, so that criteria of different units rank together: ground
    ``clearance / 1 m`` (at most 1) in the air, ``-impact speed / CRASH_SPEED`` after a contact
    (-1 and below: a crash, the harder the lower), attitude
    ``(attitude_deg - error after attitude_by) / attitude_deg``, position likewise.  A failed
    flight's margin is that of its first failing criterion in :data:`CRITERIA` order (the most
    severe); a passed flight's is its least margin.

    Parameters
    ----------
    metrics : dict
        At least ``clearance``, ``impact_speed``, ``crashed``, ``attitude_error_after``,
        ``position_error_after``.
    c : Criteria
        The pass criteria.
    """
    margins = {"ground": math.inf, "attitude": (c.attitude_deg - metrics["attitude_error_after"])
               / c.attitude_deg, "position": math.inf}
    if not c.ground_contact:
        impact = metrics["impact_speed"]
        if metrics["crashed"] or math.isfinite(impact):  # -1 and below: a crash
            margins["ground"] = -max(impact, 0.0) / CRASH_SPEED if math.isfinite(impact) else -1.0
        else:
            margins["ground"] = min(metrics["clearance"], 1.0)
    if math.isfinite(c.position_m):
        err = metrics["position_error_after"]
        margins["position"] = (c.position_m - err) / c.position_m if math.isfinite(err) else -1.0
    for name in CRITERIA:
        m = margins[name]
        if not m > 0.0:  # nan fails too
            return {"passed": False, "failed": name, "margin": float(m) if m == m else -1.0}
    return {"passed": True, "failed": "", "margin": float(min(margins.values()))}


def fly_batch(spec: CampaignSpec, b: int) -> list[dict]:
    """Fly batch ``b`` of a campaign with every controller: one row per flight and controller.

    Flights the compiled closed loop can fly (:func:`eigenquad.closed_loop.batchable`: no events,
    no ground start, no landing) fly together in it; the others one at a time.  Both give the
    same flights (``tests/test_closed_loop_batch.py``).

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    b : int
        Batch id.
    """
    from companion import gain_cache
    from eigenquad.closed_loop import batchable

    samples = [sample_flight(spec, index) for index in spec.batch_indices(b)]
    together = [s for s in samples if batchable(s.scenario) is None]
    results = {}
    with gain_cache.not_stored():  # each sampled airframe has designs of its own
        if together:
            results.update(_fly_together(spec, together))
        for sample in samples:
            for controller in spec.controllers:
                if (sample.index, controller) not in results:
                    results[sample.index, controller] = fly_flight(
                        sample.scenario, sample.airframe, controller, sample.seed, spec.settings)
    return [{"batch": b, "index": s.index, "seed": s.seed, "controller": c, **s.params,
             **results[s.index, c]} for s in samples for c in spec.controllers]


_workspace = None  # the closed loop's records, reused by the batches a worker flies


def _fly_together(spec: CampaignSpec, samples: list[Sample]) -> dict:
    """(index, controller) -> row for samples flown in the compiled closed loop."""
    from eigenquad import closed_loop

    global _workspace
    if _workspace is None:
        _workspace = closed_loop.Workspace()
    flights = [(s.scenario, s.airframe, c, s.seed) for s in samples for c in spec.controllers]
    st = spec.settings
    flown = closed_loop.fly_batch(flights, rate=st.rate, control_every=st.control_every,
                                  noise=st.noise, workspace=_workspace)
    keys = [(s.index, c) for s in samples for c in spec.controllers]
    return {key: judge_flight(f, st.criteria) for key, f in zip(keys, flown)}


def param_columns(spec: CampaignSpec) -> list[str]:
    """The sampled parameters' column names, in order.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    """
    cols = []
    for key, _ in spec.vary:
        cols.extend(VECTORS.get(key, (key,)))
    return cols + list(ATTITUDE_COLUMNS)
