"""The MAVLink parameter protocol, shared by both processes: a process declares its table
(:class:`Param` entries), this module answers PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET.

Every value travels as MAV_PARAM_TYPE_REAL32 in a PARAM_VALUE carrying the table's size
(``param_count``) and the entry's position (``param_index``); names are at most 16 characters (the
``param_id`` field).  What a process does with a refused PARAM_SET (count it, say why) is its own:
:meth:`ParamTable.set` says what happened, the process reports it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

from eigenquad_core.link import mavlink
from eigenquad_core.transport import param_name

NAME_LENGTH = 16  # characters of MAVLink's param_id

# What PARAM_SET did (ParamTable.set)
UNKNOWN = "unknown"  # no such name: nothing to answer with
NOT_FINITE = "not finite"  # NaN or infinite value: not applied
OUT_OF_RANGE = "out of range"  # outside [low, high]: not applied
READ_ONLY = "read-only"  # no setter: not applied
SET = "set"  # the setter was called with the value


@dataclasses.dataclass(frozen=True)
class Param:
    """One parameter: its name, how to read it, how to change it, its allowed range."""

    name: str  # ≤ 16 characters
    get: Callable[[], float]  # the present value, in parameter units
    set: Callable[[float], None] | None = None  # apply a value in [low, high]; None: read-only
    low: float = -math.inf  # allowed range, parameter units
    high: float = math.inf


class ParamTable:
    """A process's parameters in MAVLink order (the order of ``params``).

    Parameters
    ----------
    params : sequence of Param
        The entries; names unique, at most 16 characters.
    """

    def __init__(self, params):
        self.params = tuple(params)
        self.index = {p.name: i for i, p in enumerate(self.params)}
        if len(self.index) != len(self.params):
            raise ValueError("parameter names must be unique")
        for p in self.params:
            if not 0 < len(p.name) <= NAME_LENGTH:
                raise ValueError(f"parameter name {p.name!r}: 1..{NAME_LENGTH} characters")

    def __len__(self) -> int:
        return len(self.params)

    def find(self, raw) -> int | None:
        """The index of a parameter by ``param_id`` (bytes or text), or None.

        Parameters
        ----------
        raw : bytes, bytearray or str
            A PARAM_REQUEST_READ or PARAM_SET ``param_id``.

        Returns
        -------
        int or None
            Its position in the table.
        """
        return self.index.get(param_name(raw))

    def value_message(self, i: int):
        """PARAM_VALUE of entry ``i``, with the table's count and the entry's index.

        Parameters
        ----------
        i : int
            Position in the table.

        Returns
        -------
        MAVLink_param_value_message
            The message to send.
        """
        p = self.params[i]
        return mavlink.MAVLink_param_value_message(
            p.name.encode(), float(p.get()), mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), i)

    def list_messages(self):
        """The answer to PARAM_REQUEST_LIST: every PARAM_VALUE, in order.

        Returns
        -------
        generator of MAVLink_param_value_message
            One per entry (each value read when it is produced).
        """
        return (self.value_message(i) for i in range(len(self.params)))

    def read(self, m) -> int | None:
        """The entry a PARAM_REQUEST_READ asks for: by ``param_index`` when ≥ 0, else by name.

        Parameters
        ----------
        m : MAVLink_param_request_read_message
            The request.

        Returns
        -------
        int or None
            Its position, or None when there is no such parameter.
        """
        i = m.param_index if m.param_index >= 0 else self.find(m.param_id)
        return i if i is not None and 0 <= i < len(self.params) else None

    def set(self, m) -> tuple[int | None, str]:
        """Apply a PARAM_SET when its value is finite and in range (calling the entry's setter).

        Parameters
        ----------
        m : MAVLink_param_set_message
            The request.

        Returns
        -------
        tuple of (int or None, str)
            The entry's position (None: no such name) and what happened: UNKNOWN, NOT_FINITE,
            OUT_OF_RANGE, READ_ONLY or SET.  The answer is the entry's PARAM_VALUE either way.
        """
        i = self.find(m.param_id)
        if i is None:
            return None, UNKNOWN
        p, value = self.params[i], float(m.param_value)
        if not math.isfinite(value):
            return i, NOT_FINITE
        if p.set is None:
            return i, READ_ONLY
        if not p.low <= value <= p.high:
            return i, OUT_OF_RANGE
        p.set(value)
        return i, SET
