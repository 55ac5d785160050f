"""Scenario events: each kind applied by the plant with an asserted physical effect, one seed one
flight, and every bad event refused with one line naming the file and the key (exit 2)."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest

from eigenquad.sim import fly
from eigenquad_core import quaternion
from eigenquad_core.config import ConfigError
from eigenquad_core.events import event_table, read_events
from eigenquad_core.scenario import load_scenario
from mixer.airframe import drag_coefficients, load_airframe
from sitl_plant.plant import Plant
from sitl_plant.rigid_body import DynamicsOptions
from sitl_plant.wind import DrydenGust

HOVER = """
name = "events"
duration = {duration}
[initial]
position = [0.0, 0.0, -10.0]
motors = "hover"
[[setpoint]]
t = 0.0
position = [0.0, 0.0, -10.0]
"""


def scenario(tmp_path, events: str, duration: float = 10.0, name: str = "events"):
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(HOVER.format(duration=duration)) + textwrap.dedent(events))
    return load_scenario(str(path))


def thrust_to_weight(airframe) -> float:
    return sum(r.motor.max_thrust for r in airframe.rotors) / airframe.hover_thrust


def statustexts(path):
    """(time s, text) of every STATUSTEXT in a tlog."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (m := log.recv_match(type="STATUSTEXT")) is not None:
        out.append((m._timestamp, m.text))
    return out


# -- motor --------------------------------------------------------------------------------------


def light_default():
    """The default frame at 1.2 kg: thrust-to-weight 2.4.  A quad holds roll, pitch and yaw with
    one rotor at efficiency η only if its diagonal partner (same spin) can match it, i.e. if
    η T_max ≥ W/4, η ≥ 1/(T/W): no shipped frame (T/W 1.72-1.92) has that margin at η = 0.5."""
    return replace(load_airframe("default"), mass=1.2)


def test_no_shipped_airframe_has_the_margin_for_half_a_motor():
    for name in ("default", "quad-x", "heavy-x", "default-gnss", "px4-fmuv6c-example"):
        assert thrust_to_weight(load_airframe(name)) < 2.0
    assert thrust_to_weight(light_default()) == pytest.approx(2.4, abs=0.01)


def test_efficiency_scales_that_rotors_thrust(tmp_path):
    """At hover speeds, motor 1 at η = 0.5 takes 1/8 of the weight away: the body accelerates
    down at g/8 (plant alone, noise off)."""
    af = load_airframe("default")
    sc = scenario(tmp_path, """
        [[event]]
        t = 0.0
        kind = "motor"
        motor = 1
        efficiency = 0.5
        """)
    plant = Plant.from_scenario(sc, af, seed=0, noise=False)
    assert plant.acceleration()[2] == pytest.approx(af.gravity / 8.0, rel=1e-9)
    assert plant.event_log == [(0.0, "event 1: motor 1 efficiency 0.5")]


def test_half_a_motor_lost_at_hover_keeps_altitude(tmp_path):
    sc = scenario(tmp_path, """
        [[event]]
        t = 2.0
        kind = "motor"
        motor = 1
        efficiency = 0.5
        """)
    log = tmp_path / "loss.tlog"
    flight = fly(sc, light_default(), seed=1, control_every=4, log=str(log))
    d = flight.data
    after = d["time"] >= 2.0
    altitude_loss = np.max(d["position"][after, 2] + 10.0)
    # The dip is the position loop's answer to 20 % less thrust than it commands (the diagonal
    # partner throttles back to balance the weak rotor): 0.497 m with seed 1 (0.51 m while the
    # integral's window was 0.3 m).  The figure: within 0.5 m.
    assert altitude_loss < 0.5
    assert np.max(np.hypot(d["position"][after, 0], d["position"][after, 1])) < 0.3
    assert abs(d["rates"][-1, 2]) < 0.2  # yaw still held: the margin is there
    assert not flight.crashed
    assert flight.events == [(2.0, "event 1: motor 1 efficiency 0.5")]
    texts = statustexts(log)
    assert [(round(t, 3), text) for t, text in texts] == [(2.0, "event 1: motor 1 efficiency 0.5")]


