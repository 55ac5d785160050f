"""``eigenquad replay`` on the shared real logs: vehicle, duration and message counts checked
against pymavlink / pyulog / DFReader read directly here, damage reported, every frame kept."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest

from eigenquad_core.flightlog import read_log
from eigenquad_core.quaternion import as_euler_array

os.environ.setdefault("MAVLINK20", "1")
from harness import LOGS  # noqa: E402
from pymavlink import DFReader, mavutil  # noqa: E402

TLOGS = sorted(LOGS.glob("*.tlog"))
DRONEKIT = LOGS / "real_arducopter_quad_3dr_dronekit_flight_replay.tlog"
SQUILTER = LOGS / "real_arducopter_quad_stabilize_kresge01_squilter.tlog"
SITL = LOGS / "sitl_arducopter_guided_takeoff_ahmadkhanfar.tlog"
ULOG = LOGS / "real_px4_quad_fmuv6c_battery_brownout.ulg"
BIN = LOGS / "sitl_arducopter_guided_cweekiat_00000006.BIN"



def replay_cli(*args, timeout=120):
    """Run ``eigenquad replay`` as a user does; (exit status, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "eigenquad.cli", "replay", *map(str, args)],
                       capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def pymavlink_truth(path):
    """What pymavlink itself reads: valid message count, bad data count, the vehicle's
    HEARTBEAT type, and the duration on its boot clock (steps back > 1 s split segments)."""
    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    counts, boots, types, last_stamp = Counter(), [], Counter(), None
    while (msg := m.recv_match()) is not None:
        counts[msg.get_type()] += 1
        if msg.get_type() == "BAD_DATA":
            continue
        last_stamp = msg._timestamp
        if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
            continue
        if msg.get_type() == "HEARTBEAT":
            types[msg.type] += 1
        if hasattr(msg, "time_boot_ms"):
            boots.append(msg.time_boot_ms * 1e-3)
    segments, start, prev_max = [], boots[0], boots[0]
    for i, b in enumerate(boots[1:], 1):
        if b < boots[i - 1] - 1.0 and np.median(boots[i:i + 5]) < prev_max - 1.0:
            segments.append(prev_max - start)
            start = prev_max = b
        prev_max = max(prev_max, b)
        start = min(start, b)
    segments.append(prev_max - start)
    valid = sum(v for k, v in counts.items() if k != "BAD_DATA")
    return {"valid": valid, "bad": counts["BAD_DATA"], "type": types.most_common(1)[0][0],
            "duration": sum(segments), "resets": len(segments) - 1, "last_stamp": last_stamp}


@pytest.fixture(scope="module", params=TLOGS, ids=lambda p: p.name)
def tlog_case(request):
    return request.param, read_log(str(request.param)), pymavlink_truth(request.param)


def test_tlog_inspect_agrees_with_pymavlink(tlog_case):
    path, log, truth = tlog_case
    assert log.format == "tlog"
    assert log.vehicle == mavutil.mavlink.enums["MAV_TYPE"][truth["type"]].name[9:].lower()
    assert log.vehicle == "quadrotor"
    assert log.autopilot == "ardupilotmega"
    # every message pymavlink finds valid, and the same bad packets
    assert log.messages >= truth["valid"]
    assert log.messages == truth["valid"]
    assert log.bad_packets == truth["bad"]
    assert abs(log.duration_s - truth["duration"]) < 0.01
    assert len(log.clock_resets) == truth["resets"]
    # receive times sorted, in file order, the last one pymavlink's last
    assert np.all(np.diff(log.frame_t) >= 0)
    assert abs(log.frame_t[-1] + log.frames.stamp_us[0] * 1e-6 - truth["last_stamp"]) < 1e-5


def test_tlog_series_are_physical(tlog_case):
    path, log, truth = tlog_case
    att = log.series["attitude"]
    assert np.allclose(np.linalg.norm(att["q"], axis=1), 1.0, atol=1e-9)
    assert np.all(np.diff(att["t"]) >= 0)
    # ArduPilot's own Euler angles come back from the quaternion (ATTITUDE is the source)
    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    first = m.recv_match(type="ATTITUDE")
    assert np.allclose(as_euler_array(att["q"][:1])[0], (first.roll, first.pitch, first.yaw),
                       atol=1e-6)
    u = log.series["motors"]["u"]
    assert u.shape[1] == 4 and u.min() >= 0.0 and u.max() <= 1.0
    armed = log.armed_periods
    assert armed, "every shared log has the vehicle armed at some point"
    if armed and "position" in log.series:
        # the vehicle is only in the air while armed
        for p in log.in_air_periods:
            assert any(a["start_s"] <= p["start_s"] and p["end_s"] <= a["end_s"] + 1e-9
                       for a in armed)
    # a resting vehicle measures about 1 g of specific force
    acc = np.linalg.norm(log.series["imu"]["accel"], axis=1)
    assert 8.5 < np.median(acc) < 11.0


