"""MAVLink 2 message signing on a link: the key file, and pymavlink's signing with one fix.

A key file (``--signing-key FILE``) holds the 32-byte secret key as 64 hexadecimal digits, or a
passphrase, which becomes the key as MAVProxy's ``signing setup PASSPHRASE`` makes it: the SHA-256
digest of the passphrase's ASCII bytes.  One line; surrounding white space is not part of it.

The signing itself is pymavlink's (``mav.signing``: ``secret_key``, ``sign_outgoing``,
``allow_unsigned_callback``, ``timestamp`` in 10 µs units since 2015-01-01 as MAVProxy starts it),
with every unsigned message refused.  One method is replaced: pymavlink 2.4.50's
``MAVLink.check_signature`` stores a stream's timestamp *before* it compares the signature, so a
single forged packet (any signature) stamped in the future makes every later genuine packet of
that stream "old" and refused: a denial of service by one packet.  :func:`check_signature` compares
the signature first and accepts the timestamp only from a packet that carries the key's signature.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
import types

from eigenquad_core.config import UsageError

EPOCH_2015 = 1420070400  # s, Unix time of 2015-01-01 00:00 UTC: MAVLink's signing epoch
NEW_STREAM_WINDOW = 6_000_000  # 10 µs units (60 s): a new stream may lag our clock this much
_SIGNATURE = "Invalid signature"  # pymavlink's reason for a refused packet (BAD_DATA.reason)
_TIMESTAMP = struct.Struct("<IH")


def load_key(path: str, option: str = "--signing-key") -> bytes:
    """Read a signing key file.

    Parameters
    ----------
    path : str
        The file: 64 hexadecimal digits (the key itself), or a passphrase (hashed with SHA-256).
    option : str
        The command-line option that named it, for the error message.

    Returns
    -------
    bytes
        The 32-byte secret key.

    Raises
    ------
    UsageError
        One line naming the file and what is wrong (missing, unreadable, empty, not ASCII,
        more than one line).
    """
    try:
        with open(path, "rb") as f:
            raw = f.read(4097)
    except OSError as exc:
        raise UsageError(f"{option} {path}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise UsageError(f"{option} {path}: not ASCII (64 hex digits or a passphrase)") from None
    if not text:
        raise UsageError(f"{option} {path}: empty (64 hex digits or a passphrase)")
    if len(raw) > 4096 or "\n" in text or "\r" in text:
        raise UsageError(f"{option} {path}: more than one line (64 hex digits or a passphrase)")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass  # 64 characters that are not hex: a passphrase
    return hashlib.sha256(text.encode("ascii")).digest()


def signing_timestamp(now: float | None = None) -> int:
    """The signing clock: 10 µs units since 2015-01-01 UTC.

    Parameters
    ----------
    now : float or None
        Unix time, s; None: the wall clock.

    Returns
    -------
    int
        The timestamp (MAVProxy's ``get_signing_timestamp``).
    """
    now = time.time() if now is None else now
    return int((max(now, EPOCH_2015) - EPOCH_2015) * 1e5)


def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
    """Verify a signed packet, then accept its timestamp (pymavlink's, in the right order).

    Parameters
    ----------
    self : pymavlink MAVLink
        The parser (this replaces its method).
    msgbuf : bytearray
        The whole packet, signature block last (link id, 6-byte timestamp, 6-byte signature).
    srcSystem, srcComponent : int
        The sender, from the header.

    Returns
    -------
    bool
        True for the key's signature with a timestamp newer than the stream's last (a new stream:
        at most :data:`NEW_STREAM_WINDOW` behind our clock).  A refused packet changes nothing.
    """
    signing = self.signing
    digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    tlow, thigh = _TIMESTAMP.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], srcSystem, srcComponent)
    last = signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:  # a replay, or out of order
            return False
    elif timestamp + NEW_STREAM_WINDOW < signing.timestamp:
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def _refuse_unsigned(mav, msg_id: int) -> bool:
    return False


def enable(mav, key: bytes, *, link_id: int = 0) -> None:
    """Sign what ``mav`` packs and refuse what it parses unless signed with ``key``.

    Parameters
    ----------
    mav : pymavlink MAVLink
        A packer/parser (:func:`eigenquad.link.make_mav`).
    key : bytes
        The 32-byte secret key.
    link_id : int
        The signing link id of what it sends (0..255).

    Returns
    -------
    None
    """
    if len(key) != 32:
        raise ValueError("a MAVLink signing key is 32 bytes")
    s = mav.signing
    s.secret_key = bytes(key)
    s.link_id = link_id
    s.timestamp = signing_timestamp()
    s.sign_outgoing = True
    s.allow_unsigned_callback = _refuse_unsigned
    mav.check_signature = types.MethodType(check_signature, mav)


def is_rejection(reason) -> bool:
    """Whether a parser's failure is a signature refusal (not a damaged packet).

    Parameters
    ----------
    reason : str or Exception
        A BAD_DATA message's ``reason``, or the MAVError ``decode`` raised.

    Returns
    -------
    bool
        True for an unsigned or wrongly signed packet that signing refused.
    """
    return str(getattr(reason, "message", reason)) == _SIGNATURE


def rejected(mav) -> tuple[int, int]:
    """What signing refused on a parser so far.

    Parameters
    ----------
    mav : pymavlink MAVLink
        A parser signing was enabled on (else zeros).

    Returns
    -------
    unsigned : int
        Packets without a signature.
    bad : int
        Packets with a signature that is not the key's (or a replayed, old timestamp).
    """
    s = mav.signing
    if s.secret_key is None:
        return 0, 0
    return s.reject_count - s.badsig_count, s.badsig_count
