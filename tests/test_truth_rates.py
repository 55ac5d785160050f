"""Truth mode measures body rates with the gyro, and notices a state message in another convention.

``eigenquad companion --estimator truth`` takes attitude, position and velocity from the
simulator's HIL_STATE_QUATERNION and body rates from HIL_SENSOR's gyro.  The plant's test option
``--state-rates flu`` emulates a simulator whose state message carries FLU rates (pitch and yaw
rate of the wrong sign for FRD): the companion must fly it exactly as the FRD plant, and say so
once (a line and a STATUSTEXT) for it, never for the FRD plant.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from harness import fly_pair

from companion.truth import SUSTAIN, RateCheck

ROOT = Path(__file__).resolve().parent.parent
WARNING = "rates disagree with the HIL_SENSOR gyro"
GOAL = (2.0, 0.0, -10.0)  # the shipped step's goal: 2 m north, facing east


def _flu(w):
    return (w[0], -w[1], -w[2])


# --- the check ------------------------------------------------------------------------------------


def test_rate_check_flags_flu_rates_once_while_turning():
    check = RateCheck()
    turning = (0.1, 0.2, 1.0)  # rad/s, a yaw turn
    said = [check.update(_flu(turning), turning) for _ in range(10 * SUSTAIN)]
    assert said.index(True) == SUSTAIN - 1 and sum(said) == 1


def test_rate_check_is_silent_on_noise_lag_and_pure_roll():
    rng = np.random.default_rng(3)
    check = RateCheck()
    # Hover: gyro noise and bias ten times the shipped airframes' (0.003 and 0.005 rad/s), in FLU.
    for _ in range(20_000):
        gyro = tuple(0.05 + 0.03 * rng.standard_normal(3))
        assert not check.update(_flu(gyro), gyro)
    # A flip at 20 rad/s² peaking at 10 rad/s, the state message 4 ms (one tick) late.
    for k in range(1000):
        t = k * 1e-3
        rate = 10.0 * math.sin(2.0 * t)
        late = 10.0 * math.sin(2.0 * (t - 0.004))
        assert not check.update((late, 0.3 * late, 0.0), (rate, 0.3 * rate, 0.0))
    # A pure roll reads the same in FLU and FRD.
    for _ in range(1000):
        assert not check.update(_flu((3.0, 0.0, 0.0)), (3.0, 0.0, 0.0))
    # Disagreements broken by an agreeing sample before SUSTAIN in a row never add up.
    turning = (0.2, 0.3, 1.0)
    for k in range(1000):
        assert not check.update(turning if k % (SUSTAIN - 1) == 0 else _flu(turning), turning)
    assert not check.disagree


# --- flights over MAVLink -------------------------------------------------------------------------


def _fly_truth(tmp_path, state_rates: str) -> dict:
    """The shipped step (2 m north, 90° turn) flown by the real plant and companion processes in
    truth mode; the plant's true state, the companion's stderr and STATUSTEXTs."""
    result, tlog = tmp_path / f"{state_rates}.npz", tmp_path / f"{state_rates}.tlog"
    comp_err, _ = fly_pair(["--scenario", "step", "--result", str(result), "--state-rates",
                            state_rates],
                           ["--scenario", "step", "--estimator", "truth", "--log", str(tlog)])
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    texts = []
    while (m := conn.recv_match(type="STATUSTEXT")) is not None:
        texts.append(m.text)
    with np.load(result) as r:
        flown = r["time"] <= 6.0  # the scenario; the disarm at its end is not flight
        return {"time": r["time"][flown], "position": r["position"][flown],
                "attitude": r["attitude"][flown], "crashed": bool(r["crashed"]),
                "stderr": comp_err, "statustext": texts}


def _settle(t, distance, band) -> float:
    """Time after the step (t = 1 s) from which the distance stays within ``band``."""
    outside = np.nonzero(distance > band)[0]
    if not len(outside):
        return 0.0
    return math.inf if outside[-1] + 1 == len(t) else float(t[outside[-1] + 1] - 1.0)


def _figures(f) -> dict:
    p, t = f["position"], f["time"]
    distance = np.linalg.norm(p - np.array(GOAL), axis=1)
    w, x, y, z = f["attitude"][-1]
    yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return {"settle": _settle(t, distance, 0.05), "final": float(distance[-1]), "yaw": yaw}


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("truth")
    return {rates: _fly_truth(tmp, rates) for rates in ("frd", "flu")}


def test_truth_mode_flies_frd_and_flu_state_rates_the_same(flights):
    for f in flights.values():
        assert not f["crashed"]
    frd, flu = (_figures(flights[k]) for k in ("frd", "flu"))
    for figures in (frd, flu):
        assert figures["final"] <= 0.05 and abs(figures["yaw"] - 90.0) <= 2.0
        assert figures["settle"] <= 3.0
    assert abs(frd["settle"] - flu["settle"]) <= 0.05
    n = min(len(flights["frd"]["time"]), len(flights["flu"]["time"]))
    diff = flights["frd"]["position"][:n] - flights["flu"]["position"][:n]
    assert np.max(np.abs(diff)) <= 0.02  # the same flight, within the sensors' noise


def test_truth_mode_warns_once_for_flu_state_rates_and_never_for_frd(flights):
    assert WARNING not in flights["frd"]["stderr"]
    assert not any("disagree" in t for t in flights["frd"]["statustext"])
    assert flights["flu"]["stderr"].count(WARNING) == 1
    assert sum("disagree" in t for t in flights["flu"]["statustext"]) == 1
