"""True north: the magnetic field from the World Magnetic Model at home, the declination at the fix.

The plant's magnetometer measures WMM2025's field at the scenario's home; the estimator refers the
magnetometer's heading to true north with the same model's declination at its position fix (as
PX4's EKF2 does).  Where the declination is 15°, a flight that holds yaw 0 must point to true
north, not 15° off, in-process and over MAVLink with the real processes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from harness import fly_pair

from eigenquad.sim import fly
from eigenquad_core import environment
from eigenquad_core import quaternion as quat
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe
from sitl_plant.plant import Plant

ROOT = Path(__file__).resolve().parent.parent
SEATTLE = (47.6205, -122.3493, 50.0)  # deg, deg, m MSL: the Space Needle, declination ≈ 15° E
QUEBEC = (46.81, -71.21, 50.0)  # Québec City, declination ≈ 15° W
SYDNEY = (-33.87, 151.21, 10.0)
HOLD_FROM = 20.0  # s: the heading is judged after this long


def _yaw_deg(attitude) -> np.ndarray:
    return np.degrees([quat.as_euler(tuple(q))[2] for q in attitude])


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _takeoff_at(home, duration=HOLD_FROM + 2.0):
    """The shipped take-off (a cold start at rest: heading from the magnetometer), at ``home``."""
    return dataclasses.replace(load_scenario("takeoff"), home=home, duration=duration)


# --- the model ------------------------------------------------------------------------------------


def test_model_gives_the_published_field_shape():
    """Declinations of known places (pygeomag documents 15.07° at the Space Needle in 2025.25;
    it drifts by about -0.1° a year), a total field of 0.25-0.65 gauss (the Earth's surface
    field), pointing north, and down in the northern hemisphere, up in the southern."""
    assert math.degrees(environment.declination(*SEATTLE)) == pytest.approx(15.0, abs=0.3)
    assert math.degrees(environment.declination(*QUEBEC)) == pytest.approx(-14.9, abs=0.3)
    assert math.degrees(environment.declination(*environment.DEFAULT_HOME)) == \
        pytest.approx(3.5, abs=0.4)
    for home, down in ((SEATTLE, 1), (QUEBEC, 1), (SYDNEY, -1)):
        n, e, d = environment.field_ned(*home)
        assert 0.25 < math.sqrt(n * n + e * e + d * d) < 0.65
        assert n > 0 and d * down > 0


def test_declination_cache_evaluates_again_only_after_a_long_move():
    cache = environment.DeclinationCache()
    first = cache.at(*SEATTLE)
    assert first == environment.declination(*SEATTLE)
    lat, lon, alt = SEATTLE
    near = (lat + 0.05, lon, alt)  # 5.6 km north: within the cache's reach
    assert cache.at(*near) == first != environment.declination(*near)
    far = (lat + 1.0, lon + 1.0, alt)  # 130 km away: evaluated there
    assert cache.at(*far) == environment.declination(*far) != first


# --- flights --------------------------------------------------------------------------------------


@pytest.mark.parametrize("home", [SEATTLE, QUEBEC], ids=["seattle", "quebec"])
def test_in_process_heading_is_true_north_where_the_declination_is_15_degrees(home):
    scenario = _takeoff_at(home)
    airframe = load_airframe("default")
    # The magnetometer really points 15° away from true north there (else this proves nothing).
    field = Plant.from_scenario(scenario, airframe, 0).imu.field_ned
    assert abs(math.degrees(math.atan2(field[1], field[0]))) == pytest.approx(15.0, abs=0.5)
    flight = fly(scenario, airframe, seed=0)
    d = flight.data
    late = d["time"] >= HOLD_FROM
    true_yaw = _yaw_deg(d["attitude"][late])
    est_yaw = _yaw_deg(d["est_attitude"][late])
    assert not flight.crashed
    assert np.max(np.abs(_wrap_deg(est_yaw - true_yaw))) <= 1.0  # the estimate: true north
    assert np.max(np.abs(_wrap_deg(true_yaw))) <= 1.0  # the vehicle holds the set-point's yaw 0


def test_a_scenario_declination_turns_the_field_for_both_processes():
    """``declination = -40`` (degrees): the plant's field turned there, strength and inclination
    kept; the estimator takes it instead of the model's, and heading stays true north."""
    scenario = dataclasses.replace(_takeoff_at(environment.DEFAULT_HOME),
                                   declination=math.radians(-40.0))
    airframe = load_airframe("default")
    field = Plant.from_scenario(scenario, airframe, 0).imu.field_ned
    model = environment.field_ned(*environment.DEFAULT_HOME)
    assert math.degrees(math.atan2(field[1], field[0])) == pytest.approx(-40.0, abs=1e-9)
    assert math.dist(field, (0, 0, 0)) == pytest.approx(math.dist(model, (0, 0, 0)), rel=1e-12)
    assert field[2] == model[2]
    flight = fly(scenario, airframe, seed=0)
    late = flight.data["time"] >= HOLD_FROM
    assert np.max(np.abs(_wrap_deg(_yaw_deg(flight.data["attitude"][late])))) <= 1.0


def test_networked_heading_is_true_north_where_the_declination_is_15_degrees(tmp_path):
    """The real plant and companion processes read one scenario with ``home`` in Seattle: the
    plant measures the field there, the companion takes the declination at its HIL_GPS fixes."""
    text = (ROOT / "eigenquad_core" / "scenarios" / "takeoff.toml").read_text()
    text = re.sub(r"(?m)^duration = [0-9.]+", f"duration = {HOLD_FROM + 2.0}", text)
    text = text.replace("ground = 0.0", "home = [{}, {}, {}]\nground = 0.0".format(*SEATTLE), 1)
    scenario, result = tmp_path / "seattle.toml", tmp_path / "seattle.npz"
    scenario.write_text(text)
    fly_pair(["--scenario", str(scenario), "--result", str(result)],
             ["--scenario", str(scenario)])
    with np.load(result) as r:
        t, attitude, crashed = r["time"], r["attitude"], bool(r["crashed"])
    late = (t >= HOLD_FROM) & (t < HOLD_FROM + 2.0)  # the disarm at the end is not flight
    assert not crashed and late.sum() >= 150
    assert np.max(np.abs(_wrap_deg(_yaw_deg(attitude[late])))) <= 1.0


# --- bad input ------------------------------------------------------------------------------------


HOVER = (ROOT / "eigenquad_core" / "scenarios" / "hover.toml").read_text()
BAD_HOMES = {
    "latitude": ("[91.0, 0.0, 0.0]", "latitude"),
    "longitude": ("[45.0, -181.0, 0.0]", "longitude"),
    "two numbers": ("[45.0, 10.0]", "3 numbers"),
    "text": ('"Seattle"', "3 numbers"),
}


BAD_DECLINATIONS = {
    "above 180": ("181.0", "outside"),
    "below -180": ("-180.5", "outside"),
    "text": ('"east"', "number"),
}
BAD = {**{f"home {k}": ("home", *v) for k, v in BAD_HOMES.items()},
       **{f"declination {k}": ("declination", *v) for k, v in BAD_DECLINATIONS.items()}}


@pytest.mark.parametrize("command", ["sim", "plant"])
@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_home_or_declination_is_one_line_naming_file_and_key_exit_2(tmp_path, command, case):
    key, value, problem = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(HOVER.replace("ground = 0.0", f"{key} = {value}\nground = 0.0", 1))
    run = subprocess.run([sys.executable, "-m", "eigenquad.cli", command, "--scenario",
                          str(path)], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1, run.stderr
    assert str(path) in lines[0] and key in lines[0] and problem in lines[0]
