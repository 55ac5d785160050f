"""The handshake with the vehicle: who it is, whether it is a simulator, its hover thrust.

It starts at the first HEARTBEAT from the vehicle's autopilot component (1) and asks, by
COMMAND_LONG MAV_CMD_REQUEST_MESSAGE (512), for AUTOPILOT_VERSION (148), and by
PARAM_REQUEST_READ for the ``SIM_*`` parameters of :data:`companion.autopilot.SIM_PARAMS` and, on
PX4 or ArduPilot, for the hover-thrust parameter (MPC_THR_HOVER / MOT_THST_HOVER) and the others of
:data:`companion.autopilot.HANDSHAKE_PARAMS` (GUID_OPTIONS, GUID_TIMEOUT, the angle boost, ...).
Requests are repeated every :data:`RETRY` s (wall) until answered; what has not been
answered after :data:`TIMEOUT` s is taken as absent (a parameter that does not exist is never
answered, by the parameter protocol; an autopilot that does not know REQUEST_MESSAGE answers it
UNSUPPORTED).  A ``SIM_*`` parameter that answers settles "simulator" on its own, so the
handshake does not wait on AUTOPILOT_VERSION then: on a lossy line that long message may need
many tries while a plant in the air gets no command.  The handshake is then done and
:attr:`Handshake.autopilot` says who it is.

The class only decides what to send and when; the node sends it (one place owns the link).
"""

from __future__ import annotations

import math

from companion import autopilot as ap
from eigenquad_core import commands
from eigenquad_core.link import mavlink
from eigenquad_core.transport import param_name

RETRY = 0.25  # s wall between repeated requests (an autopilot answers in milliseconds)
TIMEOUT = 3.0  # s wall after the first heartbeat: what is not answered is absent
AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1


class Handshake:
    """Identify the vehicle (see the module docstring).

    Parameters
    ----------
    target_system : int
        The vehicle's system id.
    """

    def __init__(self, target_system: int = 1):
        self.target = target_system
        self.heartbeat_autopilot: int | None = None  # MAV_AUTOPILOT of its first HEARTBEAT
        self.started: float | None = None  # wall s of that heartbeat
        self.version = None  # AUTOPILOT_VERSION, or None
        self.version_done = False
        self.params: dict[str, float] = {}  # the parameters it answered
        self.wanted: tuple[str, ...] = ()
        self.last_sent = -math.inf
        self.autopilot: ap.Autopilot | None = None  # set when done

    @property
    def done(self) -> bool:
        """True once the vehicle is identified."""
        return self.autopilot is not None

    def heartbeat(self, m, now: float) -> list:
        """The vehicle's HEARTBEAT (component 1): the first starts the handshake.

        Parameters
        ----------
        m : MAVLink_heartbeat_message
        now : float
            Wall clock, s.

        Returns
        -------
        list of MAVLink_message
            What to send now.
        """
        if self.started is not None:
            return []
        self.heartbeat_autopilot = m.autopilot
        self.started = now
        kind = ap.kind_of(m.autopilot)
        wanted = list(ap.SIM_PARAMS)
        if kind in ap.HOVER_PARAM:
            wanted.append(ap.HOVER_PARAM[kind])
        wanted.extend(ap.HANDSHAKE_PARAMS.get(kind, ()))
        self.wanted = tuple(wanted)
        return self._requests(now)

    def _requests(self, now: float) -> list:
        self.last_sent = now
        out = []
        if not self.version_done:
            out.append(commands.command_long(self.target, AUTOPILOT_COMPONENT,
                                             mavlink.MAV_CMD_REQUEST_MESSAGE,
                                             mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        for name in self._missing():
            out.append(mavlink.MAVLink_param_request_read_message(
                self.target, AUTOPILOT_COMPONENT, name.encode(), -1))
        return out

    def _missing(self) -> list[str]:
        have_sim = any(n.startswith("SIM_") for n in self.params)
        return [n for n in self.wanted if n not in self.params
                and not (have_sim and n.startswith("SIM_"))]

    def message(self, m) -> None:
        """A message from the vehicle's autopilot: AUTOPILOT_VERSION, PARAM_VALUE, COMMAND_ACK.

        Parameters
        ----------
        m : MAVLink_message
        """
        if self.done or self.started is None:
            return
        t = m.get_type()
        if t == "AUTOPILOT_VERSION":
            self.version, self.version_done = m, True
        elif t == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and \
                m.result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
            self.version_done = True  # it cannot send one
        elif t == "PARAM_VALUE":
            name = param_name(m.param_id)
            if name in self.wanted and math.isfinite(m.param_value):
                self.params[name] = float(m.param_value)
        self._finish_if_complete(False)

    def poll(self, now: float) -> list:
        """Repeat the unanswered requests, or finish after :data:`TIMEOUT`.

        Parameters
        ----------
        now : float
            Wall clock, s.

        Returns
        -------
        list of MAVLink_message
            What to send now.
        """
        if self.done or self.started is None:
            return []
        if now - self.started >= TIMEOUT:
            self._finish_if_complete(True)
            return []
        if now - self.last_sent >= RETRY:
            return self._requests(now)
        return []

    def _finish_if_complete(self, timed_out: bool) -> None:
        have_sim = any(n.startswith("SIM_") for n in self.params)
        if not timed_out and (not (self.version_done or have_sim) or self._missing()):
            return
        sim = next((n for n in self.params if n.startswith("SIM_")), None)
        self.autopilot = ap.identify(self.heartbeat_autopilot, self.version, sim)

    def hover_thrust(self) -> float | None:
        """The autopilot's hover-thrust parameter (0..1), or None when it has none or it is out of
        range."""
        kind = ap.kind_of(self.heartbeat_autopilot) if self.heartbeat_autopilot is not None \
            else ap.GENERIC
        value = self.params.get(ap.HOVER_PARAM.get(kind, ""))
        if value is None or not 0.05 <= value <= 0.95:
            return None
        return value
