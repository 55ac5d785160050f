"""Never dropped: the companion against the real ArduPilot Copter SITL ends every flight by handing
the vehicle back to the autopilot, judged on ArduPilot's own telemetry (SERIAL2, the judge, which
sends no HEARTBEAT) and the simulator's truth (SIM_STATE).

* the scenario's end in the air: BRAKE, confirmed before the companion exits; 15 s of vehicle time
  later still armed, in BRAKE, within 0.5 m of where it was handed back; the companion's traffic
  holds no zero-thrust set-point and no disarm while ArduPilot says IN_AIR;
* the mission's landing: ArduPilot LAND, touchdown within 1 m/s vertical, 0.5 m/s horizontal, 10°
  of tilt; disarmed, and said, before the companion exits;
* a ground station's disarm mid-hover is refused by ArduPilot and the companion flies on; SIGTERM
  then hands back to BRAKE, holding;
* the autopilot's position stops reaching the companion (a relay drops LOCAL_POSITION_NED): handed
  back within 0.5 s of vehicle time, the vehicle holding.

Every figure is in vehicle time.  The scenarios are the shipped ones; the hover is
``hover-ground`` cut to 30 s (its 65 s would only make the suite longer, not the test stronger).
"""

from __future__ import annotations

import math
import os
import re
import signal
import time

import numpy as np
import pytest
from ardupilot_sitl import ArduPilotSITL, Relay, needs_ardupilot, run_companion, serial_ends
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

pytestmark = needs_ardupilot

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HOLD = np.array([0.0, 0.0, -5.0])  # m NED: hover-ground's set-point from t = 0.5 s
BRAKE, GUIDED, LAND = 17, 4, 9
IN_AIR = apm.MAV_LANDED_STATE_IN_AIR


def short_hover(tmp_path, duration: float = 30.0) -> str:
    """hover-ground.toml with a shorter duration, as a scenario file of the test's."""
    return with_duration(tmp_path, "hover-ground", duration)


def with_duration(tmp_path, name: str, duration: float) -> str:
    """A shipped scenario with another duration, as a scenario file of the test's."""
    src = os.path.join(ROOT, "eigenquad_core", "scenarios", f"{name}.toml")
    with open(src) as f:
        text = f.read()
    text, n = re.subn(r"^duration = [0-9.]+", f"duration = {duration}", text, flags=re.M)
    assert n == 1
    path = tmp_path / f"{name}-{duration:g}s.toml"
    path.write_text(text)
    return str(path)


def traffic(tlog) -> list:
    """Every message of the companion's log, in order."""
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


def no_drop_in_the_air(msgs) -> None:
    """No zero-thrust SET_ATTITUDE_TARGET and no disarm from the companion (component 191) while
    the last EXTENDED_SYS_STATE before it said IN_AIR."""
    landed = None
    for m in msgs:
        t = m.get_type()
        if t == "EXTENDED_SYS_STATE" and m.get_srcComponent() == 1:
            landed = m.landed_state
        elif m.get_srcComponent() == 191 and landed == IN_AIR:
            assert not (t == "SET_ATTITUDE_TARGET" and m.thrust == 0.0), "zero thrust in the air"
            assert not (t == "COMMAND_LONG" and m.command == apm.MAV_CMD_COMPONENT_ARM_DISARM
                        and m.param1 == 0.0), "a disarm in the air"


def hand_back_time(companion) -> float:
    """Vehicle time (s) the companion said it started handing back."""
    m = companion.wait_line(r"handing the vehicle back to \w+ at vehicle time ([0-9.]+) s", 60)
    return float(m.group(1))


def hovering(companion, judge, seconds: float) -> float:
    """Wait until the companion has flown its scenario for ``seconds`` of vehicle time (the
    climb and its settling over); the vehicle time its scenario started."""
    armed = companion.wait_line(r"flying the scenario at vehicle time ([0-9.]+) s", 90)
    t_fly = float(armed.group(1))
    judge.wait_until(t_fly + seconds, 60, f"{seconds:g} s of hover")
    return t_fly


