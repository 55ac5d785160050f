"""``eigenquad fly``: plant and companion as two processes over UDP loopback (real processes)."""

from __future__ import annotations

import math
import os
import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from eigenquad_core import quaternion  # noqa: E402
from eigenquad_core.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
NOISY = {"HEARTBEAT", "TIMESYNC", "SYSTEM_TIME"}  # wall-clock paced: not part of the comparison


def fly(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
    return subprocess.run([sys.executable, "-m", "eigenquad.cli", "fly", *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def payloads(path) -> list[tuple[str, bytes]]:
    """(type, payload bytes) of every packet in a tlog except the wall-clock paced ones."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = log.recv_msg()
        if m is None:
            return out
        if m.get_type() in NOISY or m.get_type() == "BAD_DATA":
            continue
        buf = m.get_msgbuf()
        out.append((m.get_type(), bytes(buf[10:-2])))  # MAVLink 2: 10-byte header, 2-byte CRC


def short_scenario(tmp_path, name, duration) -> str:
    src = (ROOT / "eigenquad_core" / "scenarios" / f"{name}.toml").read_text()
    path = tmp_path / f"{name}.toml"
    path.write_text(re.sub(r"(?m)^duration = [0-9.]+", f"duration = {duration}", src))
    return str(path)


def test_two_lockstep_missions_at_once_land_and_repeat_exactly(tmp_path):
    """The README's main job, twice at the same time with one seed: both land and disarm (exit
    0), the ports do not collide, and the two message sequences are identical."""
    logs = [tmp_path / "a.tlog", tmp_path / "b.tlog"]
    records = [tmp_path / "a.npz", tmp_path / "b.npz"]
    results: list = [None, None]

    def run(i):
        extra = ("--plot", str(tmp_path / "a.png")) if i == 0 else ()
        results[i] = fly("--log", str(logs[i]), "--seed", "7", "--result", str(records[i]),
                         *extra, timeout=300)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for r in results:
        assert r.returncode == 0, r.stderr + r.stdout
        assert "landed and disarmed True" in r.stdout, r.stdout
        assert "crashed False" in r.stdout
        assert re.search(r"real-time factor [0-9.]+", r.stdout), r.stdout
        assert "mission" in r.stdout.splitlines()[1]  # the metrics table
        # Loopback in lockstep loses nothing: every sequence number counted, the log's too.
        assert re.search(r"link quality: \d+ frames from the vehicle, 0 lost", r.stderr), r.stderr
    a, b = payloads(logs[0]), payloads(logs[1])
    types = {t for t, _ in a}
    assert {"HIL_SENSOR", "HIL_GPS", "HIL_ACTUATOR_CONTROLS", "COMMAND_LONG",
            "COMMAND_ACK"} <= types
    assert len(a) > 30_000
    first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), None)
    assert first is None, (f"logs differ at packet {first}: {a[first - 3:first + 3]} vs "
                           f"{b[first - 3:first + 3]}\n{results[0].stderr}\n{results[1].stderr}")
    assert len(a) == len(b), (a[-5:], b[-5:], results[0].stderr, results[1].stderr)
    png = (tmp_path / "a.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000
    for record in records:
        check_mission(record)


def check_mission(path) -> None:
    """What a pilot checks of the default mission, from the plant's true state: every waypoint
    reached within 0.1 m before the next set-point, the yaw turns flown within 2°, the landing
    within 0.2 m of the spot it was sent to, and the vehicle on the ground, disarmed."""
    scenario = load_scenario("mission")
    with np.load(path) as r:
        t, pos, att = r["time"], r["position"], r["attitude"]
        assert bool(r["landed_disarmed"]) and not bool(r["crashed"])
    yaw = np.degrees([quaternion.as_euler(q)[2] for q in att])
    points = scenario.setpoints
    for sp, nxt in zip(points[1:-1], points[2:]):
        during = (t >= sp.t) & (t < nxt.t)
        miss = np.min(np.linalg.norm(pos[during] - np.asarray(sp.position), axis=1))
        assert miss <= 0.1, (sp, miss)
        turn = np.min(np.abs((yaw[during] - math.degrees(sp.yaw) + 180.0) % 360.0 - 180.0))
        assert turn <= 2.0, (sp, turn)
    landing = points[-1]
    assert landing.land
    spot = np.asarray(landing.position)
    assert np.hypot(*(pos[-1, :2] - spot[:2])) <= 0.2, pos[-1]
    assert abs(pos[-1, 2] - scenario.ground) < 0.05  # resting on the ground plane


def test_real_time_short_flight(tmp_path):
    sc = short_scenario(tmp_path, "hover", 3.0)
    r = fly("--scenario", sc, "--realtime", timeout=60)
    assert r.returncode == 0, r.stderr + r.stdout
    assert "crashed False" in r.stdout
    m = re.search(r"real time: ([0-9.]+) s simulated in ([0-9.]+) s wall", r.stdout)
    assert m, r.stdout
    sim, wall = float(m.group(1)), float(m.group(2))
    assert sim >= 2.9 and wall >= 2.9  # paced by the wall clock


SHORT_LANDING = """
name = "short"
duration = 2.5
[initial]
position = [0.0, 0.0, 0.0]
motors = "stopped"
[[setpoint]]
t = 0.0
position = [0.0, 0.0, -2.0]
[[setpoint]]
t = 1.5
position = [0.0, 0.0, 0.0]
land = true
"""


def test_failure_is_reported_and_leaves_no_process(tmp_path):
    """A companion that cannot keep the vehicle up (a scenario too short to land in) fails the
    run; a bad option is one line and exit 2."""
    r = fly("--scenario", "nosuch")
    assert r.returncode == 2 and "no such scenario" in r.stderr and len(
        r.stderr.strip().splitlines()) == 1, r.stderr
    sc = tmp_path / "short.toml"  # the landing cannot complete in time: not landed
    sc.write_text(SHORT_LANDING)
    log = tmp_path / "m.tlog"
    r = fly("--scenario", sc, "--log", str(log), timeout=60)
    assert r.returncode == 1, r.stderr + r.stdout
    assert "landed and disarmed False" in r.stdout
    assert log.stat().st_size > 10_000  # the log written so far is kept
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(log) not in ps


def test_ground_station_output_sees_the_vehicle(tmp_path):
    """--gcs: the vehicle's telemetry (a quadrotor's heartbeat, its attitude) reaches a ground
    station while flying."""
    sc = short_scenario(tmp_path, "hover", 3.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    seen: set = set()
    done = threading.Event()

    def listen():
        while not done.is_set():
            m = gcs.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and m.type == 2:
                seen.add("quadrotor")
            elif m.get_type() in ("ATTITUDE_QUATERNION", "HIL_STATE_QUATERNION"):
                seen.add("attitude")
            elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191:
                seen.add("companion")

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    try:
        r = fly("--scenario", sc, "--realtime", "--gcs", f"udpout:127.0.0.1:{port}", timeout=60)
    finally:
        done.set()
        t.join(2)
        gcs.close()
    assert r.returncode == 0, r.stderr + r.stdout
    assert {"quadrotor", "attitude", "companion"} <= seen, seen