def test_stuck_motor_holds_its_command(tmp_path):
    af = load_airframe("default")
    sc = scenario(tmp_path, """
        [[event]]
        t = 0.0
        t_end = 0.5
        kind = "motor"
        motor = 2
        stuck = 0.0
        """, name="stuck")
    plant = Plant.from_scenario(sc, af, seed=0, noise=False)
    w0 = plant.rotor_speeds[1]
    for _ in range(200):
        plant.set_commands([0.7] * 4)
        plant.step()
    assert plant.commands[1] == 0.0 and plant.commands[0] == 0.7
    assert plant.rotor_speeds[1] < 0.2 * w0  # spinning down with nothing commanded
    for _ in range(400):
        plant.set_commands([0.7] * 4)
        plant.step()
    assert plant.commands[1] == 0.7  # released at t_end
    assert [text for _, text in plant.event_log] == ["event 1: motor 2 stuck at 0",
                                                     "event 1 ends: motor"]


# -- wind ---------------------------------------------------------------------------------------


def test_crosswind_step_is_rejected(tmp_path):
    """5 m/s from the west (the air moves east) at t = 2 s: the vehicle leans into it by the angle
    whose tangent is drag over weight, and stays within 0.35 m of its point; from 2 s after the
    step on it is at rest again (< 0.1 m/s), and the position integral then takes the offset out
    (within 0.1 m 8 s after the step)."""
    sc = scenario(tmp_path, """
        [[event]]
        t = 2.0
        kind = "wind"
        velocity = [0.0, 5.0, 0.0]
        """)
    af = load_airframe("default")
    flight = fly(sc, af, seed=1, control_every=4)
    d = flight.data
    t = d["time"]
    horizontal = np.hypot(d["position"][:, 0], d["position"][:, 1])
    assert np.max(horizontal[t < 2.0]) < 0.05
    # Measured (seed 1): 0.323 m at most, 0.081 m at 10 s.  With the integral's old 0.3 m window
    # the 0.35 m offset sat outside it and stayed.
    assert np.max(horizontal) < 0.35
    late = t >= 4.0
    assert np.max(np.linalg.norm(d["velocity"][late], axis=1)) < 0.1
    assert horizontal[-1] < 0.1
    # Drag at rest in the wind: (c_y + k_r Σω) · 5 m/s along +east; hover Σω ≈ 4 ω_h.
    cx, cy, cz, kr = drag_coefficients(af)
    omega_h = math.sqrt(af.hover_thrust / (4 * af.rotors[0].motor.thrust_coefficient))
    drag = (cy + kr * 4 * omega_h) * 5.0
    roll = np.mean([quaternion.as_euler(tuple(q))[0] for q in d["attitude"][late]])
    # The air pushes east; the thrust must lean west: left side down, roll negative (FRD).
    assert roll == pytest.approx(-math.atan(drag / af.hover_thrust), rel=0.05)


def test_dryden_intensity_and_correlation():
    """Long run of the generator at the physics step: each axis' sample standard deviation is the
    stated intensity (MIL-HDBK-1797 low altitude, σ_u = σ_v from σ_w and h), and u decorrelates
    to 1/e over L_u/V (its filter is first order)."""
    dt, airspeed = 1e-3, 25.0
    gust = DrydenGust(1.0, 10.0, airspeed, dt, np.random.default_rng(7))
    su, sv, sw = gust.sigmas
    assert sw == 1.0 and su == sv == pytest.approx(1.0 / (0.177 + 0.000823 * 10 / 0.3048) ** 0.4)
    x = gust.samples(3_000_000)  # 3000 s: ~900 correlation times of u
    std = x.std(axis=0)
    assert std == pytest.approx(gust.sigmas, rel=0.08)
    lag = round(gust.lengths[0] / airspeed / dt)
    u = x[:, 0] - x[:, 0].mean()
    assert np.dot(u[:-lag], u[lag:]) / np.dot(u, u) == pytest.approx(math.exp(-1.0), abs=0.06)


