"""The companion's start-up time against a bare Python start with the same libraries.

A companion that takes over a falling vehicle must be quick to start. Measured here: wall time from
the ``eigenquad companion`` process being spawned to its first motor command arriving, with this
process playing the vehicle (it answers the companion's first HEARTBEAT with a vehicle HEARTBEAT, a
position fix and a control tick's HIL_SENSOR, the hover scenario, so the first command is a real
control command); beside it, the time a bare ``python -c "import numpy,
pymavlink.dialects.v20.common"`` takes to run, measured in the same run.
"""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from eigenquad_core import link

ROOT = Path(__file__).resolve().parent.parent
BARE = [sys.executable, "-c", "import numpy, pymavlink.dialects.v20.common"]


def _env(cache_home: str | None) -> dict:
    env = dict(os.environ, MAVLINK20="1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(ROOT), env.get("PYTHONPATH"))))
    if cache_home is not None:
        env["XDG_CACHE_HOME"] = cache_home
    return env


def bare_start() -> float:
    """Seconds for a bare ``python -c "import numpy, pymavlink.dialects.v20.common"``."""
    start = time.perf_counter()
    subprocess.run(BARE, check=True, env=_env(None))
    return time.perf_counter() - start


def companion_start(cache_home: str | None = None, timeout: float = 60.0) -> tuple[float, list]:
    """Seconds from spawning a companion to its first motor command, and that command.

    Parameters
    ----------
    cache_home : str or None
        XDG_CACHE_HOME for the companion (an empty directory: a cold gain cache); None keeps
        this process's.
    timeout : float
        s, wall, before giving up.
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    port = sock.getsockname()[1]
    mav = link.make_mav(1, 1)
    sensor = link.pack(mav, link.hil_sensor(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665),
                                            (0.21, 0.0, 0.42), 1013.25, 10.0, 20.0))
    fix = link.pack(mav, link.hil_gps(0.0, 47.397742, 8.545594, 500.0, (0.0, 0.0, 0.0)))
    heartbeat = link.pack(mav, link.heartbeat(link.mavlink.MAV_TYPE_QUADROTOR,
                                              link.mavlink.MAV_AUTOPILOT_GENERIC, 0, 3))
    start = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "eigenquad.cli", "companion", "--connect",
         f"udpout:127.0.0.1:{port}", "--scenario", "hover"],
        env=_env(cache_home), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)
    try:
        peer = None
        while time.perf_counter() - start < timeout:
            try:
                data, addr = sock.recvfrom(4096)
            except TimeoutError:
                if proc.poll() is not None:
                    raise RuntimeError(f"the companion exited ({proc.returncode})") from None
                continue
            for m in mav.parse_buffer(data) or ():
                mid = m.get_msgId()
                if mid == link.mavlink.MAVLINK_MSG_ID_HEARTBEAT and peer is None:
                    peer = addr
                    for buf in (heartbeat, fix, sensor):
                        sock.sendto(buf, peer)
                elif mid == link.mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                    return time.perf_counter() - start, list(m.controls[:4])
        raise RuntimeError(f"no motor command from the companion within {timeout:g} s")
    finally:
        proc.kill()
        proc.wait()
        sock.close()


def startup_figures(repeats: int = 5) -> dict[str, float]:
    """Medians over ``repeats`` of the bare start, the companion's start with a warm gain cache,
    and one start with a cold (empty) cache, in s."""
    companion_start()  # warms this user's gain cache for the default airframe
    bare, warm = [], []
    for _ in range(repeats):  # interleaved: load on the machine hits both alike
        bare.append(bare_start())
        warm.append(companion_start()[0])
    with tempfile.TemporaryDirectory() as empty:
        cold, command = companion_start(empty)
    return {"bare_s": statistics.median(bare), "companion_s": statistics.median(warm),
            "cold_s": cold, "first_command_max": max(command)}
