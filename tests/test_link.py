"""eigenquad_core.link: SI <-> MAVLink conversion, geodesy, and the tlog writer, checked against
pymavlink's own reader (mavutil) and mavlogdump on real files."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from eigenquad_core import link  # noqa: E402
from eigenquad_core.link import LinkError, mavlink  # noqa: E402
from eigenquad_core.quaternion import as_euler, from_euler  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)  # lat deg, lon deg, alt m MSL
US = 1e-6  # 1 µs, the timestamp resolution

# Simulated times deliberately not on a round µs grid of float seconds.
SENSOR_TIMES = [0.0, 0.004, 1.234567, 61.000001]
GPS_TIMES = [0.1, 0.3, 12.345678]
STATE_TIMES = [0.002, 0.5, 99.999999]
ACT_CASES = [  # time, commands, armed, lockstep
    (0.004, [0.0, 0.0, 0.0, 0.0], False, False),
    (0.008, [0.1, 0.5, 0.75, 1.0], True, True),
    (2.5, [0.61, 0.62, 0.63, 0.64], True, False),
]


def sensor_values(k: int):
    gyro = (0.01 * k, -0.02 * k, 0.3 + 0.001 * k)
    accel = (0.1 * k, -0.05, -9.80665 + 0.01 * k)
    mag = (0.21, 0.01 * k, 0.42)
    alt = 10.0 + k
    return gyro, accel, mag, link.pressure_from_altitude(HOME[2] + alt), alt, 15.0 + k


def gps_values(k: int):
    lat, lon, alt = link.ned_to_geodetic((123.4 * k, -45.6 * k, -7.891 * k), *HOME)
    vel = (1.234 * k, -0.567 * k, 0.089 - 0.2 * k)
    return lat, lon, alt, vel


def state_values(k: int):
    q = from_euler(0.1 * k, -0.05 * k, 0.7 * k)
    rates = (0.2 * k, -0.1, 0.05 * k)
    lat, lon, alt = link.ned_to_geodetic((10.0 * k, 20.0 * k, -30.0 * k), *HOME)
    vel = (3.21 * k, -1.23, 0.456 * k)
    accel = (0.5 * k, -0.25 * k, -9.80665 + 0.123 * k)
    return q, rates, lat, lon, alt, vel, accel


def write_flight_log(path: Path) -> list[tuple[float, str]]:
    """A tlog with a few of each message, in time order; returns (time, type) per record."""
    records = []
    mav = link.make_mav(1, 1)
    companion = link.make_mav(1, 191)
    with link.TlogWriter(path, mav) as tlog:
        hb = link.heartbeat(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_GENERIC,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            mavlink.MAV_STATE_STANDBY,
        )
        tlog.write(0.0, hb)
        records.append((0.0, "HEARTBEAT"))
        for k, t in enumerate(SENSOR_TIMES):
            tlog.write(t, link.hil_sensor(t, *sensor_values(k)))
            records.append((t, "HIL_SENSOR"))
        for k, t in enumerate(GPS_TIMES):
            tlog.write(t, link.hil_gps(t, *gps_values(k)))
            records.append((t, "HIL_GPS"))
        for k, t in enumerate(STATE_TIMES):
            tlog.write(t, link.hil_state_quaternion(t, *state_values(k)))
            records.append((t, "HIL_STATE_QUATERNION"))
        for t, cmd, armed, lockstep in ACT_CASES:
            # As logged on a real link: the exact bytes the companion packed.
            packet = link.pack(companion, link.hil_actuator_controls(t, cmd, armed, lockstep))
            tlog.write_bytes(t, packet)
            records.append((t, "HIL_ACTUATOR_CONTROLS"))
        t = 3.0
        tlog.write(t, link.set_actuator_control_target(t, [0.2, 0.4, 0.6, 0.8], 1, 1))
        records.append((t, "SET_ACTUATOR_CONTROL_TARGET"))
        q, rates = from_euler(0.1, -0.2, 0.3), (0.01, 0.02, 0.03)
        tlog.write(4.0, link.attitude_quaternion(4.0, q, rates))
        tlog.write(4.0, link.attitude(4.0, q, rates))
        tlog.write(4.0, link.local_position_ned(4.0, (1.0, 2.0, -3.0), (0.1, 0.2, -0.3)))
        tlog.write(4.0, link.highres_imu(4.0, *sensor_values(1)))
        records += [
            (4.0, "ATTITUDE_QUATERNION"),
            (4.0, "ATTITUDE"),
            (4.0, "LOCAL_POSITION_NED"),
            (4.0, "HIGHRES_IMU"),
        ]
    return records


def read_log(path: Path) -> list:
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    msgs = []
    while True:
        m = conn.recv_match(blocking=False)
        if m is None:
            break
        msgs.append(m)
    conn.close()
    return msgs


@pytest.fixture
def flight_log(tmp_path):
    path = tmp_path / "flight.tlog"
    records = write_flight_log(path)
    return path, records, read_log(path)


def of_type(msgs, name):
    return [m for m in msgs if m.get_type() == name]


def test_tlog_records_and_timestamps(flight_log):
    _, records, msgs = flight_log
    assert [m.get_type() for m in msgs] == [name for _, name in records]
    for (t, _), m in zip(records, msgs, strict=True):
        assert abs(m._timestamp - t) <= US, (m.get_type(), m._timestamp, t)


def test_tlog_is_mavlink2_with_source_ids_and_sequence(flight_log):
    _, _, msgs = flight_log
    own = [m for m in msgs if m.get_srcComponent() == 1]
    assert all(m.get_header().incompat_flags == 0 for m in msgs)
    assert [m.get_seq() for m in own] == list(range(len(own)))  # write() advances mav.seq
    act = of_type(msgs, "HIL_ACTUATOR_CONTROLS")
    assert [(m.get_srcSystem(), m.get_srcComponent()) for m in act] == [(1, 191)] * 3
    assert [m.get_seq() for m in act] == [0, 1, 2]
    assert all(m.get_msgbuf()[0] == 0xFD for m in msgs)


def test_hil_sensor_round_trip(flight_log):
    _, _, msgs = flight_log
    sensors = of_type(msgs, "HIL_SENSOR")
    assert len(sensors) == len(SENSOR_TIMES)
    for k, (t, m) in enumerate(zip(SENSOR_TIMES, sensors, strict=True)):
        gyro, accel, mag, p_hpa, alt, temp = sensor_values(k)
        time_s, g, a, b, palt = link.decode_hil_sensor(m)
        assert m.time_usec == round(t * 1e6)
        assert abs(time_s - t) <= US
        for got, want in ((g, gyro), (a, accel), (b, mag)):
            assert got == pytest.approx(want, rel=1e-6, abs=1e-7)  # float32 on the wire
        assert palt == pytest.approx(alt, rel=1e-6)
        assert m.abs_pressure == pytest.approx(p_hpa, rel=1e-6)
        assert m.temperature == pytest.approx(temp, rel=1e-6)
        assert m.fields_updated == link.ALL_SENSOR_FIELDS == 0x1BFF
        assert m.id == 0


def test_hil_gps_round_trip(flight_log):
    _, _, msgs = flight_log
    gps = of_type(msgs, "HIL_GPS")
    assert len(gps) == len(GPS_TIMES)
    for k, (t, m) in enumerate(zip(GPS_TIMES, gps, strict=True)):
        lat, lon, alt, vel = gps_values(k)
        time_s, lat2, lon2, alt2, vel2 = link.decode_hil_gps(m)
        assert abs(time_s - t) <= US
        assert abs(lat2 - lat) <= 1e-7 and abs(lon2 - lon) <= 1e-7
        assert abs(alt2 - alt) <= 1e-3
        assert all(abs(x - y) <= 0.01 for x, y in zip(vel2, vel, strict=True))
        assert m.fix_type == 3 and m.satellites_visible == 10
        assert (m.eph, m.epv) == (30, 40)
        speed = math.hypot(vel[0], vel[1])
        assert abs(m.vel * 0.01 - speed) <= 0.01
        if k == 0:
            assert m.cog == 65535  # not moving: course unknown
        else:
            cog = math.degrees(math.atan2(vel[1], vel[0])) % 360.0
            assert abs(m.cog * 0.01 - cog) <= 0.01
            assert 0 <= m.cog < 36000


def test_hil_state_quaternion_round_trip(flight_log):
    _, _, msgs = flight_log
    states = of_type(msgs, "HIL_STATE_QUATERNION")
    assert len(states) == len(STATE_TIMES)
    for k, (t, m) in enumerate(zip(STATE_TIMES, states, strict=True)):
        q, rates, lat, lon, alt, vel, accel = state_values(k)
        time_s, q2, rates2, lat2, lon2, alt2, vel2 = link.decode_hil_state_quaternion(m)
        assert abs(time_s - t) <= US
        assert q2 == pytest.approx(q, abs=1e-7)
        assert rates2 == pytest.approx(rates, abs=1e-7)
        assert abs(lat2 - lat) <= 1e-7 and abs(lon2 - lon) <= 1e-7
        assert abs(alt2 - alt) <= 1e-3
        assert all(abs(x - y) <= 0.01 for x, y in zip(vel2, vel, strict=True))
        mg = (m.xacc, m.yacc, m.zacc)
        for got, want in zip(mg, accel, strict=True):
            assert abs(got - want / 9.80665 * 1000.0) <= 1.0  # to 1 mG
        speed_cm = math.sqrt(sum(v * v for v in vel)) * 100.0
        assert abs(m.true_airspeed - speed_cm) <= 1 and m.ind_airspeed == m.true_airspeed
    # Level at rest: z specific force -1 g is -1000 mG.
    assert of_type(msgs, "HIL_STATE_QUATERNION")[0].zacc == -1000


def test_actuator_controls_mode_bits_and_lockstep(flight_log):
    _, _, msgs = flight_log
    act = of_type(msgs, "HIL_ACTUATOR_CONTROLS")
    assert len(act) == len(ACT_CASES)
    for (t, cmd, armed, lockstep), m in zip(ACT_CASES, act, strict=True):
        assert len(m.controls) == 16
        assert all(c == 0.0 for c in m.controls[4:])
        if armed:
            assert m.mode == 128 | 1
            assert m.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert m.mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        else:
            assert m.mode == 0
        assert m.flags == (1 if lockstep else 0)
        assert bool(m.flags & mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP) is lockstep
        time_s, commands, armed2 = link.decode_actuator_commands(m, 4)
        assert abs(time_s - t) <= US
        assert commands == pytest.approx(cmd, abs=1e-7)
        assert armed2 is armed
    (target,) = of_type(msgs, "SET_ACTUATOR_CONTROL_TARGET")
    assert (target.target_system, target.target_component, target.group_mlx) == (1, 1, 0)
    assert len(target.controls) == 8
    time_s, commands, armed = link.decode_actuator_commands(target, 4)
    assert time_s == pytest.approx(3.0, abs=US)
    assert commands == pytest.approx([0.2, 0.4, 0.6, 0.8], abs=1e-7)
    assert armed is None
    assert link.decode_actuator_commands(target, 8)[1][4:] == [0.0] * 4
    with pytest.raises(LinkError, match="SET_ACTUATOR_CONTROL_TARGET"):
        link.decode_actuator_commands(target, 9)


def test_telemetry_messages(flight_log):
    _, _, msgs = flight_log
    q, rates = from_euler(0.1, -0.2, 0.3), (0.01, 0.02, 0.03)
    (aq,) = of_type(msgs, "ATTITUDE_QUATERNION")
    assert aq.time_boot_ms == 4000
    assert (aq.q1, aq.q2, aq.q3, aq.q4) == pytest.approx(q, abs=1e-7)
    assert (aq.rollspeed, aq.pitchspeed, aq.yawspeed) == pytest.approx(rates, abs=1e-7)
    (att,) = of_type(msgs, "ATTITUDE")
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
    assert (att.roll, att.pitch, att.yaw) == pytest.approx(as_euler(q), abs=1e-6)
    (lp,) = of_type(msgs, "LOCAL_POSITION_NED")
    assert (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz) == pytest.approx(
        (1.0, 2.0, -3.0, 0.1, 0.2, -0.3), abs=1e-6
    )
    (imu,) = of_type(msgs, "HIGHRES_IMU")
    gyro, accel, mag, _, alt, _ = sensor_values(1)
    assert (imu.xgyro, imu.ygyro, imu.zgyro) == pytest.approx(gyro, abs=1e-6)
    assert (imu.xacc, imu.yacc, imu.zacc) == pytest.approx(accel, abs=1e-6)
    assert imu.pressure_alt == pytest.approx(alt, abs=1e-5)
    (hb,) = of_type(msgs, "HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.mavlink_version == 3
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_mavlogdump_reads_the_log(flight_log):
    path, _, _ = flight_log
    script = Path(sys.executable).with_name("mavlogdump.py")
    if not script.exists():
        found = shutil.which("mavlogdump.py")
        assert found, "mavlogdump.py (installed with pymavlink) not found"
        script = Path(found)
    env = dict(os.environ, MAVLINK20="1")
    out = subprocess.run(
        [sys.executable, str(script), "--dialect", "common", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=True,
    ).stdout
    lines = [line for line in out.splitlines() if "HIL_SENSOR" in line]
    assert len(lines) == len(SENSOR_TIMES)
    assert "HIL_ACTUATOR_CONTROLS" in out and "HIL_GPS" in out


# --- non-finite and out-of-range values -----------------------------------------------------


def test_nan_gyro_raises_naming_the_field():
    msg = link.hil_sensor(1.0, (0.0, math.nan, 0.0), (0.0, 0.0, -9.8), (0.2, 0.0, 0.4), 1000, 0, 15)
    with pytest.raises(LinkError, match=r"HIL_SENSOR\.ygyro"):
        link.decode_hil_sensor(msg)
    # The same after a trip over the wire (NaN survives float32 packing).
    mav = link.make_mav(1, 1)
    parsed = link.make_mav(255, 0).parse_buffer(link.pack(mav, msg))
    assert parsed and parsed[0].get_type() == "HIL_SENSOR"
    with pytest.raises(LinkError, match=r"HIL_SENSOR\.ygyro"):
        link.decode_hil_sensor(parsed[0])
    # Raw constructor, an infinite temperature.
    raw = mavlink.MAVLink_hil_sensor_message(
        0, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 1000, 0, 0, math.inf, link.ALL_SENSOR_FIELDS
    )
    with pytest.raises(LinkError, match=r"HIL_SENSOR\.temperature"):
        link.decode_hil_sensor(raw)


def test_other_decoders_reject_non_finite_and_wrong_types():
    bad_q = link.hil_state_quaternion(
        0.0, (math.nan, 0, 0, 0), (0, 0, 0), *HOME, (0, 0, 0), (0, 0, -9.8)
    )
    with pytest.raises(LinkError, match=r"HIL_STATE_QUATERNION\.attitude_quaternion\[0\]"):
        link.decode_hil_state_quaternion(bad_q)
    bad_rate = link.hil_state_quaternion(
        0.0, (1, 0, 0, 0), (0, 0, math.inf), *HOME, (0, 0, 0), (0, 0, -9.8)
    )
    with pytest.raises(LinkError, match=r"yawspeed"):
        link.decode_hil_state_quaternion(bad_rate)
    bad_act = link.hil_actuator_controls(0.0, [0.5, math.nan, 0.5, 0.5], True)
    with pytest.raises(LinkError, match=r"HIL_ACTUATOR_CONTROLS\.controls\[1\]"):
        link.decode_actuator_commands(bad_act, 4)
    with pytest.raises(LinkError, match="HIL_SENSOR"):
        link.decode_hil_sensor(bad_act)
    with pytest.raises(LinkError, match="HIL_ACTUATOR_CONTROLS"):
        link.decode_actuator_commands(link.heartbeat(2, 0, 0, 3), 4)
    # Encoders refuse what cannot become an integer field, and saturate what overflows one.
    with pytest.raises(LinkError, match="lat"):
        link.hil_gps(0.0, math.nan, 8.0, 400.0, (0, 0, 0))
    with pytest.raises(LinkError, match="time"):
        link.hil_sensor(math.inf, (0, 0, 0), (0, 0, 0), (0, 0, 0), 1000, 0, 15)
    fast = link.hil_gps(0.0, 47.0, 8.0, 400.0, (400.0, 0.0, -400.0))
    assert (fast.vn, fast.vd) == (32767, -32767)
    link.pack(link.make_mav(1, 1), fast)  # packs without struct errors
    with pytest.raises(LinkError):
        link.hil_actuator_controls(0.0, [0.0] * 17, True)


# --- geodesy and atmosphere -------------------------------------------------------------------


@pytest.mark.parametrize(
    "ned",
    [(1000.0, 0.0, 0.0), (0.0, 1000.0, 0.0), (-707.1, 707.1, -100.0), (-1000.0, -1000.0, 50.0)],
)
def test_geodesy_round_trip_1km(ned):
    for home in (HOME, (-33.9, 151.2, 3.0), (0.0, 0.0, 0.0), (69.6, -140.0, 1200.0)):
        lat, lon, alt = link.ned_to_geodetic(ned, *home)
        back = link.geodetic_to_ned(lat, lon, alt, *home)
        assert math.dist(back, ned) < 1e-3
        assert alt == pytest.approx(home[2] - ned[2])


def test_geodesy_scale():
    lat, lon, _ = link.ned_to_geodetic((1000.0, 1000.0, 0.0), 0.0, 0.0, 0.0)
    metres_per_deg = 6378137.0 * math.pi / 180.0  # 111319.49 m
    assert lat == pytest.approx(1000.0 / metres_per_deg, rel=1e-12)
    assert lon == pytest.approx(1000.0 / metres_per_deg, rel=1e-12)
    _, lon60, _ = link.ned_to_geodetic((0.0, 1000.0, 0.0), 60.0, 0.0, 0.0)
    assert lon60 == pytest.approx(2000.0 / metres_per_deg, rel=1e-9)  # cos 60° = 1/2


def test_isa_pressure():
    assert link.pressure_from_altitude(0.0) == pytest.approx(1013.25, abs=1e-9)
    assert link.pressure_from_altitude(1000.0) == pytest.approx(898.75, abs=0.5)
    assert link.pressure_from_altitude(5000.0) == pytest.approx(540.2, abs=0.5)
    for h in (-100.0, 0.0, 488.0, 3000.0):
        assert link.altitude_from_pressure(link.pressure_from_altitude(h)) == pytest.approx(
            h, abs=1e-6
        )


# --- the writer itself ------------------------------------------------------------------------


def test_tlog_flushes_every_64_records(tmp_path):
    path = tmp_path / "partial.tlog"
    tlog = link.TlogWriter(path, link.make_mav(1, 1))
    msg = link.heartbeat(2, 0, 0, 3)
    for k in range(64):
        tlog.write(k * 0.01, msg)
    # Another reader sees all 64 records before the writer is closed.
    assert len(read_log(path)) == 64
    tlog.write(1.0, msg)
    tlog.close()
    tlog.close()  # idempotent
    assert tlog.closed
    assert len(read_log(path)) == 65
    with pytest.raises(ValueError):
        tlog.write(2.0, msg)


def test_tlog_keeps_records_when_the_program_fails(tmp_path):
    path = tmp_path / "crash.tlog"
    with pytest.raises(RuntimeError, match="controller blew up"):
        with link.TlogWriter(path, link.make_mav(1, 1)) as tlog:
            for k in range(3):
                tlog.write(0.004 * k, link.hil_sensor(0.004 * k, *sensor_values(k)))
            raise RuntimeError("controller blew up")
    assert tlog.closed
    msgs = read_log(path)
    assert [m.get_type() for m in msgs] == ["HIL_SENSOR"] * 3
    assert [round(m._timestamp * 1e6) for m in msgs] == [0, 4000, 8000]
    assert path.stat().st_size == sum(8 + len(m.get_msgbuf()) for m in msgs)


def test_make_mav():
    mav = link.make_mav(7, 191)
    assert mav.robust_parsing is True
    assert (mav.srcSystem, mav.srcComponent) == (7, 191)
    buf = link.pack(mav, link.heartbeat(18, 8, 0, 4))
    assert buf[0] == 0xFD and mav.seq == 1
    (m,) = link.make_mav(1, 1).parse_buffer(buf)
    assert (m.get_srcSystem(), m.get_srcComponent(), m.type) == (7, 191, 18)
