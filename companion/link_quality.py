"""Link quality of the vehicle link: packet loss from MAVLink sequence numbers, round trip from
TIMESYNC.

Loss: each sender (system, component) numbers its packets 0..255; a jump of k > 1 from one packet
to the next of the same sender means k − 1 packets lost on the way (a jump backwards by more than
half the range, or a gap after a silence, is counted as a restart, not as loss: a link that was
closed loses nothing it did not carry).  Round trip: the companion sends TIMESYNC (tc1 = 0, ts1 =
its clock in ns) at 1 Hz; an autopilot answers with tc1 = its own clock and the same ts1 (PX4's
and ArduPilot's timesync), and ``now − ts1`` is the round trip.  A TIMESYNC request from the
vehicle (tc1 = 0) is answered the same way, which is what PX4 expects of an onboard computer.
"""

from __future__ import annotations

import time

from eigenquad_core.link import mavlink

SILENCE_RESET = 1.0  # s wall without packets from a sender: its next sequence starts afresh


class LinkQuality:
    """Counts of received and lost packets per sender and TIMESYNC round trips."""

    def __init__(self):
        self._last: dict[tuple[int, int], tuple[int, float]] = {}  # sender -> (seq, wall s)
        self.received = 0
        self.lost = 0
        self.rtts: list[float] = []  # s, every round trip measured
        self._sent_ns: set[int] = set()

    def packet(self, m, now: float) -> None:
        """Count one received packet (its sequence number) of sender m.

        Parameters
        ----------
        m : MAVLink_message
            A decoded packet.
        now : float
            Wall clock, s (time.monotonic).
        """
        key = (m.get_srcSystem(), m.get_srcComponent())
        seq = m.get_seq()
        self.received += 1
        last = self._last.get(key)
        self._last[key] = (seq, now)
        if last is None or now - last[1] > SILENCE_RESET:
            return
        gap = (seq - last[0]) & 0xFF
        if 1 < gap < 128:
            self.lost += gap - 1

    @property
    def loss(self) -> float:
        """Share of the packets sent by the vehicle that did not arrive, 0..1."""
        total = self.received + self.lost
        return self.lost / total if total else 0.0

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

    def summary(self) -> str:
        """One line: packets, loss, round trip (median and worst), for the exit summary."""
        line = f"link quality: {self.received} packets from the vehicle, {self.lost} lost " \
               f"({100.0 * self.loss:.2f} %)"
        if self.rtts:
            r = sorted(self.rtts)
            line += f", round trip {1e3 * r[len(r) // 2]:.1f} ms median, {1e3 * r[-1]:.1f} ms " \
                    f"worst ({len(r)} TIMESYNC)"
        else:
            line += ", round trip unknown (no TIMESYNC answered)"
        return line
