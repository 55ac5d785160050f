"""A serial cable for tests: pseudo-terminal pairs whose masters a relay thread joins.

Each end is a real tty (``os.openpty``) reached through a symlink in a folder of the test's, so an
end can be *unplugged* (its pty closed, the symlink removed: the program on it reads EIO, then
finds no device, as when a USB autopilot is pulled) and *plugged* back (a new pty at the same
path).  The relay can corrupt bytes and insert random ones (a noisy line, seeded), and a third
end, ``intruder``, is spliced into the line: what it writes reaches both the plant and the
companion, and it hears copies of both directions.  Like a real cable the relay never pushes back:
what an end does not read is dropped.
"""

from __future__ import annotations

import os
import select
import threading
import tty
from pathlib import Path

import numpy as np


class SerialCable:
    """Plant and companion ends (and an intruder's) joined by a relay thread.

    Parameters
    ----------
    folder : Path
        Where the ends' symlinks live (``plant.tty``, ``companion.tty``, ``intruder.tty``).
    corrupt : float
        Probability that a byte on the line is replaced by a random one.
    insert : float
        Probability that a chunk the relay forwards gets 1-16 random bytes inserted somewhere.
    seed : int
        The faults' random generator.
    """

    ENDS = ("plant", "companion", "intruder")

    def __init__(self, folder: Path, corrupt: float = 0.0, insert: float = 0.0, seed: int = 0):
        self.folder = Path(folder)
        self.corrupt, self.insert = corrupt, insert
        self.rng = np.random.default_rng(seed)
        self.lock = threading.Lock()
        self.fds: dict[str, tuple[int, int] | None] = {}
        self.corrupted = self.inserted = 0  # bytes
        self.forwarded = {end: 0 for end in self.ENDS}  # bytes read from each end
        for end in self.ENDS:
            self.plug(end)
        self.stop = False
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def path(self, end: str) -> str:
        """The device path a program opens for ``end``."""
        return str(self.folder / f"{end}.tty")

    def plug(self, end: str) -> None:
        """A new pty for ``end`` at its path."""
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        path = self.path(end)
        os.symlink(os.ttyname(slave), path + ".new")
        os.replace(path + ".new", path)
        with self.lock:
            self.fds[end] = (master, slave)

    def unplug(self, end: str) -> None:
        """Close ``end``'s pty and remove its path (the program on it reads EIO, then waits)."""
        with self.lock:
            fds, self.fds[end] = self.fds[end], None
        os.unlink(self.path(end))
        for fd in fds:
            os.close(fd)

    def _faults(self, data: bytes) -> bytes:
        if not (self.corrupt or self.insert):
            return data
        a = np.frombuffer(data, dtype=np.uint8).copy()
        if self.corrupt:
            hit = np.flatnonzero(self.rng.random(a.size) < self.corrupt)
            a[hit] = self.rng.integers(0, 256, hit.size)
            self.corrupted += hit.size
        out = a.tobytes()
        if self.insert and self.rng.random() < self.insert:
            k = int(self.rng.integers(0, len(out) + 1))
            junk = self.rng.integers(0, 256, int(self.rng.integers(1, 17))).astype(np.uint8)
            out = out[:k] + junk.tobytes() + out[k:]
            self.inserted += junk.size
        return out

    def _write(self, end: str, data: bytes) -> None:
        fds = self.fds.get(end)
        if fds is None:
            return
        try:
            os.write(fds[0], data)
        except OSError:  # nobody reading there, or a full buffer: the line drops it
            pass

    def _pump(self) -> None:
        route = {"plant": ("companion",), "companion": ("plant",),
                 "intruder": ("plant", "companion")}
        while not self.stop:
            with self.lock:
                masters = {fds[0]: end for end, fds in self.fds.items() if fds is not None}
            try:
                ready, _, _ = select.select(list(masters), [], [], 0.05)
            except (OSError, ValueError):  # an end unplugged meanwhile
                continue
            for fd in ready:
                end = masters[fd]
                try:
                    data = os.read(fd, 65536)
                except OSError:  # nobody has the slave open (yet): nothing to read
                    continue
                self.forwarded[end] += len(data)
                with self.lock:
                    for to in route[end]:
                        self._write(to, self._faults(data) if end != "intruder" else data)
                    if end != "intruder":
                        self._write("intruder", data)  # the intruder hears the line

    def close(self) -> None:
        """Stop the relay and close every pty."""
        self.stop = True
        self.thread.join(timeout=2)
        for end in self.ENDS:
            if self.fds.get(end) is not None:
                self.unplug(end)
