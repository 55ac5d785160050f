"""The MAVLink byte link of both processes: the plant (``eigenquad plant``) and the companion.

One URL names the link, as pymavlink spells them:

``udpin:HOST:PORT`` (also ``udp:``)
    A UDP server socket bound to HOST:PORT.  Whom it answers is a constructor choice:
    ``peers="heartbeat"`` (the plant): every address that sent a valid HEARTBEAT (the caller says
    so with :meth:`DatagramLink.heard`), silent ones expiring after :data:`PEER_EXPIRY` s, and a
    reply also to the requester; ``peers="last"`` (the companion): one peer, :attr:`peer`, which
    the caller sets to the vehicle's address.
``udpout:HOST:PORT``
    A UDP socket that sends to HOST:PORT (and reads from anybody).
``tcp:HOST:PORT``
    A TCP client.  Either connected at once (``connect_tries``, an error if it fails) or
    connected by :meth:`StreamLink.poll`, retried every :data:`RECONNECT` s with one report
    while it waits.
``tcpin:HOST:PORT``
    A TCP server with one client at a time.
a serial device path (``/dev/ttyACM0``, optionally ``/dev/ttyACM0,921600``)
    Through pyserial.  A device that is not there yet is waited for: :meth:`StreamLink.poll`
    looks for it every :data:`SERIAL_POLL` s (reported once); a device that vanishes or hangs up
    (a USB autopilot unplugged or rebooting) is reported once, closed, and opened again when it
    returns (:attr:`StreamLink.generation` bumps).  A serial line never pushes back: what does
    not fit in the port's output buffer within :data:`SERIAL_WRITE_WAIT` s is dropped, counted.

``read()`` returns every chunk available now as ``(bytes, address)`` without waiting; datagram
links carry whole packets per chunk, stream links (TCP, serial) do not, and a stream that closed
sets :attr:`StreamLink.lost` (the caller starts its parser afresh: :func:`reset_parser`).
``fileno()`` is what to ``select`` on.  The read and send paths run at the message rate (1-10
kHz): no logging and nothing allocated there but the chunks themselves.
"""

from __future__ import annotations

import math
import os
import select
import socket
import stat
import time

from eigenquad_core.config import UsageError
from eigenquad_core.link import mavlink

PEER_EXPIRY = 5.0  # s (wall): a UDP peer silent this long stops receiving (one always stays)
RECONNECT = 0.5  # s (wall) between TCP client connection attempts
SEND_TIMEOUT = 2.0  # s (wall) a stream write waits for room before the peer is dropped
RCVBUF = 4 << 20  # bytes asked for a UDP socket's receive buffer (the kernel caps it)
SERIAL_POLL = 0.25  # s (wall) between looks for a serial device that is absent
SERIAL_WRITE_WAIT = 0.05  # s (wall) a serial write waits for room before the rest is dropped

_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcpin": "tcpin", "tcp": "tcp"}
_DONTWAIT = socket.MSG_DONTWAIT


def parse_url(url: str, option: str = "--connect"):
    """Check a link URL.

    Parameters
    ----------
    url : str
        ``udpin:``/``udp:``/``udpout:``/``tcpin:``/``tcp:HOST:PORT`` or a serial device path.
    option : str
        The command-line option that gave it, for the error message.

    Returns
    -------
    kind : str
        ``"udpin"``, ``"udpout"``, ``"tcpin"``, ``"tcp"`` or ``"serial"``.
    address : tuple of (str, int) or None
        ``(host, port)`` as written (not resolved); None for a serial device.

    Raises
    ------
    UsageError
        With a one-line message when the URL is neither.
    """
    scheme, sep, rest = url.partition(":")
    kind = _SCHEMES.get(scheme) if sep else None
    if kind is None:
        device, _ = serial_device(url, option)
        try:
            is_serial = stat.S_ISCHR(os.stat(device).st_mode)
        except FileNotFoundError:  # not plugged in yet: waited for, if its folder exists
            is_serial = device.startswith("/") and os.path.isdir(os.path.dirname(device))
        except OSError:
            is_serial = False
        if not is_serial:
            raise UsageError(f"{option} {url}: not udpin:/udpout:/udp:/tcpin:/tcp:HOST:PORT "
                             "or a serial device")
        return "serial", None
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UsageError(f"{option} {url}: expected {scheme}:HOST:PORT")
    return kind, (host, int(port))


