"""The companion's links: the select loop over the vehicle and ground-station links, framing
and routing of what arrives, link-loss detection, and what it sends (heartbeat, STATUSTEXT).

Vehicle data is taken only from the vehicle's address; a UDP datagram is parsed on its own (a
broken packet never swallows the next one); no exception escapes one message.  Link loss: no sensor
data for SENSOR_TIMEOUT, or no vehicle heartbeat for HEARTBEAT_TIMEOUT (wall clock), reported once.

Each link has its own sequence numbers (:mod:`companion.station` for the ground station's).  Let
in per link: on the vehicle link only the autopilot (system 1, component 1, from the vehicle's
address) and only what is for our system, everybody, or the station (routed there); on the
station link only the station (:meth:`companion.station.Station.admit`).  What else arrives is
ignored and counted per link (summary line at exit).
"""

from __future__ import annotations

import select
import time
import traceback

from companion.station import FOR_OTHERS, FROM_OTHERS, target_of
from eigenquad_core import link, signing
from eigenquad_core.transport import Link, reset_parser

mavlink = link.mavlink

COMPANION_SYSTEM = 1
COMPANION_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
VEHICLE_SYSTEM = 1
VEHICLE_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1

SENSOR_TIMEOUT = 0.2  # s wall: no sensor data for this long is a lost link
HEARTBEAT_TIMEOUT = 3.0  # s wall: no vehicle heartbeat for this long is a lost link
DISCOVERY_HEARTBEAT = 0.05  # s wall between heartbeats until the vehicle answers (or after a
# link loss): a plant that starts listening a moment after us starts streaming at once
LOG_STAMP_AHEAD = 0.01  # s a logged state's own time may be ahead of the last sensor's
PX4_END_WALL = 1.0  # s wall after a px4-sim disarm, at most, before the companion exits
SIGNING_TIMEOUT = 5.0  # s wall of refused vehicle messages, none verified, before giving up

_ID_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
_ID_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS
_ID_HIL_STATE = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_ID_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
_ID_COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
_ID_COMMAND_INT = mavlink.MAVLINK_MSG_ID_COMMAND_INT
_ID_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
_ID_PARAM_REQUEST_LIST = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST
_ID_PARAM_REQUEST_READ = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ
_ID_PARAM_SET = mavlink.MAVLINK_MSG_ID_PARAM_SET
# What the autopilot side reads (companion.autopilot_flight): estimate, handshake, TIMESYNC.
_AUTOPILOT_IDS = frozenset((
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ODOMETRY,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink.MAVLINK_MSG_ID_TIMESYNC,
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink.MAVLINK_MSG_ID_PARAM_VALUE,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
    mavlink.MAVLINK_MSG_ID_RC_CHANNELS, mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT))
