"""Link events on the plant server's transport: packets lost, late or cut, in either direction.

The plant's scenario events switch :class:`~sitl_plant.events.LinkFaults` on and off at their
simulated times; :class:`LinkShaper` applies what is in force to every packet the server sends
("down": plant to companion) and every read it receives ("up"): a cut drops everything, ``loss``
drops each packet with that probability (from the flight's own generator,
``default_rng([seed, 4])``, so one seed drops the same packets of the same sequence), and
``latency`` plus a uniform ``0..jitter`` (s of wall time) holds a packet back before it is sent
or handled.  Late packets may overtake one another, as datagrams do.  On a byte stream (TCP,
serial) a read is the unit, so a loss there cuts bytes out of the stream (the parser counts the
damage as bad packets).

In lockstep, time stands still while the plant waits for a tick's answer, so latency stretches the
run's wall time, not the flight; a lost sensor tick or a lost answer leaves the tick unanswered
until the actuator timeout, after which the failsafe and real time apply until commands return, as
for any link that drops what lockstep needs.
"""

from __future__ import annotations

import heapq
import math
import time

import numpy as np

from sitl_plant.events import LinkFaults

LINK_STREAM = 4  # the loss and jitter draws: default_rng([seed, LINK_STREAM])


class LinkShaper:
    """Loss, latency, jitter and cuts on one server's packets.

    Parameters
    ----------
    faults : LinkFaults or None
        What is in force now (the plant's event runner changes it); None until the events start.
    seed : int
        The flight's seed.
    send : callable
        ``send(buf, addr)``: put a packet on the link now (addr None: to the peer).
    """

    def __init__(self, faults: LinkFaults, seed: int, send):
        self.faults = faults
        self.rng = np.random.default_rng([seed, LINK_STREAM])
        self.send = send
        self._down: list = []  # heap of (release wall s, order, buf, addr)
        self._up: list = []  # heap of (release wall s, order, data, addr)
        self._order = 0
        self.dropped = {"up": 0, "down": 0}
        self.delayed = {"up": 0, "down": 0}

    @property
    def active(self) -> bool:
        """Anything in force, or packets still held back."""
        return (self.faults is not None and self.faults.active) or bool(self._down) \
            or bool(self._up)

    def _fate(self, side: dict, direction: str) -> float | None:
        """None: drop the packet; else the wall-clock delay (s) before it goes on."""
        if side["cut"] or (side["loss"] and self.rng.random() * 100.0 < side["loss"]):
            self.dropped[direction] += 1
            return None
        delay = side["latency"]
        if side["jitter"]:
            delay += side["jitter"] * self.rng.random()
        return delay

    def down(self, buf, addr=None) -> None:
        """A packet the server sends: sent now, later or never.

        Parameters
        ----------
        buf : bytes
            One packed MAVLink packet.
        addr : tuple, optional
            The address of a reply; None for the peer.
        """
        delay = self._fate(self.faults.down, "down")
        if delay is None:
            return
        if delay <= 0.0 and not self._down:
            self.send(buf, addr)
            return
        self.delayed["down"] += 1
        self._order += 1
        heapq.heappush(self._down, (time.perf_counter() + delay, self._order, buf, addr))

    def up(self, chunks) -> list:
        """What the server read: the chunks to handle now (the rest later or never), plus the
        held-back ones now due.

        Parameters
        ----------
        chunks : list of (bytes, addr)
            One read's datagrams (or stream chunks).
        """
        out = []
        side = self.faults.up
        now = time.perf_counter()
        for data, addr in chunks:
            delay = self._fate(side, "up")
            if delay is None:
                continue
            if delay <= 0.0:
                out.append((data, addr))
            else:
                self.delayed["up"] += 1
                self._order += 1
                heapq.heappush(self._up, (now + delay, self._order, data, addr))
        return self._due(self._up, now) + out if self._up else out

    def pump(self) -> None:
        """Send the held-back downlink packets now due."""
        if self._down:
            for buf, addr in self._due(self._down, time.perf_counter()):
                self.send(buf, addr)

    def next_release(self) -> float:
        """Wall time (perf_counter s) of the next held-back packet; inf when none."""
        times = [h[0][0] for h in (self._down, self._up) if h]
        return min(times) if times else math.inf

    @staticmethod
    def _due(heap: list, now: float) -> list:
        out = []
        while heap and heap[0][0] <= now:
            _, _, data, addr = heapq.heappop(heap)
            out.append((data, addr))
        return out
