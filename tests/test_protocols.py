"""The shared MAVLink protocol pieces both processes use (eigenquad_core.params, commands, streams),
on real pymavlink messages packed and parsed as they travel."""

from __future__ import annotations

import math

import pytest

from eigenquad_core import commands, link, params
from eigenquad_core.params import Param, ParamTable
from eigenquad_core.streams import Streams, interval_request

M = link.mavlink


def _wire(msg):
    """``msg`` packed by one end and parsed by the other, as it arrives."""
    sender, receiver = link.make_mav(255, 190), link.make_mav(1, 1)
    return receiver.parse_buffer(bytes(link.pack(sender, msg)))[0]


def _table():
    box = {"gain": 2.0}
    table = ParamTable([
        Param("EQ_GAIN", lambda: box["gain"], lambda v: box.update(gain=v), 0.5, 4.0),
        Param("EQ_READ_ONLY", lambda: 9.81),
        Param("SIXTEEN_CHARS_ID", lambda: -1.5),
    ])
    return table, box


def test_param_values_carry_count_index_and_the_name():
    table, _ = _table()
    got = [_wire(m) for m in table.list_messages()]
    assert [m.param_id for m in got] == ["EQ_GAIN", "EQ_READ_ONLY", "SIXTEEN_CHARS_ID"]
    assert [(m.param_count, m.param_index) for m in got] == [(3, 0), (3, 1), (3, 2)]
    assert [m.param_value for m in got] == pytest.approx([2.0, 9.81, -1.5], rel=1e-7)
    assert all(m.param_type == M.MAV_PARAM_TYPE_REAL32 for m in got)


def test_param_read_by_index_or_by_name():
    table, _ = _table()
    by_name = _wire(M.MAVLink_param_request_read_message(1, 1, b"SIXTEEN_CHARS_ID", -1))
    assert table.read(by_name) == 2
    assert table.read(_wire(M.MAVLink_param_request_read_message(1, 1, b"", 1))) == 1
    assert table.read(_wire(M.MAVLink_param_request_read_message(1, 1, b"", 3))) is None
    assert table.read(_wire(M.MAVLink_param_request_read_message(1, 1, b"EQ_NONE", -1))) is None


@pytest.mark.parametrize("value, outcome, after", [
    (3.0, params.SET, 3.0),
    (4.5, params.OUT_OF_RANGE, 2.0),
    (math.nan, params.NOT_FINITE, 2.0),
    (math.inf, params.NOT_FINITE, 2.0),
])
def test_param_set_applies_only_finite_values_in_range(value, outcome, after):
    table, box = _table()
    i, what = table.set(_wire(M.MAVLink_param_set_message(1, 1, b"EQ_GAIN", value,
                                                           M.MAV_PARAM_TYPE_REAL32)))
    assert (i, what) == (0, outcome)
    assert box["gain"] == after


def test_param_set_of_unknown_and_read_only_names():
    table, _ = _table()
    unknown = M.MAVLink_param_set_message(1, 1, b"EQ_NONE", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert table.set(_wire(unknown)) == (None, params.UNKNOWN)
    ro = M.MAVLink_param_set_message(1, 1, b"EQ_READ_ONLY", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert table.set(_wire(ro)) == (1, params.READ_ONLY)
    assert table.params[1].get() == 9.81


def test_param_names_fit_the_16_character_field():
    with pytest.raises(ValueError, match="1..16"):
        ParamTable([Param("SEVENTEEN_CHARS_X", lambda: 0.0)])
    with pytest.raises(ValueError, match="unique"):
        ParamTable([Param("A", lambda: 0.0), Param("A", lambda: 1.0)])


def test_every_command_gets_one_ack_to_its_sender():
    dispatcher = commands.CommandDispatcher()
    done = []
    dispatcher.on(M.MAV_CMD_COMPONENT_ARM_DISARM,
                  lambda m, who: (commands.ACCEPTED, lambda: done.append((who, m.param1))))
    arm = _wire(commands.command_long(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    ack, after = dispatcher.answer(arm, "gcs")
    ack = _wire(ack)
    assert (ack.command, ack.result) == (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED)
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert done == []  # the action waits for the ACK to be sent
    after()
    assert done == [("gcs", 1.0)]
    other = _wire(commands.command_long(1, 1, M.MAV_CMD_NAV_TAKEOFF))
    ack, after = dispatcher.answer(other)
    assert (_wire(ack).result, after) == (M.MAV_RESULT_UNSUPPORTED, None)


def test_command_long_fills_unused_parameters_with_zero():
    m = _wire(commands.command_long(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 33.0, -1,
                                    confirmation=2))
    assert (m.param1, m.param2, m.param3, m.param7, m.confirmation) == (33.0, -1.0, 0, 0, 2)
    assert not commands.finite(1.0, math.nan) and commands.finite(0.0, -1.0)


def test_streams_keep_their_interval_and_obey_set_message_interval():
    hb, att, fixed = (M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_ATTITUDE,
                      M.MAVLINK_MSG_ID_HIL_SENSOR)
    s = Streams({hb: 1_000_000, att: 0}, fixed=[fixed])
    sent = {hb: 0, att: 0}
    for t_us in range(0, 10_000_000, 1000):  # 10 s at 1 kHz
        for mid in s.due(t_us)[0]:
            sent[mid] += 1
    assert sent == {hb: 10, att: 0}
    request = _wire(interval_request(1, 1, att, 20_000))
    assert request.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
    assert s.set_interval(int(request.param1), request.param2, 10_000_000)
    sent = {hb: 0, att: 0}
    for t_us in range(10_000_000, 11_000_000, 1000):  # 1 s more
        for mid in s.due(t_us)[0]:
            sent[mid] += 1
    assert sent == {hb: 1, att: 50}
    assert s.set_interval(att, -1, 0) and s.intervals[att] == 0
    assert s.set_interval(hb, 0, 0) and s.intervals[hb] == 1_000_000  # the default back
    assert not s.set_interval(fixed, 1000, 0) and not s.set_interval(att, -5, 0)
    assert s.due(0) == ([hb], 1_000_000) and Streams({att: 0}).due(0)[1] == math.inf