def at(truth, t: float) -> np.ndarray:
    """The true position (m NED) at vehicle time t."""
    k = int(np.searchsorted(truth["t"], t))
    k = min(k, truth["t"].size - 1)
    return np.array([truth["n"][k], truth["e"][k], truth["d"][k]])


def attitude_targets_well_formed(msgs) -> int:
    """Every SET_ATTITUDE_TARGET of the companion is one ArduPilot takes: the three rate-ignore
    bits all set or all clear, and a unit quaternion wherever the attitude is used; returns how
    many used the attitude."""
    used = 0
    for m in msgs:
        if m.get_type() != "SET_ATTITUDE_TARGET" or m.get_srcComponent() != 191:
            continue
        assert m.type_mask & 7 in (0, 7), m.type_mask
        if not m.type_mask & 128:
            used += 1
            assert abs(math.sqrt(sum(c * c for c in m.q)) - 1.0) < 1e-6, m.q
    return used


@pytest.mark.parametrize("output", ["rates", "attitude"])
def test_end_of_hover_hands_back_to_brake_and_it_holds(sitl, tmp_path, output):
    j = sitl.judge
    tlog = tmp_path / "companion.tlog"
    args = ["--connect", sitl.companion_url, "--output", output, "--scenario",
            short_hover(tmp_path), "--log", str(tlog)]
    with run_companion(args, log=tmp_path / "companion.txt") as companion:
        armed = companion.wait_line(r"flying the scenario at vehicle time ([0-9.]+) s", 90)
        t_fly = float(armed.group(1))
        t_back = hand_back_time(companion)
        assert companion.wait(60) == 0, companion.output()
        t_exit = j.vehicle_time()
        out = companion.output()
    last = out.splitlines()[-1]
    assert "handed back to BRAKE" in out and "mode BRAKE" in last and "left armed" in last, out
    assert abs(t_back - t_fly - 30.0) < 0.5
    j.wait_vehicle(15.0)
    assert j.mode() == (BRAKE, "BRAKE") and j.armed() is True
    assert j.landed_state() == IN_AIR
    truth = j.truth_ned()
    t = truth["t"]
    p = np.stack([truth["n"], truth["e"], truth["d"]])
    hover = (t >= t_fly + 10.0) & (t < t_back)
    rms = math.sqrt(np.mean(np.sum((p[:, hover] - HOLD[:, None]) ** 2, axis=0)))
    assert hover.sum() > 100 and rms < 0.1, f"hover {rms:.3f} m RMS"
    handed = at(truth, t_back)
    after = (t >= t_exit) & (t <= t_exit + 15.0)
    drift = np.sqrt(np.sum((p[:, after] - handed[:, None]) ** 2, axis=0))
    assert after.sum() > 100 and drift.max() < 0.5, f"drifted {drift.max():.2f} m in BRAKE"
    msgs = traffic(tlog)
    no_drop_in_the_air(msgs)
    used = attitude_targets_well_formed(msgs)
    assert (used > 1000) if output == "attitude" else used == 0


