"""Scenario files: the shipped ones load, units convert, and every bad file names file and key."""

from __future__ import annotations

import itertools
import math
import textwrap

import numpy
import pytest

from eigenquad_core import quaternion
from eigenquad_core.config import ConfigError, shipped_names
from eigenquad_core.scenario import load_scenario

SHIPPED = ("hover", "step", "takeoff", "flip", "yaw", "tumble", "attitude", "mission")


def test_every_scenario_is_shipped():
    assert set(SHIPPED) <= set(shipped_names("eigenquad_core", "scenarios"))


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_loads(name):
    sc = load_scenario(name)
    assert sc.duration > 0.0
    assert sc.setpoints[0].t <= 0.0
    assert all(a.t <= b.t for a, b in itertools.pairwise(sc.setpoints))
    assert all(sp.t <= sc.duration for sp in sc.setpoints)
    for sp in sc.setpoints:
        assert (sp.position is None) != (sp.attitude is None)
        if sp.attitude is not None:
            assert math.isclose(math.sqrt(sum(c * c for c in sp.attitude)), 1.0, abs_tol=1e-12)
    assert sc.initial.position[2] <= sc.ground
    assert sc.source.endswith(f"{name}.toml")


def test_load_by_path_equals_load_by_name():
    sc = load_scenario("hover")
    assert load_scenario(sc.source) == sc


def test_flip_is_half_a_turn_about_x():
    q = load_scenario("flip").initial.attitude
    assert abs(q[1]) == pytest.approx(1.0, abs=1e-12)
    assert q[0] == pytest.approx(0.0, abs=1e-12)


def test_yaw_degrees_become_radians():
    step = load_scenario("step")
    assert step.setpoints[1].yaw == pytest.approx(math.pi / 2)
    assert step.setpoints[1].position == (2.0, 0.0, -10.0)
    assert load_scenario("yaw").setpoints[1].yaw == pytest.approx(math.radians(179.0))


def test_attitude_setpoint():
    sc = load_scenario("attitude")
    sp = sc.setpoint_at(1.0)
    assert sp.position is None and sp.thrust is None and not sp.land
    expected = quaternion.from_euler(*(math.radians(a) for a in (40.0, -30.0, 60.0)))
    assert sp.attitude == pytest.approx(expected)
    assert sp.yaw == pytest.approx(math.radians(60.0))
    assert quaternion.as_euler(sp.attitude) == pytest.approx(
        tuple(math.radians(a) for a in (40.0, -30.0, 60.0)))


def test_setpoint_at_picks_the_last_started():
    sc = load_scenario("mission")
    times = [sp.t for sp in sc.setpoints]
    assert times == [0.0, 0.5, 5.0, 10.0, 15.0, 20.0]
    assert sc.setpoint_at(-1.0) is sc.setpoints[0]
    assert sc.setpoint_at(0.0) is sc.setpoints[0]
    assert sc.setpoint_at(0.49) is sc.setpoints[0]
    assert sc.setpoint_at(0.5) is sc.setpoints[1]
    assert sc.setpoint_at(7.0).position == (5.0, 0.0, -5.0)
    assert sc.setpoint_at(7.0).yaw == pytest.approx(math.pi / 2)
    assert sc.setpoint_at(12.0).position == (5.0, 5.0, -5.0)
    assert sc.setpoint_at(100.0) is sc.setpoints[-1]
    assert sc.setpoints[-1].land and not any(sp.land for sp in sc.setpoints[:-1])


def test_positions_at_is_setpoint_at_for_every_time():
    sc = load_scenario("mission")
    times = [-1.0, 0.0, 0.49, 0.5, 4.999, 5.0, 7.0, 12.0, 20.0, 100.0]
    expected = [sc.setpoint_at(t).position for t in times]
    assert sc.positions_at(times).tolist() == [list(p) for p in expected]
    mixed = load_scenario("attitude")  # a hover, then an attitude set-point from 0.5 s
    at = mixed.positions_at([0.0, 1.0])
    assert at[0].tolist() == [0.0, 0.0, -30.0] and numpy.isnan(at[1]).all()


def test_ground_starts():
    for name in ("takeoff", "mission"):
        init = load_scenario(name).initial
        assert init.motors == "stopped"
        assert init.position == (0.0, 0.0, 0.0)
    assert load_scenario("takeoff").setpoint_at(0.5).position == (0.0, 0.0, -5.0)


