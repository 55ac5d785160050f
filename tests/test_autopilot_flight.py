"""The default mission flown end to end, plant and companion real processes on loopback UDP in
lockstep, on each command path: ``--output rates`` (SET_ATTITUDE_TARGET) against the plant
emulating PX4 (OFFBOARD) and ArduPilot (GUIDED), ``--output motors`` against the plain plant
(HIL_ACTUATOR_CONTROLS) and against the emulated PX4 (SET_ACTUATOR_CONTROL_TARGET group 0, as
PX4 1.13 reads it).  Each must take off, fly the waypoints and land without a crash, within the
position figures of the in-process loop's class, using only its path's message.
"""

from __future__ import annotations

import os

import pytest
from pymavlink import mavutil

from eigenquad.bench_output import fly_emulated

os.environ.setdefault("MAVLINK20", "1")

COMMAND_MESSAGES = ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "HIL_ACTUATOR_CONTROLS")




def sent_by_companion(tlog) -> dict[str, list]:
    """The companion's own (component 191) command messages in its log, by type."""
    out = {name: [] for name in COMMAND_MESSAGES}
    out["COMMAND_LONG"] = []
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    while (m := log.recv_match()) is not None:
        if m.get_srcComponent() == 191 and m.get_type() in out:
            out[m.get_type()].append(m)
    return out