def test_dryden_starts_stationary():
    """The first sample of many independent generators already has the stated spread: the
    filters start from their stationary state distribution, not from rest."""
    first = np.array([DrydenGust(1.0, 10.0, 5.0, 1e-3, np.random.default_rng(i)).next()
                      for i in range(1500)])
    sigmas = DrydenGust(1.0, 10.0, 5.0, 1e-3, np.random.default_rng(0)).sigmas
    assert first.std(axis=0) == pytest.approx(sigmas, rel=0.08)


def test_turbulence_same_seed_same_flight(tmp_path):
    sc = scenario(tmp_path, """
        [[event]]
        t = 0.5
        kind = "wind"
        turbulence = 1.5
        """, duration=2.0)
    af = load_airframe("default")

    def run(seed):
        plant = Plant.from_scenario(sc, af, seed=seed)
        winds = []
        for _ in range(2000):
            plant.step()
            winds.append(plant.dynamics.external.wind)
        return np.array(winds), np.array(plant.state)

    w1, s1 = run(3)
    w2, s2 = run(3)
    w3, _ = run(4)
    assert np.array_equal(w1, w2) and np.array_equal(s1, s2)
    assert not np.allclose(w1[600:], w3[600:])
    assert np.all(w1[:499] == 0.0) and np.std(w1[600:], axis=0).min() > 0.05


# -- impulse ------------------------------------------------------------------------------------


def test_impulse_changes_momentum_by_force_times_duration(tmp_path):
    """Plant alone, no gravity, no thrust: a force F for Δt changes m v by F Δt; a torque τ about
    a principal axis (rotors stopped) changes I ω by τ Δt."""
    af = load_airframe("default")
    sc = scenario(tmp_path, """
        [[event]]
        t = 0.1
        t_end = 0.35
        kind = "impulse"
        force = [3.0, -1.5, 2.0]
        torque = [0.0, 0.02, 0.0]
        """, name="impulse")
    plant = Plant(af, seed=0, noise=False,
                  options=DynamicsOptions(thrust=False, gravity=False, aerodynamic_torques=False))
    plant.reset((0, 0, -10), (0, 0, 0), quaternion.IDENTITY, (0, 0, 0), motors="stopped")
    plant.on_ground = False
    plant.set_events(sc.events, 0)
    for _ in range(500):
        plant.step()
    dt = 0.25
    momentum = af.mass * np.array(plant.velocity)
    assert momentum == pytest.approx(np.array([3.0, -1.5, 2.0]) * dt, rel=1e-9)
    assert af.inertia[1] * plant.body_rates[1] == pytest.approx(0.02 * dt, rel=1e-9)
    assert [t for t, _ in plant.event_log] == pytest.approx([0.1, 0.35])


# -- sensor -------------------------------------------------------------------------------------


def test_fix_dropout_keeps_the_hover(tmp_path):
    sc = scenario(tmp_path, """
        [[event]]
        t = 3.0
        t_end = 5.0
        kind = "sensor"
        fix = "dropout"
        """)
    flight = fly(sc, load_airframe("default"), seed=1, control_every=4)
    d = flight.data
    error = np.linalg.norm(d["position"] - [0.0, 0.0, -10.0], axis=1)
    assert np.max(error) < 1.0
    assert np.max(error[d["time"] < 3.0]) < 0.05
    assert np.max(error[d["time"] >= 8.0]) < 0.1  # back on the point after the fixes return
    assert [text for _, text in flight.events] == ["event 1: sensor fix dropout",
                                                   "event 1 ends: sensor"]