def test_fixed_initial_state_draws_nothing():
    init = load_scenario("hover").initial
    rng = numpy.random.default_rng(3)
    state = rng.bit_generator.state
    assert init.realize(rng) == (quaternion.IDENTITY, (0.0, 0.0, 0.0))
    assert rng.bit_generator.state == state


def test_tumble_realize_is_seeded_and_valid():
    init = load_scenario("tumble").initial
    assert init.attitude is None and init.body_rates is None
    assert init.rate_magnitude == 5.0
    a = init.realize(numpy.random.default_rng(42))
    b = init.realize(numpy.random.default_rng(42))
    c = init.realize(numpy.random.default_rng(43))
    assert a == b
    assert a != c
    q, rates = a
    assert len(q) == 4 and len(rates) == 3
    assert math.sqrt(sum(x * x for x in q)) == pytest.approx(1.0, abs=1e-12)
    assert math.sqrt(sum(w * w for w in rates)) == pytest.approx(5.0, abs=1e-12)
    assert all(isinstance(x, float) for x in (*q, *rates))


# ---- bad files ------------------------------------------------------------------------------

GOOD = """\
name = "test"
duration = 5.0
[initial]
position = [0.0, 0.0, -10.0]
attitude = [0.0, 0.0, 0.0]
motors = "hover"
[[setpoint]]
t = 0.0
position = [0.0, 0.0, -10.0]
"""

BAD = {
    "missing duration": (GOOD.replace("duration = 5.0\n", ""), "duration", "missing"),
    "missing initial position": (GOOD.replace("position = [0.0, 0.0, -10.0]\nattitude", "attitude"),
                                 "initial.position", "missing"),
    "wrong type": (GOOD.replace("duration = 5.0", 'duration = "5"'), "duration", "number"),
    "wrong vector length": (GOOD.replace("[0.0, 0.0, 0.0]", "[0.0, 0.0]"),
                            "initial.attitude", "3 numbers"),
    "unknown top key": ('colour = "red"\n' + GOOD, "colour", "unknown key"),
    "unknown initial key": (GOOD.replace('motors = "hover"', 'motors = "hover"\nspeed = 1.0'),
                            "initial.speed", "unknown key"),
    "unknown setpoint key": (GOOD + "yaw_deg = 3.0\n", "setpoint[0].yaw_deg", "unknown key"),
    "decreasing t": (GOOD + "[[setpoint]]\nt = 2.0\nposition = [1.0, 0.0, -10.0]\n"
                     "[[setpoint]]\nt = 1.0\nposition = [2.0, 0.0, -10.0]\n",
                     "setpoint[2].t", "decrease"),
    "first t after zero": (GOOD.replace("t = 0.0", "t = 1.0"), "setpoint[0].t", "t = 0"),
    "t after duration": (GOOD + "[[setpoint]]\nt = 6.0\nposition = [1.0, 0.0, -10.0]\n",
                         "setpoint[1].t", "end"),
    "position and attitude": (GOOD + "attitude = [10.0, 0.0, 0.0]\n", "setpoint[0].position",
                              "only one"),
    "neither position nor attitude": (GOOD + "[[setpoint]]\nt = 1.0\nyaw = 3.0\n",
                                      "setpoint[1].position", "give one of"),
    "thrust with position": (GOOD + "thrust = 10.0\n", "setpoint[0].thrust", "attitude"),
    "negative thrust": (GOOD + "[[setpoint]]\nt = 1.0\nattitude = [0.0, 0.0, 0.0]\n"
                        "thrust = -1.0\n", "setpoint[1].thrust", "positive"),
    "bad thrust word": (GOOD + '[[setpoint]]\nt = 1.0\nattitude = [0.0, 0.0, 0.0]\n'
                        'thrust = "full"\n', "setpoint[1].thrust", "hover"),
    "yaw with attitude": (GOOD + "[[setpoint]]\nt = 1.0\nattitude = [0.0, 0.0, 0.0]\n"
                          "yaw = 10.0\n", "setpoint[1].yaw", "position set-point"),
    "land with attitude": (GOOD + "[[setpoint]]\nt = 1.0\nattitude = [0.0, 0.0, 0.0]\n"
                           "land = true\n", "setpoint[1].land", "position set-point"),
    "land not a bool": (GOOD + "land = 1\n", "setpoint[0].land", "true or false"),
    "negative duration": (GOOD.replace("duration = 5.0", "duration = -1.0"), "duration",
                          "positive"),
    "zero duration": (GOOD.replace("duration = 5.0", "duration = 0.0"), "duration", "positive"),
    "angles and quaternion": (GOOD.replace('motors', 'quaternion = [1.0, 0.0, 0.0, 0.0]\nmotors'),
                              "initial.quaternion", "not both"),
    "zero quaternion": (GOOD.replace("attitude = [0.0, 0.0, 0.0]",
                                     "quaternion = [0.0, 0.0, 0.0, 0.0]"),
                        "initial.quaternion", "nonzero"),
    "bad attitude word": (GOOD.replace("[0.0, 0.0, 0.0]", '"level"'), "initial.attitude",
                          "random"),
    "bad motors": (GOOD.replace('"hover"', '"idle"'), "initial.motors", "one of"),
    "negative rate magnitude": (GOOD.replace('motors', 'body_rates = -1.0\nmotors'),
                                "initial.body_rates", "at least 0"),
    "stopped in the air": (GOOD.replace('"hover"', '"stopped"'), "initial.position", "ground"),
    "stopped and moving": (GOOD.replace("-10.0]\nattitude", "0.0]\nattitude")
                           .replace('motors = "hover"',
                                    'motors = "stopped"\nvelocity = [0.0, 0.0, -1.0]'),
                           "initial.velocity", "zero velocity"),
    "stopped and spinning": (GOOD.replace("-10.0]\nattitude", "0.0]\nattitude")
                             .replace('motors = "hover"', 'motors = "stopped"\nbody_rates = 2.0'),
                             "initial.body_rates", "zero body rates"),
    "start below the ground": (GOOD.replace("-10.0]\nattitude", "1.0]\nattitude"),
                               "initial.position", "below the ground"),
    "setpoint below the ground": (GOOD + "[[setpoint]]\nt = 1.0\nposition = [0.0, 0.0, 2.0]\n",
                                  "setpoint[1].position", "below the ground"),
    "no setpoints": (GOOD[:GOOD.index("[[setpoint]]")], "setpoint", "missing"),
}


