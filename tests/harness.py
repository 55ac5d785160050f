"""What several test files need: the shared real logs, ``eigenquad`` run as a real process, and a
plant and a companion as real processes on a free UDP loopback port, flown to the end of their
scenario (for the networked tests that only need the flight's outcome)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# The real flight logs the suite replays, kept in the repository (tests/data/logs, with SOURCES.md
# naming where each came from), so a clone passes alone; EIGENQUAD_LOGS names another folder.
LOGS = Path(os.environ.get("EIGENQUAD_LOGS") or ROOT / "tests" / "data" / "logs")


def run_cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """``eigenquad ARGS`` as a real process of this checkout, its output captured as text."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
    return subprocess.run([sys.executable, "-m", "eigenquad.cli", *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def replay_json(log, mode: str, *extra: str) -> dict:
    """``eigenquad replay LOG --mode MODE --json``: its one JSON object (the run must succeed)."""
    import json

    r = run_cli("replay", str(log), "--mode", mode, "--json", *extra)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing holds now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly_pair(plant_args, companion_args, timeout: float = 300.0) -> tuple[str, str]:
    """Run ``eigenquad plant`` and ``eigenquad companion`` until the companion exits at its
    scenario's end, then stop the plant; both must exit 0.

    Parameters
    ----------
    plant_args, companion_args : sequence of str
        Options of each process beyond ``--connect`` (which this sets).
    timeout : float
        s the companion may take (generous: it waits on events, not on this machine's speed).

    Returns
    -------
    companion_stderr, plant_stderr : str
    """
    port = free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")

    def start(*args):
        return subprocess.Popen([sys.executable, "-m", "eigenquad.cli", *args], env=env,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)

    plant = start("plant", "--connect", f"udpin:127.0.0.1:{port}", *plant_args)
    companion = start("companion", "--connect", f"udpout:127.0.0.1:{port}", *companion_args)
    try:
        _, comp_err = companion.communicate(timeout=timeout)
        plant.terminate()
        _, plant_err = plant.communicate(timeout=60)
    finally:
        for p in (companion, plant):
            if p.poll() is None:
                p.kill()
                p.wait(5)
    assert companion.returncode == 0, comp_err
    assert plant.returncode == 0, plant_err
    return comp_err, plant_err