def test_no_fix_is_delivered_during_a_dropout(tmp_path):
    sc = scenario(tmp_path, """
        [[event]]
        t = 0.1
        t_end = 0.3
        kind = "sensor"
        fix = "dropout"
        """, name="dropout")
    plant = Plant.from_scenario(sc, load_airframe("default"), seed=0)
    fixes = []
    for _ in range(400):
        if plant.position_due:
            fixes.append((round(plant.time, 3), plant.sample_position() is not None))
        plant.step()
    assert all(ok == (not 0.1 <= t < 0.3) for t, ok in fixes)
    assert len(fixes) == 20  # 50 Hz: the deliveries keep their schedule


def test_fix_delay_change(tmp_path):
    sc = scenario(tmp_path, """
        [[event]]
        t = 0.2
        kind = "sensor"
        fix_delay = 0.1
        """, name="delay")
    plant = Plant.from_scenario(sc, load_airframe("default"), seed=0)
    assert plant.position_delay == 0.0
    for _ in range(200):
        plant.step()
    assert plant.position_delay == pytest.approx(0.1)
    late = []
    for _ in range(300):
        if plant.position_due:
            s = plant.sample_position()
            late.append(plant.time - s.time)
        plant.step()
    assert late and np.allclose(late, 0.1)


def test_gyro_bias_step_shows_in_the_attitude(tmp_path):
    """A 0.05 rad/s roll-gyro bias step at 2 s: the estimator believes the body rolls, so the
    controller rolls it the other way until the estimator has learnt the bias; the true roll
    swings by more than 0.5 deg and settles back within 0.2 deg of level, the hover within 0.3 m."""
    sc = scenario(tmp_path, """
        [[event]]
        t = 2.0
        kind = "sensor"
        gyro_bias = [0.05, 0.0, 0.0]
        """)
    flight = fly(sc, load_airframe("default"), seed=1, control_every=4, noise=False)
    d = flight.data
    t = d["time"]
    roll = np.degrees([quaternion.as_euler(tuple(q))[0] for q in d["attitude"]])
    assert np.max(np.abs(roll[t < 2.0])) < 0.01
    assert np.max(np.abs(roll[(t >= 2.0) & (t < 3.0)])) > 0.5
    assert np.max(np.abs(roll[t >= 7.0])) < 0.2
    assert np.max(np.linalg.norm(d["position"] - [0, 0, -10.0], axis=1)) < 0.3


def test_gyro_saturates_and_accel_bias_steps(tmp_path):
    sc = scenario(tmp_path, """
        [[event]]
        t = 0.0
        kind = "sensor"
        gyro_limit = 1.0
        [[event]]
        t = 0.0
        kind = "sensor"
        accel_bias = [0.0, 0.0, 0.3]
        """, name="imu")
    plant = Plant.from_scenario(sc, load_airframe("default"), seed=0, noise=False)
    plant.reset((0, 0, -10), (0, 0, 0), quaternion.IDENTITY, (3.0, -2.0, 0.5))
    s = plant.sample_imu()
    assert s.gyro == (1.0, -1.0, 0.5)
    plant.reset((0, 0, -10), (0, 0, 0), quaternion.IDENTITY, (0.0, 0.0, 0.0))
    # at hover the accelerometer reads (0, 0, -g), plus the bias
    assert plant.sample_imu().accel[2] == pytest.approx(-plant.dynamics.gravity + 0.3)


# -- files --------------------------------------------------------------------------------------


def test_shipped_scenario_with_events_flies():
    sc = load_scenario("gusty-hover")
    assert {e.kind for e in sc.events} >= {"wind", "motor", "sensor", "impulse"}
    flight = fly(sc, load_airframe("default"), seed=2, control_every=4)
    assert not flight.crashed
    assert len(flight.events) >= len(sc.events)


def test_events_written_back_read_the_same(tmp_path):
    sc = load_scenario("gusty-hover")
    import tomli_w

    path = tmp_path / "back.toml"
    path.write_text(textwrap.dedent(HOVER.format(duration=sc.duration)) + tomli_w.dumps(
        {"event": [event_table(e) for e in sc.events]}))
    assert load_scenario(str(path)).events == sc.events


