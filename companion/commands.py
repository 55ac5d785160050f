"""The companion's commands: the COMMAND_LONGs it sends the vehicle (arm, disarm, stream
intervals), retried until their COMMAND_ACK, and the answers to commands addressed to it.

Commands to the autopilot go one at a time, each retried (confirmation counting up) until its
COMMAND_ACK or :data:`COMMAND_TRIES` sends: COMMAND_ACK names the command but not its
parameters, so with two SET_MESSAGE_INTERVAL in flight nobody could tell which one was refused
(MAVLink command protocol).  The others wait in order; each has a function told its result
(``None``: never answered).
"""

from __future__ import annotations

from companion.station import STATION_INTERVAL
from companion.vehicle_link import (
    _ID_COMMAND_LONG,
    _ID_HEARTBEAT,
    COMPANION_COMPONENT,
    COMPANION_SYSTEM,
    VEHICLE_COMPONENT,
    VEHICLE_SYSTEM,
)
from eigenquad_core import commands, link
from eigenquad_core.streams import interval_request
from eigenquad_core.transport import Link

mavlink = link.mavlink

COMMAND_RETRY = 0.5  # s wall between COMMAND_LONG retries
COMMAND_TRIES = 10
LOG_STATE_US = 20_000  # µs between true-state, estimate and set-point records of a log (50 Hz)
# A vehicle's ground-station streams, off when no station is attached.
STATION_STREAMS = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                   mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)