@pytest.mark.parametrize("output", ["rates", "attitude"])
def test_step_from_the_ground(sitl, tmp_path, output):
    """``step`` starts in the air at 10 m: from the ground the companion climbs to its start point
    first, then flies the 2 m step north with its 90° turn (its 6 s made 12, to see the hold);
    from 5 s on (settled) within 0.1 m RMS of (2, 0, -10) and within 5° of east; at the end
    handed to BRAKE, holding within 0.5 m."""
    j = sitl.judge
    args = ["--connect", sitl.companion_url, "--output", output, "--scenario",
            with_duration(tmp_path, "step", 12.0)]
    with run_companion(args, log=tmp_path / "companion.txt") as companion:
        companion.wait_line(r"on the ground: climbing to the scenario's start point 10.0 m up", 90)
        start = companion.wait_line(r"start point: flying the scenario at vehicle time ([0-9.]+)",
                                    90)
        t0 = float(start.group(1))
        t_back = hand_back_time(companion)
        assert companion.wait(30) == 0, companion.output()
        out = companion.output()
    assert "handed back to BRAKE" in out, out
    j.wait_vehicle(8.0)
    assert j.mode() == (BRAKE, "BRAKE") and j.armed() is True
    truth = j.truth_ned()
    t = truth["t"] - t0
    p = np.stack([truth["n"], truth["e"], truth["d"]])
    held = (t >= 5.0) & (t < t_back - t0)
    goal = np.array([2.0, 0.0, -10.0])
    rms = math.sqrt(np.mean(np.sum((p[:, held] - goal[:, None]) ** 2, axis=0)))
    err = p[:, held] - goal[:, None]
    assert held.sum() > 200 and rms < 0.1, (f"step held {rms:.3f} m RMS (first {err[:, 0]} m, "
                                            f"last {err[:, -1]} m)")
    yaw = np.degrees(truth["yaw"][held])
    turn = np.abs((yaw - 90.0 + 180.0) % 360.0 - 180.0)  # deg off east
    assert turn.max() < 5.0, f"{turn.max():.1f}° off east after the turn"
    after = truth["t"] > t_back + 1.0
    handed = at(truth, t_back)
    assert np.sqrt(np.sum((p[:, after] - handed[:, None]) ** 2, axis=0)).max() < 0.5


def test_mission_lands_through_land_and_disarms(sitl, tmp_path):
    j = sitl.judge
    tlog = tmp_path / "companion.tlog"
    args = ["--connect", sitl.companion_url, "--output", "rates", "--scenario", "mission",
            "--log", str(tlog)]
    with run_companion(args, log=tmp_path / "companion.txt") as companion:
        companion.wait_line(r"flying the scenario at vehicle time", 90)
        companion.wait_line(r"handing the vehicle back to LAND", 90)
        assert companion.wait(120) == 0, companion.output()
        out = companion.output()
    assert re.search(r"landed in LAND and disarmed by (the companion's disarm|the autopilot "
                     r"itself)", out), out
    assert "vehicle left disarmed, mode LAND" in out.splitlines()[-1], out
    j.wait_until(lambda: j.armed() is False, 10, "a disarmed heartbeat")
    truth = j.truth_ned()
    d, vd = truth["d"], truth["vd"]
    ground = d[0]  # the first SIM_STATE: at rest on the ground
    contact = np.flatnonzero((np.arange(d.size) > np.argmin(d)) & (d > ground - 0.05))
    assert contact.size, "never came back to the ground"
    k = contact[0]
    horizontal = math.hypot(truth["vn"][k], truth["ve"][k])
    tilt = math.degrees(math.acos(min(1.0, math.cos(truth["roll"][k]) * math.cos(
        truth["pitch"][k]))))
    assert vd[k] <= 1.0 and horizontal <= 0.5 and tilt <= 10.0, (vd[k], horizontal, tilt)
    no_drop_in_the_air(traffic(tlog))


def test_station_disarm_refused_then_sigterm_hands_back(sitl, tmp_path):
    j = sitl.judge
    args = ["--connect", sitl.companion_url, "--output", "rates", "--scenario",
            short_hover(tmp_path, 60.0)]
    with run_companion(args, log=tmp_path / "companion.txt") as companion:
        hovering(companion, j, 8.0)
        result = j.arm(False)  # a ground station's disarm, in the air
        assert result == apm.MAV_RESULT_FAILED
        j.wait_vehicle(2.0)
        assert j.armed() is True and j.mode() == (GUIDED, "GUIDED")
        assert companion.returncode is None
        companion.send_signal(signal.SIGTERM)
        t_back = hand_back_time(companion)
        assert companion.wait(30) == 128 + signal.SIGTERM, companion.output()
        out = companion.output()
    assert "stopped by signal 15: handed back to BRAKE" in out.splitlines()[-1], out
    j.wait_vehicle(5.0)
    assert j.mode() == (BRAKE, "BRAKE") and j.armed() is True
    truth = j.truth_ned()
    handed = at(truth, t_back)
    after = truth["t"] > t_back + 1.0
    p = np.stack([truth["n"], truth["e"], truth["d"]])[:, after]
    assert np.sqrt(np.sum((p - handed[:, None]) ** 2, axis=0)).max() < 0.5


