"""Handing the vehicle back to its autopilot: a flight through PX4 or ArduPilot never ends with
the companion simply falling silent.

Why.  Both autopilots fly the last set-point they were given until their own offboard-loss
failsafe: ArduPilot's GUIDED keeps the last attitude and thrust for ``GUID_TIMEOUT`` (3 s) and then
only levels, with no position hold (mode_guided.cpp, ``ModeGuided::angle_control_run``); PX4
waits ``COM_OF_LOSS_T``.  A zero-thrust set-point or a refused disarm in the air drops the vehicle.
So every way a flight ends (the scenario's end in the air, Ctrl-C, SIGTERM, a fatal error, a stale
or unhealthy estimate, a tick that keeps failing, a link back after a gap longer than the
autopilot's failsafe) asks the autopilot for a mode that holds the vehicle by itself, and the
companion keeps sending its hold set-points until the autopilot has confirmed the mode by its
COMMAND_ACK (ACCEPTED) *and* a HEARTBEAT showing it.

The hold modes, in the order asked (:func:`hold_modes`):

* ArduPilot BRAKE (17): mode_brake.cpp stops and holds position and altitude with the position
  controller, reading no stick.  LOITER (5) only when asked for (``--hold loiter``) *and*
  RC_CHANNELS shows the throttle stick centred: LOITER climbs or sinks with the throttle
  (mode_loiter.cpp, ``get_pilot_desired_climb_rate``), and a SITL without a transmitter sits at
  the stick's minimum, so LOITER lands it.
* PX4 AUTO.LOITER (main 4, sub 3): Navigator's loiter at the present position.
* The mode the flight was engaged from, first, when the pilot engaged the companion from a mode
  that holds (ArduPilot BRAKE, LOITER with the throttle centred, POSHOLD likewise; PX4
  AUTO.LOITER).
* Where every hold mode is refused (BRAKE needs a position estimate: mode_brake.cpp's
  ``requires_GPS``): the autopilot's own landing, ArduPilot LAND (9), PX4 AUTO.LAND (4, 6).

A landing (:meth:`HandBack.landing`) asks for LAND first (the hold modes after it), then watches
EXTENDED_SYS_STATE's landed_state until MAV_LANDED_STATE_ON_GROUND, and only then disarms
(MAV_CMD_COMPONENT_ARM_DISARM param1 0, never the force value 21196), repeated every
:data:`RETRY` s until the autopilot accepts it or disarms by itself (ArduPilot LAND disarms once
its land detector has fired: mode_land.cpp); which of the two happened is said.

A mode is asked for by MAV_CMD_DO_SET_MODE, every :data:`RETRY` s (wall) up to :data:`TRIES`
times; any answer but ACCEPTED or IN_PROGRESS is a refusal and the next mode is asked for at
once.  An ACCEPTED with no HEARTBEAT in that mode within :data:`CONFIRM` s is asked again.

The class only decides; :mod:`companion.autopilot_flight` sends and receives.
"""

from __future__ import annotations

from companion import autopilot as ap
from eigenquad_core.link import mavlink

RETRY = 1.0  # s wall between tries of one mode, and between disarms
TRIES = 3  # tries of one mode before the next
CONFIRM = 2.5  # s wall after ACCEPTED for a HEARTBEAT in the mode (both send 1 Hz heartbeats)
THROTTLE_CENTRE = 0.05  # of the stick's travel: RC_CHANNELS chan3 this close to mid is centred

ASKING, HELD, LANDING, DISARMING, DISARMED, FAILED = (
    "asking", "held", "landing", "disarming", "disarmed", "failed")
ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND


def throttle_centred(chan3_raw: int | None, low: float = 1000.0, high: float = 2000.0) -> bool:
    """True when the throttle stick (RC_CHANNELS chan3_raw, µs) is within
    :data:`THROTTLE_CENTRE` of its travel of the middle.

    Parameters
    ----------
    chan3_raw : int or None
        RC_CHANNELS.chan3_raw, µs (None or 0 or 65535: no RC).
    low, high : float
        The stick's ends, µs (ArduPilot's RC3_MIN, RC3_MAX).
    """
    if chan3_raw is None or chan3_raw in (0, 0xFFFF) or high <= low:
        return False
    return abs(chan3_raw - 0.5 * (low + high)) <= THROTTLE_CENTRE * (high - low)