def serial_device(url: str, option: str = "--connect") -> tuple[str, int | None]:
    """Split pymavlink's ``DEVICE[,BAUD]`` serial form.

    Parameters
    ----------
    url : str
        A device path, optionally followed by ``,BAUD``.
    option : str
        The command-line option that gave it, for the error message.

    Returns
    -------
    device : str
        The path.
    baud : int or None
        The baud rate written after the comma; None when there is none.

    Raises
    ------
    UsageError
        When the part after the comma is not a positive whole number.
    """
    device, sep, rate = url.partition(",")
    if not sep:
        return device, None
    if not rate.isdigit() or int(rate) <= 0:
        raise UsageError(f"{option} {url}: expected DEVICE or DEVICE,BAUD")
    return device, int(rate)


def open_link(url: str, *, baud: int = 57600, peers: str = "heartbeat", blocking_send=False,
              connect_tries: int = 0, report=None, option: str = "--connect"):
    """Open the link a URL names.

    Parameters
    ----------
    url : str
        See :func:`parse_url`.
    baud : int
        Serial baud rate (a ``DEVICE,BAUD`` URL's own rate wins).
    peers : {"heartbeat", "last"}
        Whom a ``udpin:`` link sends to: every address :meth:`DatagramLink.heard` a HEARTBEAT
        from (with expiry), or the one address in :attr:`DatagramLink.peer`.
    blocking_send : bool
        UDP sends may block briefly (a full socket buffer) instead of failing.  Reads never wait.
    connect_tries : int
        ``tcp:``: connect now, this many attempts 1 s apart, an error if none succeeds; 0: leave
        it to :meth:`StreamLink.poll`.
    report : callable or None
        ``report(text)`` for link events (connected, waiting, lost); None: silent.
    option : str
        The command-line option that gave the URL, for error messages.

    Returns
    -------
    DatagramLink or StreamLink
        The open link.

    Raises
    ------
    UsageError
        A bad URL, an unknown host, an address in use, a serial port that does not open, or a
        TCP server that does not answer ``connect_tries`` attempts; one line each.
    """
    kind, address = parse_url(url, option)
    if peers not in ("heartbeat", "last"):
        raise ValueError(f"peers={peers!r}: 'heartbeat' or 'last'")
    try:
        if kind in ("udpin", "udpout"):
            return DatagramLink(url, kind, address, learn=peers == "heartbeat",
                                blocking_send=blocking_send, report=report)
        if kind == "serial":
            return StreamLink(url, kind, None, baud=serial_device(url)[1] or baud, report=report)
        link = StreamLink(url, kind, address, report=report)
    except OSError as exc:  # unknown host, address in use, permission
        raise UsageError(f"{option} {url}: {exc.strerror or exc}") from None
    except Exception as exc:  # serial errors
        raise UsageError(f"{option} {url}: {exc}") from None
    for attempt in range(connect_tries if kind == "tcp" else 0):
        if link.connect():
            break
        if attempt + 1 == connect_tries:
            link.close()
            raise UsageError(f"{option} {url}: {link.connect_error}")
        time.sleep(1.0)
    return link


def reset_parser(mav) -> None:
    """Make a pymavlink parser forget a partial packet.

    Parameters
    ----------
    mav : pymavlink MAVLink
        The parser.  (A UDP datagram never continues in the next one; a new TCP connection
        starts a new stream.)

    Returns
    -------
    None
    """
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def param_name(raw) -> str:
    """A MAVLink ``param_id`` as text.

    Parameters
    ----------
    raw : bytes, bytearray or str
        The 16-character field, NUL-padded or not.

    Returns
    -------
    str
        The name up to the first NUL, without surrounding white space.
    """
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()