@pytest.mark.parametrize("emulate,output,message", [
    ("px4", "rates", "SET_ATTITUDE_TARGET"),
    ("ardupilot", "rates", "SET_ATTITUDE_TARGET"),
    ("px4", "attitude", "SET_ATTITUDE_TARGET"),
    ("ardupilot", "attitude", "SET_ATTITUDE_TARGET"),
    ("none", "motors", "HIL_ACTUATOR_CONTROLS"),
    ("px4", "motors", "SET_ACTUATOR_CONTROL_TARGET"),
])
def test_default_mission_on_each_path(tmp_path, emulate, output, message):
    log = tmp_path / "c.tlog"
    row = fly_emulated("mission", output, emulate=emulate, log=str(log))
    text = row["companion"]
    assert not row["crashed"], row["plant"]
    assert row["landed_disarmed"], row["plant"]
    if emulate == "none":  # the companion lands it
        assert "landed at" in text, text
    else:  # the autopilot's own landing, watched to ON_GROUND, then disarmed
        land = "AUTO.LAND" if emulate == "px4" else "LAND"
        assert f"handing the vehicle back to {land}" in text, text
        assert f"landed in {land} and disarmed by" in text, text
    # The mission ends on the ground where it started: within 5 cm, level within 2 degrees
    # (ArduPilot's LAND holds the point where it began with its own, looser position loop:
    # within 0.2 m).
    assert row["final_position_error"] < (0.2 if emulate == "ardupilot" else 0.05), row
    assert row["position_rms"] < 3.5, row  # the in-process loop's mission: 2.57 m (README)
    sent = sent_by_companion(log)
    assert len(sent[message]) > 5000, {k: len(v) for k, v in sent.items()}
    for other in COMMAND_MESSAGES:
        if other != message:
            assert sent[other] == [], other
    if message == "SET_ATTITUDE_TARGET":
        assert all(0.0 <= m.thrust <= 1.0 for m in sent[message])
        if output == "rates":
            assert all(m.type_mask == 128 for m in sent[message])
        else:  # the attitude; rates all used or all ignored (ArduPilot), PX4 the yaw rate only
            masks = {0, 7, 128} if emulate == "ardupilot" else {3, 128}
            assert {m.type_mask for m in sent[message]} <= masks
            used = [m for m in sent[message] if not m.type_mask & 128]
            assert len(used) > 5000
            assert all(abs(sum(c * c for c in m.q) - 1.0) < 1e-6 for m in used)
        # The emulated autopilot's hover thrust is m g / full thrust (0.520 on the default frame).
        flying = sorted(m.thrust for m in sent[message] if m.thrust > 0.0)
        assert abs(flying[len(flying) // 2] - 0.52) < 0.05
    if message == "SET_ACTUATOR_CONTROL_TARGET":
        assert all(m.group_mlx == 0 and all(-1.0 <= c <= 1.0 for c in m.controls[:3])
                   and 0.0 <= m.controls[3] <= 1.0 for m in sent[message])
    if emulate == "px4":
        assert "in OFFBOARD" in text
        modes = [m for m in sent["COMMAND_LONG"] if m.command == 176]
        asked = [(m.param2, m.param3) for m in modes]
        # OFFBOARD to fly, then AUTO.LAND (main 4, sub 6) for the landing, nothing else
        assert asked[0] == (6.0, 0.0) and set(asked) == {(6.0, 0.0), (4.0, 6.0)}, asked
    if emulate == "ardupilot":
        assert "in GUIDED" in text and "GUID_OPTIONS 0 -> 8" in text, text


@pytest.mark.parametrize("emulate,mode,custom,name", [("px4", 3, 3 << 16, "POSCTL"),
                                                      ("ardupilot", 5, 5, "LOITER")])
def test_ground_station_take_over_mid_flight(tmp_path, emulate, mode, custom, name):
    """A ground station on the companion's --gcs socket switches the emulated autopilot to
    POSCTL / LOITER mid-flight: the companion says take-over, sends no set-point for any tick
    after the switch, never asks for its mode again; the vehicle stays in the station's mode."""
    import socket
    import time

    from pymavlink.dialects.v20 import common as mavlink
    from test_companion_node import Proc

    from eigenquad.fly import free_udp_port

    port, gcs_port = free_udp_port(), free_udp_port()
    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    station.bind(("127.0.0.1", gcs_port))
    station.settimeout(0.05)
    log = tmp_path / "c.tlog"
    plant = Proc("plant", "--connect", f"udpin:127.0.0.1:{port}", "--emulate", emulate,
                 "--scenario", "hover", "--realtime")
    comp = Proc("companion", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "hover",
                "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--log", str(log))
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        comp.wait_for(r"flying: first set-point", 120)
        time.sleep(1.0)  # fly a while (wall; the plant runs in real time)
        peer = None
        deadline = time.monotonic() + 30
        while peer is None and time.monotonic() < deadline:
            try:
                _, peer = station.recvfrom(65536)
            except TimeoutError:
                pass
        assert peer is not None, "nothing reached the ground station"
        command = mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1.0, float(mode), 0.0, 0.0, 0.0, 0.0, 0.0)
        station.sendto(command.pack(gcs), peer)
        comp.wait_for(rf"take-over: mode changed to {name}", 30)
        switched = plant.wait_for(rf"t=([0-9.]+) s: mode {name}", 30)
        time.sleep(1.5)  # the vehicle flies on in the station's mode; nothing from the companion
    finally:
        code = comp.terminate(30)
        plant.terminate(30)
        station.close()
    assert code == 128 + 15, comp.text
    t_switch = float(switched.split("t=")[1].split(" s")[0])
    sent = sent_by_companion(log)
    after = [m.time_boot_ms for m in sent["SET_ATTITUDE_TARGET"]
             if m.time_boot_ms > t_switch * 1000 + 8]  # ticks in flight at the switch
    assert after == [], f"{len(after)} set-points after the switch at {t_switch} s"
    asks = [m for m in sent["COMMAND_LONG"] if m.command == 176]
    assert len(asks) == 1, "asked for the mode again"
    assert f"mode {name}" in comp.text.split("take-over")[-1] or "take-over" in comp.text
    assert not any("mode OFFBOARD" in line or "mode GUIDED" in line
                   for line in plant.text.split(f"mode {name}")[-1].splitlines())
    assert "vehicle left armed" in comp.text and name in comp.text.splitlines()[-1], comp.text