def test_dronekit_damage_is_all_reported_and_nothing_good_is_lost():
    log = read_log(str(DRONEKIT))
    assert log.bad_ids == {142: 1314}  # an old dialect's message, as SOURCES.md says
    assert log.truncated and "HEARTBEAT" in log.truncated
    assert len(log.clock_resets) == 1  # the autopilot's boot clock steps back once
    reset = log.clock_resets[0]
    assert reset["to_s"] < reset["from_s"] - 100
    # the duration does not fold the step back in, nor count the silent end of the file
    assert log.duration_s < log.span_s
    # every byte is accounted for: valid records + skipped = the file
    f = log.frames
    assert int((f.size + 8).sum()) + log.skipped_bytes == DRONEKIT.stat().st_size
    # modes as ArduPilot names them (pymavlink's mode mapping)
    names = {m["mode"] for m in log.modes}
    assert {"STABILIZE", "LOITER", "AUTO", "RTL"} <= names
    assert names <= set(mavutil.mode_mapping_bynumber(2).values())


@pytest.mark.parametrize("path", [DRONEKIT, SQUILTER], ids=lambda p: p.name)
def test_truncated_logs_are_read_to_the_last_whole_frame(path):
    log = read_log(str(path))
    f = log.frames
    cut = int(log.truncated.split("byte ")[1].split(":")[0])
    # the last valid record ends exactly where the cut record's timestamp starts
    assert int(f.start[-1] + f.size[-1]) == cut - 8
    assert path.stat().st_size - cut < 280


def test_ulog_against_pyulog():
    from pyulog import ULog

    u = ULog(str(ULOG))
    log = read_log(str(ULOG))
    assert (log.format, log.vehicle, log.autopilot) == ("ulog", "quadrotor", "px4")
    assert u.initial_parameters["MAV_TYPE"] == 2
    assert abs(log.duration_s - (u.last_timestamp - u.start_timestamp) * 1e-6) < 1e-6
    assert log.messages == sum(len(d.data["timestamp"]) for d in u.data_list)
    att = u.get_dataset("vehicle_attitude").data
    assert np.allclose(log.series["attitude"]["q"][:, 0], att["q[0]"], atol=1e-6)
    # actuator_motors (0..1) preferred to PWM outputs; the vehicle hovers near half throttle
    u_hover = log.series["motors"]["u"]
    assert 0.3 < np.median(u_hover[u_hover.max(axis=1) > 0.2]) < 0.7
    # hovering at about 1.2 m (SOURCES.md): the land detector's in-air period covers most of it
    air = log.in_air_periods
    assert log.in_air_source == "landed flag" and len(air) == 1
    pos = log.series["position"]
    inside = (pos["t"] > air[0]["start_s"] + 5) & (pos["t"] < air[0]["end_s"] - 5)
    assert 0.5 < -np.median(pos["pos"][inside, 2] - pos["pos"][0, 2]) < 2.0
    assert log.rates_hz["sensor_combined"] > 150


def test_dataflash_against_dfreader():
    r = DFReader.DFReader_binary(str(BIN), zero_time_base=False)
    counts, times = Counter(), []
    while (m := r.recv_msg()) is not None:
        counts[m.get_type()] += 1
        if getattr(m, "TimeUS", None) is not None:
            times.append(m.TimeUS * 1e-6)
    log = read_log(str(BIN))
    assert (log.format, log.vehicle, log.autopilot) == ("dataflash", "quadrotor", "ardupilotmega")
    assert log.messages == sum(v for k, v in counts.items() if k not in ("FMT", "FMTU"))
    assert abs(log.duration_s - (max(times) - min(times))) < 1e-6
    assert log.series["attitude"]["q"].shape == (counts["ATT"], 4)
    assert log.counts["ATT"] == counts["ATT"]
    # guided take-off: it climbs, and it is airborne only after it armed
    pos = log.series["position"]["pos"]
    assert -pos[:, 2].min() > 5.0
    assert log.in_air_periods and log.in_air_periods[0]["start_s"] >= log.armed_periods[0][
        "start_s"]
    assert [m["mode"] for m in log.modes] == ["GUIDED"]


