"""Delayed, slow and absent position fixes: the plant's sensor, the estimator's delayed fusion,
and flights that wait for their first fix (in-process; the networked flight is at the end)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import test_companion_node as node_tests

from companion.estimator import Estimator
from eigenquad.bench_fixes import hover_figures, hover_scenario, take_off_time, with_fixes
from eigenquad.sim import fly
from eigenquad_core import link
from eigenquad_core.environment import DEFAULT_HOME, field_ned
from eigenquad_core.samples import ImuSample, PositionSample
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe
from sitl_plant.plant import Plant

ROOT = Path(__file__).resolve().parent.parent
mavlink = link.mavlink
AIRFRAME = load_airframe("default")
GNSS = load_airframe("default-gnss")  # 5 Hz fixes, 0.2 s late, first after 10 s
FIELD = field_ned(*DEFAULT_HOME, declination=0.0)  # the estimator's default: no declination


def test_shipped_airframes_keep_the_undelayed_50_hz_sensor_and_gnss_is_its_own_file():
    for name in ("default", "quad-x", "heavy-x"):
        ps = load_airframe(name).position_sensor
        assert (ps.rate, ps.delay, ps.first_fix, ps.position_drift) == (50.0, 0.0, 0.0, 0.0)
    ps = GNSS.position_sensor
    assert (ps.rate, ps.delay, ps.first_fix) == (5.0, 0.2, 10.0)


def test_plant_delivers_each_fix_delay_late_at_its_rate_and_no_fix_before_the_first():
    plant = Plant(with_fixes(AIRFRAME, 5.0, 0.2, 1.0), noise=False)
    plant.reset((0.0, 0.0, -10.0), (2.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                "hover")
    truth, deliveries = [], []
    for _ in range(3001):
        truth.append(plant.position)
        if plant.position_due:
            deliveries.append((plant.steps, plant.sample_position()))
        plant.step()
    steps = [k for k, _ in deliveries]
    assert steps == list(range(200, 3001, 200))  # 5 Hz, the first one 0.2 s after start
    for k, fix in deliveries:
        measured = k - 200
        if measured < 1000:  # before the first fix (1 s): "no fix"
            assert fix is None, k
        else:
            assert fix.time == pytest.approx(measured * 1e-3)
            assert fix.position == pytest.approx(truth[measured], abs=1e-12)
            # moving at about 2 m/s: the fix is 0.4 m behind the vehicle when it arrives
            assert truth[k][0] - fix.position[0] == pytest.approx(0.4, abs=0.02)


def test_gnss_wander_is_slow_and_has_the_stated_deviation():
    params = dataclasses.replace(AIRFRAME.position_sensor, rate=5.0, position_noise=0.0,
                                 position_drift=0.5, drift_time=5.0)
    from sitl_plant.sensors import GaussianStream, PositionSensor

    sensor = PositionSensor(params, GaussianStream(np.random.default_rng(3)))
    north = np.array([sensor.sample(i * 0.2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)).position[0]
                      for i in range(20000)])
    assert np.std(north) == pytest.approx(0.5, rel=0.1)
    lag = round(5.0 / 0.2)  # one correlation time: correlation 1/e
    corr = np.corrcoef(north[:-lag], north[lag:])[0, 1]
    assert corr == pytest.approx(math.exp(-1.0), abs=0.08)


def _moving_estimate(position_delay: float, fix_delay: float = 0.2, speed: float = 2.0):
    """A level vehicle flying north at ``speed`` m/s, noise-free IMU at 1 kHz, 5 Hz fixes of its
    true position and velocity arriving ``fix_delay`` s late; the estimator starts 0.5 m off.
    Returns the position error (m, north) after 10 s."""
    g = AIRFRAME.gravity
    est = Estimator(g, position_delay=position_delay)
    est.start_at(0.0, (1.0, 0.0, 0.0, 0.0), (0.5, 0.0, -10.0), (speed, 0.0, 0.0))
    for k in range(1, 10001):
        t = k * 1e-3
        est.predict(ImuSample(t, (0.0, 0.0, 0.0), (0.0, 0.0, -g), FIELD, 10.0))
        if k % 200 == 0 and t >= fix_delay:
            measured = t - fix_delay
            est.correct_position(PositionSample(t, (speed * measured, 0.0, -10.0),
                                                (speed, 0.0, 0.0)))
    return est.p[0] - speed * 10.0


def test_estimator_fuses_a_late_fix_against_the_state_it_was_measured_at():
    # Compensated: unbiased while moving.  Assuming no delay: the estimate sits where the
    # vehicle was a delay ago (speed x delay = 0.4 m behind).
    assert abs(_moving_estimate(0.2)) < 0.005
    assert _moving_estimate(0.0) == pytest.approx(-0.4, abs=0.05)
    # Without a delay the history is not used at all: the same as before delays existed.
    assert abs(_moving_estimate(0.0, fix_delay=0.0)) < 0.005


def test_in_process_mission_waits_for_the_first_fix_then_flies_its_waypoints():
    mission = load_scenario("mission")
    flight = fly(mission, GNSS, seed=0)
    # The first fix is measured at 10 s and arrives at 10.2 s: no take-off before.
    assert flight.fix_wait == pytest.approx(10.2, abs=1e-9)
    assert 10.2 < take_off_time(flight) < 11.5
    t, p = flight.data["time"], flight.data["position"]
    assert t[0] == 0.0  # scenario time starts with the flight
    for at, goal in ((4.9, (0, 0, -5)), (9.9, (5, 0, -5)), (14.9, (5, 5, -5)),
                     (19.9, (0, 0, -5))):
        i = np.searchsorted(t, at)
        assert np.linalg.norm(p[i] - goal) < 0.1, (at, p[i])
    assert flight.landed and not flight.crashed
    assert np.linalg.norm(p[-1, :2]) < 0.2


def test_hover_on_late_slow_fixes_holds_like_undelayed_ones_and_does_not_grow():
    """40 s hover (the bench flies 60 s): compensated within 1.5x of the same hover with 5 Hz
    undelayed fixes, last 20 s within 1.2x of the first; without the compensation (the estimator
    assuming no delay) it oscillates."""
    scenario = hover_scenario(40.0)
    reference = hover_figures(fly(scenario, with_fixes(AIRFRAME, 5.0, 0.0, 0.0), seed=0))
    flight = fly(scenario, GNSS, seed=0)
    late = hover_figures(flight)
    assert flight.fix_wait == pytest.approx(10.2) and not flight.crashed
    assert late["rms"] <= 1.5 * reference["rms"], (late, reference)
    assert late["growth"] <= 1.2, late
    # The replayed corrections reach the controller smoothly: a few degrees of tilt, motors
    # with headroom (hover command about 0.67).
    assert late["tilt"] < 3.0 and late["command"] < 0.9, late
    blind = hover_figures(fly(scenario, GNSS, seed=0, position_delay=0.0))
    assert blind["rms"] > 3.0 * late["rms"] and blind["tilt"] > 3.0 * late["tilt"], (blind, late)


# --- networked: the real plant and companion processes --------------------------------------------


@pytest.fixture
def procs():
    """Start ``eigenquad`` processes (test_companion_node.Proc); killed at the end."""
    started = []

    def start(*args):
        started.append(node_tests.Proc(*args))
        return started[-1]

    yield start
    for p in started:
        p.kill()


def test_plant_sim_gps_params_override_rate_delay_and_first_fix_with_no_fix_messages(tmp_path):
    """SIM_GPS_RATE 5 Hz, SIM_GPS_DELAY 0.1 s, SIM_GPS_FIRSTFIX 1 s set before the first tick:
    HIL_GPS every 0.2 s, 0.1 s after each measurement (at multiples of 0.2 s), no fix (fix_type
    1, accuracy unknown) until the fix measured at 1 s arrives at 1.1 s, 3D fixes at home then."""
    import test_plant_server as server_tests

    plant = server_tests.PlantProcess(tmp_path, "--scenario", "mission", "--actuator-timeout", "5")
    try:
        plant.wait_ready()
        c = server_tests.Client(plant.port)
        c.answering = False  # hold simulated time at 0 while the parameters are set
        c.start()
        for name, value in (("SIM_GPS_RATE", 5.0), ("SIM_GPS_DELAY", 0.1),
                            ("SIM_GPS_FIRSTFIX", 1.0)):
            c.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value,
                                                     mavlink.MAV_PARAM_TYPE_REAL32))
            m = c.wait_for(lambda m, name=name: m.get_type() == "PARAM_VALUE"
                           and m.param_id == name)
            assert m.param_value == pytest.approx(value, rel=1e-6), name
        c.answering = True
        c.send(link.hil_actuator_controls(0.0, c.commands, False, True))  # tick 0
        c.wait_for(lambda m: m.get_type() == "HIL_SENSOR" and m.time_usec >= 2_000_000, 60)
    finally:
        assert plant.stop() == 0, plant.stderr
    gps = [m for m in c.log if m.get_type() == "HIL_GPS" and m.time_usec > 0]
    times = [m.time_usec for m in gps]
    assert times[:10] == list(range(300_000, 2_100_000, 200_000))[:10], times[:10]
    for m in gps:
        if m.time_usec < 1_100_000:
            assert m.fix_type <= 1 and m.eph == m.epv == 65535 and m.satellites_visible == 0
        else:
            assert m.fix_type == 3 and m.eph < 65535
            assert m.lat * 1e-7 == pytest.approx(47.397742, abs=1e-6)
    assert any(m.fix_type == 3 for m in gps)


def test_companion_waits_for_a_3d_fix_says_so_once_then_flies(tmp_path, procs):
    """The plant's receiver has no fix (first fix at 600 s); the companion waits on the ground,
    says so once, and reads EQ_POS_DELAY from the airframe.  A ground station sets the plant's
    SIM_GPS_FIRSTFIX to 0 through the companion: the fix comes, the flight starts and holds 5 m."""
    from pymavlink import mavutil

    _recv, free_port = node_tests._recv, node_tests.free_port

    text = (ROOT / "mixer" / "airframes" / "default-gnss.toml").read_text()
    airframe = tmp_path / "no-fix.toml"
    airframe.write_text(text.replace("first_fix = 10.0", "first_fix = 600.0"))
    sc = node_tests.scenario_file(tmp_path, "hover-ground", 8.0)
    port, gport = free_port(), free_port()
    result = tmp_path / "r.npz"
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gport}", source_system=255,
                                     source_component=190, dialect="common")
    try:
        plant = procs("plant", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", sc,
                      "--airframe", str(airframe), "--result", str(result))
        comp = procs("companion", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", sc,
                     "--airframe", str(airframe), "--gcs", f"udpout:127.0.0.1:{gport}")
        comp.wait_for(r"waiting for a 3D position fix", 60)
        _recv(gcs, "HEARTBEAT", 30)  # the ground station has heard the companion: it can talk

        def ask(send, name):
            """PARAM_VALUE of ``name``, asking again every 2 s as a ground station does (the
            companion forwards the plant's whole stream here: a loaded machine drops datagrams)."""
            for _ in range(30):
                send()
                try:
                    return _recv(gcs, "PARAM_VALUE", 2.0, lambda m: m.param_id == name)
                except AssertionError:
                    continue
            raise AssertionError(f"no PARAM_VALUE {name}")

        for system, component, name, value in ((1, 191, "EQ_POS_DELAY", 0.2),
                                                (1, 1, "SIM_GPS_DELAY", 0.2),
                                                (1, 1, "SIM_GPS_RATE", 5.0)):
            m = ask(lambda s=system, c=component, n=name: gcs.mav.param_request_read_send(
                s, c, n.encode(), -1), name)
            assert m.param_value == pytest.approx(value, rel=1e-6), name
        assert comp.proc.poll() is None and "armed" not in plant.text
        m = ask(lambda: gcs.mav.param_set_send(1, 1, b"SIM_GPS_FIRSTFIX", 0.0,
                                               mavlink.MAV_PARAM_TYPE_REAL32), "SIM_GPS_FIRSTFIX")
        assert m.param_value == 0.0
        line = comp.wait_for(r"3D position fix after [0-9.]+ s", 60)
        fix_time = float(line.split("after ")[1].split(" s")[0])
        assert comp.wait(120) == 0, comp.text
        assert plant.terminate() == 0, plant.text
    finally:
        gcs.close()
    assert sum("waiting for a 3D position fix" in line for line in comp.lines) == 1, comp.text
    armed = plant.wait_for(r"t=[0-9.]+ s: armed", 5)
    assert float(armed.split("t=")[1].split(" s")[0]) >= fix_time
    r = node_tests.load_result(result)
    t, p = r["time"], r["position"]
    up = np.nonzero(p[:, 2] < -0.05)[0]
    assert len(up) and t[up[0]] > fix_time, (t[up[0]], fix_time)  # no take-off without the fix
    hold = (t > fix_time + 6.0) & (t < fix_time + 7.9)
    assert hold.any() and np.max(np.linalg.norm(p[hold] - (0.0, 0.0, -5.0), axis=1)) < 0.15
    assert not r["crashed"]
