"""The autopilot's own estimate (``--estimator autopilot``): ATTITUDE_QUATERNION for attitude and
body rates, LOCAL_POSITION_NED (or ODOMETRY, when the autopilot sends that instead) for position
and velocity, HIGHRES_IMU for the accelerometer the rate form's thrust learning reads.

Positions are the autopilot's local NED frame moved so that the first one is the scenario's
initial position (the mission's waypoints are relative to where the flight starts, as with the
onboard estimator's first fix).  ODOMETRY's velocity is rotated into NED when its child frame is
the body (MAV_FRAME_BODY_FRD, PX4's choice).

Resets.  An EKF moves its position when it resets it (a GPS glitch accepted again, a change of
source): a LOCAL_POSITION_NED more than :data:`RESET_JUMP` from where the last one and its
velocity put it, or a new ODOMETRY ``reset_counter``, is a reset; the jump goes into the offset so
the companion's position is continuous (the vehicle is where it was: no kick), and it is counted.

Health (:meth:`AutopilotEstimate.fault`).  Every message flown on carries the autopilot's clock;
the estimate is *stale* when its attitude is older than :data:`ATTITUDE_STALE`, its position than
:data:`POSITION_STALE` or its accelerometer than :data:`IMU_STALE` on that clock (the newest time
any of them carries).  ArduPilot's EKF_STATUS_REPORT is *unhealthy* without the solution flags the
position loop needs (attitude, horizontal and vertical velocity, relative and absolute horizontal
position, absolute vertical position: :data:`EKF_NEEDED`), with constant-position mode, an
uninitialized EKF or a GPS glitch, or with two of its velocity, horizontal position and compass
variances at or above :data:`EKF_VARIANCE` (ArduPilot's own EKF failsafe test, ekf_check.cpp with
FS_EKF_THRESH's default); PX4's ESTIMATOR_STATUS likewise by its flags.  An EKF report older than
:data:`EKF_STALE` is stale too.
"""

from __future__ import annotations

import math

from eigenquad_core import quaternion as quat
from eigenquad_core.link import mavlink

_BODY_FRAMES = (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_NED,
                mavlink.MAV_FRAME_BODY_OFFSET_NED)

ATTITUDE_STALE = 0.2  # s of the autopilot's clock: ten 50 Hz attitudes missed
POSITION_STALE = 0.3  # s: fifteen 50 Hz positions missed
IMU_STALE = 0.5  # s
EKF_STALE = 1.0  # s: five 5 Hz reports missed
GAP = 0.5  # s between two messages of any stream flown on: the link was cut
RESET_JUMP = 1.0  # m off where the last position and its velocity put the next
EKF_VARIANCE = 0.8  # ArduPilot's FS_EKF_THRESH default
# The solution flags the position loop needs and those that make an estimate unfit, in the
# dialect's own enums: ArduPilot's EKF_STATUS_FLAGS, PX4's ESTIMATOR_STATUS_FLAGS.
_M = mavlink
EKF_NEEDED = (_M.EKF_ATTITUDE | _M.EKF_VELOCITY_HORIZ | _M.EKF_VELOCITY_VERT
              | _M.EKF_POS_HORIZ_REL | _M.EKF_POS_HORIZ_ABS | _M.EKF_POS_VERT_ABS)
EKF_BAD = _M.EKF_CONST_POS_MODE | _M.EKF_UNINITIALIZED | _M.EKF_GPS_GLITCHING
PX4_NEEDED = (_M.ESTIMATOR_ATTITUDE | _M.ESTIMATOR_VELOCITY_HORIZ | _M.ESTIMATOR_VELOCITY_VERT
              | _M.ESTIMATOR_POS_HORIZ_REL | _M.ESTIMATOR_POS_HORIZ_ABS
              | _M.ESTIMATOR_POS_VERT_ABS)
PX4_BAD = _M.ESTIMATOR_CONST_POS_MODE | _M.ESTIMATOR_GPS_GLITCH


def flag_faults(flags: int, enum: str, needed: int, bad: int) -> list[str]:
    """What a health report's flags say is wrong: ``no NAME`` for each needed flag missing, then
    ``NAME`` for each bad flag set, named by the dialect's enum (its common prefix dropped).

    Parameters
    ----------
    flags : int
        The report's flags.
    enum : str
        ``EKF_STATUS_FLAGS`` or ``ESTIMATOR_STATUS_FLAGS``.
    needed, bad : int
        Bit masks.
    """
    names = {bit: e.name.split("_", 1)[1] for bit, e in mavlink.enums[enum].items()
             if bit & (bit - 1) == 0}  # single flags (not the ENUM_END entry)
    missing = [f"no {names[b]}" for b in sorted(names) if b & needed and not flags & b]
    return missing + [names[b] for b in sorted(names) if b & bad and flags & b]


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