@pytest.mark.parametrize("lost,said", [
    (apm.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "estimate unfit: position"),
    (apm.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "estimate unfit: attitude"),
])
def test_lost_stream_hands_back_within_half_a_second(sitl, tmp_path, lost, said):
    j = sitl.judge
    with Relay(sitl.serial0_port) as relay:
        args = ["--connect", relay.url, "--output", "rates", "--scenario",
                short_hover(tmp_path, 60.0)]
        with run_companion(args, log=tmp_path / "companion.txt") as companion:
            hovering(companion, j, 8.0)
            t_drop = j.vehicle_time()
            relay.drop_ids = {lost}
            t_back = hand_back_time(companion)
            assert companion.wait(30) == 0, companion.output()
            out = companion.output()
    assert said in out and "handed back to BRAKE" in out, out
    assert t_back - t_drop <= 0.5, f"handed back {t_back - t_drop:.2f} s after the drop"
    j.wait_vehicle(5.0)
    assert j.mode() == (BRAKE, "BRAKE") and j.armed() is True
    truth = j.truth_ned()
    after = truth["t"] > t_back
    assert np.abs(truth["d"][after] - HOLD[2]).max() < 0.5


def test_real_vehicle_rules_wait_for_the_pilot_and_count_dropped_frames(sitl, tmp_path):
    """--real-vehicle-rules on the SITL: no DO_SET_MODE and no arm in the companion's traffic
    until the test, as the pilot on its own port, selects GUIDED and arms; then it flies, a relay
    drops 40 of the autopilot's frames mid-hover and the companion reports 40 ± 1 lost; at the end
    it hands back to BRAKE (the pilot's STABILIZE does not hold by itself)."""
    j = sitl.judge
    tlog = tmp_path / "companion.tlog"
    with Relay(sitl.serial0_port) as relay:
        args = ["--connect", relay.url, "--output", "rates", "--scenario",
                short_hover(tmp_path, 20.0), "--real-vehicle-rules", "--log", str(tlog)]
        with run_companion(args, log=tmp_path / "companion.txt") as companion:
            companion.wait_line(r"waiting for the pilot to select GUIDED and arm", 90)
            j.wait_vehicle(2.0)  # neutral set-points flow; nothing is switched
            assert j.mode()[1] != "GUIDED" and j.armed() is False
            assert j.set_mode("GUIDED") == apm.MAV_RESULT_ACCEPTED
            companion.wait_line(r"in GUIDED", 30)
            assert j.arm(True) == apm.MAV_RESULT_ACCEPTED
            armed = companion.wait_line(r"flying the scenario at vehicle time ([0-9.]+) s", 30)
            j.wait_until(float(armed.group(1)) + 8.0, 60, "8 s of hover")
            assert relay.drop_next(40) >= 40
            assert companion.wait(90) == 0, companion.output()
            out = companion.output()
    assert "handed back to BRAKE" in out, out
    lost = re.search(r"\[component 1: \d+ frames, (\d+) lost", out)
    assert lost and abs(int(lost.group(1)) - 40) <= 1, out
    own = [m for m in traffic(tlog) if m.get_srcComponent() == 191
           and m.get_type() == "COMMAND_LONG"]
    modes = [m for m in own if m.command == apm.MAV_CMD_DO_SET_MODE]
    assert [m for m in own if m.command == apm.MAV_CMD_COMPONENT_ARM_DISARM] == []
    assert modes and all(m.param2 == BRAKE for m in modes), [m.param2 for m in modes]


