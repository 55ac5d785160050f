"""The plant's command protocol: COMMAND_LONG / COMMAND_INT through the shared
:class:`eigenquad_core.commands.CommandDispatcher` (arm/disarm, SET_MESSAGE_INTERVAL,
REQUEST_MESSAGE, GET_HOME_POSITION, REQUEST_AUTOPILOT_CAPABILITIES).

What each command uses, from the MAVLink common message set (common.xml); the other parameters
are reserved and may be NaN (as MAVSDK sends them):

* MAV_CMD_COMPONENT_ARM_DISARM (400): param1 1 arm / 0 disarm (other values invalid); param2
  21196 (or ArduPilot's 2989) forces arming past the pre-arm check (a 3D position fix, see
  ARMING_CHECK), anything else (NaN included: not given) does not.  Disarming is never refused,
  but by the emulated ArduPilot in the air (not landed): MAV_RESULT_FAILED unless param2 is
  21196 (:meth:`sitl_plant.emulation.Emulation.disarm_refused`).
* MAV_CMD_SET_MESSAGE_INTERVAL (511): param1 message id, param2 interval µs (-1 off, 0 default).
* MAV_CMD_REQUEST_MESSAGE (512): param1 message id (one the plant can encode).
* MAV_CMD_GET_HOME_POSITION (410, deprecated, all reserved): HOME_POSITION after the ACK.
* MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520): param1 1: AUTOPILOT_VERSION after the ACK.
* MAV_CMD_DO_SET_MODE (176), with ``--emulate`` only: param1 base mode, param2 the emulated
  autopilot's mode number (PX4 main mode), param3 PX4's sub mode, used with AUTO only
  (:mod:`sitl_plant.emulation`).  Without ``--emulate``: UNSUPPORTED.

Every command addressed to the plant gets one COMMAND_ACK, UNSUPPORTED for the others.  A
non-finite value in a used parameter is DENIED, counted as a bad value, and said (stderr and a
STATUSTEXT naming the command and the parameter).
"""

from __future__ import annotations

import math

from eigenquad_core import commands, link
from sitl_plant.emulation import data_stream_messages

M = link.mavlink

# MAV_CMD_COMPONENT_ARM_DISARM param2 that forces: the MAVLink spec's 21196, and ArduPilot's
# 2989 for arming, which MAVProxy's "arm throttle force" sends.
FORCE = (21196, 2989)
REFUSAL_REPEAT = 1.0  # s simulated between two STATUSTEXTs giving the same refusal


class CommandsMixin:
    """The PlantServer's commands (see the module docstring)."""

    def _make_dispatcher(self) -> commands.CommandDispatcher:
        dispatcher = commands.CommandDispatcher(refuse=self._refuse)
        dispatcher.on(M.MAV_CMD_COMPONENT_ARM_DISARM, self._on_arm, uses=("param1",))
        dispatcher.on(M.MAV_CMD_SET_MESSAGE_INTERVAL, self._on_set_interval,
                      uses=("param1", "param2"))
        dispatcher.on(M.MAV_CMD_REQUEST_MESSAGE, self._on_request_message, uses=("param1",))
        dispatcher.on(M.MAV_CMD_GET_HOME_POSITION, self._on_get_home)
        dispatcher.on(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, self._on_capabilities,
                      uses=("param1",))
        if self.emulation is not None:  # the emulated autopilot's modes (sitl_plant.emulation)
            dispatcher.on(M.MAV_CMD_DO_SET_MODE, self._on_do_set_mode, uses=("param1", "param2"))
        return dispatcher

    def _on_command(self, m, addr) -> None:
        if not self._for_us(m):
            return
        ack, after = self.dispatcher.answer(m, addr)
        self._reply(ack, addr)
        if after is not None:
            after()

    def _refuse(self, text: str) -> None:
        """Count a refused command and say why, once a second (simulated) per reason: a flood
        of bad commands must not become a flood of STATUSTEXTs."""
        self.bad_values += 1
        last = self._refusals.get(text)
        if last is None or self.plant.time - last >= REFUSAL_REPEAT:
            self._refusals[text] = self.plant.time
            self._say(M.MAV_SEVERITY_WARNING, f"refused {text}")

    def _on_arm(self, m, addr):
        if m.param1 not in (0.0, 1.0):
            return commands.DENIED, lambda: self._refuse(
                f"COMPONENT_ARM_DISARM: param1 is {m.param1:g}")
        arm = m.param1 == 1.0
        forced = math.isfinite(m.param2) and round(m.param2) in FORCE
        if arm and not self.armed and not self.prearm_ok() and not forced:
            return commands.DENIED, lambda: self._say(
                M.MAV_SEVERITY_WARNING, "arming refused: pre-arm: no 3D position fix")
        if (not arm and self.emulation is not None
                and self.emulation.disarm_refused(forced and round(m.param2) == FORCE[0])):
            # as the SITL: FAILED and no STATUSTEXT; a line on stderr for the log
            return M.MAV_RESULT_FAILED, lambda: print(
                f"eigenquad plant: t={self.plant.time:.3f} s: disarm refused: flying (not "
                "landed)", file=self.out, flush=True)
        return commands.ACCEPTED, lambda: self._set_armed(arm)

    def _on_set_interval(self, m, addr):
        mid = int(m.param1)
        if mid not in self._encoders or not self.streams.set_interval(mid, m.param2, self._usec()):
            return commands.DENIED, None
        self._next_any = 0
        return commands.ACCEPTED, None

    def _on_request_message(self, m, addr):
        mid = int(m.param1)
        if mid not in self._encoders:
            return commands.DENIED, None
        return commands.ACCEPTED, lambda: self._reply(self._encoders[mid](self._usec()), addr)

    def _on_get_home(self, m, addr):
        return commands.ACCEPTED, lambda: self._reply(self._home_position(self._usec()), addr)

    def _on_capabilities(self, m, addr):
        if m.param1 != 1.0:
            return commands.DENIED, None
        return commands.ACCEPTED, lambda: self._reply(self._autopilot_version(self._usec()), addr)

    def _on_do_set_mode(self, m, addr):
        # param1 base mode, param2 custom (main) mode, param3 PX4's sub mode (NaN refused by
        # set_mode where AUTO uses it)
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