def _resolve(address):
    return socket.gethostbyname(address[0]), address[1]


class Link:
    """What both kinds of link share.

    Attributes
    ----------
    url, kind : str
        The URL and its kind (``udpin``, ``udpout``, ``tcpin``, ``tcp``, ``serial``).
    datagram : bool
        True: every chunk :meth:`read` returns holds whole packets.
    talks_first : bool
        True when the other side cannot know our address before we send (``udpout:``, ``tcp:``,
        serial): the caller sends a heartbeat to be found.
    peer : tuple or None
        The address answered (single-peer UDP), or the TCP peer; None when unknown.
    send_errors : int
        Sends that failed.
    """

    datagram = False

    def __init__(self, url: str, kind: str, report):
        self.url, self.kind, self.report = url, kind, report
        self.talks_first = kind not in ("udpin", "tcpin")
        self.sock: socket.socket | None = None
        self.listener: socket.socket | None = None
        self.serial = None
        self.peer = None
        self.send_errors = 0

    @property
    def local(self) -> str:
        """The local address.

        Returns
        -------
        str
            ``host:port`` of the socket (or the listening socket), else the URL.
        """
        for s in (self.sock, self.listener):
            if s is not None:
                try:
                    host, port = s.getsockname()[:2]
                    return f"{host}:{port}"
                except OSError:
                    pass
        return self.url

    def heard(self, addr) -> None:
        """A valid HEARTBEAT came from ``addr`` (only a peer-learning UDP server cares).

        Returns
        -------
        None
        """

    def expire(self) -> None:
        """Forget peers silent for :data:`PEER_EXPIRY` s (only a peer-learning UDP server has
        any to forget).

        Returns
        -------
        None
        """

    def poll(self, now: float) -> None:
        """Wall-clock duties (a TCP client connecting).

        Returns
        -------
        None
        """

    def close(self) -> None:
        """Close every socket and port.

        Returns
        -------
        None
        """
        for s in (self.sock, self.listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        if self.serial is not None:
            try:
                self.serial.close()
            except Exception:
                pass
        self.sock = self.listener = self.serial = None


class DatagramLink(Link):
    """A UDP link (``udpin:`` server or ``udpout:``): one datagram holds whole packets.

    Attributes
    ----------
    peers : dict
        Peer-learning mode: address -> wall time of its last HEARTBEAT (``udpout:``: the
        destination, forever).  Every :meth:`send` goes to all of them.
    learn : bool
        True: peers are learned from HEARTBEATs (``peers="heartbeat"``); False: one peer,
        :attr:`peer`, which the caller sets (``udpout:``: the destination).
    """

    datagram = True

    def __init__(self, url: str, kind: str, address, *, learn: bool, blocking_send: bool,
                 report=None):
        super().__init__(url, kind, report)
        self.server = kind == "udpin"
        self.learn = learn
        self.peers: dict[tuple, float] = {}
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock = sock
        try:
            try:  # room for bursts (the kernel caps it at net.core.rmem_max)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
            except OSError:
                pass
            if self.server:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind(address)
            else:
                address = _resolve(address)
                sock.bind(("127.0.0.1" if address[0].startswith("127.") else "", 0))
                self.peer = address
                self.peers[address] = math.inf
        except OSError:
            sock.close()
            raise
        # Sends may block briefly rather than fail (blocking_send); reads never wait.
        sock.setblocking(blocking_send)
        if learn:  # chosen once: the send path tests nothing per call
            self.send = self._send_all_peers

    def fileno(self) -> int:
        """What to select on.

        Returns
        -------
        int
            The socket's file descriptor.
        """
        return self.sock.fileno()

    def read(self, limit: int = 256) -> list:
        """Every datagram waiting now, without waiting.

        Parameters
        ----------
        limit : int
            At most this many (the caller comes back for the rest).

        Returns
        -------
        list of (bytes, tuple)
            Each datagram and the address it came from; empty when none is waiting.
        """
        out = []
        recv = self.sock.recvfrom
        for _ in range(limit):
            try:
                out.append(recv(65535, _DONTWAIT))
            except OSError:  # EAGAIN; ECONNREFUSED after sending to a closed port, and the like
                break
        return out

    def send(self, buf) -> bool:
        """Send one datagram to :attr:`peer` (peer-learning mode: to every one of
        :attr:`peers`).

        Parameters
        ----------
        buf : bytes
            Whole packets.

        Returns
        -------
        bool
            False when there was nobody to send to or a send failed (counted in
            :attr:`send_errors`).
        """
        peer = self.peer
        if peer is None:
            return False
        try:
            self.sock.sendto(buf, peer)
        except OSError:
            self.send_errors += 1
            return False
        return True

    def _send_all_peers(self, buf) -> bool:
        ok = bool(self.peers)
        sendto = self.sock.sendto
        for addr in self.peers:
            try:
                sendto(buf, addr)
            except OSError:
                self.send_errors += 1
                ok = False
        return ok

    def reply(self, buf, addr) -> bool:
        """Send an answer: to the peer(s), and to the requester ``addr`` if it is not one.

        Returns
        -------
        bool
            False when a send failed.
        """
        ok = self.send(buf)
        if addr is not None and addr != self.peer and addr not in self.peers:
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                self.send_errors += 1
                return False
            return True
        return ok

    def heard(self, addr) -> None:
        """A valid HEARTBEAT came from ``addr``: a peer-learning server sends to it from now on.

        Returns
        -------
        None
        """
        if self.server and self.learn and addr is not None:
            if addr not in self.peers:
                self.expire()
            self.peers[addr] = time.monotonic()

    def expire(self) -> None:
        """Forget peers silent for :data:`PEER_EXPIRY` s (the newest always stays).

        Returns
        -------
        None
        """
        if not self.server or len(self.peers) < 2:
            return
        now = time.monotonic()
        newest = max(self.peers, key=self.peers.get)
        for addr, seen in list(self.peers.items()):
            if addr != newest and now - seen > PEER_EXPIRY:
                del self.peers[addr]


class StreamLink(Link):
    """A byte-stream link: TCP client, TCP server (one client at a time) or serial port.

    Attributes
    ----------
    lost : bool
        Set when a connection closed (or a serial device vanished): the caller resets its parser
        and clears it.
    generation : int
        Bumps on every (re)connection.
    connect_error : str
        Why the last connection attempt failed.
    device, baud : str, int
        Serial links: the device path and its baud rate.
    dropped_bytes : int
        Serial links: bytes dropped because the port's output buffer stayed full.
    """

    datagram = False

    def __init__(self, url: str, kind: str, address, *, baud: int = 57600, report=None):
        super().__init__(url, kind, report)
        self.lost = False
        self.generation = 0
        self.next_connect = 0.0
        self.waiting_reported = False
        self.connect_error = ""
        if kind == "serial":
            self.device, self.baud = serial_device(url)[0], baud
            self.port = None
            self.fd = -1
            self.dropped_bytes = 0  # what a full output buffer made us drop
            if os.path.exists(self.device):  # there now: it must open (permissions, a busy port)
                self._open_serial(time.monotonic(), first=True)
            else:
                self._open_serial(time.monotonic())
            return
        if kind == "tcp":
            self.address = _resolve(address)
            return
        self.address = address
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(address)
            s.listen(1)
            s.setblocking(False)
        except OSError:
            s.close()
            raise
        self.listener = s

    def _open_serial(self, now: float, first: bool = False) -> bool:
        """Open the serial device if it is there (``first``: failing to open one that is there
        raises); report the wait once and each (re)connection."""
        self.next_connect = now + SERIAL_POLL
        if not os.path.exists(self.device):
            why = "not there"
        else:
            import serial  # pyserial (a pymavlink dependency), only for serial links

            try:
                port = serial.Serial(self.device, self.baud, timeout=0)
            except (OSError, ValueError, serial.SerialException) as exc:
                if first:
                    raise
                why = str(getattr(exc, "strerror", None) or exc)
            else:
                self.port = self.serial = port
                self.fd = port.fileno()
                os.set_blocking(self.fd, False)
                _min_one(self.fd)
                self.generation += 1
                if self.report is not None and (self.generation > 1 or self.waiting_reported):
                    self.report(f"{self.device}: connected at {self.baud} baud")
                self.waiting_reported = False
                return True
        self.connect_error = why
        if not self.waiting_reported:
            self.waiting_reported = True
            if self.report is not None:
                self.report(f"waiting for {self.device} ({why})")
        return False

    def _lose_serial(self, why: str) -> None:
        """The device hung up or vanished: close it, say so once, look for it again."""
        try:
            self.port.close()
        except Exception:  # a vanished device may fail to close cleanly; it is gone either way
            pass
        self.port = self.serial = None
        self.fd = -1
        self.lost = True
        self.waiting_reported = True  # the loss is the report; the wait is not said again
        self.next_connect = time.monotonic() + SERIAL_POLL
        if self.report is not None:
            self.report(f"{self.device}: device lost ({why}); waiting for it to return")

    def _attach(self, sock, addr) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock, self.peer = sock, addr
        self.generation += 1

    def connect(self) -> bool:
        """One TCP client connection attempt (blocking, up to 0.5 s); ``tcp:`` links only.

        Returns
        -------
        bool
            True when connected (or already connected); else :attr:`connect_error` says why.
        """
        if self.sock is not None or self.kind != "tcp":
            return self.sock is not None
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(0.5)
        try:
            s.connect(self.address)
        except OSError as exc:
            s.close()
            self.connect_error = str(exc.strerror or exc)
            return False
        self._attach(s, self.address)
        return True

    def poll(self, now: float) -> None:
        """Connect a TCP client link that is down, every :data:`RECONNECT` s (a serial device
        that is absent: look for it every :data:`SERIAL_POLL` s); report the wait once and each
        connection.

        Parameters
        ----------
        now : float
            Wall time, s (``time.monotonic``).

        Returns
        -------
        None
        """
        if self.kind == "serial":
            if self.port is None and now >= self.next_connect:
                self._open_serial(now)
            return
        if self.kind != "tcp" or self.sock is not None or now < self.next_connect:
            return
        self.next_connect = now + RECONNECT
        if not self.connect():
            if not self.waiting_reported:
                self.waiting_reported = True
                if self.report is not None:
                    self.report(f"waiting for {self.url} ({self.connect_error})")
            return
        self.waiting_reported = False
        if self.report is not None:
            self.report(f"connected to {self.url}")

    def fileno(self):
        """What to select on now.

        Returns
        -------
        int or None
            The serial port's, the connection's or (no client yet) the listening socket's file
            descriptor; None for a TCP client that is not connected or a serial device that is
            not there.
        """
        if self.sock is not None:
            return self.sock.fileno()
        if self.kind == "serial":
            return self.fd if self.port is not None else None
        if self.listener is not None:
            return self.listener.fileno()
        return None

    def _accept(self) -> bool:
        try:
            conn, addr = self.listener.accept()
        except OSError:
            return False
        self._attach(conn, addr)
        if self.report is not None:
            self.report(f"{self.url}: client {addr[0]}:{addr[1]}")
        return True

    def read(self, limit: int = 64) -> list:
        """Every chunk of bytes available now, without waiting (a TCP server first accepts a
        waiting client).

        Parameters
        ----------
        limit : int
            At most this many reads of up to 64 KiB.

        Returns
        -------
        list of (bytes, tuple or None)
            Each chunk and the peer's address (None for serial).  A closed connection ends the
            list and sets :attr:`lost`.
        """
        sock = self.sock
        if sock is None:
            if self.kind == "serial":
                return self._read_serial()
            if self.listener is None or not self._accept():
                return []
            sock = self.sock
        out = []
        peer = self.peer
        recv = sock.recv
        for _ in range(limit):
            try:
                data = recv(65536, _DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._drop(f"connection lost ({exc.strerror or exc})")
                break
            if not data:
                self._drop("connection closed by the peer")
                break
            out.append((data, peer))
        return out

    def _read_serial(self) -> list:
        if self.port is None:
            return []
        try:
            data = os.read(self.fd, 65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:  # EIO: the far end hung up (a pty's master closed, USB gone)
            self._lose_serial(exc.strerror or str(exc))
            return []
        if not data:
            self._lose_serial("hung up")
            return []
        return [(data, None)]

    def _send_serial(self, buf) -> bool:
        if self.port is None:
            return False
        fd, view, deadline = self.fd, memoryview(buf), None
        while view:
            try:
                view = view[os.write(fd, view):]
                continue
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:
                self.send_errors += 1
                self._lose_serial(exc.strerror or str(exc))
                return False
            now = time.monotonic()
            deadline = deadline or now + SERIAL_WRITE_WAIT
            if now >= deadline:  # the line is slower than what we send: drop, never block
                self.dropped_bytes += len(view)
                self.send_errors += 1
                return False
            select.select([], [fd], [], deadline - now)
        return True

    def _drop(self, why: str) -> None:
        try:
            self.sock.close()
        except OSError:
            pass
        self.sock = None
        self.lost = True
        if self.report is not None:
            self.report(f"{self.url}: {why}")

    def send(self, buf) -> bool:
        """Write all of ``buf``, waiting up to :data:`SEND_TIMEOUT` s for room; a connection
        that fails (or a peer that does not read) is dropped.

        Parameters
        ----------
        buf : bytes
            Packets.

        Returns
        -------
        bool
            False when not connected or the write failed (counted in :attr:`send_errors`).
        """
        sock = self.sock
        if sock is None:
            return self._send_serial(buf) if self.kind == "serial" else False
        try:
            try:
                n = sock.send(buf)
            except (BlockingIOError, InterruptedError):
                n = 0
            if n != len(buf):
                _send_rest(sock, buf, n)
        except OSError as exc:  # TimeoutError too: a peer that does not read
            self.send_errors += 1
            self._drop(f"send failed ({exc.strerror or exc})")
            return False
        return True

    def reply(self, buf, addr) -> bool:
        """Send an answer (a stream has one peer).

        Returns
        -------
        bool
            As :meth:`send`.
        """
        return self.send(buf)


def _min_one(fd: int) -> None:
    """VMIN 1 on a tty: with O_NONBLOCK a read with nothing waiting fails with EAGAIN, so that
    an empty read means a hang-up (pyserial's VMIN 0 makes an idle read return empty too)."""
    import termios

    try:
        attrs = termios.tcgetattr(fd)
        attrs[6][termios.VMIN], attrs[6][termios.VTIME] = 1, 0
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except termios.error:  # not a tty (a test's pipe): reads behave so already
        pass


def _send_rest(sock, buf, sent: int, timeout: float = SEND_TIMEOUT) -> None:
    """Write ``buf[sent:]`` to a non-blocking stream socket, waiting up to ``timeout`` s for
    room (TimeoutError after that)."""
    view = memoryview(buf)[sent:]
    deadline = None
    while view:
        try:
            view = view[sock.send(view):]
        except (BlockingIOError, InterruptedError):
            now = time.monotonic()
            if deadline is None:
                deadline = now + timeout
            elif now > deadline:
                raise TimeoutError("peer does not read") from None
            select.select([], [sock], [], 0.1)
