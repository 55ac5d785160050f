"""The companion's ground-station link (``--gcs URL``): what goes there, at what rates, with
which sequence numbers, and what is let in.

MAVLink counts loss per sender from the sequence number each sender gives its packets *on that
link*.  The companion's own messages (component 191) therefore get a sequence of their own on
the station link, and the vehicle's messages, of which the station gets only a part (never the
simulator's HIL stream, the rest at station rates), are sent on with a sequence of their own per
vehicle component (re-packed with the vehicle's system and component ids): the station sees every
packet it is sent, in order, and counts no loss that did not happen.

Station rates are those of PX4's ``normal`` MAVLink mode (``streams_mode_normal`` in
PX4-Autopilot src/modules/mavlink/mavlink_main.cpp), for the messages that reach the companion
faster for its own use (its log, its estimate); the rest go on as they come.

Routing (the MAVLink routing rules): a message addressed to a system goes to the link that system
was heard on; broadcasts (target 0, or no target) go everywhere but where they came from.  Let in:
on the station link, only the station (the system of the first message heard there that is not
the vehicle's) and only messages for the vehicle's system or everybody; what else arrives is
ignored and counted, per link, in two counts: *from others* and *for others*.
"""

from __future__ import annotations

from eigenquad_core import link

mavlink = link.mavlink

US = 1_000_000
# Minimum interval (µs of the vehicle's time) at which a message goes to the station, from PX4's
# normal mode; these are the ones that arrive faster (the log's true state at 50 Hz, the
# companion's estimate and set-points at 50 Hz).
STATION_INTERVAL = {
    mavlink.MAVLINK_MSG_ID_ATTITUDE: US // 15,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: US // 10,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: US // 1,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: US // 5,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: US // 5,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: US // 2,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: round(US / 1.5),
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: US // 1,
}
# The simulator's own traffic: never a station's.
NOT_FOR_STATIONS = frozenset((
    mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_HIL_GPS,
    mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,
    mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
))
FROM_OTHERS, FOR_OTHERS = 0, 1


def target_of(m) -> tuple[int, int]:
    """The (system, component) a message is addressed to; (0, 0) for a broadcast or a message
    without a target.

    Parameters
    ----------
    m : MAVLink_message
        Any message.

    Returns
    -------
    tuple of (int, int)
        Target system and component.
    """
    return getattr(m, "target_system", 0), getattr(m, "target_component", 0)


class LinkCounts:
    """Messages a link let not in: from systems that do not belong there, and for systems
    that are not ours (nor routed on)."""

    def __init__(self):
        self.counts = [0, 0]

    def count(self, why: int) -> None:
        """Count one message ignored.

        Parameters
        ----------
        why : int
            :data:`FROM_OTHERS` or :data:`FOR_OTHERS`.
        """
        self.counts[why] += 1

    def text(self, name: str) -> str:
        """``"NAME link: N from others, M for others"``, for the summary line.

        Parameters
        ----------
        name : str
            The link's name.

        Returns
        -------
        str
            The counts in words.
        """
        return f"{name} link: {self.counts[0]} from others, {self.counts[1]} for others"


class Station:
    """The station link's packers, rate limits and the station's identity.

    Parameters
    ----------
    system, component : int
        The companion's own ids (its messages on this link).
    vehicle_system : int
        The vehicle's system id: never the station's.
    """

    def __init__(self, system: int, component: int, vehicle_system: int):
        self.mav = link.make_mav(system, component)  # own sequence on this link
        self.vehicle_system = vehicle_system
        self.forwarders: dict[tuple[int, int], mavlink.MAVLink] = {}
        self.next_due: dict[tuple[int, int], int] = {}
        self.system: int | None = None  # the station's system id, from its first message
        self.counts = LinkCounts()
        self.forwarded = self.held = 0

    def own(self, msg, t_us: int | None = None) -> bytes | None:
        """One of the companion's messages packed for the station (its own sequence), or None
        when a rate-limited one is not due.

        Parameters
        ----------
        msg : MAVLink_message
            The message.
        t_us : int or None
            Its time, µs (for the rate limit); None: not limited.

        Returns
        -------
        bytes or None
            The packet.
        """
        if t_us is not None and not self._due(self.mav.srcComponent, msg.get_msgId(), t_us):
            return None
        return link.pack(self.mav, msg)

    def forward(self, m, t_us: int) -> bytes | None:
        """A vehicle message re-packed for the station with a sequence of its own per vehicle
        component, or None when it is not for stations or not due at station rates.

        Parameters
        ----------
        m : MAVLink_message
            A message from the vehicle.
        t_us : int
            The vehicle's time now, µs (the latest sensor time).

        Returns
        -------
        bytes or None
            The packet.
        """
        mid = m.get_msgId()
        if mid in NOT_FOR_STATIONS:
            return None
        target = target_of(m)[0]
        if target not in (0, self.system):
            return None  # for another system (ours): not routed to the station
        src = (m.get_srcSystem(), m.get_srcComponent())
        if not self._due(src[1], mid, t_us):
            self.held += 1
            return None
        mav = self.forwarders.get(src)
        if mav is None:
            mav = self.forwarders[src] = link.make_mav(*src)
        self.forwarded += 1
        return link.pack(mav, m)

    def admit(self, m) -> bool:
        """Whether a message from the station link is the station's and for the vehicle's
        system (or everybody); counts the others.

        Parameters
        ----------
        m : MAVLink_message
            A message received on the station link.

        Returns
        -------
        bool
            Let in.
        """
        src = m.get_srcSystem()
        if src == self.vehicle_system:
            self.counts.count(FROM_OTHERS)  # a vehicle's ids on the station link: not ours
            return False
        if self.system is None:
            self.system = src  # the first sender (a station need not send heartbeats first)
        if self.system is not None and src != self.system:
            self.counts.count(FROM_OTHERS)
            return False
        if target_of(m)[0] not in (0, self.vehicle_system):
            self.counts.count(FOR_OTHERS)
            return False
        return True

    def _due(self, component: int, mid: int, t_us: int) -> bool:
        """Rate limit on the vehicle's time, keeping the schedule's phase.  The time is that of
        the latest sensor sample, which a stream sent in the same step precedes: a tenth of the
        interval of slack lets a stream at the station rate through whole."""
        interval = STATION_INTERVAL.get(mid)
        if interval is None:
            return True
        key = (component, mid)
        due = self.next_due.get(key)
        slack = interval // 10
        if due is not None and due - interval <= t_us < due - slack:
            return False  # (before due - interval: the vehicle's time went back, a restart)
        on_time = due is not None and due - slack <= t_us < due + interval
        self.next_due[key] = due + interval if on_time else t_us + interval
        return True