BAD = [
    ('kind = "gremlin"\nt = 1.0', "event[0].kind", "must be one of"),
    ('kind = "motor"\nt = 1.0\nmotor = 5\nefficiency = 0.5', "event[0].motor", "out of range"),
    ('kind = "motor"\nt = 1.0\nmotor = 1\nefficiency = 1.5', "event[0].efficiency",
     "outside 0..1"),
    ('kind = "motor"\nt = 1.0\nmotor = 1', "event[0].efficiency", "missing"),
    ('kind = "motor"\nt = 1.0\nefficiency = 0.5', "event[0].motor", "missing"),
    ('kind = "sensor"\nt = 3.0\nt_end = 2.0\nfix = "dropout"', "event[0].t_end", "not after"),
    ('kind = "sensor"\nt = 3.0\nfix = "dropout"', "event[0].t_end", "missing"),
    ('kind = "impulse"\nt = 1.0\nforce = [1.0, 0.0]\nt_end = 2.0', "event[0].force",
     "list of 3"),
    ('kind = "wind"\nt = 1.0\nvelocity = [0.0, 5.0, 0.0]\nforce = [1.0, 0.0, 0.0]',
     "event[0].force", "not a key of a wind event"),
    ('t = 1.0\nmotor = 1\nefficiency = 0.5', "event[0].kind", "missing"),
    ('kind = "wind"\nvelocity = [0.0, 5.0, 0.0]', "event[0].t", "missing"),
    ('kind = "link"\nt = 1.0\nloss = 150.0', "event[0].loss", "outside 0..100"),
]


