"""The companion against a real autopilot: ArduPilot Copter SITL (tests/ardupilot_sitl.py).

Boot (EKF3 on GPS, then real time), the test's own links to it (a relay that drops and cuts, a pty
serial port), and a GUIDED hover flown by ``eigenquad companion --output rates`` judged on the
simulator's truth.  The end of the scenario (what the vehicle does once the companion stops) is
not asserted here.
"""

from __future__ import annotations

import os
import select
import socket
import time
import tty

import numpy as np
from ardupilot_sitl import (
    ArduPilotSITL,
    Relay,
    needs_ardupilot,
    run_companion,
    serial_ends,
    split_frames,
)
from pymavlink.dialects.v20 import ardupilotmega as apm

# hover-ground.toml: on the ground at (0, 0, 0), then from t = 0.5 s hold (0, 0, -5) m NED, yaw 0
HOLD = np.array([0.0, 0.0, -5.0])  # m NED, scenario frame = where the vehicle started
SETTLE = 10.0  # s of flight (vehicle time) after arming: the climb and its overshoot are over
WINDOW = 15.0  # s of vehicle time over which the hold is measured
TRUTH_HZ = 50.0  # SIM_STATE rate the judge asks for


def _v1_frame(msg_id: int, payload: bytes, seq: int = 0) -> bytes:
    """A MAVLink 1 frame of the ardupilotmega dialect (header, payload, CRC with CRC_EXTRA)."""
    body = bytes([len(payload), seq, 1, 1, msg_id]) + payload
    crc = apm.x25crc(body + bytes([apm.mavlink_map[msg_id].crc_extra])).crc
    return b"\xfe" + body + crc.to_bytes(2, "little")


def test_split_frames_cuts_whole_frames_and_passes_every_byte():
    """The relay's framing, without an autopilot: v1, v2 and signed frames among noise, fed in
    random chunks, come out whole with their ids, and the bytes joined are the bytes fed."""
    rng = np.random.default_rng(3)
    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    att = [apm.MAVLink_attitude_message(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav) for i in range(3)]
    heartbeat = apm.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(mav)
    signed = bytearray(att[0][:-2])
    signed[2] |= 0x01  # incompat flag 1: a 13-byte signature follows the CRC
    crc = apm.x25crc(bytes(signed[1:]) + bytes([apm.MAVLink_attitude_message.crc_extra])).crc
    signed = bytes(signed) + crc.to_bytes(2, "little") + bytes(range(13))
    bad = bytearray(att[1])
    bad[-1] ^= 0xFF  # a wrong CRC: not a frame; its bytes pass as noise
    v1 = _v1_frame(0, bytes(9))  # HEARTBEAT, 9-byte payload
    parts = [(b"\x00\xfd\x01", None), (att[0], 30), (bytes(bad), None), (att[2], 30),
             (b"\xfe", None), (heartbeat, 0), (signed, 30), (v1, 0), (b"xyz", None)]
    stream = b"".join(p for p, _ in parts)
    for _ in range(20):  # 20 random ways to cut the stream into chunks
        pieces, buf = [], bytearray()
        cuts = np.sort(rng.integers(0, len(stream), int(rng.integers(1, 40))))
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(stream)]):
            buf += stream[a:b]
            out, buf = split_frames(buf)
            pieces += out
        assert b"".join(p for p, _ in pieces) + bytes(buf) == stream  # every byte, in order
        frames = [(p, mid) for p, mid in pieces if mid is not None]
        assert frames == [(p, mid) for p, mid in parts if mid is not None]


@needs_ardupilot
def test_boot_ekf_on_gps_then_real_time(sitl):
    j = sitl.judge
    ekf = j.latest("EKF_STATUS_REPORT")
    assert ekf.flags & apm.EKF_POS_HORIZ_ABS and ekf.flags & apm.EKF_POS_VERT_ABS
    assert not ekf.flags & apm.EKF_CONST_POS_MODE
    assert any("is using GPS" in text for _, _, text, _ in j.statustexts())
    assert 30.0 < sitl.gps_vehicle < 90.0  # s vehicle: EKF3 waits ~40 s for GPS, not wall time
    assert j.latest("SYS_STATUS").onboard_control_sensors_health & apm.MAV_SYS_STATUS_PREARM_CHECK
    assert j.set_param("SIM_SPEEDUP", 1.0) == 1.0
    assert j.armed() is False and j.landed_state() == apm.MAV_LANDED_STATE_ON_GROUND
    # real time now: 3 s of vehicle time take 3 s of wall time (generous band: a loaded machine)
    t0, w0 = j.vehicle_time(), time.monotonic()
    j.wait_vehicle(3.0)
    ratio = (j.vehicle_time() - t0) / (time.monotonic() - w0)
    assert 0.7 < ratio < 1.3, f"vehicle s per wall s {ratio:.2f}"
    # the truth stays where the vehicle rests (m), at the rate asked for
    truth = j.truth_ned()
    recent = truth["t"] > t0
    assert np.abs(np.stack([truth[k][recent] for k in "ned"])).max() < 0.05
    assert recent.sum() >= 0.4 * 3.0 * TRUTH_HZ  # (ArduPilot thins its streams when loaded)


def _read_frames(read, mav, seconds: float) -> list:
    """MAVLink messages read for ``seconds`` (s wall) with ``read(timeout) -> bytes``."""
    msgs, end = [], time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        msgs += mav.parse_buffer(read(left)) or []
    return msgs


def _seq_gaps(msgs) -> int:
    """Frames missing between consecutive ones from the vehicle (by MAVLink seq, mod 256)."""
    seqs = [m.get_seq() for m in msgs if (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)]
    return int(sum((b - a - 1) % 256 for a, b in zip(seqs, seqs[1:])))


