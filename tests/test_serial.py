"""Plant and companion over serial lines: two real pseudo-terminals joined like a cable."""

from __future__ import annotations

import os
import select
import subprocess
import sys
import threading
import tty
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


class NullModemCable:
    """Two pty pairs whose masters are joined: what one slave writes, the other reads.

    Like a real cable it never pushes back: what the far end does not read is dropped.
    """

    def __init__(self):
        self.ends = []
        self.masters = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)  # a cable never blocks: bytes nobody reads are lost
            self.masters.append(master)
            self.ends.append((slave, os.ttyname(slave)))
        self.stop = False
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    @property
    def devices(self) -> tuple[str, str]:
        return self.ends[0][1], self.ends[1][1]

    def _pump(self) -> None:
        a, b = self.masters
        while not self.stop:
            ready, _, _ = select.select([a, b], [], [], 0.1)
            for fd in ready:
                try:
                    os.write(b if fd == a else a, os.read(fd, 65536))
                except OSError:  # nothing to read, or nobody listening on the other end
                    continue

    def close(self) -> None:
        self.stop = True
        self.thread.join(timeout=2)
        for fd in self.masters + [s for s, _ in self.ends]:
            os.close(fd)


def test_companion_flies_the_plant_over_a_serial_cable(tmp_path):
    cable = NullModemCable()
    plant_tty, companion_tty = cable.devices
    scenario = tmp_path / "hover.toml"
    scenario.write_text((ROOT / "eigenquad_core" / "scenarios" / "hover.toml").read_text()
                        .replace("duration = 10.0", "duration = 3.0"))
    result = tmp_path / "result.npz"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cli = [sys.executable, "-m", "eigenquad.cli"]
    plant = subprocess.Popen(cli + ["plant", "--connect", plant_tty, "--baud", "921600",
                                    "--scenario", str(scenario), "--duration", "4.0",
                                    "--result", str(result)],
                             env=env, stderr=subprocess.PIPE, text=True)
    companion = subprocess.Popen(cli + ["companion", "--connect", companion_tty,
                                        "--baud", "921600", "--scenario", str(scenario)],
                                 env=env, stderr=subprocess.PIPE, text=True)
    try:  # the companion flies its 3 s and exits; the plant runs on to its 4 s
        companion_err = companion.communicate(timeout=120)[1]
        plant_err = plant.communicate(timeout=30)[1]
    finally:
        for p in (plant, companion):
            if p.poll() is None:
                p.kill()
        cable.close()
    assert plant.returncode == 0, plant_err
    assert companion.returncode == 0, companion_err
    r = np.load(result)
    assert not r["crashed"] and int(r["bad_packets"]) == 0
    flown = r["time"] <= 3.0  # lockstep over the tty: the whole flight
    assert float(r["time"][flown][-1]) >= 2.99
    # Hover held over the serial link: within 5 cm of the set-point throughout the flight.
    error = np.abs(r["position"][flown] - np.array([0.0, 0.0, -10.0]))
    assert error.max() < 0.05
