"""Who is on the other end of the vehicle link: PX4, ArduPilot, or a generic vehicle (our plant),
a simulator or a real vehicle, and each autopilot's own flight-mode numbers.

Identity comes from HEARTBEAT.autopilot (MAV_AUTOPILOT_PX4 12, MAV_AUTOPILOT_ARDUPILOTMEGA 3,
anything else generic) and AUTOPILOT_VERSION.  A simulator says so: its AUTOPILOT_VERSION's
custom version strings (flight, middleware or OS, 8 bytes each) contain "sim" or "sitl", or it
answers a ``SIM_*`` parameter (``eigenquad plant`` has ``SIM_EMULATE`` and ``SIM_ACT_TIMEOUT``;
ArduPilot SITL has ``SIM_SPEEDUP``).  A vehicle that says neither is real: the companion then
never arms it unless ``--arm`` is given.

Modes.  PX4's custom_mode is ``main << 16 | sub << 24`` (px4_custom_mode.h: MANUAL 1, ALTCTL 2,
POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7); MAV_CMD_DO_SET_MODE takes param1 =
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = main mode, param3 = sub mode.  ArduCopter's
custom_mode is the mode number (STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND
9, POSHOLD 16), and DO_SET_MODE takes it as param2.  The companion commands only in the mode it
asked for (PX4 OFFBOARD, ArduPilot GUIDED); a generic vehicle has no modes to ask for.
"""

from __future__ import annotations

from dataclasses import dataclass

from eigenquad_core.link import mavlink

PX4 = "px4"
ARDUPILOT = "ardupilot"
GENERIC = "generic"

PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                  7: "STABILIZED", 8: "RATTITUDE"}
PX4_OFFBOARD = 6
PX4_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}  # AUTO's
PX4_AUTO, PX4_AUTO_LOITER, PX4_AUTO_LAND = 4, 3, 6
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                6: "RTL", 7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS"}
COPTER_GUIDED, COPTER_LOITER, COPTER_LAND, COPTER_POSHOLD, COPTER_BRAKE = 4, 5, 9, 16, 17
GUID_OPTIONS_THRUST = 8  # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not climb

HOVER_PARAM = {PX4: "MPC_THR_HOVER", ARDUPILOT: "MOT_THST_HOVER"}  # normalized 0..1
# Read at the handshake beside the hover thrust: how each autopilot applies what the companion
# sends (thrust option, angle boost, airmode), its offboard-loss failsafe time, the throttle
# stick's ends (is it centred, for LOITER).
HANDSHAKE_PARAMS = {
    ARDUPILOT: ("GUID_OPTIONS", "GUID_TIMEOUT", "ATC_ANGLE_BOOST", "ATC_THR_MIX_MAX", "RC3_MIN",
                "RC3_MAX", "ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX", "ATC_ACCEL_Y_MAX"),
    PX4: ("COM_OF_LOSS_T", "MC_AIRMODE"),
}
# The --output values each kind takes: rates (SET_ATTITUDE_TARGET) needs an autopilot's
# offboard mode; motors is HIL_ACTUATOR_CONTROLS on a generic vehicle and
# SET_ACTUATOR_CONTROL_TARGET group 0 on PX4; ArduPilot takes no motor commands from a companion.
OUTPUTS = {PX4: ("motors", "rates", "attitude"), ARDUPILOT: ("rates", "attitude"),
           GENERIC: ("motors",)}
# What an autopilot that refuses MAV_CMD_SET_MESSAGE_INTERVAL for a message the companion reads is
# asked instead, by REQUEST_DATA_STREAM: ArduCopter's stream groups (ArduCopter/GCS_Mavlink.cpp,
# STREAM_*_msgs).  ATTITUDE_QUATERNION is in none, but EXTRA1 carries ATTITUDE, which the companion
# reads in its place; LOCAL_POSITION_NED is in POSITION; HIGHRES_IMU is in none.  PX4 has no
# stream groups.
DATA_STREAM_FALLBACK = {ARDUPILOT: {
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: mavlink.MAV_DATA_STREAM_EXTRA1,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: mavlink.MAV_DATA_STREAM_POSITION}}
# Asked for at the handshake; any answer means SITL.
SIM_PARAMS = ("SIM_EMULATE", "SIM_ACT_TIMEOUT", "SIM_SPEEDUP")
_SIM_WORDS = (b"sim", b"sitl")


@dataclass(frozen=True)
class Autopilot:
    """The vehicle the companion talks to, as the handshake found it."""

    kind: str  # PX4, ARDUPILOT or GENERIC
    sitl: bool  # a simulator (it said so), not a real vehicle
    why: str  # how the SITL question was decided, for the user
    version: str = ""  # flight software version, "major.minor.patch", or "" unknown

    @property
    def has_modes(self) -> bool:
        """PX4 and ArduPilot switch modes; a generic vehicle flies what it gets."""
        return self.kind in (PX4, ARDUPILOT)

    def describe(self) -> str:
        """One line for the user: kind, version, simulator or real."""
        v = f" {self.version}" if self.version else ""
        return f"{self.kind}{v}, {'SITL' if self.sitl else 'real vehicle'} ({self.why})"


def kind_of(heartbeat_autopilot: int) -> str:
    """PX4, ARDUPILOT or GENERIC from HEARTBEAT.autopilot (MAV_AUTOPILOT).

    Parameters
    ----------
    heartbeat_autopilot : int
        MAV_AUTOPILOT of the vehicle's HEARTBEAT.
    """
    if heartbeat_autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return PX4
    if heartbeat_autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ARDUPILOT
    return GENERIC