@needs_ardupilot
def test_relay_drops_and_cuts_and_serial_port_carries_mavlink(tmp_path):
    with serial_ends(tmp_path) as (ap_tty, companion_tty, _cable), \
            ArduPilotSITL(tmp_path / "sitl", serial1=f"uart:{ap_tty}:921600",
                          params={"DISARM_DELAY": 8}) as s, \
            Relay(s.serial0_port) as relay:
        assert s.judge.set_param("DISARM_DELAY", 8) == 8.0  # s: what boot set, confirmed again
        mav = apm.MAVLink(None, srcSystem=251, srcComponent=190)
        mav.robust_parsing = True
        att = apm.MAVLINK_MSG_ID_ATTITUDE
        ask = apm.MAVLink_command_long_message(1, 1, apm.MAV_CMD_SET_MESSAGE_INTERVAL, 0, att,
                                               20_000, 0, 0, 0, 0, 0).pack(mav)  # 50 Hz
        # --- the relay, in place of a companion on SERIAL0
        sock = socket.create_connection(("127.0.0.1", relay.port))

        def read_tcp(timeout):
            return sock.recv(65536) if select.select([sock], [], [], timeout)[0] else b""

        sock.sendall(ask)
        msgs = _read_frames(read_tcp, mav, 1.5)
        assert not [m for m in msgs if m.get_type() == "BAD_DATA"]  # forwarded byte-identically
        assert sum(m.get_type() == "ATTITUDE" for m in msgs) >= 0.3 * 1.5 * 50
        assert _seq_gaps(msgs) == 0
        relay.drop_ids = {att}
        msgs = _read_frames(read_tcp, mav, 1.0)
        n_att = sum(m.get_type() == "ATTITUDE" for m in msgs)
        relay.drop_ids = set()
        assert n_att <= 2  # frames already on their way when the set changed
        before = relay.dropped
        assert relay.drop_next(25) == before + 25
        msgs = _read_frames(read_tcp, mav, 1.0)
        assert sum(m.get_type() == "ATTITUDE" for m in msgs) >= 0.3 * 50
        relay.cut(1.0)
        cut_start = time.monotonic()
        msgs = _read_frames(read_tcp, mav, 0.8)
        assert msgs == [] and relay.cut_discarded > 0
        while relay.cutting():
            read_tcp(0.05)
        after = _read_frames(read_tcp, mav, 1.0)
        assert time.monotonic() - cut_start > 1.0 and len(after) > 20
        sock.close()
        # --- the serial port: SERIAL1 on a pty, read at the companion's end
        fd = os.open(companion_tty, os.O_RDWR | os.O_NOCTTY)
        try:
            tty.setraw(fd)
            os.write(fd, ask)

            def read_tty(timeout):
                return os.read(fd, 65536) if select.select([fd], [], [], timeout)[0] else b""

            msgs = _read_frames(read_tty, mav, 2.0)
        finally:
            os.close(fd)
        kinds = [m.get_type() for m in msgs]
        assert "HEARTBEAT" in kinds and kinds.count("ATTITUDE") >= 0.3 * 50
        assert "BAD_DATA" not in kinds
        # the companion on the pty by its device path: identified, GUIDED accepted
        args = ["--connect", companion_tty, "--baud", "921600", "--output", "rates",
                "--scenario", "hover-ground"]
        with run_companion(args, log=tmp_path / "companion.log") as companion:
            companion.wait_line(r"vehicle: ardupilot .*SITL", 30)
            companion.wait_line(r"in GUIDED \(COMMAND_ACK accepted\)", 30)
            s.judge.wait_until(lambda: s.judge.mode()[1] == "GUIDED", 10, "GUIDED")
            assert companion.stop() == 128 + 15  # SIGTERM: its clean stop


@needs_ardupilot
def test_guided_hover_holds_5_m_within_10_cm_rms(sitl, tmp_path):
    j = sitl.judge
    args = ["--connect", sitl.companion_url, "--output", "rates", "--scenario", "hover-ground"]
    with run_companion(args, log=tmp_path / "companion.log") as companion:
        armed = companion.wait_line(r"flying the scenario at vehicle time ([0-9.]+) s", 90)
        companion.wait_line(r"flying: first set-point at vehicle time", 30)
        t_fly = float(armed.group(1))  # s vehicle: the scenario's t = 0
        j.wait_until(t_fly + SETTLE + WINDOW, 3 * (SETTLE + WINDOW) + 30,
                     "the end of the hold window")
        assert j.mode() == (4, "GUIDED") and j.armed()
        assert companion.returncode is None, companion.output()
        companion.stop()
    truth = j.truth_ned()  # origin: the first SIM_STATE, the vehicle at rest where it started
    t = truth["t"] - t_fly
    hold = (t >= SETTLE) & (t < SETTLE + WINDOW)
    assert hold.sum() >= 0.4 * WINDOW * TRUTH_HZ
    err = np.stack([truth["n"], truth["e"], truth["d"]])[:, hold] - HOLD[:, None]  # m
    rms = float(np.sqrt((err ** 2).sum(axis=0).mean()))
    print(f"hold {SETTLE:g}-{SETTLE + WINDOW:g} s: RMS {rms:.3f} m (n, e, d: "
          f"{np.sqrt((err ** 2).mean(axis=1)).round(3)}); boot {sitl.boot_wall:.1f} s wall")
    assert rms < 0.1, f"hold RMS {rms:.3f} m"
    assert np.abs(err).max() < 0.3  # m: no excursion inside the window either