def holds(kind: str, custom_mode: int, throttle_ok: bool) -> bool:
    """True when a mode holds the vehicle by itself (see the module docstring).

    Parameters
    ----------
    kind : str
        PX4 or ARDUPILOT.
    custom_mode : int
        HEARTBEAT.custom_mode.
    throttle_ok : bool
        The throttle stick is centred (modes that follow it hold only then).
    """
    if kind == ap.PX4:  # (POSCTL holds only with the sticks centred and RC present)
        return ap.same_mode(kind, custom_mode, ap.hold_mode(kind))
    if custom_mode == ap.COPTER_BRAKE:
        return True
    return custom_mode in (ap.COPTER_LOITER, ap.COPTER_POSHOLD) and throttle_ok


def hold_modes(kind: str, engaged_from: int | None = None, loiter: bool = False,
               throttle_ok: bool = False) -> list[int]:
    """The modes a hand-back asks for, in order (module docstring).

    Parameters
    ----------
    kind : str
        PX4 or ARDUPILOT.
    engaged_from : int, optional
        custom_mode the pilot engaged the companion from; first when it holds.
    loiter : bool
        ArduPilot: LOITER before BRAKE (``--hold loiter``), only with ``throttle_ok``.
    throttle_ok : bool
        RC_CHANNELS shows the throttle centred.
    """
    modes = []
    if engaged_from is not None and holds(kind, engaged_from, throttle_ok):
        modes.append(engaged_from)
    if kind == ap.ARDUPILOT and loiter and throttle_ok:
        modes.append(ap.COPTER_LOITER)
    modes.append(ap.hold_mode(kind))
    modes.append(ap.land_mode(kind))
    out = []
    for m in modes:  # each once, in order
        if not any(ap.same_mode(kind, m, o) for o in out):
            out.append(m)
    return out