@pytest.mark.parametrize("body, key, problem", BAD)
def test_bad_event_exits_2_with_one_line(tmp_path, body, key, problem):
    path = tmp_path / "bad.toml"
    path.write_text(textwrap.dedent(HOVER.format(duration=10.0)) + "[[event]]\n" + body + "\n")
    proc = subprocess.run([sys.executable, "-m", "eigenquad.cli", "sim", "--scenario", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"eigenquad: {path}: {key}: ") or \
        f"{path}: {key}: " in lines[0], lines[0]
    assert problem in lines[0]


def test_sim_refuses_link_events(tmp_path):
    path = tmp_path / "link.toml"
    path.write_text(textwrap.dedent(HOVER.format(duration=10.0))
                    + '[[event]]\nkind = "link"\nt = 1.0\ncut = true\nt_end = 2.0\n')
    proc = subprocess.run([sys.executable, "-m", "eigenquad.cli", "sim", "--scenario", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "event[0].kind" in proc.stderr and "networked" in proc.stderr


def test_read_events_none():
    from eigenquad_core.config import Table

    assert read_events(Table({}, "x.toml"), 1.0) == ()
    with pytest.raises(ConfigError, match="x.toml: event: must be a non-empty array"):
        read_events(Table({"event": []}, "x.toml"), 1.0)


# -- campaigns ----------------------------------------------------------------------------------


def test_campaign_samples_event_values_and_writes_them_back(tmp_path):
    from eigenquad import campaign
    from eigenquad.describe import airframe_table, scenario_table, write_toml

    spec = campaign.load_campaign("motor-loss")
    values = []
    for i in range(6):
        s = campaign.sample_flight(spec, i)
        eta = s.params["event1_efficiency"]
        assert s.scenario.events[0].efficiency == eta and 0.0 <= eta <= 1.0
        values.append(eta)
        write_toml(tmp_path / "s.toml", scenario_table(s.scenario))
        write_toml(tmp_path / "a.toml", airframe_table(s.airframe))
        assert load_scenario(str(tmp_path / "s.toml")).events == s.scenario.events
        assert load_airframe(str(tmp_path / "a.toml")).drag == s.airframe.drag
    assert len(set(values)) == 6
    assert "event1_efficiency" in campaign.param_columns(spec)


BAD_SPECS = [
    ("event1_efficiency = {uniform = [0.0, 1.0]}", "event1_efficiency = {uniform = [0.0, 1.5]}",
     "vary.event1_efficiency", "outside 0..1"),
    ("event1_efficiency = {uniform = [0.0, 1.0]}", "event2_efficiency = {uniform = [0.0, 1.0]}",
     "vary.event2_efficiency", "no event 2"),
    ("event1_efficiency = {uniform = [0.0, 1.0]}", "event1_stuck = {uniform = [0.0, 1.0]}",
     "vary.event1_stuck", "no value 'stuck'"),
]


@pytest.mark.parametrize("old, new, key, problem", BAD_SPECS)
def test_bad_event_distribution_in_a_spec_is_one_line(tmp_path, old, new, key, problem):
    from eigenquad.campaign import load_campaign
    from eigenquad_core.config import resolve

    text = resolve("motor-loss", "eigenquad", "campaigns", "campaign").read_text()
    path = tmp_path / "spec.toml"
    path.write_text(text.replace(old, new))
    with pytest.raises(ConfigError) as exc:
        load_campaign(str(path))
    assert f"{path}: {key}: " in str(exc.value) and problem in str(exc.value)


def test_campaign_refuses_link_events(tmp_path):
    from eigenquad.campaign import load_campaign

    sc = tmp_path / "link.toml"
    sc.write_text(textwrap.dedent(HOVER.format(duration=2.0))
                  + '[[event]]\nkind = "link"\nt = 1.0\nloss = 10.0\n')
    spec = tmp_path / "spec.toml"
    spec.write_text(f'name = "x"\nscenario = "{sc}"\nflights = 1\n[pass]\n')
    with pytest.raises(ConfigError, match=r"spec.toml: scenario: .*event\[0\].kind.*networked"):
        load_campaign(str(spec))


def test_motor_loss_campaign_fails_below_the_thrust_margin(tmp_path):
    """Default frame, T/W 1.92: below efficiency 1/1.92 = 0.52 the yaw is given up and the
    frame spins and tilts; flights well below fail, flights well above pass.

    Between about 0.33 and 0.52 the spinning frame may or may not keep its tilt within the
    criteria's 5°: with this seed, at 0.36 it holds 4.8° and 0.39 m (it passes since the position
    integral's window is 1.05 m; it failed at 0.51 m before), at 0.45 and 0.51 it tilts 17-23°.
    Well below is 0.2 under the margin (0.06-0.31 here: 6.5-23° of tilt, all fail)."""
    from eigenquad import campaign

    af = load_airframe("default")
    threshold = 1.0 / thrust_to_weight(af)
    assert threshold == pytest.approx(0.52, abs=0.01)
    out = tmp_path / "out"
    env = dict(__import__("os").environ, PYTHONPATH=str(_root()))
    run = subprocess.run([sys.executable, "-m", "eigenquad.cli", "campaign", "motor-loss",
                          "--flights", "12", "--out", str(out), "--workers", "1", "--json"],
                         capture_output=True, text=True, timeout=900, env=env)
    assert run.returncode == 0, run.stderr
    from eigenquad.campaign_run import read_flights

    rows = read_flights(out).to_pylist()
    assert sorted(r["index"] for r in rows) == list(range(12))
    low = [r for r in rows if r["event1_efficiency"] < threshold - 0.2]
    high = [r for r in rows if r["event1_efficiency"] > threshold + 0.08]
    assert low and high
    assert not any(r["passed"] for r in low)
    assert all(r["passed"] for r in high)
    assert (out / "failures.png").is_file()
    assert campaign.load_campaign("motor-loss").flights == 200


def _root():
    from pathlib import Path

    return Path(__file__).resolve().parent.parent


# -- drag ---------------------------------------------------------------------------------------


def test_drag_table_and_its_defaults(tmp_path):
    """Defaults: 0.1 N/(m/s) per kg on each body axis, and rotor drag such that the rotors at
    hover speed give 0.25 N/(m/s) per kg; a [drag] table's keys replace them; an airframe with
    [drag] feels drag in still air (a body moving at 2 m/s north decelerates by c_x/m·2)."""
    af = load_airframe("default")
    cx, cy, cz, kr = drag_coefficients(af)
    assert (cx, cy, cz) == pytest.approx((0.15, 0.15, 0.15))
    omega_h = math.sqrt(af.hover_thrust / (4 * af.rotors[0].motor.thrust_coefficient))
    assert kr * 4 * omega_h == pytest.approx(0.25 * af.mass)
    text = open(af.source).read() + "\n[drag]\nlinear = [0.3, 0.4, 0.5]\n"
    path = tmp_path / "dragged.toml"
    path.write_text(text)
    dragged = load_airframe(str(path))
    assert drag_coefficients(dragged) == pytest.approx((0.3, 0.4, 0.5, kr))
    plant = Plant(dragged, noise=False, options=DynamicsOptions(thrust=False, gravity=False))
    plant.reset((0, 0, -10), (2.0, 0, 0), quaternion.IDENTITY, (0, 0, 0), motors="stopped")
    assert plant.acceleration() == pytest.approx((-0.3 * 2.0 / af.mass, 0.0, 0.0))
    path.write_text(text.replace("linear = [0.3, 0.4, 0.5]", "linear = [0.3, -0.4, 0.5]"))
    with pytest.raises(ConfigError, match=r"dragged.toml: drag.linear: must be at least 0"):
        load_airframe(str(path))
    path.write_text(text + "quadratic = 0.1\n")
    with pytest.raises(ConfigError, match=r"dragged.toml: drag.quadratic: unknown key"):
        load_airframe(str(path))


# -- networked: the plant server says events and shapes its link --------------------------------


def _plant_with(tmp_path, events: str, *args):
    from test_plant_server import PlantProcess

    sc = scenario(tmp_path, events, duration=10.0, name="net")
    plant = PlantProcess(tmp_path, "--scenario", sc.source, "--duration", "2", *args)
    plant.wait_ready()
    return plant


def _run_to_end(plant, client):
    import time

    client.start()
    deadline = time.monotonic() + 120.0
    while plant.proc.poll() is None and time.monotonic() < deadline:
        client.batch(0.05)
    client.collect(0.2)
    assert plant.stop() == 0, plant.stderr


def test_plant_server_says_events_and_loses_downlink_packets(tmp_path):
    """Real time, so that a lost packet costs no lockstep wait: half the sensor messages between
    0.5 and 1.0 s never arrive (the flight's own generator), the others do; each event is a
    STATUSTEXT and a line."""
    from test_plant_server import Client

    plant = _plant_with(tmp_path, """
        [[event]]
        t = 0.3
        kind = "motor"
        motor = 2
        efficiency = 0.9
        [[event]]
        t = 0.5
        t_end = 1.0
        kind = "link"
        direction = "down"
        loss = 50.0
        """, "--realtime")
    try:
        c = Client(plant.port)
        _run_to_end(plant, c)
    finally:
        plant.stop()
    times = [m.time_usec for m in c.log if m.get_type() == "HIL_SENSOR"]
    inside = [t for t in times if 500_000 <= t < 1_000_000]
    before = [t for t in times if 100_000 <= t < 500_000]
    assert len(before) >= 0.95 * 400  # nothing lost outside the event (1 kHz IMU)
    assert 0.35 * 500 < len(inside) < 0.65 * 500
    texts = [m.text for m in c.log if m.get_type() == "STATUSTEXT"]
    assert "event 1: motor 2 efficiency 0.9" in texts
    assert "event 2 ends: link" in texts  # the start was said into the lossy link
    assert "event 2: link down loss 50" in plant.stderr
    assert "link events: dropped" in plant.stderr


def test_plant_server_link_cut_in_lockstep_fails_safe_and_resumes(tmp_path):
    """A 0.2 s downlink cut in lockstep: the tick's sensor message is lost, the plant waits the
    actuator timeout, fails safe in real time through the cut, and lockstep resumes after it."""
    from test_plant_server import Client

    plant = _plant_with(tmp_path, """
        [[event]]
        t = 1.0
        t_end = 1.2
        kind = "link"
        direction = "down"
        cut = true
        """)
    try:
        c = Client(plant.port)
        _run_to_end(plant, c)
    finally:
        plant.stop()
    times = [m.time_usec for m in c.log if m.get_type() == "HIL_SENSOR"]
    assert not [t for t in times if 1_000_000 <= t < 1_200_000]
    assert max(times) == 2_000_000
    assert [t for t in c.answered if t > 1_300_000]  # lockstep answered again after the cut
    assert "failsafe on" in plant.stderr and "failsafe off" in plant.stderr


def test_networked_flight_log_holds_the_event_at_its_time(tmp_path):
    """``eigenquad fly`` (plant and companion as processes): the plant says the event, the
    companion's log holds its STATUSTEXT at the event's simulated time, and the companion,
    which knows nothing of it, holds the hover on the default frame (efficiency 0.8)."""
    from harness import run_cli

    sc = scenario(tmp_path, """
        [[event]]
        t = 1.5
        kind = "motor"
        motor = 3
        efficiency = 0.8
        """, duration=4.0, name="netloss")
    log = tmp_path / "fly.tlog"
    r = run_cli("fly", "--scenario", sc.source, "--log", str(log), timeout=600)
    assert r.returncode == 0, r.stderr + r.stdout
    texts = [(t, text) for t, text in statustexts(log) if text.startswith("event")]
    assert len(texts) == 1 and texts[0][1] == "event 1: motor 3 efficiency 0.8"
    assert texts[0][0] == pytest.approx(1.5, abs=0.005)
    assert "crashed False" in r.stdout


GROUND = """
name = "ground-events"
duration = 3.0
[initial]
position = [0.0, 0.0, 0.0]
motors = "stopped"
[[setpoint]]
t = 0.0
position = [0.0, 0.0, -2.0]
[[event]]
t = 1.0
kind = "motor"
motor = 3
efficiency = 0.9
"""


def test_ground_start_events_start_with_the_first_fix_in_sim_and_fly(tmp_path):
    """default-gnss: the first fix arrives after 10 s; a ground start waits for it, and the
    scenario's clock, set-points and events start with it, in sim as in the networked pair."""
    from harness import run_cli

    path = tmp_path / "ground.toml"
    path.write_text(GROUND)
    flight = fly(load_scenario(str(path)), load_airframe("default-gnss"), seed=1,
                 control_every=4)
    assert flight.fix_wait > 10.0
    assert flight.events == [(pytest.approx(1.0), "event 1: motor 3 efficiency 0.9")]
    log = tmp_path / "ground.tlog"
    r = run_cli("fly", "--scenario", str(path), "--airframe", "default-gnss", "--log", str(log),
                timeout=600)
    assert r.returncode == 0, r.stderr + r.stdout
    texts = [(t, text) for t, text in statustexts(log) if text.startswith("event")]
    assert [text for _, text in texts] == ["event 1: motor 3 efficiency 0.9"]
    assert texts[0][0] == pytest.approx(flight.fix_wait + 1.0, abs=0.01)


def test_bench_events_prints_every_case_beside_the_baseline():
    from harness import run_cli

    from eigenquad.bench_events import CASES

    r = run_cli("bench", "events", "--duration", "0.5", "--rounds", "1", timeout=600)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    for name in CASES:
        row = [line for line in lines if line.startswith(name)]
        assert len(row) == 1, r.stdout
        assert len(row[0][len(name):].split()) == 5  # plant us, ratio, loop us, steps/s, ratio
    assert [line for line in lines if line.startswith("no events")][0].split()[-1] == "1.00"
    bad = run_cli("bench", "events", "--rounds", "0")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
