"""The companion process: the eigenaxis flight controller behind a MAVLink link.

``eigenquad companion`` talks to a vehicle (the SITL plant, or any simulator PX4 SITL could use)
over MAVLink only: it never imports the plant.  Everything it knows about the vehicle comes from the
airframe file and the link, as on a real vehicle.  It is system 1, component 191
(MAV_COMP_ID_ONBOARD_COMPUTER) on both protocols; the vehicle is system 1, component 1.

``mavlink`` (default; UDP ``udpout:127.0.0.1:14560``)
    HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) at 1 Hz of simulated time while
    sensors flow, of wall time otherwise (20 Hz until the vehicle is heard, and after a link loss,
    so that a plant starting or restarting starts streaming at once).  At the first HIL_SENSOR the
    scenario starts: MAV_CMD_SET_MESSAGE_INTERVAL turns off the telemetry nobody reads (unless a
    ground station is attached; HIL_STATE_QUATERNION at the control rate for ``--estimator
    truth``), then MAV_CMD_COMPONENT_ARM_DISARM p1=1 to (1, 1), retried every 0.5 s (wall) until
    its COMMAND_ACK.  Lockstep: at each control tick (HIL_SENSOR ``time_usec`` a multiple of the
    control period) the plant waits for the HIL_ACTUATOR_CONTROLS carrying that ``time_usec``
    (mode SAFETY_ARMED|CUSTOM_MODE while armed, flags LOCKSTEP), or a SET_ACTUATOR_CONTROL_TARGET
    (group 0) with ``--actuator-message``; the companion answers exactly those sensor messages, one
    command each, even when the controller failed (a *safe command*, counted: zeros unless armed
    and flying, else the last good command).  At the scenario's end (its duration after the first
    sensor time) or once the mission has landed: zeros, disarm (p1=0), exit 0 at its ACK.

``px4-sim`` (TCP client, ``tcp:127.0.0.1:4560``)
    The flight-stack side of PX4's simulator protocol: HEARTBEAT as PX4 sends it
    (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, SAFETY_ARMED in base_mode while armed: that is how it
    arms and disarms), one HIL_ACTUATOR_CONTROLS with the lockstep flag answering *every*
    HIL_SENSOR; the controller runs at ``--control-rate`` and the last command is repeated in
    between.  After the disarm it answers 0.1 s of simulated time with zeros, then exits 0.

A scenario that starts on the ground (motors "stopped") waits for the first HIL_GPS with a 3D fix
(fix_type ≥ 3; earlier ones are ignored): it says "waiting for a 3D position fix" once, answers
every tick with zeros and does not arm; the scenario's time starts at the first HIL_SENSOR after
the fix.  A fix is taken as measured ``EQ_POS_DELAY`` s before its ``time_usec`` (see
companion.estimator).

Per HIL_SENSOR: predict the estimator with it, apply the position fixes (HIL_GPS) up to its time,
then (on a control tick) run mission, controller and mixer: the order of ``eigenquad.sim``.
The estimator starts like the in-process loop's: at rest from the first samples when the scenario's
motors are "stopped", otherwise from the scenario's initial state realized with
``np.random.default_rng([seed, 1])``.  Positions are HIL_GPS (or, for ``--estimator truth``,
HIL_STATE_QUATERNION) lat/lon/alt relative to the flight's first one, which is placed at the
scenario's initial position.  Each HIL_GPS fix also gives the estimator the world magnetic model's
declination there (:class:`eigenquad_core.environment.DeclinationCache`): heading refers to true
north.
Truth mode takes attitude, position and velocity from HIL_STATE_QUATERNION but body rates from the
HIL_SENSOR gyro, and says once (a line, a STATUSTEXT) when the state message's rates disagree
with it (:mod:`companion.truth`).

Parameters: the controller's gains and limits (:data:`companion.settings.PARAMS`, ``EQ_*``) answer
PARAM_REQUEST_LIST / READ / SET with PARAM_VALUE; a valid PARAM_SET re-designs the gains
(FlightController.configure) before the next tick when the design is in the gain cache
(:mod:`companion.gain_cache`), else in a background thread while the present gains fly on, applied
when it is done; an invalid one is refused (STATUSTEXT, PARAM_VALUE with the unchanged value).
COMMAND_LONG to component 191 is answered with COMMAND_ACK (UNSUPPORTED but for
MAV_CMD_REQUEST_MESSAGE of HEARTBEAT). With ``--gcs URL`` the companion is also a router
(:mod:`companion.station`): the vehicle's telemetry goes to the ground station at station rates
(PX4's normal mode; never the HIL stream), each link with its own sequence numbers; the ground
station's messages go to the vehicle, those for component 191 are answered here.  Per link, what
comes from systems that do not belong there, or is for other systems, is ignored and counted.

Log (``--log FILE.tlog``): every message received and sent; the vehicle's true state asked for at
50 Hz by SET_MESSAGE_INTERVAL (the plant's ATTITUDE_QUATERNION and LOCAL_POSITION_NED; a
PX4-protocol simulator's HIL_STATE_QUATERNION), logged as it came and stamped with its own time;
and at 50 Hz the companion's estimate (ATTITUDE_QUATERNION, LOCAL_POSITION_NED) and set-points
(ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED) from component 191, written to the log only (and to
the ground station when one is attached, never to the vehicle).

Serial links (``--connect /dev/ttyACM0 --baud 921600``, the default baud): a device that is not
there yet is waited for (looked for every 0.25 s, said once); one that vanishes is reported once,
commands stop (the autopilot's own failsafe holds the vehicle), and the port is opened again when
it returns, the flight resuming.  A line too slow for the command stream lowers the control rate
(:mod:`companion.link_budget`), said at start.  SIGTERM or Ctrl-C stops the stream, says in what
state the vehicle was left and closes the port.

Signing (``--signing-key FILE``, :mod:`eigenquad_core.signing`): everything sent on the vehicle link
is signed, and vehicle messages not signed with the key are refused and counted (summary line).
With no verified vehicle heartbeat after 5 s of refused ones the companion says why (another key,
or an unsigned vehicle) and exits 1.

Robustness: every message of every read is handled and no exception escapes one; a UDP datagram is
parsed on its own (a broken packet never swallows the next datagram); vehicle data is taken only
from the vehicle's address.  Bad packets (CRC, framing) and bad values (non-finite fields, refused
parameters) are counted, stale samples too, and frames of an id the dialect (ardupilotmega, which
includes common) does not know apart ("unknown id": no crc_extra, so no CRC to check, and no
damage either), all reported in a summary line on exit; the link quality line after it gives the
loss per sender from every whole frame's sequence number (:mod:`companion.link_quality`).
Link loss (no sensor data for 0.2 s, no vehicle heartbeat for 3 s, wall clock) is reported once
and the companion keeps waiting; when data returns it says so and goes on (references reset if
simulated time went on meanwhile).  Sensor time going back after a silence (or for 25 samples
in a row) means the plant restarted: the flight starts again.

Where each part lives (the :class:`Node` here holds the state and combines them):

* :mod:`companion.vehicle_link` -- the select loop, framing, routing, link loss, heartbeat;
* :mod:`companion.settings` -- the ``EQ_*`` parameters and the background gain design;
* :mod:`companion.commands` -- arm/disarm and stream requests sent (retried until ACK), commands
  answered;
* :mod:`companion.flight` -- one flight: sensors into the estimator, control ticks, the mission's
  end;
* :mod:`companion.handshake`, :mod:`companion.autopilot` -- who the vehicle is (PX4, ArduPilot,
  generic; SITL or real), its hover thrust;
* :mod:`companion.autopilot_flight`, :mod:`companion.autopilot_estimate`,
  :mod:`companion.offboard`, :mod:`companion.rate_output` -- flying through an autopilot (its
  estimate and its health, OFFBOARD / GUIDED, attitude or body rates and thrust or PX4's group 0
  controls), arming and engaging rules;
* :mod:`companion.handback` -- the end of every flight through an autopilot: a hold mode (or
  LAND) confirmed before the companion stops, a landing watched to the ground and disarmed;
* :mod:`companion.link_quality` -- loss from sequence numbers, round trip from TIMESYNC;
* :mod:`companion.command_line` -- ``eigenquad companion``'s options and start;
* shared with the plant: :mod:`eigenquad_core.params`, :mod:`eigenquad_core.commands`,
  :mod:`eigenquad_core.streams` (the MAVLink parameter, command and stream-interval protocols).
"""

