"""A tiny stand-in for a *real* (not simulated) PX4 or ArduPilot on a UDP socket, for traffic
checks only: it has no physics (the vehicle hangs still where it is), says nothing of a
simulator, and records every message the companion sends it.

It answers what a real autopilot answers at a companion's handshake: HEARTBEAT (1 Hz, component
1, its own custom_mode), AUTOPILOT_VERSION on MAV_CMD_REQUEST_MESSAGE, PARAM_VALUE for the
parameters it has (MPC_THR_HOVER, COM_OF_LOSS_T, MC_AIRMODE or MOT_THST_HOVER, GUID_OPTIONS,
GUID_TIMEOUT, ATC_ANGLE_BOOST 0, ...; never a SIM_*), COMMAND_ACK for every command (DO_SET_MODE
accepted and applied with its sub mode, ARM accepted and applied), TIMESYNC; and it streams
ATTITUDE_QUATERNION, LOCAL_POSITION_NED and HIGHRES_IMU at 50 Hz of wall time, and at 5 Hz
EXTENDED_SYS_STATE (in the air while armed or above the ground) and a healthy estimator's report
(ArduPilot's EKF_STATUS_REPORT, PX4's ESTIMATOR_STATUS).
"""

from __future__ import annotations

import os
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

PX4_POSCTL = 3 << 16
PX4_OFFBOARD = 6 << 16


class FakeAutopilot:
    """A UDP server (udpin) that is the autopilot; ``received`` holds what arrived, in order."""

    def __init__(self, kind: str = "px4", armed: bool = False, altitude: float = 5.0):
        self.kind = kind
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.peer = None
        self.armed = armed
        self.custom_mode = PX4_POSCTL if kind == "px4" else 5  # POSCTL / LOITER
        self.altitude = altitude
        self.received: list[tuple[float, object]] = []  # (wall s, message)
        self.mode_log: list[tuple[float, int]] = []  # (wall s, custom_mode) at each change
        self.lock = threading.Lock()
        self.stop = False
        self.t0 = time.monotonic()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _send(self, msg) -> None:
        if self.peer is not None:
            self.sock.sendto(msg.pack(self.mav), self.peer)

    def set_mode(self, custom_mode: int) -> None:
        """Change the mode as a pilot or ground station would."""
        with self.lock:
            self.custom_mode = custom_mode
            self.mode_log.append((time.monotonic(), custom_mode))
        self._heartbeat()

    def _heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        autopilot = (mavlink.MAV_AUTOPILOT_PX4 if self.kind == "px4"
                     else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        self._send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode,
            mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY, 3))

    def _params(self) -> dict:
        if self.kind == "px4":
            return {"MPC_THR_HOVER": 0.42, "COM_OF_LOSS_T": 1.0, "MC_AIRMODE": 0.0}
        return {"MOT_THST_HOVER": 0.42, "GUID_OPTIONS": 8.0, "GUID_TIMEOUT": 3.0,
                "ATC_ANGLE_BOOST": 0.0, "ATC_THR_MIX_MAX": 0.5, "RC3_MIN": 1000.0,
                "RC3_MAX": 2000.0}

    def _handle(self, m) -> None:
        t = m.get_type()
        if t == "COMMAND_LONG":
            result = mavlink.MAV_RESULT_ACCEPTED
            if m.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
                self._ack(m, result)
                if int(m.param1) == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                    self._send(mavlink.MAVLink_autopilot_version_message(
                        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, 1 << 24 | 13 << 16 | 3 << 8,
                        0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1))
                return
            if m.command == mavlink.MAV_CMD_DO_SET_MODE:
                self._ack(m, result)
                mode = (int(m.param2) << 16 | int(m.param3) << 24 if self.kind == "px4"
                        else int(m.param2))
                self.set_mode(mode)
                return
            if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = m.param1 == 1.0
            self._ack(m, result)
        elif t == "PARAM_REQUEST_READ":
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            params = self._params()
            if name in params:
                self._send(mavlink.MAVLink_param_value_message(
                    name.encode(), params[name], mavlink.MAV_PARAM_TYPE_REAL32, len(params), 0))
        elif t == "TIMESYNC" and m.tc1 == 0:
            self._send(mavlink.MAVLink_timesync_message(time.monotonic_ns(), m.ts1))

    def _ack(self, m, result) -> None:
        self._send(mavlink.MAVLink_command_ack_message(m.command, result, 0, 0,
                                                       m.get_srcSystem(), m.get_srcComponent()))

    def _run(self) -> None:
        next_hb = next_stream = next_state = time.monotonic()
        while not self.stop:
            try:
                data, addr = self.sock.recvfrom(4096)
                self.peer = addr
                for m in self.parser.parse_buffer(data) or []:
                    with self.lock:
                        self.received.append((time.monotonic(), m))
                    self._handle(m)
            except TimeoutError:
                pass
            except OSError:
                return
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self._heartbeat()
            if now >= next_state:
                next_state = now + 0.2
                landed = (mavlink.MAV_LANDED_STATE_IN_AIR if self.armed or self.altitude > 0.0
                          else mavlink.MAV_LANDED_STATE_ON_GROUND)  # it hangs where it is
                self._send(mavlink.MAVLink_extended_sys_state_message(0, landed))
                if self.kind == "px4":
                    self._send(mavlink.MAVLink_estimator_status_message(
                        int((now - self.t0) * 1e6), 63, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1))
                else:
                    self._send(mavlink.MAVLink_ekf_status_report_message(63, 0.1, 0.1, 0.1, 0.1,
                                                                         0.0))
            if now >= next_stream:
                next_stream = now + 0.02
                ms = int((now - self.t0) * 1e3)
                self._send(mavlink.MAVLink_attitude_quaternion_message(ms, 1.0, 0.0, 0.0, 0.0,
                                                                       0.0, 0.0, 0.0))
                self._send(mavlink.MAVLink_local_position_ned_message(ms, 0.0, 0.0,
                                                                      -self.altitude, 0.0,
                                                                      0.0, 0.0))
                self._send(mavlink.MAVLink_highres_imu_message(ms * 1000, 0.0, 0.0, -9.81, 0.0,
                                                               0.0, 0.0, 0.2, 0.0, 0.4, 1013.0,
                                                               0.0, 0.0, 20.0, 0x1FFF))

    def messages(self, name: str) -> list[tuple[float, object]]:
        """What the companion sent of one type, as (wall s, message)."""
        with self.lock:
            return [(t, m) for t, m in self.received if m.get_type() == name]

    def close(self) -> None:
        """Stop the thread and the socket."""
        self.stop = True
        self.thread.join(5)
        self.sock.close()
