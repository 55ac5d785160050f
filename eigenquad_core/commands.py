"""The MAVLink command protocol (COMMAND_LONG / COMMAND_INT → COMMAND_ACK), shared by both
processes: a process registers a handler per command it supports; every command addressed to it
gets one COMMAND_ACK (MAV_RESULT_UNSUPPORTED for the others), sent before whatever the command
does afterwards (an answer to MAV_CMD_REQUEST_MESSAGE follows its ACK).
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
    """Command id → handler; :meth:`answer` runs the handler and makes the ACK."""

    def __init__(self):
        self.handlers: dict[int, Handler] = {}

    def on(self, command: int, handler: Handler) -> None:
        """Handle MAV_CMD ``command`` with ``handler``.

        Parameters
        ----------
        command : int
            MAV_CMD id.
        handler : callable
            ``handler(m, *context) -> (result, after)``; ``after`` (or None) is for the caller
            to run once the ACK is sent.
        """
        self.handlers[command] = handler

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
        result, after = (UNSUPPORTED, None) if handler is None else handler(m, *context)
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