def says_simulator(version_msg) -> bool:
    """True when an AUTOPILOT_VERSION's custom version strings contain "sim" or "sitl".

    Parameters
    ----------
    version_msg : MAVLink_autopilot_version_message or None
        The vehicle's AUTOPILOT_VERSION.
    """
    if version_msg is None:
        return False
    for field in ("flight_custom_version", "middleware_custom_version", "os_custom_version"):
        raw = bytes(int(b) & 0xFF for b in getattr(version_msg, field, ()) or ())
        if any(word in raw.lower() for word in _SIM_WORDS):
            return True
    return False


def version_string(version_msg) -> str:
    """``major.minor.patch`` of AUTOPILOT_VERSION.flight_sw_version ("" when absent or zero).

    Parameters
    ----------
    version_msg : MAVLink_autopilot_version_message or None
    """
    if version_msg is None or not version_msg.flight_sw_version:
        return ""
    v = version_msg.flight_sw_version
    return f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}"


def identify(heartbeat_autopilot: int, version_msg, sim_param: str | None) -> Autopilot:
    """The autopilot from its HEARTBEAT, AUTOPILOT_VERSION and the SIM_* parameter probe.

    Parameters
    ----------
    heartbeat_autopilot : int
        MAV_AUTOPILOT of its HEARTBEAT.
    version_msg : MAVLink_autopilot_version_message or None
        Its AUTOPILOT_VERSION (None: it did not answer).
    sim_param : str or None
        The name of a ``SIM_*`` parameter it answered, or None.
    """
    reasons = []
    if says_simulator(version_msg):
        reasons.append("AUTOPILOT_VERSION says simulator")
    if sim_param is not None:
        reasons.append(f"it has {sim_param}")
    why = " and ".join(reasons) if reasons else (
        "no simulator in AUTOPILOT_VERSION, no SIM_* parameter" if version_msg is not None
        else "no AUTOPILOT_VERSION, no SIM_* parameter")
    return Autopilot(kind_of(heartbeat_autopilot), bool(reasons), why, version_string(version_msg))


def offboard_custom_mode(kind: str) -> int:
    """HEARTBEAT.custom_mode of the mode the companion flies in (PX4 OFFBOARD, ArduPilot GUIDED).

    Parameters
    ----------
    kind : str
        PX4 or ARDUPILOT.
    """
    return px4_mode(PX4_OFFBOARD) if kind == PX4 else COPTER_GUIDED


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode of a main and sub mode (px4_custom_mode.h's union)."""
    return main << 16 | sub << 24


def hold_mode(kind: str) -> int:
    """custom_mode of the mode that holds the vehicle where it is whatever the sticks: ArduPilot
    BRAKE (mode_brake.cpp: position and altitude held by the position controller, no pilot input),
    PX4 AUTO.LOITER (Navigator's loiter at the present position).

    Parameters
    ----------
    kind : str
        PX4 or ARDUPILOT.
    """
    return px4_mode(PX4_AUTO, PX4_AUTO_LOITER) if kind == PX4 else COPTER_BRAKE


def land_mode(kind: str) -> int:
    """custom_mode of the autopilot's own landing: ArduPilot LAND, PX4 AUTO.LAND.

    Parameters
    ----------
    kind : str
        PX4 or ARDUPILOT.
    """
    return px4_mode(PX4_AUTO, PX4_AUTO_LAND) if kind == PX4 else COPTER_LAND


def same_mode(kind: str, a: int, b: int) -> bool:
    """True when two HEARTBEAT.custom_mode values are one mode (PX4: main and, for AUTO, sub).

    Parameters
    ----------
    kind : str
        PX4, ARDUPILOT or GENERIC.
    a, b : int
        HEARTBEAT.custom_mode values.
    """
    if kind != PX4:
        return a == b
    main_a, main_b = a >> 16 & 0xFF, b >> 16 & 0xFF
    return main_a == main_b and (main_a != PX4_AUTO or a >> 24 & 0xFF == b >> 24 & 0xFF)


def mode_name(kind: str, custom_mode: int) -> str:
    """A mode's name from HEARTBEAT.custom_mode ("MODE n" when not known).

    Parameters
    ----------
    kind : str
        PX4, ARDUPILOT or GENERIC.
    custom_mode : int
        HEARTBEAT.custom_mode.
    """
    if kind == PX4:
        main, sub = custom_mode >> 16 & 0xFF, custom_mode >> 24 & 0xFF
        name = PX4_MAIN_MODES.get(main, f"MODE {main}")
        return f"{name}.{PX4_SUB_MODES.get(sub, sub)}" if main == PX4_AUTO and sub else name
    if kind == ARDUPILOT:
        return COPTER_MODES.get(custom_mode, f"MODE {custom_mode}")
    return f"MODE {custom_mode}"


def in_offboard(kind: str, custom_mode: int) -> bool:
    """True when HEARTBEAT.custom_mode is the companion's mode (PX4: main mode OFFBOARD).

    Parameters
    ----------
    kind : str
        PX4 or ARDUPILOT.
    custom_mode : int
        HEARTBEAT.custom_mode.
    """
    return same_mode(kind, custom_mode, offboard_custom_mode(kind))


def set_mode_params(kind: str, custom_mode: int | None = None) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE param1..3 asking for a mode (default the companion's own).

    Parameters
    ----------
    kind : str
        PX4 or ARDUPILOT.
    custom_mode : int, optional
        HEARTBEAT.custom_mode of the mode wanted (default :func:`offboard_custom_mode`).
    """
    base = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    mode = offboard_custom_mode(kind) if custom_mode is None else custom_mode
    if kind == PX4:
        return base, float(mode >> 16 & 0xFF), float(mode >> 24 & 0xFF)
    return base, float(mode), 0.0
