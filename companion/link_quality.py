"""Link quality of the vehicle link: frame loss per sender from MAVLink sequence numbers, round
trip from TIMESYNC.

Loss.  Each sender (system, component) numbers every frame it sends on a link 0..255, whatever
the message (MAVLink 2 spec, "packet sequence number"), so every frame that arrives counts: the
decoded, those of an id this dialect does not know (``MAVLink_unknown``: its header is whole, only
its CRC cannot be checked) and those only logged, never decoded.  A frame that fails its CRC is
not counted: its header may be the damaged part.  A jump of k > 1 (mod 256) from one frame to the
next of the same sender is k − 1 frames lost on the way; a duplicate (k = 0) or a jump backwards
(k ≥ 128: reordered, or the sender restarted) loses nothing; a sender silent for
:data:`SILENCE_RESET` s, or a new connection (:meth:`LinkQuality.new_link`), starts afresh: a
link that was down loses nothing it did not carry.  The vehicle's own components (its system id:
the autopilot, component 1, and any other on board) are the link's loss; senders of other system
ids, routed through the vehicle, are counted and reported apart.

Round trip: the companion sends TIMESYNC (tc1 = 0, ts1 = its clock in ns) at 1 Hz; an autopilot
answers with tc1 = its own clock and the same ts1 (PX4's and ArduPilot's timesync), and
``now − ts1`` is the round trip.  A TIMESYNC request from the vehicle (tc1 = 0) is answered the
same way, which is what PX4 expects of an onboard computer.
"""

from __future__ import annotations

import time

from eigenquad_core.link import mavlink

# s wall without frames from a sender before its next sequence number starts afresh: the
# companion's heartbeat timeout, so that a component heard only at 1 Hz (its heartbeat) still
# counts a lost heartbeat or two, while a link down for longer than a link loss loses nothing.
SILENCE_RESET = 3.0


class _Sender:
    """One sender's count: frames received, frames lost, its last sequence number and time."""

    __slots__ = ("received", "lost", "seq", "wall")

    def __init__(self, seq: int, wall: float):
        self.received, self.lost, self.seq, self.wall = 0, 0, seq, wall


class LinkQuality:
    """Frames received and lost per sender on the vehicle link, and TIMESYNC round trips.

    Parameters
    ----------
    vehicle_system : int
        The vehicle's system id: its components' loss is the link's; other systems are routed
        through it and reported apart.
    """

    def __init__(self, vehicle_system: int = 1):
        self.vehicle_system = vehicle_system
        self.senders: dict[tuple[int, int], _Sender] = {}
        self.rtts: list[float] = []  # s, every round trip measured
        self._sent_ns: set[int] = set()

    def frame(self, system: int, component: int, seq: int, now: float) -> None:
        """Count one frame that arrived whole, from its header.

        Parameters
        ----------
        system, component : int
            Its sender.
        seq : int
            Its sequence number, 0..255.
        now : float
            Wall clock, s (time.monotonic).
        """
        key = (system, component)
        s = self.senders.get(key)
        if s is None:
            s = self.senders[key] = _Sender(seq, now)
        elif now - s.wall <= SILENCE_RESET:
            gap = (seq - s.seq) & 0xFF
            if 1 < gap < 128:
                s.lost += gap - 1
        s.received += 1
        s.seq, s.wall = seq, now

    def new_link(self) -> None:
        """A new connection (a TCP link made again): every sender's numbering starts afresh."""
        for s in self.senders.values():
            s.wall = -float("inf")

    def _vehicle(self):
        return [s for (system, _), s in self.senders.items() if system == self.vehicle_system]

    @property
    def received(self) -> int:
        """Frames that arrived from the vehicle's own components."""
        return sum(s.received for s in self._vehicle())

    @property
    def lost(self) -> int:
        """Frames the vehicle's own components sent that did not arrive."""
        return sum(s.lost for s in self._vehicle())

    @property
    def loss(self) -> float:
        """Share of the frames sent by the vehicle's components that did not arrive, 0..1."""
        received, lost = self.received, self.lost
        return lost / (received + lost) if received + lost else 0.0

    def request(self):
        """A TIMESYNC request (tc1 = 0, ts1 = now in ns) to send; its answer is a round trip."""
        ns = time.monotonic_ns()
        self._sent_ns.add(ns)
        if len(self._sent_ns) > 32:
            self._sent_ns.discard(min(self._sent_ns))
        return mavlink.MAVLink_timesync_message(0, ns)

    def timesync(self, m):
        """Handle a received TIMESYNC: record a round trip, or return the answer to a request.

        Parameters
        ----------
        m : MAVLink_timesync_message
            The vehicle's TIMESYNC.

        Returns
        -------
        MAVLink_timesync_message or None
            The answer to send when m is a request (tc1 = 0), else None.
        """
        if m.tc1 == 0:
            return mavlink.MAVLink_timesync_message(time.monotonic_ns(), m.ts1)
        if m.ts1 in self._sent_ns:
            self._sent_ns.discard(m.ts1)
            self.rtts.append((time.monotonic_ns() - m.ts1) * 1e-9)
        return None

    @staticmethod
    def _count(s: _Sender) -> str:
        text = f"{s.received} frames, {s.lost} lost"
        if s.lost:
            text += f" ({100.0 * s.lost / (s.received + s.lost):.2f} %)"
        return text

    def summary(self) -> str:
        """One line for the exit summary: the vehicle's frames and loss, per component; the
        routed senders' apart; the round trip (median and worst)."""
        own = sorted((c, s) for (system, c), s in self.senders.items()
                     if system == self.vehicle_system)
        routed = sorted((k, s) for k, s in self.senders.items() if k[0] != self.vehicle_system)
        line = (f"link quality: {self.received} frames from the vehicle, {self.lost} lost "
                f"({100.0 * self.loss:.2f} %)")
        if own:
            line += " [" + "; ".join(f"component {c}: {self._count(s)}" for c, s in own) + "]"
        line += "; routed through it: " + ("; ".join(
            f"system {k[0]} component {k[1]}: {self._count(s)}" for k, s in routed)
            if routed else "none")
        if self.rtts:
            r = sorted(self.rtts)
            line += f"; round trip {1e3 * r[len(r) // 2]:.1f} ms median, {1e3 * r[-1]:.1f} ms " \
                    f"worst ({len(r)} TIMESYNC)"
        else:
            line += "; round trip unknown (no TIMESYNC answered)"
        return line
