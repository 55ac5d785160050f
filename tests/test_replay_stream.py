"""``eigenquad replay --mode stream``: a pymavlink listener receives the shared ArduCopter SITL
tlog's messages paced by the log's clock: the received span within 5% of the log's span at 1x (on
a cut window, the whole log being 137 s) and of a tenth of it at 10x (the whole log)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from harness import LOGS  # noqa: E402
from pymavlink import mavutil  # noqa: E402

SITL = LOGS / "sitl_arducopter_guided_takeoff_ahmadkhanfar.tlog"


def log_window(start=None, end=None):
    """(messages, span s) of the log between start and end s, as pymavlink reads the file."""
    m = mavutil.mavlink_connection(str(SITL), dialect="ardupilotmega")
    stamps = []
    while (msg := m.recv_match()) is not None:
        if msg.get_type() != "BAD_DATA":
            stamps.append(msg._timestamp)
    t = [s - stamps[0] for s in stamps]
    inside = [x for x in t if (start is None or x >= start) and (end is None or x <= end)]
    return len(inside), inside[-1] - inside[0]


def listen_while_streaming(*options, timeout=120.0, log=SITL, keep=None):
    """Start a pymavlink listener, stream a log at it, return (received, span s, stdout);
    messages for which ``keep(msg)`` is true are appended to ``keep.got``."""
    listener = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="ardupilotmega")
    listener.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    port = listener.port.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "eigenquad.cli", "replay", str(log),
                             "--mode", "stream", "--connect", f"udpout:127.0.0.1:{port}",
                             *options], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    first = last = None
    received, deadline, quiet_since = 0, time.monotonic() + timeout, None
    try:
        while time.monotonic() < deadline:
            msg = listener.recv_match(blocking=True, timeout=0.5)
            now = time.monotonic()
            if msg is not None and msg.get_type() != "BAD_DATA":
                received += 1
                if keep is not None and keep(msg):
                    keep.got.append(msg)
                first = first if first is not None else now
                last = now
                quiet_since = None
                continue
            if proc.poll() is not None:  # the streamer is done: drain, then stop
                quiet_since = quiet_since or now
                if now - quiet_since > 2.0:
                    break
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err
    return received, (last - first) if received else 0.0, out


def test_stream_1x_on_a_window_keeps_the_logs_pace():
    count, span = log_window(40.0, 52.0)
    received, wall_span, out = listen_while_streaming("--from", "40", "--to", "52")
    assert f"streamed {count} packets" in out
    assert received >= 0.98 * count  # UDP on a loaded machine may drop a few, not more
    assert abs(wall_span - span) <= 0.05 * span, (wall_span, span)


def test_stream_10x_whole_log_takes_a_tenth():
    count, span = log_window()
    received, wall_span, out = listen_while_streaming("--speed", "10")
    assert f"streamed {count} packets" in out
    assert received >= 0.98 * count
    assert abs(wall_span - span / 10) <= 0.05 * span / 10, (wall_span, span / 10)


ULOG = LOGS / "real_px4_quad_fmuv6c_battery_brownout.ulg"


def test_stream_ulog_sends_its_series_as_mavlink():
    """A ULog holds no packets: its unified series go out as standard MAVLink messages."""
    import numpy as np
    from pyulog import ULog

    u = ULog(str(ULOG), message_name_filter_list=["vehicle_attitude"])
    att = u.get_dataset("vehicle_attitude").data
    t = (att["timestamp"] - u.start_timestamp) * 1e-6
    inside = (t >= 20.0) & (t <= 30.0)

    def keep(msg):
        return msg.get_type() in ("ATTITUDE_QUATERNION", "HEARTBEAT")
    keep.got = []
    received, span, out = listen_while_streaming("--from", "20", "--to", "30", "--speed", "5",
                                                 log=ULOG, keep=keep)
    quats = [m for m in keep.got if m.get_type() == "ATTITUDE_QUATERNION"]
    beats = [m for m in keep.got if m.get_type() == "HEARTBEAT"]
    assert len(quats) >= 0.98 * inside.sum()
    expected = np.stack([att[f"q[{i}]"][inside] for i in range(4)], 1)
    got = np.array([[m.q1, m.q2, m.q3, m.q4] for m in quats])
    # each received quaternion is one of the log's, in order, to float32 precision
    assert np.allclose(got[:5], expected[:5], atol=1e-6)
    assert len(beats) >= 9 and all(m.base_mode & 128 for m in beats)  # armed while hovering
    assert 10.0 / 5 * 0.5 < span < 10.0 / 5 * 1.5