from __future__ import annotations

import math
import os
import sys
import time

from companion.autopilot_estimate import AutopilotEstimate
from companion.autopilot_flight import AutopilotMixin
from companion.command_line import add_parser, run_companion  # noqa: F401 (the subcommand)
from companion.commands import CommandsMixin
from companion.flight import Flight, FlightMixin
from companion.handshake import Handshake
from companion.link_quality import LinkQuality
from companion.settings import ParamsMixin
from companion.station import LinkCounts, Station
from companion.truth import RateCheck
from companion.vehicle_link import (
    COMPANION_COMPONENT,
    COMPANION_SYSTEM,
    VEHICLE_SYSTEM,
    LinkMixin,
)
from eigenquad_core import link, signing
from eigenquad_core.environment import DeclinationCache
from eigenquad_core.samples import PositionSample
from eigenquad_core.transport import open_link


class Node(LinkMixin, ParamsMixin, CommandsMixin, FlightMixin, AutopilotMixin):
    """The companion: link, estimator, mission, controller, parameters."""

    def __init__(self, args, scenario, airframe, config, report=None):
        self.args, self.scenario, self.airframe, self.config = args, scenario, airframe, config
        self.position_delay = airframe.position_sensor.delay  # s, EQ_POS_DELAY
        self.first_sensor_us: int | None = None  # of a flight waiting for its first 3D fix
        self.wait_hb_us = 0
        self.report = report or (lambda text: print(f"companion: {text}", file=sys.stderr,
                                                    flush=True))
        self.protocol = args.protocol
        self.px4 = self.protocol == "px4-sim"
        self.truth_mode = args.estimator == "truth"
        self.estimator_kind = args.estimator or "onboard"  # settled by the handshake
        self.use_sact = False
        # The handshake (not in px4-sim, where we are the flight stack): who the vehicle is.
        self.handshake = None if self.px4 else Handshake()
        self.autopilot = None  # companion.autopilot.Autopilot, once identified
        self.output = "motors" if self.px4 else None
        self.message_kind = "hil"  # hil, sact (PX4 group 0) or rates (SET_ATTITUDE_TARGET)
        self.offboard = None  # companion.offboard.OffboardMode on PX4 / ArduPilot
        self.rate_out = None  # companion.rate_output.RateOutput for rates
        self.ap_est = AutopilotEstimate(scenario.initial.position)
        self.ap_attitude_seen = False
        self.quality = LinkQuality(VEHICLE_SYSTEM)
        self.last_timesync = -math.inf
        self.held_sensor = None  # the first HIL_SENSOR, answered once the handshake is done
        self.taken_over = False
        # Ending a flight through an autopilot (companion.handback): the hand-back under way, what
        # it holds to, and what the autopilot said of the ground, its estimator and its sticks.
        self.handback = None
        self.hold_level = False
        self.hold_target = None
        self.stop_code: int | None = None  # exit status once handed back (a signal's)
        self.landed_state: int | None = None  # EXTENDED_SYS_STATE.landed_state
        self.throttle_raw: int | None = None  # RC_CHANNELS.chan3_raw, µs
        self.engaged_from: int | None = None  # custom_mode before the companion's mode
        self.real_rules = False  # a real vehicle (or --real-vehicle-rules): the pilot engages
        self.failsafe_s = 3.0  # s: the autopilot's own offboard-loss failsafe
        self.failing = 0  # control ticks failed in a row
        self.estimate_wait_wall: float | None = None
        self.gap_back_s: float | None = None  # autopilot s the link came back after a short gap
        self.takeoff_to = None  # m NED: an airborne scenario's start, climbed to from the ground
        self.takeoff_yaw = 0.0  # rad
        self.station_mode = None  # ((system, component), custom_mode): a station's mode change
        self.hil_ticks = False  # the vehicle streams HIL_SENSOR: ticks come from it
        self.mode_command_sent = False
        self.setpoints = 0
        self.n = len(airframe.rotors)
        self.period_us = round(1e6 / args.control_rate)
        self.imu_period_us = round(1e6 / airframe.imu.rate)
        # Component 191 on both protocols (PX4 itself sends from component 1, which a simulator
        # sharing system id 1 and component 1 could take for its own echo).
        self.mav = link.make_mav(COMPANION_SYSTEM, COMPANION_COMPONENT)
        self.vehicle = open_link(args.connect, baud=args.baud, peers="last", report=self.report)
        self.vehicle.parser = link.make_mav(255, 0)
        self.signed = args.signing_key is not None
        if self.signed:  # the vehicle link signs and verifies (a ground station's is its own)
            signing.enable(self.mav, args.signing_key)
            signing.enable(self.vehicle.parser, args.signing_key)
        self.gcs = None
        self.station = Station(COMPANION_SYSTEM, COMPANION_COMPONENT, VEHICLE_SYSTEM)
        self.vehicle_counts = LinkCounts()
        if args.gcs:
            self.gcs = open_link(args.gcs, baud=args.baud, peers="last", report=self.report,
                                 option="--gcs")
            self.gcs.parser = link.make_mav(255, 0)
        self.tlog = link.TlogWriter(args.log, self.mav) if args.log else None
        self.full_thrust = sum(r.motor.max_thrust for r in airframe.rotors)  # N, all rotors
        # Vehicle messages only the log reads (with no ground station to forward them to).
        self.log_only = frozenset()
        if self.tlog is not None and self.gcs is None:
            ids = [link.mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                   link.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
            if not self.truth_mode:
                ids.append(link.mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)
            self.log_only = frozenset(ids)
        self.log_time = 0.0  # s, time_usec of the latest HIL_SENSOR: the tlog's clock
        # counters
        self.ticks = self.safe = self.bad_packets = self.bad_values = self.stale = 0
        self.ignored = self.errors = self.restarts = self.losses = 0
        self.unknown_ids = 0  # whole frames of an id the dialect lacks (not bad)
        self.sensors = 0
        # link state
        self.now = time.monotonic()
        self.sensor_wall: float | None = None
        self.vehicle_hb_wall: float | None = None
        self.sensor_lost = self.hb_lost = False
        self.last_hb_sent = -math.inf
        self.last_sensor_us: int | None = None
        self.backward_run = 0
        self.backward_last: int | None = None
        # Position fixes older than the flight's (a restarted plant), as (time_usec, sample) with
        # the sample's position still (lat, lon, alt).
        self.orphans: list[tuple[int, PositionSample]] = []
        self.vehicle_armed: bool | None = None
        self.command: dict | None = None  # the COMMAND_LONG waiting for its ACK
        self.commands_waiting: list[dict] = []  # the ones after it, in order
        self.exit_code: int | None = None
        self.refused = False  # refused at the handshake: its one line is the last said
        self.stop_signal: int | None = None
        self.reported: set[str] = set()
        self.signing_refused_wall: float | None = None  # the first refused vehicle message
        # The magnetic model at the fixes (HIL_GPS), or the scenario's declination if it sets one.
        self.declination = DeclinationCache(scenario.declination)
        self.rate_check = RateCheck()  # truth mode: state message rates against the gyro
        self.designing: dict | None = None  # a gain design running in the background
        self.flight = Flight(self)
        self.param_table = self._make_param_table()
        self.dispatcher = self._make_dispatcher()
        self.sim_total = 0.0
        self.wall_first = None


os.environ.setdefault("MAVLINK20", "1")