def test_gps_lost_mid_hover_hands_back_or_the_ekf_failsafe_acts(sitl, tmp_path):
    """SIM_GPS1_ENABLE 0 mid-hover: the EKF loses its absolute position; the companion hands back
    on EKF_STATUS_REPORT (to BRAKE, or LAND where BRAKE, which needs a position, is refused: it
    is, MAV_RESULT 4), or ArduPilot's own EKF failsafe takes the vehicle first (a take-over,
    said); nothing falls: no descent faster than 2 m/s (LAND's own is 1.5 then 0.5), level."""
    j = sitl.judge
    args = ["--connect", sitl.companion_url, "--output", "attitude", "--scenario",
            short_hover(tmp_path, 90.0)]
    with run_companion(args, log=tmp_path / "companion.txt") as companion:
        hovering(companion, j, 8.0)
        t_off = j.vehicle_time()
        j.set_param("SIM_GPS1_ENABLE", 0.0)
        line = companion.wait_line(r"estimate unfit: EKF_STATUS_REPORT|take-over", 60)
        assert companion.wait(60) in (0, 1), companion.output()
        out = companion.output()
    assert "handed back to" in out or "take-over" in line.group(0), out
    j.wait_vehicle(10.0)
    truth = j.truth_ned()
    after = truth["t"] > t_off
    assert truth["vd"][after].max() < 2.0, f"fell at {truth['vd'][after].max():.2f} m/s"
    assert np.abs(truth["roll"][after]).max() < math.radians(30.0)


@pytest.mark.parametrize("output", ["rates", "attitude"])
def test_sigkill_mid_hover_ardupilot_levels_and_holds(sitl, tmp_path, output):
    """SIGKILL mid-hover leaves no chance to hand back: ArduPilot flies the last target until
    GUID_TIMEOUT, then levels and holds its climb rate at zero (mode_guided.cpp): within 30 s of
    vehicle time at most 2 m lost and no ground contact; the horizontal drift is reported."""
    j = sitl.judge
    args = ["--connect", sitl.companion_url, "--output", output, "--scenario",
            short_hover(tmp_path, 90.0)]
    with run_companion(args, log=tmp_path / "companion.txt") as companion:
        hovering(companion, j, 8.0)
        t_kill = j.vehicle_time()
        companion.send_signal(signal.SIGKILL)
        companion.wait(30)
    j.wait_until(t_kill + 30.0, 90, "30 s after the kill")
    truth = j.truth_ned()
    after = truth["t"] >= t_kill
    d = truth["d"][after]
    lost = d.max() - at(truth, t_kill)[2]  # m down
    drift = math.hypot(truth["n"][after][-1] - at(truth, t_kill)[0],
                       truth["e"][after][-1] - at(truth, t_kill)[1])
    print(f"SIGKILL on {output}: {lost:.2f} m lost, {drift:.2f} m horizontal drift in 30 s")
    assert lost <= 2.0 and d.max() < -1.0, f"{lost:.2f} m lost"
    assert j.armed() is True and j.mode() == (GUIDED, "GUIDED")


def test_serial_hover_hands_back_and_motors_refused(tmp_path):
    """Over a pty pair at 921600 baud (SERIAL1): the hover and its hand-back to BRAKE; then
    ``--output motors`` on the same port: one line, exit 2, within 5 s of the handshake."""
    with serial_ends(tmp_path) as (ap_tty, companion_tty, _cable), \
            ArduPilotSITL(tmp_path / "sitl", serial1=f"uart:{ap_tty}:921600") as s:
        j = s.judge
        args = ["--connect", companion_tty, "--baud", "921600", "--output", "attitude",
                "--scenario", short_hover(tmp_path, 20.0)]
        with run_companion(args, log=tmp_path / "companion.txt") as companion:
            companion.wait_line(r"flying the scenario at vehicle time", 90)
            t_back = hand_back_time(companion)
            assert companion.wait(60) == 0, companion.output()
        j.wait_vehicle(3.0)
        assert j.mode() == (BRAKE, "BRAKE") and j.armed() is True
        truth = j.truth_ned()
        after = truth["t"] > t_back + 1.0
        p = np.stack([truth["n"], truth["e"], truth["d"]])[:, after]
        assert np.sqrt(np.sum((p - at(truth, t_back)[:, None]) ** 2, axis=0)).max() < 0.5
        args = ["--connect", companion_tty, "--baud", "921600", "--output", "motors",
                "--scenario", "hover"]
        with run_companion(args, log=tmp_path / "motors.txt") as motors:
            motors.wait_line(r"vehicle: ardupilot", 60)
            seen = time.monotonic()
            assert motors.wait(30) == 2
            assert time.monotonic() - seen < 5.0
            last = motors.output().splitlines()[-1]
        assert "--output motors refused" in last, motors.output()


