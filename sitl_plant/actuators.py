"""The plant's motors: motor commands in (HIL_ACTUATOR_CONTROLS, SET_ACTUATOR_CONTROL_TARGET),
arming, and the failsafe (motors at SIM_FS_CMD while armed when commands stop).

With ``--emulate`` the emulated autopilot flies the motors (:mod:`sitl_plant.emulation`):
SET_ATTITUDE_TARGET and SET_ACTUATOR_CONTROL_TARGET are its set-points, HIL_ACTUATOR_CONTROLS only
answers lockstep ticks, and a missing answer only lets the clock run in real time (the motors are
not cut).
"""

from __future__ import annotations

import time

from eigenquad_core import link

M = link.mavlink

_ARMED_BIT = M.MAV_MODE_FLAG_SAFETY_ARMED


class ActuatorsMixin:
    """The PlantServer's motor commands, arming and failsafe."""

    def _on_actuators(self, m, addr) -> None:
        sact = m.get_msgId() == M.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
        if sact and self.emulation is not None:
            if not self._for_us(m) or not self.emulation.on_actuator_target(m):
                return
            commands, armed_flag = None, None  # a set-point of the emulated autopilot
        else:
            if sact and (not self._for_us(m) or m.group_mlx != 0):
                return
            _, commands, armed_flag = link.decode_actuator_commands(m, self.n)  # LinkError
            commands = [float(c) for c in commands]
        if self.lockstep and not self.fs_active:
            if self.awaiting is None or self.answered:
                if sact:
                    self.pending = (commands, armed_flag)
                else:
                    self.stale += 1
                return
            if not (sact or self.px4 or m.time_usec == self.awaiting):
                self.stale += 1
                return
            self.answered = True
        elif not sact and self._tick_sent:
            sent = self._tick_sent.pop(round(m.time_usec * 1e-6 * self.plant.rate), None)
            if sent is not None:
                self.latency.append(time.perf_counter() - sent)
        self._accept(commands, armed_flag)

    def _on_attitude_target(self, m, addr) -> None:
        """SET_ATTITUDE_TARGET (--emulate): a set-point; in lockstep it answers the tick whose
        time it carries in time_boot_ms."""
        if not self._for_us(m):
            return
        self.emulation.on_attitude_target(m)  # LinkError: counted
        if self.lockstep and not self.fs_active:
            if (self.awaiting is not None and not self.answered
                    and m.time_boot_ms == self.awaiting // 1000):
                self.answered = True
                self._accept(None, None)
            return
        self._accept(None, None)

    def _accept(self, commands, armed_flag) -> None:
        self.commands_in += 1
        if self.emulation is None:
            if self.px4 and armed_flag is not None:
                self._set_armed(armed_flag)
            self.cmd = commands if armed_flag is not False else [0.0] * self.n
        self.last_cmd_time = self.plant.time
        if self.fs_active:
            self.fs_active = False
            self._say(M.MAV_SEVERITY_INFO, "lockstep on: answers back" if self.emulation
                      is not None else "failsafe off: motor commands back")
        self._motors()

    def _motors(self) -> None:
        if not self.armed:
            out = [0.0] * self.n
        elif self.emulation is not None:
            out = self.emulation.commands
        elif self.fs_active:
            out = [self.fs_command] * self.n
        else:
            out = self.cmd
        self.plant.set_commands(out)

    def _set_armed(self, armed: bool) -> None:
        if armed == self.armed:
            return
        self.armed = armed
        self.last_cmd_time = self.plant.time
        if not armed and self.fs_active and not self.lockstep:
            self.fs_active = False
        self._say(M.MAV_SEVERITY_INFO, "armed" if armed else "disarmed")
        self._motors()

    def _failsafe(self, why: str) -> None:
        self.fs_active = True
        if self.emulation is not None:  # the emulated autopilot flies on; only the clock changes
            self._say(M.MAV_SEVERITY_NOTICE, f"lockstep off: {why}")
            return
        self.failsafe_events += 1
        self._say(M.MAV_SEVERITY_CRITICAL, f"failsafe on: {why}")
        self._motors()
