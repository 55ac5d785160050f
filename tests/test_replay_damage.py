"""Bad input to ``eigenquad replay``: one clear line each, exit 2 when nothing is usable, the rest
of a damaged log recovered with every skip reported; and a log we write ourselves read back in SI.
Damaged files are made in tmp_path from the clean shared SITL tlog or written with pymavlink."""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys

import numpy as np
import pytest

from eigenquad_core import tlog_frames as tf
from eigenquad_core.flightlog import read_log

os.environ.setdefault("MAVLINK20", "1")
from harness import LOGS  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402

SITL = LOGS / "sitl_arducopter_guided_takeoff_ahmadkhanfar.tlog"
ULOG = LOGS / "real_px4_quad_fmuv6c_battery_brownout.ulg"


def replay_cli(*args, timeout=120):
    p = subprocess.run([sys.executable, "-m", "eigenquad.cli", "replay", *map(str, args)],
                       capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def one_line_no_traceback(err: str) -> None:
    assert "Traceback" not in err
    assert err.strip(), "an error must say what is wrong"


@pytest.fixture(scope="module")
def clean():
    data = SITL.read_bytes()
    return data, tf.frame_file(data)


def records(clean):
    """The clean log as a list of (timestamp bytes + packet) records."""
    data, f = clean
    return [data[s - 8:s + n] for s, n in zip(f.start.tolist(), f.size.tolist())]


def test_empty_file(tmp_path):
    p = tmp_path / "empty.tlog"
    p.write_bytes(b"")
    code, out, err = replay_cli(p)
    assert code == 2 and "empty file" in err and str(p) in err
    one_line_no_traceback(err)
    assert len(err.strip().splitlines()) == 1


def test_other_format_and_missing_file(tmp_path):
    p = tmp_path / "notes.txt"
    p.write_text("this is not a flight log\n" * 20)
    code, out, err = replay_cli(p)
    assert code == 2 and "not a tlog, ULog or DataFlash log" in err
    one_line_no_traceback(err)
    code, out, err = replay_cli(tmp_path / "absent.tlog")
    assert code == 2 and "No such file" in err
    one_line_no_traceback(err)


def test_random_bytes(tmp_path):
    p = tmp_path / "noise.tlog"
    p.write_bytes(np.random.default_rng(3).integers(0, 256, 200_000, dtype=np.uint8).tobytes())
    code, out, err = replay_cli(p)
    assert code == 2 and "no valid MAVLink frame" in err
    one_line_no_traceback(err)


def test_truncated_mid_packet(tmp_path, clean):
    data, f = clean
    i = len(f.start) // 2
    cut = int(f.start[i]) + int(f.size[i]) // 2
    p = tmp_path / "cut.tlog"
    p.write_bytes(data[:cut])
    code, out, err = replay_cli(p, "--json")
    assert code == 0
    d = json.loads(out)
    assert d["messages"] == i  # every whole frame before the cut
    assert "last frame cut off" in err and "Traceback" not in err
    assert d["truncated"].startswith(f"last frame cut off at byte {int(f.start[i])}")


def test_crc_failures_are_counted_with_their_ids(tmp_path, clean):
    data, f = clean
    buf = bytearray(data)
    rng = np.random.default_rng(5)
    hit = np.sort(rng.choice(len(f.start), 40, replace=False))
    for i in hit.tolist():  # flip a payload byte: the frame stays framed but fails its CRC
        pos = int(f.start[i]) + (10 if f.version[i] == 2 else 6)
        buf[pos] ^= 0x5A
    p = tmp_path / "crc.tlog"
    p.write_bytes(bytes(buf))
    log = read_log(str(p))
    expected = {}
    for i in hit.tolist():
        expected[int(f.msgid[i])] = expected.get(int(f.msgid[i]), 0) + 1
    assert log.bad_ids == expected
    assert log.messages == len(f.start) - len(hit)  # everything else recovered
    code, out, err = replay_cli(p, "--json")
    assert code == 0 and json.loads(out)["bad_packets"] == 40
    assert "40 packets fail CRC" in err


def test_interleaved_and_duplicated_writes(tmp_path, clean):
    recs = records(clean)
    out, inserted, dups = [], 0, 0
    for k, r in enumerate(recs):
        out.append(r)
        if k % 97 == 5:  # a second writer's half record lands between two records
            junk = recs[(k * 7) % len(recs)][: len(recs[(k * 7) % len(recs)]) // 2]
            out.append(junk)
            inserted += len(junk)
        if k % 113 == 7:  # the same record written twice
            out.append(r)
            dups += 1
    p = tmp_path / "mixed.tlog"
    p.write_bytes(b"".join(out))
    log = read_log(str(p))
    assert log.messages == len(recs)  # every original frame, no duplicate counted
    assert log.duplicates == dups
    assert log.skipped_bytes == inserted
    code, o, err = replay_cli(p)
    assert code == 0 and "bytes skipped" in err and "duplicated records dropped" in err


def test_timestamps_backwards_and_bogus_do_not_lose_frames(tmp_path, clean):
    recs = [bytearray(r) for r in records(clean)]
    n = len(recs)
    # one bogus stamp (year 2106) a third of the way in: pymavlink's recovery scan can lose
    # the rest of a file after one; and a stretch stamped 5 s back (a host clock stepped)
    recs[n // 3][:8] = struct.pack(">Q", 2 ** 62)
    recs[-1][:8] = struct.pack(">Q", 2 ** 61)  # and the last record's
    for r in recs[n // 2:n // 2 + 50]:
        t = struct.unpack(">Q", bytes(r[:8]))[0] - 5_000_000
        r[:8] = struct.pack(">Q", t)
    p = tmp_path / "stamps.tlog"
    p.write_bytes(b"".join(bytes(r) for r in recs))
    log = read_log(str(p))
    assert log.messages == n  # no frame lost to a bad stamp
    assert np.all(np.diff(log.frame_t) >= 0)  # per-type (and overall) times sorted
    assert log.backwards >= 1
    assert any("2 records with a bad timestamp" in d for d in log.damage)
    # the span is the log's, not the bogus stamp's
    assert log.span_s < 200
    # the pacing clock falls back to the vehicle's boot clock
    assert log.pace_clock == "vehicle boot clock"
    assert abs(log.pace_t[-1] - log.pace_t[0] - log.duration_s) < 2.0
    code, o, err = replay_cli(p)
    assert code == 0 and "bad timestamp" in err and "stamped before" in err


def write_tlog(path, messages, signed_from=None):
    """Write (t_s, message[, sysid]) as a tlog with pymavlink; MAVLink 2, signed from an index."""
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    with open(path, "wb") as fh:
        for k, (t, msg, *sysid) in enumerate(messages):
            mav.srcSystem = sysid[0] if sysid else 1
            if signed_from is not None and k == signed_from:
                mav.signing.secret_key = bytes(range(32))
                mav.signing.link_id = 1
                mav.signing.timestamp = 1
                mav.signing.sign_outgoing = True
            fh.write(struct.pack(">Q", int(1.7e15 + t * 1e6)) + msg.pack(mav))


def own_flight():
    """A 20 s flight at 10 Hz written with pymavlink: known attitude, position, motors, modes."""
    out = [(0.0, apm.MAVLink_param_value_message(b"MOT_PWM_MIN", 1100, 9, 2, 0)),
           (0.0, apm.MAVLink_param_value_message(b"MOT_PWM_MAX", 1900, 9, 2, 1))]
    for k in range(200):
        t = 0.1 * k
        armed = 2.0 <= t < 18.0
        up = max(0.0, min(t - 4.0, 3.0, 16.0 - t))  # climbs 1 m/s to 3 m, holds, lands
        if k % 10 == 0:
            out.append((t, apm.MAVLink_heartbeat_message(
                2, 3, 1 | (128 if armed else 0), 5 if t >= 10 else 0, 4, 3)))
            out.append((t, apm.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 255))  # a GCS too
        roll, yaw = 0.1 * math.sin(t), 0.5
        cr, sr, cy, sy = math.cos(roll / 2), math.sin(roll / 2), math.cos(yaw / 2), math.sin(
            yaw / 2)
        q = [cr * cy, sr * cy, -sr * sy, cr * sy]
        out.append((t, apm.MAVLink_attitude_quaternion_message(
            int(t * 1000), *q, 0.1 * math.cos(t), 0.0, 0.0)))
        out.append((t, apm.MAVLink_local_position_ned_message(
            int(t * 1000), 1.0, 2.0, -up, 0.0, 0.0, 0.0)))
        pwm = 1500 if armed else 1100
        out.append((t, apm.MAVLink_servo_output_raw_message(int(t * 1e6), 0, pwm, pwm, pwm,
                                                            1900, 0, 0, 0, 0)))
        landed = 1 if up <= 0.0 else 2
        out.append((t, apm.MAVLink_extended_sys_state_message(0, landed)))
    return out


def test_own_mavlink2_log_read_back_in_si(tmp_path):
    p = tmp_path / "own.tlog"
    msgs = own_flight()
    write_tlog(p, msgs, signed_from=len(msgs) // 2)  # the second half carries signatures
    log = read_log(str(p))
    assert log.messages == len(msgs) and log.bad_packets == 0 and log.skipped_bytes == 0
    assert log.frames.size.max() > log.frames.size[:10].max()  # signed frames were framed
    assert (log.vehicle, log.autopilot, log.sysid) == ("quadrotor", "ardupilotmega", 1)
    att = log.series["attitude"]
    assert np.allclose(np.linalg.norm(att["q"], axis=1), 1.0, atol=1e-6)
    assert np.allclose(log.series["rates"]["omega"][:, 0], 0.1 * np.cos(att["t"]), atol=1e-6)
    # MOT_PWM_MIN/MAX from the log: 1500 µs is half throttle, 1900 full, 1100 zero
    u = log.series["motors"]["u"]
    t_m = log.series["motors"]["t"]
    assert np.allclose(u[(t_m > 3) & (t_m < 17), 0], 0.5) and np.allclose(u[:, 3], 1.0)
    assert np.allclose(u[t_m < 1.9, 0], 0.0)
    assert log.pwm_range == (1100.0, 1900.0)
    assert [m["mode"] for m in log.modes] == ["STABILIZE", "LOITER"]
    assert abs(log.modes[1]["start_s"] - 10.0) < 1e-3
    (armed,) = log.armed_periods
    assert abs(armed["start_s"] - 2.0) < 1e-3 and abs(armed["end_s"] - 18.0) < 1e-3
    (air,) = log.in_air_periods
    assert log.in_air_source == "landed flag"
    assert abs(air["start_s"] - 4.1) < 1e-3 and abs(air["end_s"] - 16.0) < 1e-3
    assert abs(log.duration_s - 19.9) < 1e-3 and log.clock_resets == []
    assert log.counts["HEARTBEAT"] == 20  # the vehicle's own, not the GCS's


def test_log_without_the_messages_a_mode_needs(tmp_path):
    # only a ground station's heartbeats: no vehicle at all
    p = tmp_path / "gcs.tlog"
    write_tlog(p, [(0.1 * k, apm.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 255)
                   for k in range(30)])
    code, out, err = replay_cli(p)
    assert code == 2 and "no messages from a vehicle" in err
    one_line_no_traceback(err)
    # a vehicle's heartbeats only: inspect works, a plot has nothing to draw
    p = tmp_path / "hb.tlog"
    write_tlog(p, [(1.0 * k, apm.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3))
                   for k in range(10)])
    code, out, err = replay_cli(p, "--plot", tmp_path / "x.png")
    assert code == 2 and "no attitude, rates, position or motor outputs" in err
    assert "quadrotor" in out and "Traceback" not in err


def test_stream_needs_packets_and_a_link(tmp_path):
    code, out, err = replay_cli(ULOG, "--mode", "stream", "--connect", "udpout:127.0.0.1:9",
                                "--from", "500", "--to", "600")
    assert code == 2 and "no packet between --from and --to" in err
    one_line_no_traceback(err)
    code, out, err = replay_cli(SITL, "--mode", "stream")
    assert code == 2 and "--connect" in err
    one_line_no_traceback(err)
    code, out, err = replay_cli(SITL, "--mode", "stream", "--connect", "bogus")
    assert code == 2 and "bogus" in err
    one_line_no_traceback(err)
    code, out, err = replay_cli(SITL, "--from", "10", "--to", "5")
    assert code == 2 and "--to" in err
    one_line_no_traceback(err)


def test_pymavlink_reads_the_frames_we_write(tmp_path):
    """Our framer and pymavlink agree on a log pymavlink itself wrote (both versions mixed)."""
    p = tmp_path / "both.tlog"
    v2 = own_flight()[:60]
    write_tlog(p, v2)
    m = mavutil.mavlink_connection(str(p), dialect="ardupilotmega")
    n = 0
    while m.recv_match() is not None:
        n += 1
    assert read_log(str(p)).messages == n == 60


DRONEKIT = LOGS / "real_arducopter_quad_3dr_dronekit_flight_replay.tlog"


def test_a_bogus_stamp_before_a_bad_packet_loses_nothing(tmp_path):
    """The damage that makes pymavlink's timestamp scan skip the rest of the dronekit log."""
    from eigenquad.bench_replay import bogus_stamp_copy

    copy = tmp_path / "bogus.tlog"
    total = bogus_stamp_copy(str(DRONEKIT), str(copy))
    log = read_log(str(copy))
    assert log.messages == total == 75477
    assert log.bad_ids == {142: 1314}
    assert any("1 records with a bad timestamp" in d for d in log.damage)
    assert log.span_s < 1400  # the bogus stamp is not the end of the log


BIN = LOGS / "sitl_arducopter_guided_cweekiat_00000006.BIN"


def test_dataflash_with_junk_and_a_cut_end(tmp_path):
    clean = read_log(str(BIN))
    data = BIN.read_bytes()
    junk = np.random.default_rng(1).integers(0, 256, 777, dtype=np.uint8).tobytes()
    p = tmp_path / "junk.bin"
    p.write_bytes(data[:1_000_000] + junk + data[1_000_000:])
    code, out, err = replay_cli(p, "--json")
    assert code == 0 and "bad header" not in out + err  # DFReader's per-byte lines muted
    d = json.loads(out)
    assert d["skipped_bytes"] == 777 and "777 bytes skipped" in err
    assert d["messages"] == clean.messages  # every message on both sides of the junk
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[:1_000_000])
    log = read_log(str(cut))
    assert log.truncated and "cut off" in log.truncated
    assert 0 < log.messages < clean.messages


def test_px4_tlog_modes_are_named_as_pymavlink_names_them(tmp_path):
    p = tmp_path / "px4.tlog"
    posctl, mission = 3 << 16, (4 << 16) | (4 << 24)  # PX4 main mode 3; main 4 sub 4
    beats = [(1.0 * k, apm.MAVLink_heartbeat_message(2, 12, 1 | 128, posctl if k < 5 else mission,
                                                     4, 3)) for k in range(10)]
    write_tlog(p, beats)
    log = read_log(str(p))
    assert (log.vehicle, log.autopilot) == ("quadrotor", "px4")
    assert [m["mode"] for m in log.modes] == [mavutil.interpret_px4_mode(129, posctl),
                                              mavutil.interpret_px4_mode(129, mission)]
    assert [m["mode"] for m in log.modes] == ["POSCTL", "MISSION"]
