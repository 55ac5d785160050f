"""The autopilot's own estimate (``--estimator autopilot``): ATTITUDE_QUATERNION for attitude and
body rates, LOCAL_POSITION_NED (or ODOMETRY, when the autopilot sends that instead) for position
and velocity, HIGHRES_IMU for the accelerometer the rate form's thrust learning reads.

Positions are the autopilot's local NED frame moved so that the first one is the scenario's
initial position (the mission's waypoints are relative to where the flight starts, as with the
onboard estimator's first fix).  ODOMETRY's velocity is rotated into NED when its child frame is
the body (MAV_FRAME_BODY_FRD, PX4's choice).
"""

from __future__ import annotations

import math

from eigenquad_core import quaternion as quat
from eigenquad_core.link import mavlink

_BODY_FRAMES = (mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_NED,
                mavlink.MAV_FRAME_BODY_OFFSET_NED)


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
        return True

    def _place(self, t: float, p, v) -> None:
        if self.offset is None:
            self.offset = tuple(self.initial[k] - p[k] for k in range(3))
        o = self.offset
        self.position = (t, (p[0] + o[0], p[1] + o[1], p[2] + o[2]), tuple(v))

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
        self._place(m.time_usec * 1e-6, p, v)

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
