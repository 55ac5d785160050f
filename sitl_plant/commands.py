"""The plant's command protocol: COMMAND_LONG / COMMAND_INT through the shared
:class:`eigenquad_core.commands.CommandDispatcher` (arm/disarm, SET_MESSAGE_INTERVAL,
REQUEST_MESSAGE).
"""

from __future__ import annotations

from eigenquad_core import commands, link
from sitl_plant.emulation import data_stream_messages

M = link.mavlink


class CommandsMixin:
    """The PlantServer's commands: MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_CMD_REQUEST_MESSAGE (of a message it can encode), MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    (param1 1: AUTOPILOT_VERSION), and with ``--emulate`` MAV_CMD_DO_SET_MODE (the emulated
    autopilot's modes, :mod:`sitl_plant.emulation`); the others are UNSUPPORTED.  A non-finite
    param1 or param2 is DENIED and counted as a bad value."""

    def _make_dispatcher(self) -> commands.CommandDispatcher:
        dispatcher = commands.CommandDispatcher()
        dispatcher.on(M.MAV_CMD_COMPONENT_ARM_DISARM, self._on_arm)
        dispatcher.on(M.MAV_CMD_SET_MESSAGE_INTERVAL, self._on_set_interval)
        dispatcher.on(M.MAV_CMD_REQUEST_MESSAGE, self._on_request_message)
        dispatcher.on(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, self._on_capabilities)
        if self.emulation is not None:
            dispatcher.on(M.MAV_CMD_DO_SET_MODE, self._on_do_set_mode)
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

    def _on_capabilities(self, m, addr):
        if m.param1 != 1.0:
            return commands.DENIED, None
        return commands.ACCEPTED, lambda: self._reply(self._autopilot_version(self._usec()), addr)

    def _on_do_set_mode(self, m, addr):
        # param1 base mode, param2 custom (main) mode, param3 PX4's sub mode; NaN in param1 or
        # param2: DENIED by set_mode
        return self.emulation.set_mode(m.param1, m.param2, m.param3), None

    def _on_set_mode(self, m, addr) -> None:
        """SET_MODE (11), answered with a COMMAND_ACK as the emulated autopilot answers it (PX4:
        command 176, ArduPilot: command 11)."""
        if m.target_system not in (0, self.sysid):
            self.other_targets += 1
            return
        px4 = self.emulation.px4
        result = self.emulation.set_mode(m.base_mode, m.custom_mode >> 16 & 0xFF if px4
                                         else m.custom_mode, m.custom_mode >> 24 if px4 else 0)
        command = M.MAV_CMD_DO_SET_MODE if px4 else M.MAVLINK_MSG_ID_SET_MODE
        self._reply(M.MAVLink_command_ack_message(command, result, 0, 0, m.get_srcSystem(),
                                                  m.get_srcComponent()), addr)

    def _on_data_stream(self, m, addr) -> None:
        """REQUEST_DATA_STREAM (66, ArduPilot emulation): a group of streams at a rate, or off."""
        if not self._for_us(m):
            return
        on = m.start_stop and m.req_message_rate > 0
        interval = 1e6 / m.req_message_rate if on else -1
        for mid in data_stream_messages(m.req_stream_id):
            self.streams.set_interval(mid, interval, self._usec())
        self._next_any = 0
