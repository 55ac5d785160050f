"""The pieces of ArduPilot Copter that ``--emulate ardupilot`` follows beyond modes and set-points:
the land detector, the pilot's throttle stick (RC input, RC_CHANNELS_OVERRIDE), LAND's descent
rate, angle boost and the EKF status flags.  :mod:`sitl_plant.emulation` flies them.

Each follows ArduPilot master as the SITL in ``shared/autopilots/ardupilot`` is built (commit
90700977c553, ArduCopter 4.7.0-dev, 2025-07-21).  The source was read through the stored index of
ArduPilot/ardupilot (file versions of master around 4.6/4.7; the whole repository was too large to
fetch at that commit); the figures marked *measured* come from that SITL binary itself (``--model
+ --defaults copter.parm``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as apm

from eigenquad_core import link

M = link.mavlink

# ArduCopter/config.h
LAND_DETECTOR_TRIGGER_SEC = 1.0  # s the landed criteria must hold
LAND_DETECTOR_ACCEL_MAX = 1.0  # m/s², 1 Hz filtered earth-frame acceleration
LAND_DETECTOR_ACCEL_LPF_CUTOFF = 1.0  # Hz
LAND_DETECTOR_VEL_Z_MAX = 1.0  # m/s
LAND_CHECK_LARGE_ANGLE = math.radians(15.0)  # rad: a larger tilt request is no landing
LAND_CHECK_ANGLE_ERROR = math.radians(30.0)  # rad: a larger attitude error is no landing
THROTTLE_LOW = 0.125  # of the hover collective: "near minimum (less than 12.5% hover throttle)"

# RC input as the SITL reports it with no transmitter (measured: RC_CHANNELS chancount 8, rssi
# 255); throttle (channel 3) at its minimum RC3_MIN 1000 µs.
RC_IDLE = (1500, 1500, 1000, 1500, 1800, 1000, 1000, 1800)
RC3_MIN, RC3_MAX = 1000, 2000  # µs (copter.parm)
GCS_SYSID = 255  # MAV_GCS_SYSID (measured; SYSID_MYGCS before 4.7): overrides only from it

# EKF_STATUS_REPORT flags (measured: 831 = 0x33f once EKF3 uses GPS; 167 = 0xa7 without a fix,
# before the first one and after SIM_GPS1_ENABLE 0).
EKF_HEALTHY = (apm.EKF_ATTITUDE | apm.EKF_VELOCITY_HORIZ | apm.EKF_VELOCITY_VERT
               | apm.EKF_POS_HORIZ_REL | apm.EKF_POS_HORIZ_ABS | apm.EKF_POS_VERT_ABS
               | apm.EKF_PRED_POS_HORIZ_REL | apm.EKF_PRED_POS_HORIZ_ABS)
EKF_NO_FIX = (apm.EKF_ATTITUDE | apm.EKF_VELOCITY_HORIZ | apm.EKF_VELOCITY_VERT
              | apm.EKF_POS_VERT_ABS | apm.EKF_CONST_POS_MODE)
EKF_STATUS_REPORT = apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT  # 193, an ardupilotmega message
# Variances (velocity, horizontal position, vertical position, compass, terrain, airspeed), of a
# healthy EKF3 at rest in the SITL (measured), reported as they are.
EKF_VARIANCES = (0.0084, 0.0048, 1.6e-5, 0.020, 0.0, 0.0)


def ekf_status(has_fix: bool):
    """EKF_STATUS_REPORT of the emulated EKF3 (AP_NavEKF3_Outputs.cpp send_status_report).

    Parameters
    ----------
    has_fix : bool
        The plant's latest position fix is a 3D fix.

    Returns
    -------
    pymavlink.dialects.v20.ardupilotmega.MAVLink_ekf_status_report_message
        Packed by the plant's common-dialect link all the same (its CRC extra is its own).
        Flags :data:`EKF_HEALTHY` or :data:`EKF_NO_FIX` (the real EKF takes a few seconds to
        drop aiding; the emulation drops it with the fix), variances :data:`EKF_VARIANCES`.
    """
    return apm.MAVLink_ekf_status_report_message(EKF_HEALTHY if has_fix else EKF_NO_FIX,
                                               *EKF_VARIANCES)


def angle_boost(throttle: float, cos_tilt: float, target_tilt: float) -> float:
    """The throttle with angle boost (AC_AttitudeControl_Multi::get_throttle_boosted).

    Parameters
    ----------
    throttle : float
        Throttle in, 0..1.
    cos_tilt : float
        Cosine of the present tilt (cos roll · cos pitch): the boost fades out between 84° and
        90° of tilt and is zero past 90° (``inverted_factor = constrain(10 cos_tilt, 0, 1)``).
    target_tilt : float
        Tilt of the attitude target's thrust axis, rad: the boost is ``1 / cos`` of it, its
        cosine held to 0.1..1 (at most ×10).

    Returns
    -------
    float
        ``throttle · inverted_factor / constrain(cos target_tilt, 0.1, 1)``.
    """
    inverted = min(max(10.0 * cos_tilt, 0.0), 1.0)
    return throttle * inverted / min(max(math.cos(target_tilt), 0.1), 1.0)


def pilot_climb_rate(pwm: int, speed_up: float, speed_down: float, deadzone: float) -> float:
    """Climb rate the throttle stick asks for (Copter::get_pilot_desired_climb_rate, Attitude.cpp).

    Parameters
    ----------
    pwm : int
        Channel 3, µs (RC3_MIN..RC3_MAX map to 0..1000, the middle 500).
    speed_up, speed_down : float
        PILOT_SPEED_UP, and PILOT_SPEED_DN (0: PILOT_SPEED_UP, as get_pilot_speed_dn), cm/s.
    deadzone : float
        THR_DZ, in the 0..1000 stick range (default 100).

    Returns
    -------
    float
        m/s, up positive: −speed_down at the stick's minimum, 0 in the dead band round the
        middle, +speed_up at its maximum, linear between.
    """
    control = min(max((pwm - RC3_MIN) * 1000.0 / (RC3_MAX - RC3_MIN), 0.0), 1000.0)
    deadzone = min(max(deadzone, 0.0), 400.0)
    down = speed_down if speed_down > 0 else speed_up
    bottom, top = 500.0 - deadzone, 500.0 + deadzone
    if control < bottom:
        return down * (control - bottom) / bottom * 0.01
    if control > top:
        return speed_up * (control - top) / (1000.0 - top) * 0.01
    return 0.0


def sqrt_controller(error: float, p: float, accel: float) -> float:
    """AP_Math/control.cpp sqrt_controller (no time step limit): the rate that closes ``error``.

    Parameters
    ----------
    error : float
        m.
    p : float
        Proportional gain, 1/s (PSC_POSZ_P, 1.0).
    accel : float
        Acceleration limit, m/s².

    Returns
    -------
    float
        m/s: ``p · error`` within ``accel / p²``, ``±sqrt(2 accel (|error| − accel / 2p²))``
        beyond.
    """
    linear = accel / (p * p)
    if error > linear:
        return math.sqrt(2.0 * accel * (error - linear / 2.0))
    if error < -linear:
        return -math.sqrt(2.0 * accel * (-error - linear / 2.0))
    return error * p


def land_descent_rate(height: float, land_speed: float, speed_high: float, speed_down: float,
                      alt_low: float, p: float = 1.0, accel: float = 1.0) -> float:
    """LAND's descent rate (ModeLand land_run_vertical_control, mode.cpp).

    Parameters
    ----------
    height : float
        Height above the ground (home), m.
    land_speed : float
        LAND_SPEED, cm/s (default 50).
    speed_high : float
        LAND_SPEED_HIGH, cm/s (0: the position controller's down speed, WPNAV_SPEED_DN).
    speed_down : float
        WPNAV_SPEED_DN, cm/s (default 150).
    alt_low : float
        LAND_ALT_LOW, cm (default 1000), at least 100.
    p, accel : float
        PSC_POSZ_P (1/s) and WPNAV_ACCEL_Z (m/s²), the sqrt controller's.

    Returns
    -------
    float
        m/s down, in ``LAND_SPEED .. max(LAND_SPEED, LAND_SPEED_HIGH or WPNAV_SPEED_DN)``: the
        sqrt controller's rate toward LAND_ALT_LOW above it (measured in the SITL from 30 m:
        1.47-1.49 m/s above 10 m, 0.50 m/s below, touching down at 0.50 m/s).
    """
    slow = abs(land_speed) * 0.01
    fast = max((speed_high if speed_high > 0 else speed_down) * 0.01, slow)
    rate = -sqrt_controller(max(alt_low, 100.0) * 0.01 - height, p, accel)
    return min(max(rate, slow), fast)


class RcInput:
    """The RC input the emulated Copter reads: no transmitter (:data:`RC_IDLE`, throttle at its
    minimum, as the SITL), and RC_CHANNELS_OVERRIDE from the ground station (GCS_Common.cpp
    handle_rc_channels_override: only from MAV_GCS_SYSID; for channels 1-8 0 releases the
    override and 65535 leaves the channel as it is; 9-18 are not emulated).  An override lapses
    RC_OVERRIDE_TIME (3 s) after the last message (RC_Channel::has_override; measured in the
    SITL: 1500 µs held, 1000 µs again 3 s after the last override).
    """

    def __init__(self):
        self.override = [0] * len(RC_IDLE)  # µs, 0: none
        self.override_time = -math.inf  # sim s of the last override
        self.timeout = 3.0  # s, RC_OVERRIDE_TIME

    def on_override(self, m, now: float) -> bool:
        """Take an RC_CHANNELS_OVERRIDE.

        Parameters
        ----------
        m : MAVLink_rc_channels_override_message
            The message.
        now : float
            Sim s.

        Returns
        -------
        bool
            True when taken (from the ground station's system id).
        """
        if m.get_srcSystem() != GCS_SYSID:
            return False
        for i in range(len(RC_IDLE)):
            v = getattr(m, f"chan{i + 1}_raw")
            if v != 65535:
                self.override[i] = v
        self.override_time = now
        return True

    def pwm(self, now: float) -> tuple[int, ...]:
        """Channels 1-8 now, µs (overrides that have not lapsed, else :data:`RC_IDLE`).

        Parameters
        ----------
        now : float
            Sim s.

        Returns
        -------
        tuple of int
            µs per channel.
        """
        live = self.timeout <= 0 or now - self.override_time < self.timeout
        return tuple(o if live and o else idle for o, idle in zip(self.override, RC_IDLE))

    def message(self, now: float):
        """RC_CHANNELS (65) as the SITL sends it.

        Parameters
        ----------
        now : float
            Sim s (``time_boot_ms``).

        Returns
        -------
        MAVLink_rc_channels_message
            8 channels, the others 0, rssi 255.
        """
        pwm = list(self.pwm(now)) + [0] * 10
        return M.MAVLink_rc_channels_message(round(now * 1000) & 0xFFFFFFFF, len(RC_IDLE),
                                             *pwm, 255)


@dataclass
class LandDetector:
    """Copter::update_land_detector (land_detector.cpp) on the emulated state.

    Landed (``ap.land_complete``) when disarmed; once armed it stays landed until a flight mode
    takes off (the emulation clears it when the mode demands a climb, as GUIDED's angle control
    and the altitude-hold state machine do).  In the air it becomes landed when, for
    LAND_DETECTOR_TRIGGER_SEC (1 s) without a break: the throttle is near its minimum
    (:data:`THROTTLE_LOW` of the hover collective: ``motors->limit.throttle_lower``), no
    tilt over 15° is asked for, the attitude error is under 30°, the 1 Hz filtered earth-frame
    acceleration is under 1 m/s² and the vertical speed under 1 m/s.  Not emulated: the
    throttle-mix test (taken as met), rangefinder, weight-on-wheels and air mode.
    """

    landed: bool = True
    count: float = 0.0  # s the criteria have held
    accel: tuple = (0.0, 0.0, 0.0)  # m/s², filtered earth-frame acceleration

    def update(self, dt: float, throttle_low: bool, target_tilt: float, angle_error: float,
               accel, vz: float) -> bool:
        """One loop in the air; the landed flag.

        Parameters
        ----------
        dt : float
            s since the last update.
        throttle_low : bool
            The collective is near its minimum.
        target_tilt, angle_error : float
            Tilt of the attitude target and angle between it and the attitude, rad.
        accel : tuple of 3 float
            Earth-frame acceleration (gravity removed), m/s².
        vz : float
            Vertical speed, m/s.

        Returns
        -------
        bool
            Landed.
        """
        a = dt / (dt + 1.0 / (2.0 * math.pi * LAND_DETECTOR_ACCEL_LPF_CUTOFF))
        self.accel = tuple(f + a * (x - f) for f, x in zip(self.accel, accel))
        if self.landed:
            return True
        still = (math.sqrt(sum(x * x for x in self.accel)) <= LAND_DETECTOR_ACCEL_MAX
                 and abs(vz) < LAND_DETECTOR_VEL_Z_MAX)
        if (throttle_low and still and target_tilt <= LAND_CHECK_LARGE_ANGLE
                and angle_error <= LAND_CHECK_ANGLE_ERROR):
            self.count += dt
            if self.count >= LAND_DETECTOR_TRIGGER_SEC - 1e-9:
                self.set(True)
        else:
            self.count = 0.0
        return self.landed

    def set(self, landed: bool) -> None:
        """Set the landed flag (Copter::set_land_complete: the count restarts).

        Parameters
        ----------
        landed : bool
            The new flag.
        """
        self.landed = landed
        self.count = 0.0
