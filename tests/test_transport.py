"""eigenquad_core.transport over real loopback sockets (and a pty): UDP peer learning, TCP client
reconnection, lost streams, bad URLs."""

from __future__ import annotations

import os
import select
import socket
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eigenquad_core import link  # noqa: E402
from eigenquad_core.config import UsageError  # noqa: E402
from eigenquad_core.transport import (  # noqa: E402
    PEER_EXPIRY,
    open_link,
    param_name,
    reset_parser,
)


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def read_some(lk, timeout: float = 2.0) -> list:
    """Chunks from ``lk`` once something arrives (select, then a non-blocking read)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        fd = lk.fileno()
        if fd is not None:
            select.select([fd], [], [], 0.05)
        chunks = lk.read()
        if chunks:
            return chunks
    return []


def heartbeat_bytes(system: int = 1) -> bytes:
    mav = link.make_mav(system, 1)
    return link.pack(mav, link.heartbeat(link.mavlink.MAV_TYPE_GCS,
                                         link.mavlink.MAV_AUTOPILOT_INVALID, 0, 0))


def local_address(lk) -> tuple:
    host, port = lk.local.rsplit(":", 1)
    return host, int(port)


@pytest.fixture
def links():
    opened = []

    def make(*args, **kwargs):
        lk = open_link(*args, **kwargs)
        opened.append(lk)
        return lk

    yield make
    for lk in opened:
        lk.close()


def test_udp_round_trip_learns_peers_from_heartbeats(links):
    port = free_port()
    server = links(f"udpin:127.0.0.1:{port}", peers="heartbeat")
    client = links(f"udpout:127.0.0.1:{port}", peers="last")
    assert server.datagram and client.datagram
    assert client.talks_first and not server.talks_first
    assert server.send(b"nobody yet") is False  # no peer until a heartbeat
    hb = heartbeat_bytes()
    assert client.send(hb)
    chunks = read_some(server)
    assert chunks == [(hb, local_address(client))]
    addr = chunks[0][1]
    server.heard(addr)
    assert list(server.peers) == [addr]
    assert server.send(b"to every peer")
    assert read_some(client) == [(b"to every peer", ("127.0.0.1", port))]
    # A request from somebody who is not a peer is answered to it and to the peers.
    other = links(f"udpout:127.0.0.1:{port}", peers="last")
    other.send(b"request")
    (_, other_addr), = read_some(server)
    server.reply(b"answer", other_addr)
    assert read_some(other) == [(b"answer", ("127.0.0.1", port))]
    assert read_some(client) == [(b"answer", ("127.0.0.1", port))]
    assert other_addr not in server.peers
    # Peers silent for PEER_EXPIRY s go when a new one is heard; the newest always stays.
    server.heard(other_addr)
    assert list(server.peers) == [addr, other_addr]
    server.peers[addr] -= PEER_EXPIRY + 1.0
    server.expire()
    assert list(server.peers) == [other_addr]
    server.peers[other_addr] -= PEER_EXPIRY + 1.0
    server.expire()
    assert list(server.peers) == [other_addr]
    assert server.send_errors == 0


def test_udpin_single_peer_answers_the_address_it_is_given(links):
    port = free_port()
    server = links(f"udp:127.0.0.1:{port}", peers="last")
    assert server.kind == "udpin"
    client = links(f"udpout:localhost:{port}", peers="last")
    assert server.send(b"x") is False  # no peer yet
    client.send(b"vehicle")
    (_, addr), = read_some(server)
    server.heard(addr)  # a single-peer link is told its peer, not taught by heartbeats
    assert server.peer is None
    server.peer = addr
    assert server.send(b"back")
    assert read_some(client) == [(b"back", ("127.0.0.1", port))]


def test_udp_read_returns_every_waiting_datagram_without_waiting(links):
    port = free_port()
    server = links(f"udpin:127.0.0.1:{port}")
    client = links(f"udpout:127.0.0.1:{port}", peers="last")
    assert server.read() == []
    for i in range(300):
        client.send(bytes([i % 256]) * 10)
    time.sleep(0.1)
    got = server.read() + server.read()  # at most 256 per call
    assert [d for d, _ in got] == [bytes([i % 256]) * 10 for i in range(300)]


def test_tcp_client_reconnects_to_a_late_server_and_reports_once(links):
    port = free_port(socket.SOCK_STREAM)
    reports = []
    client = links(f"tcp:127.0.0.1:{port}", report=reports.append)
    assert client.fileno() is None and client.send(b"early") is False
    t = 100.0
    for _ in range(4):  # every 0.5 s: refused, reported once
        client.poll(t)
        client.poll(t + 0.1)  # too soon: no attempt
        t += 0.5
    assert client.fileno() is None
    assert len(reports) == 1 and reports[0].startswith(f"waiting for tcp:127.0.0.1:{port}")
    server = links(f"tcpin:127.0.0.1:{port}", report=reports.append)
    assert not server.talks_first and client.talks_first
    client.poll(t)
    assert client.fileno() is not None and client.generation == 1
    assert reports[1] == f"connected to tcp:127.0.0.1:{port}"
    assert client.send(b"hello")
    chunks = read_some(server)  # accepts the client, then reads
    assert b"".join(d for d, _ in chunks) == b"hello"
    assert chunks[0][1] == local_address(client)
    assert reports[2].startswith(f"tcpin:127.0.0.1:{port}: client 127.0.0.1:")
    big = bytes(range(256)) * 4096  # 1 MiB: more than one write
    assert server.reply(big, None)
    got = b""
    while len(got) < len(big):
        got += b"".join(d for d, _ in read_some(client))
    assert got == big
    assert not client.lost and not server.lost


def test_lost_stream_is_detected_both_ways(links):
    port = free_port(socket.SOCK_STREAM)
    reports = []
    server = links(f"tcpin:127.0.0.1:{port}")
    client = links(f"tcp:127.0.0.1:{port}", connect_tries=1, report=reports.append)
    assert client.fileno() is not None  # connected at once
    client.send(b"ping")
    assert b"".join(d for d, _ in read_some(server)) == b"ping"
    listening = server.listener.fileno()
    server.sock.close()  # the server drops its client
    server.sock = None
    deadline = time.monotonic() + 2.0
    while not client.lost and time.monotonic() < deadline:
        select.select([client.fileno()], [], [], 0.05)
        client.read()
    assert client.lost and client.fileno() is None
    assert reports[-1] == f"tcp:127.0.0.1:{port}: connection closed by the peer"
    assert client.send(b"gone") is False
    client.lost = False
    client.poll(time.monotonic())  # reconnects
    assert client.generation == 2
    read_some(server, 0.5)  # accepts the new connection
    assert server.fileno() != listening
    client.close()
    deadline = time.monotonic() + 2.0
    while not server.lost and time.monotonic() < deadline:
        server.read()
        time.sleep(0.01)
    assert server.lost and server.fileno() == listening  # back to accepting


def test_serial_over_a_pty(links):
    master, slave = os.openpty()
    try:
        lk = links(os.ttyname(slave), baud=115200)
        assert lk.kind == "serial" and not lk.datagram and lk.talks_first
        os.write(master, b"from the wire")
        assert b"".join(d for d, _ in read_some(lk)) == b"from the wire"
        assert lk.send(b"to the wire")
        got = b""
        deadline = time.monotonic() + 2.0
        while len(got) < 11 and time.monotonic() < deadline:
            select.select([master], [], [], 0.05)
            got += os.read(master, 100)
        assert got == b"to the wire"
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("url", [
    "udpout:127.0.0.1:notaport", "udpin::14560", "tcp:127.0.0.1", "tcpin:127.0.0.1:70000",
    "bogus:1:2", "/nonexistent/tty", "udpout:no.such.host.invalid:14560", "/tmp",
])
def test_bad_urls_are_one_line_usage_errors(url):
    with pytest.raises(UsageError) as err:
        open_link(url)
    text = str(err.value)
    assert text.startswith(f"--connect {url}: ") and "\n" not in text, text


def test_busy_address_and_refused_connection_are_usage_errors():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(UsageError) as err:
            open_link(f"tcpin:127.0.0.1:{port}", option="--gcs")
        assert str(err.value).startswith(f"--gcs tcpin:127.0.0.1:{port}: ")
    with pytest.raises(UsageError) as err:
        open_link(f"tcp:127.0.0.1:{port}", connect_tries=1)
    assert "\n" not in str(err.value)
    with pytest.raises(UsageError, match="expected udpout:HOST:PORT"):
        open_link("udpout:127.0.0.1:notaport")


def test_reset_parser_and_param_name():
    mav = link.make_mav(255, 0)
    hb = heartbeat_bytes()
    assert mav.parse_buffer(hb[:5]) is None and mav.buf_len() == 5
    reset_parser(mav)
    assert mav.buf_len() == 0
    msgs = mav.parse_buffer(hb)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert param_name(b"SIM_NOISE\x00\x00\x00") == "SIM_NOISE"
    assert param_name(bytearray(b"EQ_POS_P\x00junk")) == "EQ_POS_P"
    assert param_name("EQ_ATT_RATE ") == "EQ_ATT_RATE"
