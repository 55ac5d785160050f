"""``eigenquad replay --mode controller``: the eigenaxis controller fed a recorded flight, beside
what the autopilot commanded, on the shared PX4 ULog, the ArduPilot DataFlash log and a ``fly``
log (where the autopilot *is* our controller: the replay must command what it commanded)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from eigenquad_core import link

ROOT = Path(__file__).resolve().parent.parent
from harness import LOGS as SHARED  # noqa: E402
from harness import replay_json, run_cli  # noqa: E402

ULOG = SHARED / "real_px4_quad_fmuv6c_battery_brownout.ulg"
DATAFLASH = SHARED / "sitl_arducopter_guided_cweekiat_00000006.BIN"


def controller_json(log, *extra: str) -> dict:
    return replay_json(log, "controller", *extra)


def assert_finite_metrics(m: dict, motors: int) -> None:
    assert len(m["motors"]) == motors and len(m["moments"]) == 3
    for row in m["motors"] + m["moments"]:
        assert math.isfinite(row["correlation"]) and -1.0 <= row["correlation"] <= 1.0, row
        assert math.isfinite(row["rms_difference"]) and row["rms_difference"] >= 0.0, row
    assert m["compared_samples"] > 100


@pytest.fixture(scope="module")
def fly_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("ctl") / "step.tlog"
    r = run_cli("fly", "--scenario", "step", "--log", str(path))
    assert r.returncode == 0, r.stderr[-2000:]
    return path


def test_on_our_own_flight_the_replay_commands_what_the_controller_commanded(fly_log, tmp_path):
    png = tmp_path / "ctl.png"
    m = controller_json(fly_log, "--airframe", "default", "--plot", str(png))
    assert_finite_metrics(m, 4)
    assert m["state"] == "estimate" and m["setpoints"]["position"] == m["ticks"]
    for row in m["motors"]:
        assert row["correlation"] > 0.9, row
        assert row["rms_difference"] < 0.05, row  # of a 0..1 command
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("log, airframe", [(ULOG, "px4-fmuv6c-example"),
                                           (DATAFLASH, "px4-fmuv6c-example")])
def test_metrics_and_plot_on_the_px4_and_ardupilot_logs(log, airframe, tmp_path):
    png = tmp_path / "ctl.png"
    m = controller_json(log, "--airframe", airframe, "--plot", str(png))
    assert_finite_metrics(m, 4)
    assert m["span_s"][1] - m["span_s"][0] > 30.0  # the flight, not a moment of it
    assert png.stat().st_size > 10_000


def test_a_log_without_motor_outputs_is_one_line_and_status_2(tmp_path):
    path = tmp_path / "nomotors.tlog"
    with link.TlogWriter(path, link.make_mav(1, 1)) as tlog:
        for k in range(20):
            tlog.write(0.1 * k, link.heartbeat(2, 3, 0, 4))
            tlog.write(0.1 * k, link.attitude_quaternion(0.1 * k, (1.0, 0.0, 0.0, 0.0),
                                                         (0.0, 0.0, 0.0)))
    r = run_cli("replay", str(path), "--mode", "controller")
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert "no motors in the log" in last and str(path) in last
    assert "Traceback" not in r.stderr
