"""Loss per sender from MAVLink sequence numbers, over every frame: crafted frames through
pymavlink's parser into :class:`companion.link_quality.LinkQuality`, and through a real UDP socket
into a running companion, whose exit summary says the loss per component."""

from __future__ import annotations

import os
import re
import socket
import struct

os.environ.setdefault("MAVLINK20", "1")

from test_companion_node import Proc  # noqa: E402

from companion.link_quality import SILENCE_RESET, LinkQuality  # noqa: E402
from eigenquad_core import link  # noqa: E402
from eigenquad_core.link import mavlink  # noqa: E402

UNKNOWN_ID = 0xABCDEF  # in no dialect: its frames cannot be CRC-checked


def frame(system: int, component: int, seq: int, unknown: bool = False) -> bytes:
    """One MAVLink 2 frame from (system, component) numbered seq: a HEARTBEAT, or a frame of an
    id no dialect has (a whole header, 4 payload bytes, a CRC nobody can check)."""
    if unknown:
        header = struct.pack("<BBBBBBB", 0xFD, 4, 0, 0, seq, system, component)
        return header + UNKNOWN_ID.to_bytes(3, "little") + b"\x01\x02\x03\x04" + b"\xAA\x55"
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.seq = seq
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR,
                                             mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 3, 3).pack(mav)


def count(q: LinkQuality, frames, now: float = 0.0, step: float = 0.01) -> float:
    """Each frame parsed as the companion parses it, then counted from its header."""
    parser = link.make_mav(255, 0)
    for buf in frames:
        m = parser.parse_char(buf)
        assert m is not None and m.get_msgId() != mavlink.MAVLINK_MSG_ID_BAD_DATA, m
        now += step
        q.frame(*link.frame_header(m.get_msgbuf()), now)
    return now


def test_unknown_ids_count_in_the_sequence():
    """Frames of an unknown id are numbered like every other: 10 frames, every other one of an
    unknown id, none lost; 5 of them dropped in the middle of a run of unknown ids, 5 lost."""
    m = link.make_mav(255, 0).parse_char(frame(1, 1, 7, unknown=True))
    assert m.get_msgId() == mavlink.MAVLINK_MSG_ID_UNKNOWN and link.frame_header(
        m.get_msgbuf()) == (1, 1, 7)
    q = LinkQuality()
    count(q, [frame(1, 1, s, unknown=s % 2 == 1) for s in range(10)])
    assert (q.received, q.lost) == (10, 0)
    q = LinkQuality()
    count(q, [frame(1, 1, s, unknown=True) for s in range(20) if not 8 <= s < 13])
    assert (q.received, q.lost) == (15, 5)


def test_wrap_and_gaps():
    """Across the wrap 255 -> 0 nothing is lost; a gap of N frames is N lost, for N = 1..126;
    a duplicate or a jump backwards (reordered, restarted) loses nothing."""
    q = LinkQuality()
    count(q, [frame(1, 1, s & 0xFF) for s in range(240, 280)])
    assert (q.received, q.lost) == (40, 0)
    for n in (1, 2, 37, 126):
        q = LinkQuality()
        count(q, [frame(1, 1, s & 0xFF) for s in range(250, 250 + 10 + n)
                  if not 255 <= s < 255 + n])  # the gap straddles the wrap
        assert q.lost == n, n
    q = LinkQuality()
    count(q, [frame(1, 1, s) for s in (10, 11, 11, 12, 5, 6)])
    assert q.lost == 0


def test_silence_and_new_link_restart_the_numbering():
    q = LinkQuality()
    now = count(q, [frame(1, 1, s) for s in range(5)])
    count(q, [frame(1, 1, 100)], now=now + SILENCE_RESET + 0.1)
    assert q.lost == 0
    now = count(q, [frame(1, 1, 101)], now=now + SILENCE_RESET + 0.2)
    q.new_link()  # a TCP link made again: what it did not carry was not lost
    count(q, [frame(1, 1, 50)], now=now)
    assert (q.received, q.lost) == (8, 0)


def test_per_component_and_routed_apart():
    """Each sender has its own numbering; the vehicle's components (system 1) are the link's
    loss, one line names each; a routed system's loss is reported apart and is not the link's."""
    q = LinkQuality(vehicle_system=1)
    frames = []
    for s in range(30):
        if s != 4:
            frames.append(frame(1, 1, s))
        if s not in (10, 11):
            frames.append(frame(1, 154, (s + 200) & 0xFF, unknown=True))
        if not 3 <= s < 9:
            frames.append(frame(2, 1, s))
    count(q, frames)
    assert (q.received, q.lost) == (29 + 28, 1 + 2)
    assert abs(q.loss - 3 / 60) < 1e-12
    line = q.summary()
    assert "57 frames from the vehicle, 3 lost (5.00 %)" in line, line
    assert "component 1: 29 frames, 1 lost (3.33 %)" in line, line
    assert "component 154: 28 frames, 2 lost (6.67 %)" in line, line
    assert "routed through it: system 2 component 1: 24 frames, 6 lost (20.00 %)" in line, line


def test_companion_counts_every_frame_it_reads():
    """Crafted frames on a real UDP socket into a running companion (udpin): the autopilot's
    heartbeats with frames of an unknown id between them, one frame dropped; another component
    of the vehicle; a routed system with a gap of 7.  Its exit summary: no bad packets, the
    unknown ids counted apart, the loss per component and the routed sender apart."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    comp = Proc("companion", "--connect", f"udpin:127.0.0.1:{port}", "--scenario", "hover")
    try:
        comp.wait_for(r"companion: link udpin:", 30)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in range(40):
            if s != 20:  # (20 is lost on the way)
                sock.sendto(frame(1, 1, s, unknown=s % 4 == 3), ("127.0.0.1", port))
            sock.sendto(frame(1, 42, s), ("127.0.0.1", port))
            if not 10 <= s < 17:
                sock.sendto(frame(7, 1, s), ("127.0.0.1", port))
        sock.close()
        comp.wait_for(r"vehicle: generic", 30)  # 3 s after the first heartbeat: all was read
        comp.terminate()
    finally:
        comp.kill()
    text = comp.text
    summary = next(line for line in comp.lines if "summary:" in line)
    assert " 0 bad packets, 10 unknown id," in summary, text
    quality = next(line for line in comp.lines if "link quality:" in line)
    assert re.search(r"component 1: 39 frames, 1 lost \(2\.50 %\)", quality), quality
    assert "component 42: 40 frames, 0 lost" in quality, quality
    assert "routed through it: system 7 component 1: 33 frames, 7 lost" in quality, quality
    assert "79 frames from the vehicle, 1 lost" in quality, quality
