"""``eigenquad plant --emulate px4|ardupilot``: the plant stands in for a PX4 or ArduPilot
autopilot on its MAVLink link, with that autopilot's identity, flight-mode numbers, parameters,
off-board set-point rules and failsafes, flying the rotors itself through its own rate loop and
mixer.  Everything here is standard MAVLink as the real autopilots behave; where the emulation
differs it says so below.

PX4 behaviour names the PX4 v1.13.3 file (and function) it follows, read on PX4's release/1.13
branch (437b6b9844, 2023-08): no commit on that branch touches the files cited after 2022-10
(46a12a09bf), so v1.13.3 has the same text; the v1.13.3 tag itself was not at hand.  It is checked
only against this emulation, never against a real PX4 or PX4 SITL (none is available here).
ArduPilot behaviour names the ArduPilot file it follows.

Identity
--------
* HEARTBEAT (1 Hz, component 1): type MAV_TYPE_QUADROTOR, autopilot MAV_AUTOPILOT_PX4 (12) or
  MAV_AUTOPILOT_ARDUPILOTMEGA (3), base_mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | SAFETY_ARMED while
  armed (ArduPilot also STABILIZE_ENABLED, and GUIDED_ENABLED in GUIDED and AUTO), system_status
  ACTIVE armed / STANDBY disarmed, custom_mode in the autopilot's numbering:

  - PX4: ``main_mode << 16 | sub_mode << 24`` (commander/px4_custom_mode.h, union
    px4_custom_mode): MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4 (sub modes READY 1, TAKEOFF 2, LOITER 3,
    MISSION 4, RTL 5, LAND 6), ACRO 5, OFFBOARD 6, STABILIZED 7.  Boots in POSCTL, where v1.13.3
    boots in MANUAL (Commander::Commander: nav_state MANUAL, main_state 0 = MANUAL).  v1.13.3's
    HEARTBEAT (mavlink/streams/HEARTBEAT.hpp, mode from get_px4_custom_mode in
    mavlink_messages.cpp) also sets MANUAL_INPUT / STABILIZE / GUIDED / AUTO_ENABLED from the
    control mode, sends system_status CRITICAL armed in a failsafe, and never reports AUTO.READY;
    here base_mode is CUSTOM_MODE_ENABLED and SAFETY_ARMED only.
  - ArduPilot Copter: the mode number: STABILIZE 0, ACRO 1, ALT_HOLD 2, AUTO 3, GUIDED 4,
    LOITER 5, RTL 6, LAND 9, POSHOLD 16, BRAKE 17, GUIDED_NOGPS 20.  Boots in STABILIZE.

* AUTOPILOT_VERSION (on MAV_CMD_REQUEST_MESSAGE with param1 148, or on
  MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES with param1 1; the generic plant answers both too):
  flight_sw_version PX4 v1.13.3 (the last PX4 that takes SET_ACTUATOR_CONTROL_TARGET) or
  ArduCopter 4.5.7, encoded ``major << 24 | minor << 16 | patch << 8 | 255`` (official release;
  PX4: lib/version/version.c version_tag_to_number, FIRMWARE_TYPE_RELEASE 255);
  capabilities MAVLINK2, PARAM_FLOAT, COMMAND_INT, SET_ATTITUDE_TARGET (and, PX4,
  SET_ACTUATOR_TARGET, bit 1024, reserved in today's common.xml), a subset of v1.13.3's
  (mavlink_main.cpp Mavlink::send_autopilot_capabilities also sets MISSION_FLOAT, MISSION_INT,
  PARAM_ENCODE_BYTEWISE, FTP, SET_POSITION_TARGET_LOCAL_NED, MISSION_FENCE, MISSION_RALLY).
  **It says that it is a simulator**, whatever it emulates: ``vendor_id`` 0x4551 ("EQ"),
  ``product_id`` 0x5349 ("SI") and ``os_custom_version`` the ASCII bytes ``eqsim`` padded with
  zeros (:data:`SIM_VENDOR_ID`, :data:`SIM_PRODUCT_ID`, :data:`SIM_MARK`); and the parameter
  ``SIM_EMULATE`` (0 none, 1 px4, 2 ardupilot) is always in its parameter list, beside the other
  ``SIM_*``.  A PX4 or ArduPilot on a vehicle has neither (their own SITL builds have SIM_*
  parameters too, and are simulators as well); SIM_EMULATE and the vendor/product ids name this
  plant.

Parameters (besides the SIM_* ones)
-----------------------------------
* PX4: MPC_THR_HOVER (read-only: the airframe's ``m g / Σ T_max``, see
  :mod:`sitl_plant.rate_loop`; in v1.13.3, mc_pos_control/mc_pos_control_params.c, a writable
  0.5 by default, 0.1..0.8, and with MPC_USE_HTE 1 the hover thrust estimator's value is flown
  instead), COM_OF_LOSS_T (s, default 1.0, 0..60) and COM_OBL_RC_ACT (default 0; 0 Position,
  1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold; v1.13.3 also has -1 Disabled, 6 Terminate,
  7 Lockdown), both commander/commander_params.c.  COM_OBL_ACT, COM_RCL_EXCEPT, NAV_RCL_ACT,
  COM_DISARM_LAND and MPC_LAND_* are not emulated (see the failsafes and landing below).
* ArduPilot: MOT_THST_HOVER (read-only, the same value), GUID_OPTIONS (default 0; bit 3 = 8: the
  thrust of SET_ATTITUDE_TARGET is thrust, otherwise a climb rate), GUID_TIMEOUT (s, default 3,
  0.1..5), WPNAV_SPEED_UP (cm/s, default 250), WPNAV_SPEED_DN (cm/s, default 150), and those of
  :data:`ARDUPILOT_PARAMS` (LAND_*, PILOT_SPEED_*, THR_DZ, DISARM_DELAY, MOT_SPOOL_TIME,
  ATC_ANGLE_BOOST, ATC_THR_MIX_MAX, RC_OVERRIDE_TIME) and MAV_GCS_SYSID (255, read-only).

Modes: MAV_CMD_DO_SET_MODE (176) and SET_MODE (11)
--------------------------------------------------
* PX4 (commander/Commander.cpp Commander::handle_command, VEHICLE_CMD_DO_SET_MODE, and
  commander/state_machine_helper.cpp main_state_transition; the ACK from
  Commander::answer_command): param1 base_mode with CUSTOM_MODE_ENABLED, param2 main mode, param3
  sub mode (AUTO with sub mode 0 is MISSION, as there).  COMMAND_ACK ACCEPTED, or
  TEMPORARILY_REJECTED (Commander's answer when main_state_transition denies it) for OFFBOARD
  without a live set-point stream, with the STATUSTEXT "Switching to Offboard is currently not
  possible" (v1.13.3 sends no text for a commanded change: that wording is its event's, and its
  STATUSTEXT "Switching to Offboard is currently not available", Commander::print_reject_mode,
  answers RC mode switches only).  A live stream: the last two set-points (SET_ATTITUDE_TARGET,
  or SET_ACTUATOR_CONTROL_TARGET group 0) less than 0.5 s apart and the last less than 0.5 s
  old: faster than 2 Hz, the rule of PX4's v1.13 Offboard Mode page; v1.13.3's code is looser
  (Commander::offboard_control_update: any one set-point makes the stream available, lost
  COM_OF_LOSS_T after the last).  Unknown main/sub modes and a base_mode without
  CUSTOM_MODE_ENABLED: DENIED, where v1.13.3 acknowledges an unknown main mode ACCEPTED and stays
  where it is, an unknown AUTO sub mode TEMPORARILY_REJECTED ("Unsupported auto mode"), and takes
  a base_mode without CUSTOM_MODE_ENABLED from its flags (AUTO_ENABLED: MISSION, MANUAL_INPUT with
  GUIDED: POSCTL, with STABILIZE: STABILIZED, else MANUAL); DENIED is what a companion can act
  on.  Not as v1.13.3 either: AUTO.READY and AUTO.MISSION without a mission are ACCEPTED here
  (v1.13.3: "Unsupported auto mode", and MISSION needs a valid mission: TEMPORARILY_REJECTED),
  and the position-estimate conditions of main_state_transition always hold (the estimate is the
  true state).  SET_MODE is answered by the same COMMAND_ACK (command 176), as PX4 turns SET_MODE
  into that command (mavlink/mavlink_receiver.cpp MavlinkReceiver::handle_message_set_mode:
  param1 base_mode, param2 main_mode, param3 sub_mode).
* ArduPilot: param1 base_mode with CUSTOM_MODE_ENABLED, param2 the mode number.  ACCEPTED, or
  FAILED for a mode it does not have or that is not emulated (GCS_MAVLINK::_set_mode_common's
  answer), with the STATUSTEXT "No such mode N" / "Mode N not emulated"; UNSUPPORTED without
  CUSTOM_MODE_ENABLED.  SET_MODE is answered by a COMMAND_ACK whose command is 11 (the SET_MODE
  message id), as ArduPilot does.

Set-points
----------
* SET_ATTITUDE_TARGET (82), addressed to this system (target_system 0 or ours): body rates
  (type_mask bits 1/2/4 ignore roll/pitch/yaw rate: 0 then) and thrust 0..1; with type_mask bit 128
  clear the attitude quaternion too (flown by the attitude loop, the rates fed forward).  PX4: a
  set-point whose thrust is ignored (bit 64) is ignored (counted).  PX4 v1.13.3
  (MavlinkReceiver::handle_message_set_attitude_target, MAV_FWDEXTSP 1) differs: with bit 64 it
  still publishes the set-point with zero thrust and counts it as the stream; with an attitude it
  feeds forward only the yaw rate (yaw_sp_move_rate, about the world z axis:
  mc_att_control/AttitudeControl/AttitudeControl.cpp AttitudeControl::update), not roll and pitch
  rates, and with the roll and pitch rate bits clear it also publishes a rates set-point beside
  the attitude one; without an attitude it needs the roll and pitch rates (otherwise nothing is
  taken, not even as the stream) and reads an ignored yaw rate as NaN, not 0; it takes any
  quaternion (AttitudeControl::setAttitudeSetpoint normalizes it), where a norm under 0.5 is a
  bad value here; bit 32 (thrust_body) is not emulated; thrust is ``thrust_body[2] = -thrust``
  (fill_thrust), not clamped there.  ArduPilot takes it as
  GCS_MAVLINK_Copter::handle_message_set_attitude_target does (ArduCopter/GCS_Mavlink.cpp, see
  ``_ardupilot_attitude_target``): ignored thrust, mixed rate-ignore bits or a non-unit
  quaternion restart GUIDED silently; the attitude target is advanced by its body rates; thrust
  as thrust gets angle boost (ATC_ANGLE_BOOST).  PX4 flies it in OFFBOARD and
  counts it as the off-board stream in any mode; ArduPilot flies it in GUIDED and GUIDED_NOGPS and
  ignores it in other modes.  Thrust 0..1 is a fraction of the collective at full thrust, so the
  hover thrust is MPC_THR_HOVER / MOT_THST_HOVER.  ArduPilot without GUID_OPTIONS bit 3 reads the
  thrust as a climb rate, as it does: 0.5 holds the height, 1.0 climbs at WPNAV_SPEED_UP, 0.0
  descends at WPNAV_SPEED_DN (linear between), the emulated vertical speed loop setting the
  collective.
* SET_ACTUATOR_CONTROL_TARGET (139), PX4 only, group_mlx 0, read as PX4 ≤ 1.13 reads it
  (MavlinkReceiver::handle_message_set_actuator_control_target: offboard_control_mode.actuator
  in any mode, actuator_controls group 0 in OFFBOARD): controls[0..2] roll, pitch, yaw moments
  −1..1 and controls[3] thrust 0..1 into the mixer (the normalization of
  :class:`sitl_plant.rate_loop.Normalization`, clamped here, not in v1.13.3's receiver), flown in
  OFFBOARD (the rate loop is then bypassed, as in PX4's offboard actuator mode:
  Commander::update_control_mode enables no controller for an actuator-only OFFBOARD), counted
  as the off-board stream in any mode.  v1.13.3 counts groups 1-3 as the stream too (ignored
  here), and a PX4 build with the lockstep scheduler (its SITL) drops the message ("not supported
  with lockstep enabled").  ArduPilot ignores it.
* HIL_ACTUATOR_CONTROLS: a real PX4 or ArduPilot takes no motor commands from a companion, so the
  motor values are not applied; the message still answers its lockstep tick.
* Lockstep: a SET_ATTITUDE_TARGET answers the control tick whose time it carries in
  ``time_boot_ms`` (the HIL_SENSOR time it answers, in ms; control periods are whole ms); one
  carrying another time still applies as a set-point.  SET_ACTUATOR_CONTROL_TARGET answers any
  tick, as in the generic plant.  With no answer within SIM_ACT_TIMEOUT the plant runs on in real
  time and the emulated autopilot keeps flying (its motors are not cut: the autopilot, not the
  companion, flies them), until answers come back.

Telemetry
---------
Both stream what the generic plant streams and take MAV_CMD_SET_MESSAGE_INTERVAL.  ArduPilot also
takes REQUEST_DATA_STREAM (66), as older ArduPilot versions need: ``req_message_rate`` Hz for
every message of ``req_stream_id`` that the plant has (:data:`ARDUPILOT_DATA_STREAMS`; HIGHRES_IMU
stands in for RAW_IMU), ``start_stop`` 0 stops them; MAV_DATA_STREAM_ALL (0) sets them all.

Failsafes (sim time; each announced in a STATUSTEXT, CRITICAL)
---------------------------------------------------------------
* PX4: in OFFBOARD, no set-point for COM_OF_LOSS_T (1 s): the mode COM_OBL_RC_ACT names
  (default 0, Position: POSCTL holding where it is), text "Failsafe: offboard lost, POSCTL".
  The vehicle stays in that mode when set-points come back: the companion must ask for OFFBOARD
  again (a choice: the emulation never hands control back on its own).  v1.13.3 differs
  (Commander::offboard_control_update, state_machine_helper.cpp set_nav_state, case
  MAIN_STATE_OFFBOARD): the failsafe changes nav_state only, main_state stays OFFBOARD, so it flies
  OFFBOARD again as soon as set-points return; COM_OBL_RC_ACT (set_offboard_loss_rc_nav_state)
  applies only while RC is present, and with no RC, as here, COM_OBL_ACT (default 0, Land:
  set_offboard_loss_nav_state); its text is "Failsafe enabled: no offboard" (or "no RC and no
  offboard").  With no RC at all v1.13.3 also takes the RC-loss failsafe (NAV_RCL_ACT, default
  Return, held COM_RCL_ACT_T 15 s first) when armed in MANUAL, STABILIZED, ACRO, ALTCTL, POSCTL
  and, unless COM_RCL_EXCEPT bit 2 is set, OFFBOARD; none of that is emulated.
* ArduPilot: in GUIDED flying set-points, none for GUID_TIMEOUT (3 s): level attitude at the
  attitude target's heading and climb rate 0, no horizontal hold, still GUIDED (mode_guided.cpp
  angle_control_run's timeout; emulated as holding the height where the timeout hit), text
  "Guided: set-point timeout, holding level".  A new set-point takes over again.

Flying without set-points
-------------------------
POSCTL, AUTO (READY, TAKEOFF, LOITER, MISSION; no mission is emulated), BRAKE, AUTO, and GUIDED
before its first set-point hold the position and heading where the mode began; MANUAL, STABILIZED,
ACRO, ALTCTL, STABILIZE hold the height level (the horizontal velocity is not held; no manual
throttle is emulated).  PX4: LAND and RTL descend where they are at 0.7 m/s (MPC_LAND_SPEED) and
disarm on touch-down; on the ground, armed in a hold mode, the motors idle at zero (PX4 has no RC
here: its sticks rest centred).  PX4 v1.13.3, where it differs:

* AUTO.LOITER (navigator/loiter.cpp Loiter::set_loiter_position) holds the current position
  plus the braking distance on a multicopter (setLoiterItemFromCurrentPositionWithBreaking), not
  the position where the mode began.  POSCTL's hold with centred sticks: not verified.
* AUTO.LAND lands where it is (navigator/land.cpp Land::on_activation, set_land_item at the
  current location), but descends at MPC_LAND_SPEED (0.7 m/s) only below MPC_LAND_ALT2 (5 m),
  at MPC_Z_VEL_MAX_DN (1 m/s) above MPC_LAND_ALT1 (10 m), graded between
  (flight_mode_manager/tasks/Auto/FlightTaskAuto.cpp FlightTaskAuto::_prepareLandSetpoints;
  defaults in mc_pos_control_params.c); here 0.7 m/s at every height.
* AUTO.RTL climbs, flies home and lands there (navigator/rtl.cpp, RTL_STATE_CLIMB ...
  RTL_STATE_LAND); here it only descends where it is.
* Landing is the land detector's (land_detector/MulticopterLandDetector.cpp: ground contact,
  maybe-landed, landed over LNDMC_TRIG_TIME 1 s), and the disarm Commander's, in any mode,
  COM_DISARM_LAND (2 s) after landing, or COM_DISARM_PRFLT (10 s) after arming without a take-off
  (Commander.cpp, the auto-disarm block of Commander::run); here the plant's ground contact is
  "landed" and LAND / RTL disarm at once.
* EXTENDED_SYS_STATE (mavlink/streams/EXTENDED_SYS_STATE.hpp): ON_GROUND when landed, else
  IN_AIR, or TAKEOFF / LANDING in an auto mode whose current set-point is a take-off / landing;
  here ON_GROUND or IN_AIR from the ground contact, never LANDING.
* A MAVLink disarm in the air is refused (Commander::disarm: "Disarming denied! Not landed",
  TEMPORARILY_REJECTED) unless param2 is 21196; the emulated PX4 never refuses one.
* No ESTIMATOR_STATUS is sent.

ArduPilot (ArduCopter master 90700977c553, 4.7.0-dev, as the SITL in shared/autopilots; the
pieces in :mod:`sitl_plant.copter`): LOITER and POSHOLD hold the position, ALT_HOLD levels, and
all three climb as the throttle stick asks (mode_loiter.cpp / mode_althold.cpp through
get_pilot_desired_climb_rate); with no transmitter the stick rests at its minimum (RC_CHANNELS
chan3 1000, as the SITL), so they descend at PILOT_SPEED_UP and land, unless RC_CHANNELS_OVERRIDE
moves it.  BRAKE holds whatever the sticks (mode_brake.cpp).  LAND and RTL (no return flight)
descend where they are at LAND's rate (mode_land.cpp / mode.cpp land_run_vertical_control).  The
land detector (land_detector.cpp) says when it has landed; landed, a mode idles until it demands
a climb; LAND then disarms once spooled down (MOT_SPOOL_TIME), any mode after DISARM_DELAY with
the throttle stick at its minimum (motors.cpp auto_disarm_check); a MAVLink disarm is refused
until landed unless forced (AP_Arming_Copter.cpp).  EXTENDED_SYS_STATE follows the detector;
RC_CHANNELS and EKF_STATUS_REPORT are sent on request.

The loops run at 250 Hz (PX4 SITL's gyro rate, not verified in PX4's source; the motor commands
hold between), the failsafe checks at every physics step; they are those of :mod:`sitl_plant.hold`
and :mod:`sitl_plant.rate_loop`; the estimate is the true state.  The attitude gains and rate
limits there are v1.13.3's defaults (mc_att_control/mc_att_control_params.c: MC_ROLL_P,
MC_PITCH_P 6.5, MC_YAW_P 2.8, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX 220 °/s, MC_YAWRATE_MAX
200 °/s); MC_YAW_WEIGHT (0.4, yaw de-prioritized) and PX4's rate controller gains are not
emulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from eigenquad_core import commands, link
from eigenquad_core import quaternion as quat
from eigenquad_core.params import Param
from mixer.allocation import Mixer
from sitl_plant import copter, hold
from sitl_plant.rate_loop import Normalization, RateLoop, attitude_rates

M = link.mavlink

KINDS = ("none", "px4", "ardupilot")  # --emulate choices; SIM_EMULATE is the index

# The simulator's marks in AUTOPILOT_VERSION, whatever it emulates.
SIM_VENDOR_ID = 0x4551  # "EQ"
SIM_PRODUCT_ID = 0x5349  # "SI"
SIM_MARK = b"eqsim"  # os_custom_version, zero-padded to 8 bytes

# What a mode flies.
SETPOINTS = "set-points"  # PX4 OFFBOARD
GUIDED = "guided"  # ArduPilot GUIDED: set-points, else a hold
POSITION = "position"  # hold position and heading
ALTITUDE = "altitude"  # hold height, level
LAND = "land"  # descend where it is, disarm on touch-down
PILOT_POSITION = "loiter"  # ArduPilot: hold position, climb as the throttle stick asks
PILOT_ALTITUDE = "alt_hold"  # ArduPilot: level, climb as the throttle stick asks

LOOP_RATE = 250.0  # Hz, the emulated rate, attitude and hold loops (PX4 SITL's gyro rate)
STREAM_GAP = 0.5  # s: set-points further apart than this are not a > 2 Hz stream (PX4 v1.13 docs)
OFFBOARD = (6, 0)  # PX4 (main, sub): PX4_CUSTOM_MAIN_MODE_OFFBOARD (px4_custom_mode.h, v1.13.3)
PX4_LAND_SPEED = 0.7  # m/s, MPC_LAND_SPEED default (mc_pos_control_params.c, v1.13.3)
ARDUPILOT_LAND_SPEED = 0.5  # m/s, LAND_SPEED default (50 cm/s)
THRUST_AS_THRUST = 8  # GUID_OPTIONS bit 3


@dataclass(frozen=True)
class Mode:
    """One flight mode of an emulated autopilot."""

    name: str  # as that autopilot's ground stations name it
    custom_mode: int  # HEARTBEAT custom_mode
    flies: str  # SETPOINTS, GUIDED, POSITION, ALTITUDE, LAND, PILOT_POSITION or PILOT_ALTITUDE


def _px4(main: int, sub: int, name: str, flies: str) -> tuple[tuple[int, int], Mode]:
    # union px4_custom_mode (commander/px4_custom_mode.h, v1.13.3): main_mode byte 2, sub_mode 3
    return (main, sub), Mode(name, main << 16 | sub << 24, flies)


PX4_MODES = dict([
    _px4(1, 0, "MANUAL", ALTITUDE), _px4(2, 0, "ALTCTL", ALTITUDE),
    _px4(3, 0, "POSCTL", POSITION), _px4(4, 1, "AUTO.READY", POSITION),
    _px4(4, 2, "AUTO.TAKEOFF", POSITION), _px4(4, 3, "AUTO.LOITER", POSITION),
    _px4(4, 4, "AUTO.MISSION", POSITION), _px4(4, 5, "AUTO.RTL", LAND),
    _px4(4, 6, "AUTO.LAND", LAND), _px4(5, 0, "ACRO", ALTITUDE),
    _px4(6, 0, "OFFBOARD", SETPOINTS), _px4(7, 0, "STABILIZED", ALTITUDE),
])
# COM_OBL_RC_ACT value -> the mode an offboard loss switches to (v1.13.3's 0..5,
# state_machine_helper.cpp set_offboard_loss_rc_nav_state; -1, 6 and 7 are not emulated).
PX4_LOSS_ACTIONS = {0: (3, 0), 1: (2, 0), 2: (1, 0), 3: (4, 5), 4: (4, 6), 5: (4, 3)}

ARDUPILOT_MODES = {n: Mode(name, n, flies) for n, name, flies in (
    (0, "STABILIZE", ALTITUDE), (1, "ACRO", ALTITUDE), (2, "ALT_HOLD", PILOT_ALTITUDE),
    (3, "AUTO", POSITION), (4, "GUIDED", GUIDED), (5, "LOITER", PILOT_POSITION), (6, "RTL", LAND),
    (9, "LAND", LAND), (16, "POSHOLD", PILOT_POSITION), (17, "BRAKE", POSITION),
    (20, "GUIDED_NOGPS", GUIDED))}
# Copter mode numbers that exist but are not emulated (FAILED "Mode N not emulated").
ARDUPILOT_OTHER = (7, 11, 13, 14, 15, 18, 19, 21, 22, 23, 24, 25, 26, 27, 28, 29)


# ArduPilot parameters kept as values (name: default, min, max), each read where it acts; the
# copter.parm / firmware defaults, as the SITL reports them (measured).
ARDUPILOT_PARAMS = {
    "LAND_SPEED": (50.0, 30.0, 200.0),  # cm/s, LAND's last stage (mode_land / mode.cpp)
    "LAND_SPEED_HIGH": (0.0, 0.0, 2500.0),  # cm/s above LAND_ALT_LOW; 0: WPNAV_SPEED_DN
    "LAND_ALT_LOW": (1000.0, 100.0, 10000.0),  # cm
    "PILOT_SPEED_UP": (250.0, 50.0, 500.0),  # cm/s, throttle stick at its maximum
    "PILOT_SPEED_DN": (0.0, 0.0, 500.0),  # cm/s at its minimum; 0: PILOT_SPEED_UP
    "THR_DZ": (100.0, 0.0, 300.0),  # throttle dead band round the middle (of 0..1000)
    "DISARM_DELAY": (10.0, 0.0, 127.0),  # s landed, throttle low, before the auto disarm
    "MOT_SPOOL_TIME": (0.5, 0.05, 2.0),  # s: LAND disarms once spooled down to ground idle
    "ATC_ANGLE_BOOST": (1.0, 0.0, 1.0),  # 1: GUIDED's thrust divided by cos(tilt target)
    "ATC_THR_MIX_MAX": (0.5, 0.5, 0.9),  # kept, not flown: the mixer's priority is its own
    "RC_OVERRIDE_TIME": (3.0, -1.0, 120.0),  # s an RC_CHANNELS_OVERRIDE lasts (<= 0 forever)
}

# REQUEST_DATA_STREAM groups (ArduPilot's GCS_MAVLink stream tables, the messages we have).
ARDUPILOT_DATA_STREAMS = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (M.MAVLINK_MSG_ID_HIGHRES_IMU,),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS,),
    M.MAV_DATA_STREAM_RC_CHANNELS: (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
                                    M.MAVLINK_MSG_ID_RC_CHANNELS),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                 M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA3: (copter.EKF_STATUS_REPORT,),
}


def data_stream_messages(stream_id: int) -> tuple[int, ...]:
    """The message ids a REQUEST_DATA_STREAM group sets (ArduPilot emulation).

    Parameters
    ----------
    stream_id : int
        MAV_DATA_STREAM; MAV_DATA_STREAM_ALL (0) is every group.

    Returns
    -------
    tuple of int
        Message ids (empty for a group with none of ours).
    """
    if stream_id == M.MAV_DATA_STREAM_ALL:
        return tuple(mid for group in ARDUPILOT_DATA_STREAMS.values() for mid in group)
    return ARDUPILOT_DATA_STREAMS.get(stream_id, ())


def _version(major: int, minor: int, patch: int) -> int:
    return major << 24 | minor << 16 | patch << 8 | 255  # FIRMWARE_VERSION_TYPE_OFFICIAL


_CAPS = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
         | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
_ATT = M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
_ACT = 1024  # SET_ACTUATOR_TARGET when PX4 1.13 set it; common.xml now calls bit 10 RESERVED3


def autopilot_version(kind: str, sysid: int):
    """AUTOPILOT_VERSION of the plant emulating ``kind``, with the simulator's marks.

    Parameters
    ----------
    kind : str
        "none" (the generic plant), "px4" or "ardupilot".
    sysid : int
        The plant's system id (the message's ``uid``).

    Returns
    -------
    MAVLink_autopilot_version_message
        Capabilities and version of the emulated autopilot; vendor_id SIM_VENDOR_ID, product_id
        SIM_PRODUCT_ID, os_custom_version SIM_MARK.
    """
    caps, version = {"none": (_CAPS, 0), "px4": (_CAPS | _ATT | _ACT, _version(1, 13, 3)),
                     "ardupilot": (_CAPS | _ATT, _version(4, 5, 7))}[kind]
    mark = list(SIM_MARK.ljust(8, b"\0"))
    return M.MAVLink_autopilot_version_message(caps, version, 0, 0, 0, [0] * 8, [0] * 8, mark,
                                               SIM_VENDOR_ID, SIM_PRODUCT_ID, sysid)


class Emulation:
    """The emulated autopilot of one PlantServer: modes, set-points, failsafes, its loops.

    Parameters
    ----------
    server : PlantServer
        The plant process (its plant, arming, STATUSTEXT and output stream).
    kind : str
        "px4" or "ardupilot".
    """

    def __init__(self, server, kind: str):
        if kind not in ("px4", "ardupilot"):
            raise ValueError(f"emulate {kind!r}: px4 or ardupilot")
        self.server = server
        self.kind = kind
        self.px4 = kind == "px4"
        airframe = server.plant.airframe
        self.mass, self.gravity = airframe.mass, server.plant.dynamics.gravity
        self.scale = Normalization.from_airframe(airframe)
        self.hover = self.scale.hover_thrust(airframe)
        self.mixer = Mixer(airframe)
        self.rates = RateLoop(airframe.inertia)
        self.hold_gains = hold.HoldGains()
        # The loops run at LOOP_RATE (every `every` physics steps; the motors hold between).
        self.every = max(1, round(server.plant.rate / LOOP_RATE))
        self.dt = self.every * server.plant.dt
        self.commands = [0.0] * server.n
        # parameters
        self.loss_timeout = 1.0  # s, COM_OF_LOSS_T
        self.loss_action = 0  # COM_OBL_RC_ACT
        self.guided_options = 0  # GUID_OPTIONS
        self.guided_timeout = 3.0  # s, GUID_TIMEOUT
        self.speed_up, self.speed_down = 250.0, 150.0  # cm/s, WPNAV_SPEED_UP / _DN
        # set-points: the last two arrival times (sim s) and the last content
        self.sp_time = self.sp_prev = -math.inf
        self.sp_rates = (0.0, 0.0, 0.0)
        self.sp_q = None  # attitude set-point, or None (rates only)
        self.sp_thrust = 0.0  # normalized
        self.sp_controls = None  # PX4 actuator controls (roll, pitch, yaw, thrust), or None
        self.ignored = 0  # set-points not usable in this mode or form, counted
        self.guided_flying = False  # ArduPilot: set-points fly GUIDED now
        self.guided_level = False  # ArduPilot: GUIDED after a set-point timeout (level)
        self.failsafes = 0
        # ArduPilot: its parameters kept as values, the RC input, the land detector
        self.ap = {name: d[0] for name, d in ARDUPILOT_PARAMS.items()}
        self.rc = copter.RcInput()
        self.detector = copter.LandDetector(landed=server.plant.on_ground or not server.armed)
        self.landed_since = 0.0 if self.detector.landed else None  # sim s, for the disarms
        self.target_tilt = 0.0  # rad, tilt of the last attitude target flown
        self.modes = PX4_MODES if self.px4 else ARDUPILOT_MODES
        self.mode = self.modes[(3, 0)] if self.px4 else self.modes[0]
        self._hold_here()

    # -- identity --------------------------------------------------------------------------------

    def heartbeat(self, armed: bool):
        """HEARTBEAT of the emulated autopilot (see the module docstring).

        Parameters
        ----------
        armed : bool
            The SAFETY_ARMED bit.

        Returns
        -------
        MAVLink_heartbeat_message
            type QUADROTOR, the autopilot's MAV_AUTOPILOT, base_mode and custom_mode.
        """
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        if self.px4:
            autopilot = M.MAV_AUTOPILOT_PX4
        else:
            autopilot = M.MAV_AUTOPILOT_ARDUPILOTMEGA
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.mode.flies in (GUIDED,) or self.mode.name == "AUTO":
                base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        status = M.MAV_STATE_ACTIVE if armed else M.MAV_STATE_STANDBY
        return link.heartbeat(M.MAV_TYPE_QUADROTOR, autopilot, base, status,
                              self.mode.custom_mode)

    def params(self) -> list[Param]:
        """The emulated autopilot's parameters (module docstring), for the plant's table.

        Returns
        -------
        list of Param
            PX4's or ArduPilot's entries.
        """
        if self.px4:
            return [
                Param("MPC_THR_HOVER", lambda: self.hover),
                Param("COM_OF_LOSS_T", lambda: self.loss_timeout,
                      lambda v: setattr(self, "loss_timeout", v), 0.0, 60.0),
                Param("COM_OBL_RC_ACT", lambda: float(self.loss_action),
                      lambda v: setattr(self, "loss_action", round(v)), 0.0, 5.0),
            ]
        return [
            Param("MOT_THST_HOVER", lambda: self.hover),
            Param("GUID_OPTIONS", lambda: float(self.guided_options),
                  lambda v: setattr(self, "guided_options", round(v)), 0.0, 65535.0),
            Param("GUID_TIMEOUT", lambda: self.guided_timeout,
                  lambda v: setattr(self, "guided_timeout", v), 0.1, 5.0),
            Param("WPNAV_SPEED_UP", lambda: self.speed_up,
                  lambda v: setattr(self, "speed_up", v), 10.0, 1000.0),
            Param("WPNAV_SPEED_DN", lambda: self.speed_down,
                  lambda v: setattr(self, "speed_down", v), 10.0, 500.0),
        ] + [Param(name, (lambda n=name: self.ap[n]), (lambda v, n=name: self._set_ap(n, v)),
                   lo, hi) for name, (_, lo, hi) in ARDUPILOT_PARAMS.items()] + [
            Param("MAV_GCS_SYSID", lambda: float(copter.GCS_SYSID)),
        ]

    def _set_ap(self, name: str, value: float) -> None:
        self.ap[name] = value
        if name == "RC_OVERRIDE_TIME":
            self.rc.timeout = value

    # -- modes -----------------------------------------------------------------------------------

    def set_mode(self, base_mode: float, custom: float, sub: float = 0.0) -> int:
        """Try a mode change as DO_SET_MODE's parameters give it; the MAV_RESULT.

        Parameters
        ----------
        base_mode : float
            param1 (SET_MODE's base_mode).
        custom : float
            param2: PX4 main mode, ArduPilot mode number.
        sub : float
            param3: PX4 sub mode, used with AUTO only (NaN there: DENIED; elsewhere ignored, NaN
            allowed); ArduPilot ignores it.

        Returns
        -------
        int
            MAV_RESULT (module docstring); the change is made when ACCEPTED.
        """
        if not (math.isfinite(base_mode) and math.isfinite(custom)):
            return commands.DENIED
        custom_enabled = int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.px4:
            if not custom_enabled:
                return commands.DENIED
            main = int(custom)
            if main == 4 and not math.isfinite(sub):
                return commands.DENIED  # AUTO uses the sub mode: NaN there is refused
            sub = int(sub) if main == 4 else 0  # the others do not use param3 (NaN allowed)
            if main == 4 and sub == 0:
                sub = 4  # AUTO without a sub mode: MISSION
            mode = self.modes.get((main, sub))
            if mode is None:
                return commands.DENIED
            if (main, sub) == OFFBOARD and not self.stream_alive() and self.mode is not mode:
                self.server._say(M.MAV_SEVERITY_CRITICAL,
                                 "Switching to Offboard is currently not possible")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
        else:
            if not custom_enabled:
                return commands.UNSUPPORTED
            number = int(custom)
            mode = self.modes.get(number)
            if mode is None:
                text = (f"Mode {number} not emulated" if number in ARDUPILOT_OTHER
                        else f"No such mode {number}")
                self.server._say(M.MAV_SEVERITY_WARNING, text)
                return M.MAV_RESULT_FAILED
        self.enter(mode)
        return commands.ACCEPTED

    def enter(self, mode: Mode) -> None:
        """Switch to ``mode`` (its hold point is where the vehicle is now).

        Parameters
        ----------
        mode : Mode
            One of this autopilot's modes.
        """
        if mode is self.mode:
            return
        self.mode = mode
        self.guided_flying = self.guided_level = False
        self._hold_here()
        print(f"eigenquad plant: t={self.server.plant.time:.3f} s: mode {mode.name}",
              file=self.server.out, flush=True)

    def stream_alive(self) -> bool:
        """The off-board set-point stream is faster than 2 Hz now (module docstring; the rule of
        PX4's v1.13 Offboard Mode page, stricter than v1.13.3's Commander::offboard_control_update).

        Returns
        -------
        bool
            The last two set-points less than STREAM_GAP apart, the last less than STREAM_GAP old.
        """
        t = self.server.plant.time
        return t - self.sp_time < STREAM_GAP and self.sp_time - self.sp_prev < STREAM_GAP

    def _hold_here(self) -> None:
        p = self.server.plant
        self.hold_point = p.position
        self.hold_yaw = quat.as_euler(p.attitude)[2]

    # -- set-points ------------------------------------------------------------------------------

    def _stamp(self) -> None:
        self.sp_prev, self.sp_time = self.sp_time, self.server.plant.time

    def on_attitude_target(self, m) -> bool:
        """A SET_ATTITUDE_TARGET (addressed to us): take it as the autopilot would.

        Parameters
        ----------
        m : MAVLink_set_attitude_target_message
            The set-point.

        Returns
        -------
        bool
            True when it counts as a set-point (PX4: always when usable; ArduPilot: in GUIDED).

        Raises
        ------
        eigenquad_core.link.LinkError
            A non-finite rate, thrust or (when used) quaternion: counted as a bad value.

        Notes
        -----
        PX4: after MavlinkReceiver::handle_message_set_attitude_target (mavlink_receiver.cpp,
        v1.13.3), with the differences the module docstring lists (ignored thrust, the rates
        beside an attitude, a missing roll or pitch rate, the quaternion check).
        """
        mask = m.type_mask
        if not self.px4:
            return self._ardupilot_attitude_target(m)
        if mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            self.ignored += 1
            return False
        rates = tuple(0.0 if mask & bit else float(v) for bit, v in (
            (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, m.body_roll_rate),
            (M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE, m.body_pitch_rate),
            (M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE, m.body_yaw_rate)))
        values = [*rates, float(m.thrust)]
        q = None
        if not mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            q = tuple(float(v) for v in m.q)
            values += q
        if not all(math.isfinite(v) for v in values):
            raise link.LinkError("SET_ATTITUDE_TARGET: non-finite field")
        if q is not None:
            if quat.norm(q) < 0.5:
                raise link.LinkError("SET_ATTITUDE_TARGET: quaternion not unit")
            q = quat.normalize(q)
        self._stamp()
        self.sp_rates, self.sp_q, self.sp_controls = rates, q, None
        self.sp_thrust = float(m.thrust)
        return True

    def _ardupilot_attitude_target(self, m) -> bool:
        """SET_ATTITUDE_TARGET as GCS_MAVLINK_Copter::handle_message_set_attitude_target takes it.

        Outside GUIDED: ignored.  Thrust ignored (type_mask bit 64), a quaternion (used) whose
        squared norm is off 1 by 1e-3 or more (Quaternion::is_unit_length), or body-rate ignore
        bits neither all set nor all clear: ``mode_guided.init(true)``, silently (no ACK, no
        text): GUIDED starts again, stopping and holding the position where it is.  Otherwise
        the attitude (or none: rates only) and the body rates (all three, or zero) are the
        target, advanced by those rates at every loop until the next message (set_angle and
        AC_AttitudeControl::input_quaternion), and the thrust a climb rate or, with GUID_OPTIONS
        bit 3, thrust.
        """
        mask = m.type_mask
        if self.mode.flies != GUIDED:
            self.ignored += 1  # ArduPilot takes it only in GUIDED
            return False
        rate_bits = [bool(mask & bit) for bit in (
            M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
            M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
            M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)]
        rates = (0.0, 0.0, 0.0) if all(rate_bits) else (
            float(m.body_roll_rate), float(m.body_pitch_rate), float(m.body_yaw_rate))
        q = None
        if not mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            q = tuple(float(v) for v in m.q)
        if not all(math.isfinite(v) for v in (*rates, float(m.thrust), *(q or ()))):
            raise link.LinkError("SET_ATTITUDE_TARGET: non-finite field")
        if (mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE or any(rate_bits) != all(rate_bits)
                or (q is not None and abs(sum(v * v for v in q) - 1.0) >= 1e-3)):
            self.ignored += 1
            self.guided_flying = self.guided_level = False  # mode_guided.init(true)
            self._hold_here()
            return False
        self._stamp()
        self.sp_rates, self.sp_q, self.sp_controls = rates, q, None
        self.sp_thrust = float(m.thrust)
        if not self.guided_flying:
            self.rates.reset()
        self.guided_flying, self.guided_level = True, False
        return True

    def on_actuator_target(self, m) -> bool:
        """A SET_ACTUATOR_CONTROL_TARGET (addressed to us), as PX4 ≤ 1.13 reads group 0
        (MavlinkReceiver::handle_message_set_actuator_control_target, mavlink_receiver.cpp,
        v1.13.3; that one counts groups 1-3 as the stream too and clamps nothing).

        Parameters
        ----------
        m : MAVLink_set_actuator_control_target_message
            controls[0..3]: roll, pitch, yaw (−1..1), thrust (0..1).

        Returns
        -------
        bool
            True when taken (PX4, group 0); ArduPilot ignores it.

        Raises
        ------
        eigenquad_core.link.LinkError
            A non-finite control: counted as a bad value.
        """
        if not self.px4 or m.group_mlx != 0:
            self.ignored += 1
            return False
        c = [float(v) for v in m.controls[:4]]
        if not all(math.isfinite(v) for v in c):
            raise link.LinkError("SET_ACTUATOR_CONTROL_TARGET: non-finite control")
        self._stamp()
        self.sp_controls = (max(-1.0, min(1.0, c[0])), max(-1.0, min(1.0, c[1])),
                            max(-1.0, min(1.0, c[2])), max(0.0, min(1.0, c[3])))
        return True

    # -- the loop --------------------------------------------------------------------------------

    def step(self) -> None:
        """One physics step: failsafes, then the motor commands for what the mode flies."""
        s = self.server
        p = s.plant
        t = p.time
        flies = self.mode.flies
        if flies == SETPOINTS and t - self.sp_time > self.loss_timeout:
            self._offboard_lost()
            flies = self.mode.flies
        elif (flies == GUIDED and self.guided_flying
              and t - self.sp_time > self.guided_timeout):
            self._guided_timeout()
        if not s.armed:
            self.rates.reset()
            if not self.px4:
                self._set_landed(True)  # disarmed is landed (land_detector.cpp)
            return
        if p.steps % self.every:
            return  # the loops run at LOOP_RATE; the motors hold their commands in between
        if self.px4:
            self._px4_loop(p, flies)
        else:
            self._ardupilot_loop(p, flies)

    def _px4_loop(self, p, flies) -> None:
        """PX4: the mode's loops; on the ground a hold idles, LAND disarms on touch-down (at once,
        on ground contact; v1.13.3's Commander disarms COM_DISARM_LAND after its land detector
        says landed, in any mode: see the module docstring)."""
        s = self.server
        if p.on_ground and (flies == LAND or (flies in (POSITION, ALTITUDE) or
                                              (flies == GUIDED and not self.guided_flying))):
            self.rates.reset()
            self._output(0.0, (0.0, 0.0, 0.0))
            if flies == LAND:
                s._say(M.MAV_SEVERITY_INFO, f"{self.mode.name}: landed, disarming")
                s._set_armed(False)
            return
        if flies == SETPOINTS and self.sp_controls is not None:
            r, pi, y, thrust = self.sp_controls
            mx, my, mz = self.scale.max_moment
            self._output(thrust * self.scale.max_thrust, (r * mx, pi * my, y * mz))
            return
        if flies == SETPOINTS:
            q_sp, ff, thrust, _ = self._from_setpoint(p)
        else:
            q_sp, thrust, _ = self._holding(p, flies)
            ff = (0.0, 0.0, 0.0)
        self._fly(p, q_sp, ff, thrust)

    def _ardupilot_loop(self, p, flies) -> None:
        """ArduPilot Copter: the mode's demand; landed (the land detector), it idles until the
        mode demands a climb (a take-off), LAND disarms once spooled down (ModeLand::gps_run),
        and any mode disarms after DISARM_DELAY landed with the throttle stick low
        (Copter::auto_disarm_check, motors.cpp)."""
        s = self.server
        t = p.time
        if flies == GUIDED and self.guided_flying:
            q_sp, ff, thrust, climb = self._from_setpoint(p)
        else:
            q_sp, thrust, climb = self._holding(p, flies)
            ff = (0.0, 0.0, 0.0)
        if self.detector.landed:
            if climb > 0.0:
                self._set_landed(False)  # the mode takes off
            else:
                self.rates.reset()
                self._output(0.0, (0.0, 0.0, 0.0))  # make_safe_ground_handling
                self.detector.update(self.dt, True, 0.0, 0.0, p.acceleration(), p.velocity[2])
                landed_for = t - self.landed_since
                if flies == LAND and landed_for >= self.ap["MOT_SPOOL_TIME"] - 1e-9:
                    s._say(M.MAV_SEVERITY_INFO, f"{self.mode.name}: landed, disarming")
                    s._set_armed(False)
                elif (0 < self.ap["DISARM_DELAY"] <= landed_for + 1e-9
                      and self.rc.pwm(t)[2] <= copter.RC3_MIN):
                    s._say(M.MAV_SEVERITY_INFO, "auto disarm: landed, throttle low")
                    s._set_armed(False)
                return
        if p.on_ground and climb < 0.0:
            # Pressed on the ground while descending: the vertical loop's integrator winds the
            # throttle down to its minimum (emulated as at once).
            thrust = 0.0
        self._fly(p, q_sp, ff, thrust)
        target = q_sp if q_sp is not None else p.attitude
        self.target_tilt = math.acos(min(1.0, max(-1.0, quat.body_z(target)[2])))
        error = quat.angle_between(target, p.attitude)
        low = thrust <= copter.THROTTLE_LOW * self.mass * self.gravity
        if self.detector.update(self.dt, low, self.target_tilt, error, p.acceleration(),
                                p.velocity[2]):
            self._set_landed(True)
            s._say(M.MAV_SEVERITY_INFO, f"{self.mode.name}: landed")

    def _set_landed(self, landed: bool) -> None:
        if landed == self.detector.landed and (self.landed_since is not None) == landed:
            return
        self.detector.set(landed)
        self.landed_since = self.server.plant.time if landed else None

    def landed_state(self) -> int:
        """MAV_LANDED_STATE as GCS_MAVLINK_Copter::landed_state gives it (ArduPilot emulation).

        Returns
        -------
        int
            ON_GROUND (1) when landed, LANDING (4) in LAND and RTL (RTL descends where it is
            here), IN_AIR (2) otherwise; TAKEOFF (3) is never sent: no take-off is emulated.
        """
        if self.detector.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode.flies == LAND:
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def disarm_refused(self, forced: bool) -> bool:
        """A MAVLink disarm is refused (AP_Arming_Copter::disarm: "do not allow disarm via mavlink
        if we think we are flying"; GCS_Common.cpp answers MAV_RESULT_FAILED, measured 4).

        Parameters
        ----------
        forced : bool
            param2 was 21196 (GCS_Common.cpp's magic force-disarm value).

        Returns
        -------
        bool
            ArduPilot, armed, not landed and not forced.  PX4: never, though v1.13.3 refuses
            one in the air unless forced (Commander::disarm, Commander.cpp: "Disarming denied!
            Not landed", TEMPORARILY_REJECTED).
        """
        return (not self.px4 and self.server.armed and not self.detector.landed
                and not forced)

    def _fly(self, p, q_sp, ff, thrust) -> None:
        """The attitude and rate loops to the motors: attitude set-point (or None), rate
        feed-forward (rad/s) and collective (N)."""
        rate_sp = ff
        if q_sp is not None:
            att = attitude_rates(p.attitude, q_sp)
            rate_sp = (att[0] + ff[0], att[1] + ff[1], att[2] + ff[2])
        if p.on_ground:
            self.rates.reset()
        self._output(thrust, self.rates.moments(rate_sp, p.body_rates, self.dt))

    def _output(self, thrust: float, moments) -> None:
        self.commands = self.mixer.commands(thrust, *moments)
        self.server.plant.set_commands(self.commands)

    def _from_setpoint(self, p):
        """The set-point's attitude (or None), rate feed-forward (rad/s), collective (N) and
        the climb rate it asks for (m/s up; ArduPilot: a positive thrust counts as a climb).

        ArduPilot (mode_guided.cpp angle_control_run): the attitude target is advanced by the
        body rates at every loop (input_quaternion rotates it by ``ω dt``); the thrust is a climb
        rate (GCS_MAVLINK_Copter: 0.5 holds, 1 climbs at WPNAV_SPEED_UP, 0 descends at
        WPNAV_SPEED_DN) flown by the vertical speed loop, or with GUID_OPTIONS bit 3 thrust
        (0..1 of the collective at full thrust) with angle boost when ATC_ANGLE_BOOST is 1
        (set_throttle_out(thrust, true): :func:`sitl_plant.copter.angle_boost`, capped at full
        thrust).
        """
        thrust = self.sp_thrust
        if self.px4:
            return self.sp_q, self.sp_rates, min(max(thrust, 0.0), 1.0) * self.scale.max_thrust, 0.0
        if self.sp_q is not None:
            w = self.sp_rates
            self.sp_q = quat.normalize(quat.mul(self.sp_q, quat.from_rotation_vector(
                (w[0] * self.dt, w[1] * self.dt, w[2] * self.dt))))
        if self.guided_options & THRUST_AS_THRUST:
            thrust = min(max(thrust, 0.0), 1.0)
            if self.ap["ATC_ANGLE_BOOST"]:
                target = self.sp_q if self.sp_q is not None else p.attitude
                tilt = math.acos(min(1.0, max(-1.0, quat.body_z(target)[2])))
                thrust = min(copter.angle_boost(thrust, quat.body_z(p.attitude)[2], tilt), 1.0)
            return self.sp_q, self.sp_rates, thrust * self.scale.max_thrust, thrust
        thrust = min(max(thrust, 0.0), 1.0)
        climb = ((thrust - 0.5) * 2.0 * self.speed_up if thrust >= 0.5
                 else (thrust - 0.5) * 2.0 * self.speed_down) * 0.01
        az = hold.vertical_accel(self.hold_gains, p.position[2], p.velocity[2], None, -climb)
        return self.sp_q, self.sp_rates, hold.collective(self.mass, self.gravity, az,
                                                         p.attitude), climb

    def _holding(self, p, flies):
        """Attitude set-point, collective (N) and climb rate (m/s up) of a hold, level, pilot's
        climb or landing."""
        g = self.hold_gains
        pos, vel = p.position, p.velocity
        climb = 0.0
        if flies == GUIDED:  # before the first set-point: hold the position; after a timeout:
            flies = ALTITUDE if self.guided_level else POSITION  # level at that height
        if flies in (PILOT_POSITION, PILOT_ALTITUDE):
            a = self.ap
            climb = copter.pilot_climb_rate(self.rc.pwm(p.time)[2], a["PILOT_SPEED_UP"],
                                            a["PILOT_SPEED_DN"], a["THR_DZ"])
        elif flies == LAND:
            climb = -(PX4_LAND_SPEED if self.px4 else self._land_speed(p))
        if flies in (ALTITUDE, PILOT_ALTITUDE):
            az = (hold.vertical_accel(g, pos[2], vel[2], self.hold_point[2]) if climb == 0.0
                  else hold.vertical_accel(g, pos[2], vel[2], None, -climb))
            q_sp = hold.level_attitude(self.hold_yaw)
        else:
            ax, ay = hold.horizontal_accel(g, pos, vel, self.hold_point[:2])
            if climb != 0.0 or flies == LAND:
                az = hold.vertical_accel(g, pos[2], vel[2], None, -climb)
            else:
                az = hold.vertical_accel(g, pos[2], vel[2], self.hold_point[2])
            q_sp = hold.attitude_for((ax, ay, az), self.hold_yaw, self.gravity, g.max_tilt)
        if climb != 0.0:
            self.hold_point = (self.hold_point[0], self.hold_point[1], pos[2])  # stick released
        return q_sp, hold.collective(self.mass, self.gravity, az, p.attitude), climb

    def _land_speed(self, p) -> float:
        """ArduPilot LAND's descent rate here, m/s (:func:`sitl_plant.copter.land_descent_rate`;
        the height is above the ground plane, where home is)."""
        a = self.ap
        return copter.land_descent_rate(p.ground - p.position[2], a["LAND_SPEED"],
                                        a["LAND_SPEED_HIGH"], self.speed_down, a["LAND_ALT_LOW"])

    # -- failsafes -------------------------------------------------------------------------------

    def _offboard_lost(self) -> None:
        """PX4 offboard loss: the COM_OBL_RC_ACT mode, kept after the stream returns (v1.13.3
        flies OFFBOARD again then, and with no RC uses COM_OBL_ACT: see the module docstring)."""
        key = PX4_LOSS_ACTIONS.get(self.loss_action, (3, 0))
        mode = self.modes[key]
        self.failsafes += 1
        self.server.failsafe_events += 1
        self.server._say(M.MAV_SEVERITY_CRITICAL, f"Failsafe: offboard lost, {mode.name}")
        self.enter(mode)

    def _guided_timeout(self) -> None:
        """mode_guided.cpp angle_control_run, no set-point for GUID_TIMEOUT: the attitude
        target levelled at its own heading, rates zero, climb rate zero (the height held where
        the timeout hit; thrust becomes a climb rate again); no horizontal hold: it drifts."""
        target_yaw = quat.as_euler(self.sp_q)[2] if self.sp_q is not None else None
        self.guided_flying = False
        self.failsafes += 1
        self.server.failsafe_events += 1
        self.guided_level = True
        self._hold_here()
        if target_yaw is not None:
            self.hold_yaw = target_yaw
        self.server._say(M.MAV_SEVERITY_CRITICAL, "Guided: set-point timeout, holding level")