def tilt_deg(truth, mask) -> np.ndarray:
    """Tilt (deg) of the true attitude where ``mask``."""
    c = np.cos(truth["roll"][mask]) * np.cos(truth["pitch"][mask])
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


@pytest.mark.parametrize("output", ["rates", "attitude"])
def test_two_second_cut_and_return_without_a_kick(sitl, tmp_path, output):
    """A relay cuts the companion's link for 2 s mid-hover (shorter than GUID_TIMEOUT, 3 s): the
    companion flies on from the present state when it returns; the largest tilt in the 3 s after
    the return is within 5° of the largest in the 3 s before the cut, no hand-back."""
    j = sitl.judge
    with Relay(sitl.serial0_port) as relay:
        args = ["--connect", relay.url, "--output", output, "--scenario",
                short_hover(tmp_path, 40.0)]
        with run_companion(args, log=tmp_path / "companion.txt") as companion:
            hovering(companion, j, 10.0)
            t_cut = j.vehicle_time()
            relay.cut(2.0)
            companion.wait_line(r"link restored after", 30)
            t_back = j.vehicle_time()
            j.wait_until(t_back + 3.0, 30, "3 s after the return")
            assert companion.returncode is None, companion.output()
            assert "handing the vehicle back" not in companion.output()
            assert companion.wait(60) == 0, companion.output()
    truth = j.truth_ned()
    t = truth["t"]
    before = tilt_deg(truth, (t >= t_cut - 3.0) & (t < t_cut)).max()
    after = tilt_deg(truth, (t >= t_back) & (t < t_back + 3.0)).max()
    print(f"2 s cut on {output}: tilt {before:.2f}° before, {after:.2f}° after the return")
    assert after <= before + 5.0, f"{after:.1f}° after the return, {before:.1f}° before"


def test_sim_faults_mid_hover_nothing_falls(sitl, tmp_path):
    """ArduPilot's own SIM_* faults during one hover on ``--output attitude``, one after the
    other: an 8 m/s wind (6 s) and one motor at 70 % (6 s), which the companion flies through,
    then a 5 m GPS glitch (5 s), which ArduPilot's EKF flags (GPS_GLITCHING): the companion hands
    back to BRAKE on it.  Nothing falls: no ground contact, no descent faster than 2 m/s, tilt
    under 45°."""
    j = sitl.judge
    args = ["--connect", sitl.companion_url, "--output", "attitude", "--scenario",
            short_hover(tmp_path, 40.0)]
    faults = [("SIM_WIND_SPD", 8.0, 0.0, 6.0),  # m/s
              ("SIM_ENGINE_MUL", 0.7, 1.0, 6.0),  # thrust of SIM_ENGINE_FAIL's motor
              ("SIM_GPS1_GLTCH_X", 5.0 / 111_320.0, 0.0, 5.0)]  # deg of latitude: 5 m north
    with run_companion(args, log=tmp_path / "companion.txt") as companion:
        hovering(companion, j, 8.0)
        t_first = j.vehicle_time()
        j.set_param("SIM_ENGINE_MUL", 1.0)  # whole, before choosing the motor: its default is 0
        j.set_param("SIM_ENGINE_FAIL", 1.0)  # which motor (ArduPilot 4.7: a mask of them)
        phases = []
        for name, on, off, seconds in faults:
            t_on = j.vehicle_time()
            j.set_param(name, on)
            j.wait_vehicle(seconds)
            j.set_param(name, off)
            phases.append((name, t_on, j.vehicle_time()))
            if name != "SIM_GPS1_GLTCH_X":  # flown through
                assert "handing the vehicle back" not in companion.output(), name
        assert companion.wait(90) in (0, 1), companion.output()
        out = companion.output()
    assert "GPS_GLITCH" in out and "handed back to BRAKE" in out, out
    truth = j.truth_ned()
    after = truth["t"] >= t_first
    print("SIM faults:", "handed back early" if "estimate unfit" in out else "flown through",
          f"; lowest {-truth['d'][after].max():.2f} m up, tilt at most "
          f"{tilt_deg(truth, after).max():.1f}°")
    for name, t_on, t_off in phases:
        phase = (truth["t"] >= t_on) & (truth["t"] < t_off + 2.0)
        print(f"  {name}: tilt at most {tilt_deg(truth, phase).max():.1f}°, lowest "
              f"{-truth['d'][phase].max():.2f} m up")
    # (the position loop answers the wind's onset at its 5 m/s² limit, 27° of tilt, plus the
    # attitude's own transient: 45° is far from falling)
    assert truth["d"][after].max() < -1.0, "came down to the ground"
    assert truth["vd"][after].max() < 2.0 and tilt_deg(truth, after).max() < 45.0