class AutopilotEstimate:
    """Latest attitude, position and IMU from the autopilot's telemetry.

    Parameters
    ----------
    initial_position : tuple of 3 float
        m NED: where the scenario starts; the autopilot's first position is placed there.
    """

    def __init__(self, initial_position=(0.0, 0.0, 0.0)):
        self.initial = tuple(initial_position)
        self.offset = None  # m, added to the autopilot's local positions
        self.attitude = None  # (time s, q, rates)
        self.position = None  # (time s, position, velocity)
        self.accel = None  # (time s, body specific force m/s²)
        self.bad = 0  # messages with non-finite or impossible values
        self.clock = None  # s: the newest autopilot time any message flown on carried
        self.ekf = None  # (time s, text of what is wrong or None) from the last health report
        self.resets = 0  # position resets taken into the offset
        self.reset_counter = None  # ODOMETRY's, last seen
        self.gap_end = None  # s: the autopilot's time of the first message after a gap

    def place_at(self, position) -> None:
        """Move the frame so that the latest position is ``position`` (m NED): a scenario that
        starts in the air, flown from the ground, starts where the vehicle stands.

        Parameters
        ----------
        position : tuple of 3 float
            m NED, scenario frame.
        """
        self.initial = tuple(position)
        if self.position is None:
            return
        t, p, v = self.position
        o = self.offset
        raw = [p[k] - o[k] for k in range(3)]
        self.offset = tuple(position[k] - raw[k] for k in range(3))
        self.position = (t, tuple(position), v)

    def _tick(self, t: float) -> None:
        if self.clock is None or t > self.clock:
            if self.clock is not None and t - self.clock > GAP:
                self.gap_end = t  # nothing came for a while: the link is back from a gap
            self.clock = t

    def attitude_quaternion(self, m) -> bool:
        """ATTITUDE_QUATERNION: attitude (w, x, y, z, body FRD to NED) and body rates; False when
        its values are bad.

        Parameters
        ----------
        m : MAVLink_attitude_quaternion_message
        """
        q = (m.q1, m.q2, m.q3, m.q4)
        w = (m.rollspeed, m.pitchspeed, m.yawspeed)
        if not _finite(*q, *w) or not 0.5 < quat.norm(q) < 1.5:
            self.bad += 1
            return False
        self.attitude = (m.time_boot_ms * 1e-3, quat.normalize(q), w)
        self._tick(self.attitude[0])
        return True

    def euler(self, m) -> bool:
        """ATTITUDE (ZYX Euler), for autopilots that send no quaternion; False when its values
        are bad.

        Parameters
        ----------
        m : MAVLink_attitude_message
        """
        values = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
        if not _finite(*values):
            self.bad += 1
            return False
        self.attitude = (m.time_boot_ms * 1e-3, quat.from_euler(m.roll, m.pitch, m.yaw),
                         values[3:])
        self._tick(self.attitude[0])
        return True

    def _place(self, t: float, p, v, reset: bool = False) -> None:
        if self.offset is None:
            self.offset = tuple(self.initial[k] - p[k] for k in range(3))
        o = self.offset
        if self.position is not None:
            t0, p0, v0 = self.position
            dt = max(t - t0, 0.0)
            ahead = [p0[k] + v0[k] * dt - o[k] for k in range(3)]  # where the last one put it
            jump = [p[k] - ahead[k] for k in range(3)]
            if reset or math.sqrt(sum(j * j for j in jump)) > RESET_JUMP:
                self.resets += 1
                o = self.offset = tuple(o[k] - jump[k] for k in range(3))
        self.position = (t, (p[0] + o[0], p[1] + o[1], p[2] + o[2]), tuple(v))
        self._tick(t)

    def local_position(self, m) -> None:
        """LOCAL_POSITION_NED: position (m) and velocity (m/s) NED.

        Parameters
        ----------
        m : MAVLink_local_position_ned_message
        """
        p, v = (m.x, m.y, m.z), (m.vx, m.vy, m.vz)
        if not _finite(*p, *v):
            self.bad += 1
            return
        self._place(m.time_boot_ms * 1e-3, p, v)

    def odometry(self, m) -> None:
        """ODOMETRY in MAV_FRAME_LOCAL_NED (others ignored); a body-frame velocity is rotated
        into NED with the message's own attitude.

        Parameters
        ----------
        m : MAVLink_odometry_message
        """
        if m.frame_id not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_FRD):
            return
        p, v, q = (m.x, m.y, m.z), (m.vx, m.vy, m.vz), tuple(m.q)
        if not _finite(*p, *v, *q) or not 0.5 < quat.norm(q) < 1.5:
            self.bad += 1
            return
        if m.child_frame_id in _BODY_FRAMES:
            v = quat.rotate(quat.normalize(q), v)
        counter = getattr(m, "reset_counter", None)
        reset = counter is not None and self.reset_counter is not None \
            and counter != self.reset_counter
        self.reset_counter = counter
        self._place(m.time_usec * 1e-6, p, v, reset)

    def highres_imu(self, m) -> None:
        """HIGHRES_IMU: the accelerometer (body FRD specific force, m/s²).

        Parameters
        ----------
        m : MAVLink_highres_imu_message
        """
        a = (m.xacc, m.yacc, m.zacc)
        if not _finite(*a):
            self.bad += 1
            return
        self.accel = (m.time_usec * 1e-6, a)
        self._tick(self.accel[0])

    def ekf_status(self, m, t: float | None = None) -> None:
        """ArduPilot's EKF_STATUS_REPORT: healthy or what is wrong (module docstring).

        Parameters
        ----------
        m : MAVLink_ekf_status_report_message
        t : float, optional
            Its time on the autopilot's clock, s (it carries none: default the newest seen).
        """
        wrong = flag_faults(int(m.flags), "EKF_STATUS_FLAGS", EKF_NEEDED, EKF_BAD)
        variances = {"velocity": m.velocity_variance, "position": m.pos_horiz_variance,
                     "compass": m.compass_variance}
        high = [f"{k} variance {v:.2f}" for k, v in variances.items()
                if not math.isfinite(v) or v >= EKF_VARIANCE]
        if len(high) >= 2:
            wrong += high
        self._health(t, f"EKF_STATUS_REPORT: {', '.join(wrong)}" if wrong else None)

    def estimator_status(self, m) -> None:
        """PX4's ESTIMATOR_STATUS: healthy or what is wrong, by its solution flags.

        Parameters
        ----------
        m : MAVLink_estimator_status_message
        """
        wrong = flag_faults(int(m.flags), "ESTIMATOR_STATUS_FLAGS", PX4_NEEDED, PX4_BAD)
        self._health(m.time_usec * 1e-6,
                     f"ESTIMATOR_STATUS: {', '.join(wrong)}" if wrong else None)

    def _health(self, t: float | None, wrong: str | None) -> None:
        if t is None or t <= 0.0:
            t = self.clock if self.clock is not None else 0.0
        self.ekf = (t, wrong)

    def fault(self, health: bool) -> str | None:
        """What makes the estimate unfit to fly on now, or None (module docstring).

        Parameters
        ----------
        health : bool
            The autopilot sends a health report (EKF_STATUS_REPORT or ESTIMATOR_STATUS): one must
            have come, and be fresh and healthy.
        """
        now = self.clock
        if self.attitude is None or self.position is None or now is None:
            return "no attitude and position yet"
        for name, sample, limit in (("attitude", self.attitude, ATTITUDE_STALE),
                                    ("position", self.position, POSITION_STALE),
                                    ("accelerometer", self.accel, IMU_STALE)):
            if sample is not None and now - sample[0] > limit:
                return f"{name} {now - sample[0]:.2f} s old (limit {limit:g} s)"
        if not health:
            return None
        if self.ekf is None:
            return "no estimator health report yet"
        if now - self.ekf[0] > EKF_STALE:
            return f"estimator health report {now - self.ekf[0]:.2f} s old"
        return self.ekf[1]

    def estimate(self, time_s: float):
        """The Estimate at ``time_s`` (flight time, s), or None before attitude and position.

        Parameters
        ----------
        time_s : float
            The flight's time, s (stamped on the estimate).
        """
        from companion.estimator import Estimate

        if self.attitude is None or self.position is None:
            return None
        _, q, w = self.attitude
        _, p, v = self.position
        return Estimate(time_s, q, w, p, v)
