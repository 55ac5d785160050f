"""``eigenquad replay --mode plant``: the plant driven by a log's motor outputs over restarted
1 s windows, against the recorded attitude and rates.  On a ``fly`` log of the default airframe
the model is the vehicle's own: the replay must reproduce the recorded attitude."""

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


def plant_json(log, *extra: str) -> dict:
    return replay_json(log, "plant", *extra)


def assert_finite(m: dict) -> None:
    for key in ("attitude_error_deg", "attitude_max_deg", "rate_error_dps"):
        v = m[key]
        assert math.isfinite(v["median"]) and math.isfinite(v["worst"]), key
        assert 0.0 <= v["median"] <= v["worst"], key
    assert m["attitude_max_deg"]["worst"] <= 180.0 + 1e-9  # an angle between two attitudes


@pytest.fixture(scope="module")
def fly_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("plant") / "step.tlog"
    r = run_cli("fly", "--scenario", "step", "--log", str(path))
    assert r.returncode == 0, r.stderr[-2000:]
    return path


def test_our_plant_reproduces_our_flight_to_a_degree_per_window(fly_log, tmp_path):
    png = tmp_path / "plant.png"
    m = plant_json(fly_log, "--airframe", "default", "--plot", str(png))
    assert_finite(m)
    assert m["windows"] >= 5  # the 6 s step flight in 1 s windows
    assert m["attitude_error_deg"]["median"] <= 1.0
    assert m["rate_error_dps"]["median"] <= 5.0
    assert png.stat().st_size > 10_000


def test_a_wrong_airframe_explains_our_flight_worse(fly_log):
    """The figure measures the model: the heavy airframe flown on this flight's motors drifts
    far more than the airframe that flew it."""
    right = plant_json(fly_log, "--airframe", "default")
    wrong = plant_json(fly_log, "--airframe", "heavy-x")
    assert wrong["attitude_error_deg"]["median"] > 5 * max(right["attitude_error_deg"]["median"],
                                                             0.1)


@pytest.mark.parametrize("log", [ULOG, DATAFLASH])
def test_metrics_and_plot_on_the_px4_and_ardupilot_logs(log, tmp_path):
    png = tmp_path / "plant.png"
    m = plant_json(log, "--airframe", "px4-fmuv6c-example", "--plot", str(png))
    assert_finite(m)
    assert m["windows"] > 30
    assert png.stat().st_size > 10_000


def test_a_log_without_motor_outputs_is_one_line_and_status_2(tmp_path):
    path = tmp_path / "nomotors.tlog"
    with link.TlogWriter(path, link.make_mav(1, 1)) as tlog:
        for k in range(20):
            tlog.write(0.1 * k, link.heartbeat(2, 3, 0, 4))
    r = run_cli("replay", str(path), "--mode", "plant")
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert "the plant mode needs" in last and str(path) in last
    assert "Traceback" not in r.stderr