class CommandsMixin:
    """The Node's command protocol, both ways."""

    def _command_long(self, command: int, p1: float) -> None:
        """Arm (p1 1) or disarm (p1 0) the vehicle: MAV_CMD_COMPONENT_ARM_DISARM, in turn."""
        self._queue_command(command, (p1,), lambda result: self._arm_answer(p1, result))

    def _queue_command(self, command: int, params: tuple, done) -> None:
        """Send a COMMAND_LONG to the autopilot now, or after the ones before it are answered.

        Parameters
        ----------
        command : int
            MAV_CMD.
        params : tuple of float
            param1.. (the rest 0).
        done : callable
            Called with the COMMAND_ACK's result, or None when it was never answered.
        """
        self.commands_waiting.append({"command": command, "params": params, "done": done})
        if self.command is None:
            self._next_command()

    def _next_command(self) -> None:
        self.command = self.commands_waiting.pop(0) if self.commands_waiting else None
        c = self.command
        if c is not None:
            c["tries"], c["sent"] = 1, self.now
            self._send(commands.command_long(VEHICLE_SYSTEM, VEHICLE_COMPONENT, c["command"],
                                             *c["params"]))

    def _drop_commands(self) -> None:
        """Forget the commands in flight and waiting (the plant restarted: a new flight)."""
        self.command = None
        self.commands_waiting = []

    def _arm_answer(self, p1: float, result: int | None) -> None:
        what = "arm" if p1 else "disarm"
        if result is None:
            self.report(f"no COMMAND_ACK for {what} after {COMMAND_TRIES} tries")
        elif result != mavlink.MAV_RESULT_ACCEPTED:
            self.report(f"{what} refused by the vehicle (MAV_RESULT {result})")
        else:
            self.vehicle_armed = bool(p1)  # before its next heartbeat says so
        if not p1 and (result is None or self.flight.finished):
            self.exit_code = 0

    def _make_dispatcher(self) -> commands.CommandDispatcher:
        """The commands the companion answers: MAV_CMD_REQUEST_MESSAGE of HEARTBEAT (by
        COMMAND_LONG; param1 used, the others may be NaN); every other command is
        UNSUPPORTED."""
        dispatcher = commands.CommandDispatcher(refuse=self._refuse)
        dispatcher.on(mavlink.MAV_CMD_REQUEST_MESSAGE, self._on_request_message, uses=("param1",))
        return dispatcher

    def _refuse(self, text: str) -> None:
        """A command refused for a non-finite parameter it uses: counted and said."""
        self.bad_values += 1
        self._statustext(mavlink.MAV_SEVERITY_WARNING, f"refused {text}")

    def _on_request_message(self, m, to: Link):
        if m.get_msgId() == _ID_COMMAND_LONG and m.param1 == _ID_HEARTBEAT:
            return commands.ACCEPTED, self._heartbeat
        return commands.UNSUPPORTED, None

    def _command(self, m, to: Link) -> None:
        ack, after = self.dispatcher.answer(m, to)
        self._send(ack, to)
        if after is not None:
            after()

    def _command_ack(self, m) -> None:
        self._mode_ack(m)
        back = self.handback
        if back is not None and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and \
                getattr(m, "target_component", 0) in (0, COMPANION_COMPONENT):
            back.disarm_ack(m.result)
            if m.result == mavlink.MAV_RESULT_ACCEPTED:
                self.vehicle_armed = False  # before its next heartbeat says so
            else:
                self.once(f"disarm-refused-{m.result}", f"disarm refused (MAV_RESULT "
                                                        f"{m.result}): trying again")
            self._hand_back_poll()
            return
        c = self.command
        if c is None or m.command != c["command"]:
            return
        if getattr(m, "target_system", 0) not in (0, COMPANION_SYSTEM) or getattr(
                m, "target_component", 0) not in (0, COMPANION_COMPONENT):
            return  # somebody else's command (a ground station's)
        self._next_command()
        c["done"](m.result)

    def _request_streams(self) -> None:
        """Ask for the streams the companion needs and stop the telemetry nobody reads (less to
        pack, send and parse in the lockstep loop): HIL_STATE_QUATERNION at the control rate for
        ``--estimator truth``, else off; without a ground station the plant's ground-station
        and state streams off; with one, the state streams at station rates (PX4's normal
        mode) and HIGHRES_IMU off.  With a log, the plant's true state (ATTITUDE_QUATERNION,
        LOCAL_POSITION_NED) at :data:`LOG_STATE_US` (the station gets them at its rates).  Sent
        before the first tick's answer, so every lockstep run sees the same streams."""
        aq = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
        lp = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        interval = {mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
                    self.period_us if self.truth_mode else -1,
                    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: -1}
        if self.gcs is None:
            for mid in (aq, lp) + STATION_STREAMS:
                interval[mid] = -1
        else:
            interval[aq] = STATION_INTERVAL[aq]
            interval[lp] = STATION_INTERVAL[lp]
        if self.tlog is not None:
            interval[aq] = interval[lp] = LOG_STATE_US
        if self.estimator_kind == "autopilot":  # the vehicle's estimate, at every tick
            interval[aq] = interval[lp] = self.period_us
        for mid, us in interval.items():
            self._send(interval_request(VEHICLE_SYSTEM, VEHICLE_COMPONENT, mid, us))

    def _request_truth(self) -> None:
        """A PX4-protocol simulator's true state, HIL_STATE_QUATERNION at :data:`LOG_STATE_US`,
        for the log alone (some simulators send it only when asked)."""
        if self.tlog is not None:
            self._send(interval_request(VEHICLE_SYSTEM, VEHICLE_COMPONENT,
                                        mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                                        LOG_STATE_US))

    def _retry_command(self, now: float) -> None:
        """Send the COMMAND_LONG waiting for its ACK again, every COMMAND_RETRY s, up to
        COMMAND_TRIES (wall clock; not while the link is down)."""
        c = self.command
        if c is not None and now - c["sent"] >= COMMAND_RETRY:
            if c["tries"] >= COMMAND_TRIES:
                self._next_command()
                c["done"](None)
            elif not self.sensor_lost:
                c["tries"] += 1
                c["sent"] = now
                self._send(commands.command_long(VEHICLE_SYSTEM, VEHICLE_COMPONENT, c["command"],
                                                 *c["params"], confirmation=c["tries"] - 1))