_ID_BAD_DATA = mavlink.MAVLINK_MSG_ID_BAD_DATA  # framing, CRC or signature failures
_ID_UNKNOWN = mavlink.MAVLINK_MSG_ID_UNKNOWN  # a whole frame of an id the dialect lacks
_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
_ARMED_BASE_MODE = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class LinkMixin:
    """The Node's link handling (see the module docstring)."""

    def _send(self, msg, to=None) -> None:
        """Send one of our messages on one link (default the vehicle's), packed with that
        link's own sequence, and log it."""
        if to is not None and to is self.gcs:
            buf = self.station.own(msg)
        else:
            buf = link.pack(self.mav, msg)
        (to or self.vehicle).send(buf)
        if self.tlog is not None:
            self.tlog.write_bytes(self.log_time, buf)

    def _send_gcs_too(self, msg) -> None:
        """Send one of our messages on both links, each with its own sequence (the vehicle
        link's packet is the one logged)."""
        buf = link.pack(self.mav, msg)
        self.vehicle.send(buf)
        if self.gcs is not None:
            self.gcs.send(self.station.own(msg))
        if self.tlog is not None:
            self.tlog.write_bytes(self.log_time, buf)

    def _to_station(self, m) -> None:
        """A vehicle message on to the station, if it is a station's (and due)."""
        buf = self.station.forward(m, round(self.log_time * 1e6))
        if buf is not None:
            self.gcs.send(buf)

    def _heartbeat(self) -> None:
        self.last_hb_sent = self.now
        if self.px4:
            armed = self.flight.armed
            msg = link.heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                 _ARMED_BASE_MODE if armed else 0,
                                 mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY)
        else:
            msg = link.heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                 0, mavlink.MAV_STATE_ACTIVE)
        self._send_gcs_too(msg)

    def _statustext(self, severity: int, text: str) -> None:
        self._send_gcs_too(mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))

    def once(self, key: str, text: str) -> None:
        if key not in self.reported:
            self.reported.add(key)
            self.report(text)

    def run(self) -> int:
        self.report(f"link {self.vehicle.url} (local {self.vehicle.local}), protocol "
                    f"{self.protocol}, control {self.args.control_rate:g} Hz, scenario "
                    f"{self.scenario.name}, estimator {self.args.estimator or 'by the vehicle'}")
        stopping = None  # what asked to stop while a hand-back finishes
        try:
            while self.exit_code is None:
                try:
                    if self.stop_signal is not None and stopping is None:
                        stopping = f"signal {self.stop_signal}"
                        if not self._stop_for(stopping, 128 + self.stop_signal):
                            break
                    self._loop_once()
                except KeyboardInterrupt:
                    if stopping is not None or not self._stop_for("Ctrl-C", 130):
                        self.exit_code = 130
                        break
                    stopping = "Ctrl-C"
                except Exception as exc:  # a fatal error: hand back if flying, then stop
                    self.report(f"fatal error: {exc!r}\n{traceback.format_exc()}")
                    if stopping is not None or not self._stop_for("a fatal error", 1):
                        self.exit_code = 1
                        break
                    stopping = "a fatal error"
        finally:
            self._close()
        if self.stop_signal is not None and self.exit_code is None:
            return 128 + self.stop_signal
        return self.exit_code if self.exit_code is not None else 1

    def _loop_once(self) -> None:
        """One pass of the select loop: wall duties, then what every ready link brought."""
        self.now = time.monotonic()
        self._wall_duties()
        links = [t for t in (self.vehicle, self.gcs) if t is not None]
        fds, owner = [], {}
        for t in links:
            fd = t.fileno()
            if fd is not None:
                fds.append(fd)
                owner[fd if isinstance(fd, int) else fd.fileno()] = t
        if not fds:
            time.sleep(0.05)
            return
        try:
            ready, _, _ = select.select(fds, [], [], 0.05)
        except (OSError, ValueError):
            time.sleep(0.01)
            return
        self.now = time.monotonic()
        for fd in ready:
            t = owner[fd if isinstance(fd, int) else fd.fileno()]
            for data, addr in t.read():
                if self.exit_code is not None:
                    break  # done: what comes after the disarm's ACK is not ours to log
                self._chunk(t, data, addr)
            if getattr(t, "lost", False):  # a new connection starts a new byte stream
                t.lost = False
                reset_parser(t.parser)
                if t is self.vehicle:  # and new sequence numbers
                    self.quality.new_link()

    def _stop_for(self, why: str, code: int) -> bool:
        """Asked to stop (a signal, Ctrl-C, a fatal error): True when a hand-back to the
        autopilot is under way and the loop must go on until it is done (said), False to stop
        now."""
        if not self.stop_requested(why, code):
            return False
        self.report(f"{why}: the companion stops once the autopilot holds the vehicle "
                    f"(Ctrl-C again stops at once)")
        return True

    def _close(self) -> None:
        if self.refused:  # nothing was flown or commanded: the refusal's line says it all
            return self._close_links()
        f = self.flight
        sim = self.sim_total + f.sim_end
        wall = (time.monotonic() - self.wall_first) if self.wall_first is not None else 0.0
        rtf = f"{sim / wall:.1f}x" if wall > 0 else "-"
        self.report(f"summary: {self.ticks} ticks, {self.safe} safe commands, {self.bad_packets} "
                    f"bad packets, {self.unknown_ids} unknown id, {self.bad_values} bad values, "
                    f"{self.stale} stale samples, {self.errors} handler errors, {self.ignored} "
                    f"ignored, {self.losses} link losses, {self.restarts} "
                    f"restarts{self._rejected()}; sim {sim:.2f} s in "
                    f"{wall:.2f} s wall ({rtf} real time)")
        self.report(self.link_stats())
        if not self.px4:
            quality = self.quality.summary()
            self.report(quality)
            if self.tlog is not None:  # the link's loss in the log too (STATUSTEXT, 191); not
                # the round trip, a wall-clock figure: a lockstep log is the same for one seed
                loss = f"link loss {100.0 * self.quality.loss:.2f} %"
                self.tlog.write_bytes(self.log_time, link.pack(
                    self.mav, mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO,
                                                                 loss.encode()[:50])))
        stopped = self.stop_signal is not None or self.exit_code == 130
        state = self.vehicle_state()  # the last line says how the vehicle was left
        if stopped:
            how = f"signal {self.stop_signal}" if self.stop_signal is not None else "Ctrl-C"
            back = self.handback
            if back is not None and back.done:
                state = f"stopped by {how}: {back.describe()}; {self.vehicle.url} closed; {state}"
            else:
                state = (f"stopped by {how}: no more commands (the vehicle's own failsafe takes "
                         f"over); {self.vehicle.url} closed; {state}")
        if stopped or not self.px4:
            self.report(state)
        self._close_links()

    def _close_links(self) -> None:
        if self.tlog is not None:
            try:
                self.tlog.close()
            except OSError as exc:
                self.report(f"cannot write the log: {exc}")
        for t in (self.vehicle, self.gcs):
            if t is not None:
                t.close()

    def link_stats(self) -> str:
        """What each link let not in (from other systems, for other systems) and, with a ground
        station, what went there."""
        text = "links: " + self.vehicle_counts.text("vehicle")
        if self.gcs is not None:
            st = self.station
            text += (f"; {st.counts.text('station')}; to the station {st.forwarded} vehicle "
                     f"messages forwarded, {st.held} held back to station rates")
        return text

    def _ignore(self, counts, why: int) -> None:
        counts.count(why)
        self.ignored += 1

    def _rejected(self) -> str:
        if not self.signed:
            return ""
        unsigned, bad = signing.rejected(self.vehicle.parser)
        return f", rejected {unsigned} unsigned, {bad} bad signature"

    def _wall_duties(self) -> None:
        now = self.now
        self._design_done()
        self.vehicle.poll(now)
        if self.gcs is not None:
            self.gcs.poll(now)
        if (self.sensor_wall is not None and not self.sensor_lost
                and now - self.sensor_wall > SENSOR_TIMEOUT):
            self.sensor_lost = True
            self.losses += 1
            self.report(f"link lost: no sensor data for {SENSOR_TIMEOUT:g} s")
        if (self.vehicle_hb_wall is not None and not self.hb_lost
                and now - self.vehicle_hb_wall > HEARTBEAT_TIMEOUT):
            self.hb_lost = True
            self.losses += 1
            self.report(f"link lost: no vehicle heartbeat for {HEARTBEAT_TIMEOUT:g} s")
        # Heartbeats: simulated 1 Hz while sensors flow (in _sensor), wall clock otherwise.
        flowing = self.sensor_wall is not None and now - self.sensor_wall < 0.5
        if not flowing:
            contact = self.sensor_wall is not None or self.vehicle_hb_wall is not None
            interval = 1.0 if contact and not self.sensor_lost else DISCOVERY_HEARTBEAT
            if now - self.last_hb_sent >= interval:
                self._heartbeat()
        self._retry_command(now)
        if self.handback is not None:
            self._hand_back_poll()
        hs = self.handshake
        if hs is not None and not hs.done:
            self._handshake_send(hs.poll(now))
            if hs.done:
                self._handshake_finished()
        if hs is not None and hs.started is not None and now - self.last_timesync >= 1.0:
            self.last_timesync = now
            self._send(self.quality.request())
        o = self.offboard
        if o is not None and o.state == "asking" and o.should_ask(0.0, now):
            self._ask_mode()
        if self.signed and self.vehicle_hb_wall is None:
            self._check_signing(now)
        f = self.flight
        if (self.px4 and f.finished and f.finish_wall is not None
                and now - f.finish_wall > PX4_END_WALL):
            self.exit_code = 0

    def _check_signing(self, now: float) -> None:
        """Before the first verified vehicle heartbeat: say once that the vehicle's messages are
        refused (the key differs, or the vehicle does not sign), and give up after
        SIGNING_TIMEOUT s of that."""
        unsigned, bad = signing.rejected(self.vehicle.parser)
        if not unsigned + bad:
            return
        if self.signing_refused_wall is None:
            self.signing_refused_wall = now
            why = ("signed with another key" if bad >= unsigned else
                   "unsigned (the vehicle does not sign)")
            self.report(f"vehicle messages refused: {why}; check --signing-key")
        elif now - self.signing_refused_wall > SIGNING_TIMEOUT:
            self.report(f"no verified vehicle heartbeat in {SIGNING_TIMEOUT:g} s: {bad} messages "
                        f"with another key's signature, {unsigned} unsigned: wrong --signing-key")
            self.exit_code = 1

    def _chunk(self, t: Link, data: bytes, addr) -> None:
        parser = t.parser
        if t.datagram:
            n = len(data)
            if n > 11 and data[0] == 0xFD and data[1] + 12 == n and data[2] == 0 \
                    and not self.signed:
                if t is self.vehicle and self.log_only and \
                        data[7] | data[8] << 8 | data[9] << 16 in self.log_only:
                    # The true state asked for the log alone: logged as it came, not decoded
                    # (the log's reader checks its CRC).
                    self.log_time = self._stamp(data)  # what follows is of that step too
                    self.tlog.write_bytes(self.log_time, data)
                    self._count_frame(data[5], data[6], data[4], addr)  # not lost
                    return
                # One unsigned MAVLink 2 packet, the whole datagram (what a vehicle sends):
                # decode it without the byte-wise framing.
                try:
                    m = parser.decode(bytearray(data))
                except Exception:
                    self.bad_packets += 1
                    return
                try:
                    if t is self.vehicle:
                        self._vehicle_message(m, addr)
                    else:
                        self._gcs_message(m, addr)
                except Exception as exc:
                    self.errors += 1
                    self.once(f"error:{type(exc).__name__}",
                              f"error handling {m.get_type()}: {exc!r}\n{traceback.format_exc()}")
                return
            reset_parser(parser)
        try:
            m = parser.parse_char(data)
        except Exception:
            self.bad_packets += 1
            reset_parser(parser)
            return
        while m is not None:
            try:
                if t is self.vehicle:
                    self._vehicle_message(m, addr)
                else:
                    self._gcs_message(m, addr)
            except Exception as exc:  # no exception escapes a message
                self.errors += 1
                self.once(f"error:{type(exc).__name__}",
                          f"error handling {m.get_type()}: {exc!r}\n{traceback.format_exc()}")
            if self.exit_code is not None:
                return
            try:
                m = parser.parse_char(b"")
            except Exception:
                self.bad_packets += 1
                reset_parser(parser)
                return

    def _stamp(self, data: bytes) -> float:
        """The log time of a log-only state packet: its own time_boot_ms (the first field of
        ATTITUDE_QUATERNION and LOCAL_POSITION_NED) where that is within LOG_STAMP_AHEAD after
        the last sensor's time (in lockstep the plant sends a step's streams just before its
        HIL_SENSOR, so they are stamped with the time they describe), else the last sensor's."""
        now = self.log_time
        if data[7] == _ID_HIL_STATE or data[1] < 4:  # (a payload cut short: zeros)
            return now
        sent = int.from_bytes(data[10:14], "little") * 1e-3
        return sent if now <= sent <= now + LOG_STAMP_AHEAD else now

    def _intake(self, m) -> bool:
        """Count a bad packet or a frame of an unknown id, or log a good one; True for a message
        to handle.  (An unknown id is no damage: its CRC cannot be checked without the
        message's crc_extra, so it is counted apart and not handled.)"""
        mid = m.get_msgId()
        if mid == _ID_UNKNOWN:
            self.unknown_ids += 1
            return False
        if mid == _ID_BAD_DATA:
            if not signing.is_rejection(getattr(m, "reason", "")):  # refusals: signing counts
                self.bad_packets += 1
            return False
        if self.tlog is not None:
            self.tlog.write_bytes(self.log_time, m.get_msgbuf())
        return True

    def _count_frame(self, system: int, component: int, seq: int, addr) -> None:
        """A whole frame on the vehicle link, for its sender's sequence (link_quality): every
        sender on the vehicle's address but the companion itself (an echo is not the
        vehicle's)."""
        v = self.vehicle
        if v.datagram and v.peer is not None and addr != v.peer:
            return  # another endpoint, not this link
        if system == COMPANION_SYSTEM and component == COMPANION_COMPONENT:
            return
        self.quality.frame(system, component, seq, self.now)

    def _vehicle_message(self, m, addr) -> None:
        if m.get_msgId() != _ID_BAD_DATA:  # a whole frame, known id or not: its sequence counts
            self._count_frame(*link.frame_header(m.get_msgbuf()), addr)
        if not self._intake(m):
            return
        mid = m.get_msgId()
        from_vehicle = self.px4 or (m.get_srcSystem() == VEHICLE_SYSTEM
                                    and m.get_srcComponent() == VEHICLE_COMPONENT)
        v = self.vehicle
        if from_vehicle and v.datagram and addr != v.peer:
            # Vehicle data only from the vehicle's address (udpout: the one we send to; udpin:
            # the first sender of vehicle messages, or a new one after a link loss).
            if v.kind == "udpin" and (v.peer is None or self._silent()):
                v.peer = addr
            else:
                from_vehicle = False
        if not from_vehicle:  # only the autopilot belongs on the vehicle link
            self._ignore(self.vehicle_counts, FROM_OTHERS)
            return
        target = target_of(m)[0]
        station = self.station.system if self.gcs is not None else None
        if target not in (0, COMPANION_SYSTEM) and (station is None or target != station):
            self._ignore(self.vehicle_counts, FOR_OTHERS)
            return
        if self.gcs is not None:
            self._to_station(m)
            if target != 0 and target == station:
                if mid == _ID_COMMAND_ACK:
                    self._mode_ack(m)  # a station's mode change accepted: a take-over, at once
                return  # the station's answer, routed there: not ours
        if mid in _AUTOPILOT_IDS:
            self._ap_message(m)
            return
        if mid == _ID_HIL_SENSOR:
            if m.id == 0:  # the primary IMU (PX4 keys lockstep on it too)
                self._sensor(m)
            else:
                self.ignored += 1
        elif mid == _ID_HIL_GPS:
            self._gps(m)
        elif mid == _ID_HIL_STATE:
            self._state(m)
        elif mid == _ID_HEARTBEAT:
            self._vehicle_heartbeat(m)
        elif mid == _ID_COMMAND_ACK:
            if from_vehicle and self.handshake is not None and not self.handshake.done:
                self._ap_message(m)
            self._command_ack(m)
        else:
            self._addressed(m, self.vehicle)

    def _gcs_message(self, m, addr) -> None:
        if not self._intake(m):
            return
        if not self.station.admit(m):
            self.ignored += 1
            return
        if self.gcs.kind == "udpin" and addr is not None:
            self.gcs.peer = addr
        target = target_of(m)
        if target != (COMPANION_SYSTEM, COMPANION_COMPONENT):
            self.vehicle.send(m.get_msgbuf())  # for the vehicle (or everybody)
            self._station_command(m)
        if target[1] in (0, COMPANION_COMPONENT):
            self._addressed(m, self.gcs)

    def _addressed(self, m, reply_to: Link) -> None:
        """Parameter and command messages addressed to the companion."""
        mid = m.get_msgId()
        if mid not in (_ID_PARAM_REQUEST_LIST, _ID_PARAM_REQUEST_READ, _ID_PARAM_SET,
                       _ID_COMMAND_LONG, _ID_COMMAND_INT):
            return
        system, component = m.target_system, m.target_component
        me = COMPANION_COMPONENT
        if system not in (0, COMPANION_SYSTEM):
            self.ignored += 1
            return
        if mid in (_ID_COMMAND_LONG, _ID_COMMAND_INT):
            if component == me:
                self._command(m, reply_to)
            return
        if component not in (0, me):
            self.ignored += 1
            return
        self._on_param(m, reply_to)

    def _vehicle_heartbeat(self, m) -> None:
        self.vehicle_hb_wall = self.now
        self.vehicle_armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        if not self.px4:
            self._ap_heartbeat(m)
        if self.hb_lost:
            self.hb_lost = False
            self.report("link restored: vehicle heartbeat")

    def _silent(self) -> bool:
        """No sensor data for SENSOR_TIMEOUT (or never)."""
        return self.sensor_wall is None or self.now - self.sensor_wall > SENSOR_TIMEOUT
