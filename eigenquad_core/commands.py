"""The MAVLink command protocol (COMMAND_LONG / COMMAND_INT → COMMAND_ACK), shared by both
processes: a process registers a handler per command it supports; every command addressed to it
gets one COMMAND_ACK (MAV_RESULT_UNSUPPORTED for the others), sent before whatever the command
does afterwards (an answer to MAV_CMD_REQUEST_MESSAGE follows its ACK).

Reserved and unused parameters may be NaN (the command protocol says "reserved (default: NaN)",
and MAVSDK sends NaN in every parameter it does not set).  A handler names the parameters its
command *uses*; only a non-finite value there is refused: MAV_RESULT_DENIED, and a one-line reason
naming the command and the parameter for the process to say (STATUSTEXT) after the ACK.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from eigenquad_core.link import mavlink

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

# A handler: (message, *context) -> (MAV_RESULT, what to do after the ACK is sent, or None)
Handler = Callable[..., tuple[int, Callable[[], None] | None]]

PARAMS = ("param1", "param2", "param3", "param4", "param5", "param6", "param7")
# COMMAND_INT carries param5/param6 as x/y (int32, never NaN) and param7 as z.
_INT_FIELDS = {"param5": "x", "param6": "y", "param7": "z"}


def finite(*values: float) -> bool:
    """True when every value is a finite number (a command's used parameters).

    Parameters
    ----------
    *values : float
        Command parameters.

    Returns
    -------
    bool
        None of them NaN or infinite.
    """
    return all(math.isfinite(v) for v in values)


def command_name(command: int) -> str:
    """A MAV_CMD's name without its ``MAV_CMD_`` prefix (its number when the dialect lacks it).

    Parameters
    ----------
    command : int
        MAV_CMD id.

    Returns
    -------
    str
        For example ``COMPONENT_ARM_DISARM``.
    """
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


def param_value(m, name: str) -> float:
    """Parameter ``name`` (``param1`` .. ``param7``) of a COMMAND_LONG or COMMAND_INT.

    Parameters
    ----------
    m : MAVLink_command_long_message or MAVLink_command_int_message
        The command.
    name : str
        ``param1`` .. ``param7`` (COMMAND_INT: param5..7 are its x, y, z).

    Returns
    -------
    float
        The value as sent.
    """
    if m.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_INT and name in _INT_FIELDS:
        return float(getattr(m, _INT_FIELDS[name]))
    return float(getattr(m, name))


def non_finite(m, uses) -> str | None:
    """The first parameter of ``uses`` that is NaN or infinite in command ``m``, or None.

    Parameters
    ----------
    m : MAVLink_command_long_message or MAVLink_command_int_message
        The command.
    uses : iterable of str
        The parameters the command uses (``param1`` ..); the others may hold anything.

    Returns
    -------
    str or None
        For example ``"param1 is nan"``.
    """
    for name in uses:
        v = param_value(m, name)
        if not math.isfinite(v):
            return f"{name} is {v}"
    return None


def ack(m, result: int):
    """COMMAND_ACK answering command message ``m``, addressed to its sender.

    Parameters
    ----------
    m : MAVLink_command_long_message or MAVLink_command_int_message
        The command.
    result : int
        MAV_RESULT.

    Returns
    -------
    MAVLink_command_ack_message
        The answer (progress 0, result_param2 0).
    """
    return mavlink.MAVLink_command_ack_message(m.command, result, 0, 0, m.get_srcSystem(),
                                               m.get_srcComponent())


class CommandDispatcher:
    """Command id → handler; :meth:`answer` runs the handler and makes the ACK.

    Parameters
    ----------
    refuse : callable or None
        ``refuse(text)``, run after the ACK of a command refused for a non-finite used parameter
        (the process says why: a line and a STATUSTEXT); None: refused silently.
    """

    def __init__(self, refuse: Callable[[str], None] | None = None):
        self.handlers: dict[int, Handler] = {}
        self.uses: dict[int, tuple[str, ...]] = {}
        self.refuse = refuse
        self.refused = 0  # commands DENIED for a non-finite used parameter

    def on(self, command: int, handler: Handler, uses=()) -> None:
        """Handle MAV_CMD ``command`` with ``handler``.

        Parameters
        ----------
        command : int
            MAV_CMD id.
        handler : callable
            ``handler(m, *context) -> (result, after)``; ``after`` (or None) is for the caller
            to run once the ACK is sent.
        uses : iterable of str
            The parameters the command uses (``param1`` ..): a non-finite value in one of them
            is DENIED before the handler runs; the others may be NaN (reserved, unused).
        """
        self.handlers[command] = handler
        self.uses[command] = tuple(uses)

    def answer(self, m, *context):
        """The COMMAND_ACK for ``m`` and what to do after sending it.

        Parameters
        ----------
        m : MAVLink_command_long_message or MAVLink_command_int_message
            A command addressed to this component.
        *context
            Passed on to the handler (e.g. where the command came from).

        Returns
        -------
        tuple of (MAVLink_command_ack_message, callable or None)
            The ACK (UNSUPPORTED for a command without a handler) and the after-action.
        """
        handler = self.handlers.get(m.command)
        if handler is None:
            return ack(m, UNSUPPORTED), None
        bad = non_finite(m, self.uses[m.command])
        if bad is not None:
            self.refused += 1
            text = f"{command_name(m.command)}: {bad}"
            return ack(m, DENIED), (None if self.refuse is None else lambda: self.refuse(text))
        result, after = handler(m, *context)
        return ack(m, result), after


def command_long(target_system: int, target_component: int, command: int, *params: float,
                 confirmation: int = 0):
    """A COMMAND_LONG with up to seven parameters (the rest 0).

    Parameters
    ----------
    target_system, target_component : int
        Whom it is for.
    command : int
        MAV_CMD id.
    *params : float
        param1, param2, ... in order.
    confirmation : int
        0 for the first transmission, then 1, 2, ... for retries.

    Returns
    -------
    MAVLink_command_long_message
        The message.
    """
    p = list(params) + [0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target_system, target_component, command,
                                                confirmation, *p)