def test_cut_during_the_turn_attitude_target_drifts_under_5_degrees(sitl, tmp_path):
    """``step`` on ``--output attitude``, the link cut for 2 s in the middle of its 90° turn: the
    autopilot's own attitude target (ATTITUDE_TARGET, asked of it on the judge's port) moves by at
    most 5° of heading during the cut, where a rate command would have kept turning it."""
    j = sitl.judge
    j.request_rates({"ATTITUDE_TARGET": 20.0})
    with Relay(sitl.serial0_port) as relay:
        args = ["--connect", relay.url, "--output", "attitude", "--scenario",
                with_duration(tmp_path, "step", 12.0)]
        with run_companion(args, log=tmp_path / "companion.txt") as companion:
            start = companion.wait_line(r"start point: flying the scenario at vehicle time "
                                        r"([0-9.]+)", 90)
            j.wait_until(float(start.group(1)) + 1.6, 30, "the middle of the turn")
            t_cut = j.vehicle_time()
            relay.cut(2.0)
            companion.wait_line(r"link restored after", 30)
            t_back = j.vehicle_time()
            assert companion.wait(60) == 0, companion.output()
    s = j.series("ATTITUDE_TARGET")
    during = (s["t"] > t_cut + 0.1) & (s["t"] < t_back - 0.05)
    assert during.sum() >= 10, "no ATTITUDE_TARGET during the cut"
    w, x, y, z = np.asarray(s["q"], dtype=float)[during].T  # (w, x, y, z), body FRD to NED
    yaw = np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    drift = np.abs((yaw - yaw[0] + 180.0) % 360.0 - 180.0).max()
    print(f"cut during the turn: the autopilot's target moved {drift:.2f}° in "
          f"{t_back - t_cut:.2f} s")
    assert drift <= 5.0, f"{drift:.1f}°"


def test_ctrl_c_during_the_climb_hands_back(sitl, tmp_path):
    """Ctrl-C (SIGINT) 3 m into the companion's climb to ``step``'s start point: handed back to
    BRAKE before it exits 130; BRAKE stops the climb and holds (within 0.3 m over the last 2 s of
    the 8 s after)."""
    j = sitl.judge
    args = ["--connect", sitl.companion_url, "--scenario", "step"]
    with run_companion(args, log=tmp_path / "companion.txt") as companion:
        companion.wait_line(r"on the ground: climbing to the scenario's start point", 90)
        j.wait_until(lambda: j.latest("LOCAL_POSITION_NED").z < -3.0, 60, "3 m of the climb")
        companion.send_signal(signal.SIGINT)
        t_back = hand_back_time(companion)
        assert companion.wait(30) == 130, companion.output()
        out = companion.output()
    assert "stopped by Ctrl-C: handed back to BRAKE" in out.splitlines()[-1], out
    j.wait_vehicle(8.0)
    assert j.mode() == (BRAKE, "BRAKE") and j.armed() is True
    truth = j.truth_ned()
    t = truth["t"]
    p = np.stack([truth["n"], truth["e"], truth["d"]])
    assert p[2][t > t_back].max() < -1.0  # never back on the ground
    held = p[:, t > t[-1] - 2.0]  # BRAKE has stopped the climb: it holds
    assert np.ptp(held, axis=1).max() < 0.3, np.ptp(held, axis=1)
