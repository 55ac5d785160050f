"""The plant's command protocol: COMMAND_LONG / COMMAND_INT through the shared
:class:`eigenquad_core.commands.CommandDispatcher` (arm/disarm, SET_MESSAGE_INTERVAL,
REQUEST_MESSAGE).
"""

from __future__ import annotations

from eigenquad_core import commands, link

M = link.mavlink


class CommandsMixin:
    """The PlantServer's commands: MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_CMD_REQUEST_MESSAGE (of a message it can encode); the others are UNSUPPORTED.  A
    non-finite param1 or param2 is DENIED and counted as a bad value."""

    def _make_dispatcher(self) -> commands.CommandDispatcher:
        dispatcher = commands.CommandDispatcher()
        dispatcher.on(M.MAV_CMD_COMPONENT_ARM_DISARM, self._on_arm)
        dispatcher.on(M.MAV_CMD_SET_MESSAGE_INTERVAL, self._on_set_interval)
        dispatcher.on(M.MAV_CMD_REQUEST_MESSAGE, self._on_request_message)
        return dispatcher

    def _on_command(self, m, addr) -> None:
        if not self._for_us(m):
            return
        ack, after = self.dispatcher.answer(m, addr)
        self._reply(ack, addr)
        if after is not None:
            after()

    def _finite(self, m) -> bool:
        if commands.finite(m.param1, m.param2):
            return True
        self.bad_values += 1
        return False

    def _on_arm(self, m, addr):
        if not self._finite(m) or m.param1 not in (0.0, 1.0):
            return commands.DENIED, None
        arm = m.param1 == 1.0
        return commands.ACCEPTED, lambda: self._set_armed(arm)

    def _on_set_interval(self, m, addr):
        if not self._finite(m):
            return commands.DENIED, None
        mid = int(m.param1)
        if mid not in self._encoders or not self.streams.set_interval(mid, m.param2, self._usec()):
            return commands.DENIED, None
        self._next_any = 0
        return commands.ACCEPTED, None

    def _on_request_message(self, m, addr):
        if not self._finite(m):
            return commands.DENIED, None
        mid = int(m.param1)
        if mid not in self._encoders:
            return commands.DENIED, None
        return commands.ACCEPTED, lambda: self._reply(self._encoders[mid](self._usec()), addr)
