"""The companion's flight mode on an autopilot: asking for PX4 OFFBOARD or ArduPilot GUIDED, and
noticing a take-over.

PX4 accepts OFFBOARD only while a set-point stream above 2 Hz is already flowing (and falls back
after COM_OF_LOSS_T without one), so the companion streams *neutral* set-points (zero body rates
and zero thrust, or zero actuator controls: nothing to fly) for :data:`PRESTREAM` s of vehicle time
and at least :data:`PRESTREAM_COUNT` of them before it sends MAV_CMD_DO_SET_MODE, and keeps
streaming them until it is in the mode and the vehicle is armed.  The mode counts as entered when
its COMMAND_ACK says ACCEPTED (both autopilots switch before they answer) or the vehicle's
HEARTBEAT shows it; any other answer but IN_PROGRESS, or no answer after :data:`ASK_TRIES` tries,
is a refusal.  The neutral set-point is zero body rates with zero thrust while the vehicle is
disarmed, and with the hover thrust while it is armed (a vehicle hovering in POSCTL that switches
to OFFBOARD on it is held, not dropped, until the first real set-point a tick later).

Once in the mode, the vehicle's HEARTBEAT showing another mode is a *take-over* (a pilot's switch,
a ground station, a failsafe): the companion stops commanding at once, says so and never asks for
the mode back on its own.
"""

from __future__ import annotations

from companion import autopilot as ap

PRESTREAM = 1.0  # s of vehicle time of neutral set-points before asking for the mode
PRESTREAM_COUNT = 10
ASK_RETRY = 1.0  # s wall between DO_SET_MODE tries
ASK_TRIES = 5

STREAM, ASKING, ACTIVE, TAKEN, REFUSED = "stream", "asking", "active", "taken over", "refused"


class OffboardMode:
    """Where the companion stands with the autopilot's mode (see the module docstring).

    Parameters
    ----------
    kind : str
        companion.autopilot.PX4 or ARDUPILOT.
    """

    def __init__(self, kind: str):
        self.kind = kind
        self.state = STREAM
        self.stream_start: float | None = None  # vehicle s of the first neutral set-point
        self.streamed = 0
        self.asked_wall: float | None = None
        self.tries = 0
        self.custom_mode: int | None = None  # the vehicle's, from its HEARTBEAT
        self.left_to: str | None = None  # the mode it was taken over into

    @property
    def mode(self) -> str:
        """The vehicle's mode now, by name ("unknown" before its first HEARTBEAT)."""
        if self.custom_mode is None:
            return "unknown"
        return ap.mode_name(self.kind, self.custom_mode)

    @property
    def wanted(self) -> str:
        """The name of the mode the companion flies in."""
        return ap.mode_name(self.kind, ap.offboard_custom_mode(self.kind))

    def streamed_one(self, t: float) -> None:
        """A neutral set-point was sent at vehicle time t (s).

        Parameters
        ----------
        t : float
            Vehicle time, s.
        """
        if self.stream_start is None:
            self.stream_start = t
        self.streamed += 1

    def should_ask(self, t: float, wall: float) -> bool:
        """True when DO_SET_MODE should be sent now (first try or a retry).

        Parameters
        ----------
        t : float
            Vehicle time, s.
        wall : float
            Wall clock, s.
        """
        if self.state == STREAM:
            return (self.stream_start is not None and t - self.stream_start >= PRESTREAM
                    and self.streamed >= PRESTREAM_COUNT)
        if self.state == ASKING:
            return wall - self.asked_wall >= ASK_RETRY
        return False

    def asked(self, wall: float) -> bool:
        """DO_SET_MODE sent at wall time ``wall``; False when the tries are used up (refused).

        Parameters
        ----------
        wall : float
            Wall clock, s.
        """
        if self.tries >= ASK_TRIES:
            self.state = REFUSED
            return False
        self.state, self.asked_wall = ASKING, wall
        self.tries += 1
        return True

    def ack(self, result: int) -> str | None:
        """The COMMAND_ACK of DO_SET_MODE (MAV_RESULT); returns ACTIVE when it accepted the
        mode (PX4 and ArduPilot switch before they answer, and the HEARTBEAT sent before the
        ACK arrives before it on an ordered link), REFUSED when it refused.

        Parameters
        ----------
        result : int
            MAV_RESULT.
        """
        from eigenquad_core.link import mavlink

        if self.state != ASKING:
            return None
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self.state = ACTIVE
            self.custom_mode = ap.offboard_custom_mode(self.kind)
            return ACTIVE
        if result != mavlink.MAV_RESULT_IN_PROGRESS:
            self.state = REFUSED
            return REFUSED
        return None

    def heartbeat(self, custom_mode: int) -> str | None:
        """The vehicle's HEARTBEAT.custom_mode; returns ACTIVE when the mode was just entered,
        TAKEN when it was just left, else None.

        Parameters
        ----------
        custom_mode : int
            HEARTBEAT.custom_mode.
        """
        self.custom_mode = custom_mode
        inside = ap.in_offboard(self.kind, custom_mode)
        if self.state in (STREAM, ASKING) and inside:
            self.state = ACTIVE
            return ACTIVE
        if self.state == ACTIVE and not inside:
            self.state = TAKEN
            self.left_to = self.mode
            return TAKEN
        return None