def _write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def test_good_base_file_loads(tmp_path):
    sc = load_scenario(str(_write(tmp_path, GOOD, "good.toml")))
    assert sc.name == "test" and sc.ground == 0.0
    assert sc.initial.velocity == (0.0, 0.0, 0.0)
    assert sc.initial.body_rates == (0.0, 0.0, 0.0) and sc.initial.rate_magnitude == 0.0
    assert sc.setpoints[0].yaw == 0.0 and not sc.setpoints[0].land


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_file_names_file_and_key(tmp_path, case):
    text, key, words = BAD[case]
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(str(path))
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert info.value.key == key
    assert words in info.value.problem, message


def test_bad_toml_syntax_names_the_file(tmp_path):
    path = _write(tmp_path, GOOD.replace("duration = 5.0", "duration = = 5.0"))
    with pytest.raises(ConfigError) as info:
        load_scenario(str(path))
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    assert "not valid TOML" in message and "line 2" in message


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_scenario(str(tmp_path / "absent.toml"))
    with pytest.raises(ConfigError, match="shipped: .*hover"):
        load_scenario("no-such-scenario")


def test_quaternion_is_normalized_and_ground_moves(tmp_path):
    text = """\
name = "raised"
duration = 3.0
ground = -2.0
[initial]
position = [0.0, 0.0, -2.0]
quaternion = [0.0, 2.0, 0.0, 0.0]
motors = "stopped"
[[setpoint]]
t = -0.5
position = [0.0, 0.0, -4.0]
"""
    sc = load_scenario(str(_write(tmp_path, text, "q.toml")))
    assert sc.ground == -2.0
    assert sc.initial.position == (0.0, 0.0, -2.0)
    assert sc.initial.attitude == (0.0, 1.0, 0.0, 0.0)
    assert sc.setpoint_at(0.0) is sc.setpoints[0]


def test_thrust_in_newtons_and_equal_times(tmp_path):
    text = GOOD + ("[[setpoint]]\nt = 1.0\nquaternion = [1.0, 0.0, 0.0, 1.0]\nthrust = 12.5\n"
                   "[[setpoint]]\nt = 1.0\nposition = [1.0, 0.0, -10.0]\n")
    sc = load_scenario(str(_write(tmp_path, text, "t.toml")))
    sp = sc.setpoints[1]
    assert sp.thrust == 12.5
    assert sp.yaw == pytest.approx(math.pi / 2)
    assert sc.setpoint_at(1.0) is sc.setpoints[2]