@pytest.mark.parametrize("path,fmt", [(SITL, "tlog"), (ULOG, "ulog"), (BIN, "dataflash"),
                                      (DRONEKIT, "tlog")], ids=lambda x: getattr(x, "name", x))
def test_cli_inspect_json(path, fmt):
    code, out, err = replay_cli(path, "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["format"] == fmt and d["vehicle"] == "quadrotor"
    for key in ("autopilot", "duration_s", "messages", "bad_packets", "skipped_bytes",
                "clock_resets", "modes", "rates_hz"):
        assert key in d
    assert all(set(m) == {"mode", "start_s", "end_s"} for m in d["modes"])
    assert d["duration_s"] > 60
    if path == DRONEKIT:
        assert d["bad_packets"] == 1314 and d["bad_ids"] == {"142": 1314}
        assert d["skipped_bytes"] > 0 and len(d["clock_resets"]) == 1
        assert "bytes skipped" in err and "cut off" in err
        assert abs(d["rates_hz"]["HEARTBEAT"] - 1.0) < 0.2  # ArduPilot's 1 Hz heartbeat


def test_cli_text_plot_and_export(tmp_path):
    png, npz, csv = tmp_path / "a.png", tmp_path / "a.npz", tmp_path / "a.csv"
    code, out, err = replay_cli(SITL, "--plot", png, "--export", npz)
    assert code == 0, err
    assert "quadrotor" in out and "GUIDED" in out and "in air" in out
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    z = np.load(npz)
    assert z["attitude.q"].shape[1] == 4 and len(z["attitude.t"]) == len(z["attitude.q"])
    code, out, err = replay_cli(SITL, "--export", csv, "--from", "50", "--to", "60")
    assert code == 0, err
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("series,t,qw,qx,qy,qz")
    t = np.array([float(x.split(",")[1]) for x in lines[1:]])
    assert t.min() >= 50 and t.max() <= 60 and len(t) > 100


def test_export_csv_of_a_log_without_a_fix(tmp_path):
    """The indoor log has no position fix: its barometric height is exported and marks the
    in-air period (armed and climbing) instead."""
    csv = tmp_path / "k.csv"
    code, out, err = replay_cli(SQUILTER, "--export", csv, "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["in_air_source"] == "armed and climb" and len(d["in_air"]) >= 1
    (armed,) = d["armed"]
    assert armed["start_s"] <= d["in_air"][0]["start_s"] < d["in_air"][-1]["end_s"] <= armed[
        "end_s"]
    rows = [r.split(",") for r in csv.read_text().splitlines()]
    col = rows[0].index("up")
    heights = [float(r[col]) for r in rows[1:] if r[0] == "height"]
    assert len(heights) == d["counts"]["GLOBAL_POSITION_INT"] and max(heights) > 1.0


def test_bench_replay_runs_and_reads_as_many_messages_as_pymavlink():
    """The benchmark's figures are printed (timing is not asserted: it is the bench's job)."""
    p = subprocess.run([sys.executable, "-m", "eigenquad.cli", "bench", "replay", "--repeat",
                        "1"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rows = {}
    for line in p.stdout.split("damage:")[0].splitlines():  # the throughput table
        words = line.split()
        if line.startswith("  ") and words[0] in ("mavlogdump.py", "pymavlink", "eigenquad"):
            numbers = [w for w in words if w.replace(".", "").rstrip("x").isdigit()]
            rows[words[0]] = int(numbers[1])  # wall s, messages, msg/s, ratio
    assert rows["eigenquad"] >= rows["mavlogdump.py"] == rows["pymavlink"] == 75477
    assert "70% lost" in p.stdout or "% lost" in p.stdout
    assert "pyulog's load" in p.stdout


@pytest.mark.parametrize("path", [ULOG, BIN], ids=lambda p: p.name)
def test_attitude_setpoints_are_what_the_vehicle_tracked(path):
    """The logged attitude target and the attitude agree to a few degrees in flight (the
    autopilots track it): the setpoint series is in the same convention as the attitude."""
    from eigenquad_core import quaternion as quat

    log = read_log(str(path))
    sp, att = log.series["att_setpoint"], log.series["attitude"]
    air = log.in_air_periods[0]
    pick = np.flatnonzero((sp["t"] > air["start_s"] + 5) & (sp["t"] < air["end_s"] - 5))
    near = np.searchsorted(att["t"], sp["t"][pick]).clip(0, len(att["t"]) - 1)
    angles = [quat.angle_between(tuple(a), tuple(b))
              for a, b in zip(att["q"][near], sp["q"][pick])]
    assert np.degrees(np.median(angles)) < 3.0
    assert np.degrees(np.percentile(angles, 99)) < 30.0
