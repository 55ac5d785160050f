"""A ``fly`` log says everything: the companion's estimate and set-points (component 191), the
plant's true state (component 1, 50 Hz) and every sensor sample and motor command; and a flight
is graded from the log alone with the figures the result table printed."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eigenquad.metrics import evaluate_log
from eigenquad_core import quaternion
from eigenquad_core.flightlog import read_log
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

ROOT = Path(__file__).resolve().parent.parent
LOG_PERIOD = 0.02  # s: the log's true-state records (50 Hz), the resolution of a graded time


def fly(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
    return subprocess.run([sys.executable, "-m", "eigenquad.cli", "fly", *args], env=env,
                          capture_output=True, text=True, timeout=180)


def table(stdout: str) -> dict:
    """The result table's one row, by column header (the headers hold spaces: split on 2+)."""
    import re

    lines = [ln for ln in stdout.splitlines() if ln.strip()]
    i = next(k for k, ln in enumerate(lines) if ln.split()[:2] == ["scenario", "controller"])
    heads = re.split(r"\s{2,}", lines[i].strip())
    cells = re.split(r"\s{2,}", lines[i + 1].strip())
    return dict(zip(heads, cells))


@pytest.fixture(scope="module")
def step_flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("flightlog") / "f.tlog"
    r = fly("--scenario", "step", "--log", str(path))
    assert r.returncode == 0, r.stderr[-2000:]
    return path, table(r.stdout)


def test_fly_log_holds_estimate_setpoints_truth_sensors_and_motors(step_flight):
    path, _ = step_flight
    log = read_log(str(path))
    s = log.series
    duration = load_scenario("step").duration
    # Truth (the plant, component 1) at 50 Hz or more over the whole flight.
    for name in ("attitude", "position"):
        t = s[name]["t"]
        assert len(t) >= 50 * duration * 0.98
        assert np.max(np.diff(t)) <= LOG_PERIOD + 1e-6
    # The estimate, the set-points (component 191) and every motor command and IMU sample.
    for name in ("est_attitude", "est_position", "att_setpoint", "pos_setpoint"):
        assert len(s[name]["t"]) >= 50 * duration * 0.98, name
    assert len(s["motors"]["t"]) == pytest.approx(250 * duration, abs=3)  # every control tick
    assert len(s["imu"]["t"]) == pytest.approx(1000 * duration, abs=3)  # every IMU sample
    assert log.counts["HIL_GPS"] >= 50 * duration * 0.98
    # The estimate follows the truth: within a few cm and a degree at the same times.
    est, tru = s["est_position"], s["position"]
    truth_at = np.column_stack([np.interp(est["t"], tru["t"], tru["pos"][:, k]) for k in range(3)])
    assert np.median(np.linalg.norm(est["pos"] - truth_at, axis=1)) < 0.05
    qa, qt = s["est_attitude"], s["attitude"]
    k = np.clip(np.searchsorted(qt["t"], qa["t"]), 0, len(qt["t"]) - 1)
    angle = [quaternion.angle_between(a, b) for a, b in zip(qa["q"], qt["q"][k])]
    assert math.degrees(float(np.median(angle))) < 1.0
    # The position set-point is the scenario's step: 0 m north, then 2 m from t = 1 s.
    sp = s["pos_setpoint"]
    assert sp["pos"][sp["t"] < 0.9, 0] == pytest.approx(0.0, abs=1e-6)
    assert sp["pos"][sp["t"] > 1.1, 0] == pytest.approx(2.0, abs=1e-6)
    assert np.all((s["att_setpoint"]["thrust"] > 0) & (s["att_setpoint"]["thrust"] < 1))


def test_a_flight_graded_from_its_log_alone_matches_the_result_table(step_flight):
    path, printed = step_flight
    row = evaluate_log(read_log(str(path)), load_scenario("step"), load_airframe("default"))
    # Times within the log's resolution (and the table's rounding); the RMS within 1 %.
    for key, head in (("settle_time", "settle s"), ("heading_settle", "heading s"),
                      ("level_time", "level s")):
        assert row[key] == pytest.approx(float(printed[head]), abs=LOG_PERIOD + 0.005), key
    assert row["position_rms"] == pytest.approx(float(printed["pos rms m"]), rel=0.01)
    assert row["final_position_error"] == pytest.approx(float(printed["final pos m"]), abs=0.005)
    assert row["overshoot"] == pytest.approx(float(printed["overshoot %"]), abs=0.5)