class HandBack:
    """One hand-back (see the module docstring).

    Parameters
    ----------
    kind : str
        PX4 or ARDUPILOT.
    modes : list of int
        custom_mode values to ask for, in order (:func:`hold_modes`).
    why : str
        What ended the flight, for the user.
    land : bool
        A landing: after the first mode that is a landing mode, wait for ON_GROUND, then disarm.
    """

    def __init__(self, kind: str, modes: list[int], why: str, land: bool = False):
        self.kind, self.modes, self.why, self.land = kind, list(modes), why, land
        self.index = 0
        self.tries = 0
        self.asked_wall: float | None = None
        self.accepted_wall: float | None = None
        self.state = ASKING
        self.refusals: list[tuple[str, int | None]] = []  # (mode, MAV_RESULT or None: silent)
        self.disarmed_by: str | None = None  # "the companion's disarm" or "the autopilot itself"
        self.disarm_tries = 0
        self.disarm_wall: float | None = None

    @classmethod
    def landing(cls, kind: str, why: str = "the scenario's landing") -> HandBack:
        """A hand-back to the autopilot's own landing (LAND first, the hold modes after it)."""
        modes = [ap.land_mode(kind)] + [m for m in hold_modes(kind)
                                        if not ap.same_mode(kind, m, ap.land_mode(kind))]
        return cls(kind, modes, why, land=True)

    @property
    def wanted(self) -> int | None:
        """custom_mode asked for now (None once every mode was refused)."""
        return self.modes[self.index] if self.index < len(self.modes) else None

    @property
    def wanted_name(self) -> str:
        return ap.mode_name(self.kind, self.wanted) if self.wanted is not None else "-"

    @property
    def done(self) -> bool:
        """True when the companion may stop sending: held, disarmed, or nothing left to ask."""
        return self.state in (HELD, DISARMED, FAILED)

    @property
    def in_landing_mode(self) -> bool:
        return self.wanted is not None and ap.same_mode(self.kind, self.wanted,
                                                        ap.land_mode(self.kind))

    def due(self, wall: float) -> tuple[float, float, float] | None:
        """MAV_CMD_DO_SET_MODE param1..3 to send now (a first try or a retry), else None.

        Parameters
        ----------
        wall : float
            Wall clock, s.
        """
        if self.state != ASKING:
            return None
        if self.accepted_wall is not None:
            if wall - self.accepted_wall < CONFIRM:
                return None
            self.accepted_wall = None  # accepted, yet never shown: ask again
        if self.asked_wall is not None and wall - self.asked_wall < RETRY:
            return None
        if self.tries >= TRIES:
            self._next(None)
            if self.state != ASKING:
                return None
        self.tries += 1
        self.asked_wall = wall
        return ap.set_mode_params(self.kind, self.wanted)

    def _next(self, result: int | None) -> None:
        self.refusals.append((self.wanted_name, result))
        self.index += 1
        self.tries = 0
        self.asked_wall = self.accepted_wall = None
        if self.wanted is None:
            self.state = FAILED

    def ack(self, result: int, wall: float) -> None:
        """The COMMAND_ACK of our DO_SET_MODE.

        Parameters
        ----------
        result : int
            MAV_RESULT.
        wall : float
            Wall clock, s.
        """
        if self.state != ASKING:
            return
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self.accepted_wall = wall
        elif result != mavlink.MAV_RESULT_IN_PROGRESS:
            self._next(result)

    def heartbeat(self, custom_mode: int, armed: bool) -> None:
        """The vehicle's HEARTBEAT: the mode confirmed (with its ACK), or a disarm seen.

        Parameters
        ----------
        custom_mode : int
            HEARTBEAT.custom_mode.
        armed : bool
            MAV_MODE_FLAG_SAFETY_ARMED in its base_mode.
        """
        if self.state == ASKING and self.accepted_wall is not None \
                and ap.same_mode(self.kind, custom_mode, self.wanted):
            self.state = LANDING if self.land and self.in_landing_mode else HELD
        if not armed and self.state in (LANDING, DISARMING):
            self.state = DISARMED
            self.disarmed_by = self.disarmed_by or "the autopilot itself"

    def landed_state(self, state: int) -> None:
        """EXTENDED_SYS_STATE.landed_state: ON_GROUND in LAND starts the disarm.

        Parameters
        ----------
        state : int
            MAV_LANDED_STATE.
        """
        if self.state == LANDING and state == ON_GROUND:
            self.state = DISARMING

    def disarm_due(self, wall: float) -> bool:
        """True when a disarm (param1 0, not forced) should be sent now.

        Parameters
        ----------
        wall : float
            Wall clock, s.
        """
        if self.state != DISARMING:
            return False
        if self.disarm_wall is not None and wall - self.disarm_wall < RETRY:
            return False
        self.disarm_wall = wall
        self.disarm_tries += 1
        return True

    def disarm_ack(self, result: int) -> None:
        """The COMMAND_ACK of our disarm: accepted ends the landing; a refusal is tried again.

        Parameters
        ----------
        result : int
            MAV_RESULT.
        """
        if self.state == DISARMING and result == mavlink.MAV_RESULT_ACCEPTED:
            self.state = DISARMED
            self.disarmed_by = "the companion's disarm"

    def describe(self) -> str:
        """One line: what was reached and how."""
        refused = "; ".join(
            f"{name} refused (MAV_RESULT {r})" if r is not None else f"{name} not answered"
            for name, r in self.refusals)
        refused = f" ({refused})" if refused else ""
        if self.state == HELD:
            return f"handed back to {self.wanted_name}{refused}"
        if self.state == DISARMED:
            return (f"landed in {self.wanted_name} and disarmed by {self.disarmed_by}"
                    f"{refused}")
        if self.state == FAILED:
            return f"no hold mode accepted{refused}"
        return f"hand-back to {self.wanted_name} not confirmed ({self.state}){refused}"
