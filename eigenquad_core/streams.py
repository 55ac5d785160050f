"""Telemetry streams, shared by both processes: the sender's schedule (message id → interval,
changed by MAV_CMD_SET_MESSAGE_INTERVAL) and the receiver's request for an interval.

Intervals are µs of the sender's clock (simulated time in the plant); 0 is off.  In
SET_MESSAGE_INTERVAL, param2 -1 turns a stream off, 0 restores its default, > 0 sets it.
"""

from __future__ import annotations

import math

from eigenquad_core.commands import command_long
from eigenquad_core.link import mavlink


class Streams:
    """The schedule of the messages a process streams.

    Parameters
    ----------
    defaults : dict of int to int
        Message id → default interval, µs (0: off until asked for).
    fixed : iterable of int
        Message ids sent on their own schedule, which SET_MESSAGE_INTERVAL does not change.
    """

    def __init__(self, defaults: dict[int, int], fixed=()):
        self.defaults = dict(defaults)
        self.intervals = dict(defaults)
        self.next_due = {mid: 0 for mid in defaults}
        self.fixed = frozenset(fixed)

    def due(self, t_us: int) -> tuple[list[int], float]:
        """The streams due at ``t_us`` (in table order), advancing their schedule.

        Parameters
        ----------
        t_us : int
            The sender's clock, µs.

        Returns
        -------
        tuple of (list of int, float)
            Message ids to send now, and the earliest time any stream is due next (µs; inf
            when every stream is off).
        """
        out, nxt, next_due = [], math.inf, self.next_due
        for mid, interval in self.intervals.items():
            if interval <= 0:
                continue
            due = next_due[mid]
            if t_us >= due:
                out.append(mid)
                due += interval
                if due <= t_us:
                    due = t_us + interval
                next_due[mid] = due
            nxt = min(nxt, due)
        return out, nxt

    def set_interval(self, mid: int, interval_us: float, now_us: int) -> bool:
        """Apply SET_MESSAGE_INTERVAL (param1 ``mid``, param2 ``interval_us``).

        Parameters
        ----------
        mid : int
            Message id.
        interval_us : float
            -1 off, 0 default, > 0 the interval in µs.
        now_us : int
            The sender's clock, µs: a changed stream is next due now.

        Returns
        -------
        bool
            Accepted (False: not a stream of ours, a fixed one, or a negative interval other
            than -1).
        """
        if mid not in self.intervals or mid in self.fixed:
            return False
        if interval_us == -1:
            self.intervals[mid] = 0
        elif interval_us == 0:
            self.intervals[mid] = self.defaults[mid]
        elif interval_us > 0:
            self.intervals[mid] = max(1, round(interval_us))
        else:
            return False
        self.next_due[mid] = now_us
        return True


def interval_request(target_system: int, target_component: int, mid: int, interval_us: float):
    """MAV_CMD_SET_MESSAGE_INTERVAL asking a sender for a stream.

    Parameters
    ----------
    target_system, target_component : int
        The sender.
    mid : int
        Message id.
    interval_us : float
        -1 off, 0 default, > 0 the interval in µs.

    Returns
    -------
    MAVLink_command_long_message
        The request.
    """
    return command_long(target_system, target_component, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                        mid, interval_us)
