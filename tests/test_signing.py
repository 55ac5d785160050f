"""MAVLink 2 signing (eigenquad.signing): key files as MAVProxy makes them, pymavlink's signing
refusing unsigned, wrongly signed and replayed packets, the forged-future-timestamp attack that
pymavlink 2.4.50's check_signature falls to, and what a command stream costs on a serial line."""

from __future__ import annotations

import hashlib
import struct
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from companion.link_budget import (  # noqa: E402
    BITS_PER_BYTE,
    COMMAND_SHARE,
    command_bytes,
    command_rate,
)
from eigenquad_core import link, signing  # noqa: E402
from eigenquad_core.config import UsageError  # noqa: E402

KEY = hashlib.sha256(b"correct horse battery staple").digest()
DAY = 8_640_000_000  # 10 µs units


def test_key_files_hex_or_passphrase_as_mavproxy(tmp_path):
    hexfile = tmp_path / "hex"
    hexfile.write_text(KEY.hex().upper() + "\n")
    assert signing.load_key(str(hexfile)) == KEY
    phrase = tmp_path / "phrase"
    phrase.write_text("  correct horse battery staple \n")
    # MAVProxy's passphrase_to_key: sha256 of the ASCII passphrase (here without the blanks).
    assert signing.load_key(str(phrase)) == KEY
    for name, content in [("empty", b"\n\n"), ("two", b"a\nb\n"), ("latin", "clé".encode())]:
        bad = tmp_path / name
        bad.write_bytes(content)
        with pytest.raises(UsageError) as err:
            signing.load_key(str(bad))
        assert str(err.value).startswith(f"--signing-key {bad}: ") and "\n" not in str(err.value)
    with pytest.raises(UsageError, match="No such file"):
        signing.load_key(str(tmp_path / "missing"))


def pair(key_tx=KEY, key_rx=KEY):
    tx = link.make_mav(1, 191)
    rx = link.make_mav(1, 1)
    if key_tx is not None:
        signing.enable(tx, key_tx)
    signing.enable(rx, key_rx)
    return tx, rx


def heartbeat(mav) -> bytes:
    return link.pack(mav, link.heartbeat(18, 8, 0, 4))


def parse(rx, buf) -> list[str]:
    return [m.get_type() for m in rx.parse_buffer(buf) or []]


def test_signed_accepted_unsigned_wrong_key_and_replays_refused_and_counted():
    tx, rx = pair()
    genuine = heartbeat(tx)
    assert genuine[2] & 1 and len(genuine) == 12 + 9 + 13  # signed: the 13-byte block
    assert parse(rx, genuine) == ["HEARTBEAT"]
    assert parse(rx, genuine) == ["BAD_DATA"]  # the same packet again: a replay
    plain = link.make_mav(1, 191)
    assert parse(rx, heartbeat(plain)) == ["BAD_DATA"]
    other, _ = pair(key_tx=bytes(32))
    assert parse(rx, heartbeat(other)) == ["BAD_DATA"]
    assert signing.rejected(rx) == (1, 2)  # 1 unsigned; the replay and the wrong key
    assert parse(rx, heartbeat(tx)) == ["HEARTBEAT"]  # the next genuine one passes


def forged_future(tx) -> bytes:
    """The sender's next packet stamped a day ahead: its signature cannot be right."""
    buf = bytearray(heartbeat(tx))
    stamp = struct.unpack("<Q", bytes(buf[-12:-6]) + b"\0\0")[0] + DAY
    buf[-12:-6] = struct.pack("<Q", stamp)[:6]
    return bytes(buf)


def test_a_forged_future_timestamp_does_not_lock_genuine_packets_out():
    tx, rx = pair()
    assert parse(rx, heartbeat(tx)) == ["HEARTBEAT"]  # the stream is known
    assert parse(rx, forged_future(tx)) == ["BAD_DATA"]
    stream = (0, 1, 191)
    # Refused without touching the stream's timestamp (nor our clock) ...
    assert rx.signing.stream_timestamps[stream] < tx.signing.timestamp
    assert rx.signing.timestamp < tx.signing.timestamp + DAY // 2
    # ... so every later genuine packet passes.
    assert [t for _ in range(20) for t in parse(rx, heartbeat(tx))] == ["HEARTBEAT"] * 20
    # A forged packet opening a new stream (first packet ever) does not either.
    tx2, rx2 = pair()
    assert parse(rx2, forged_future(tx2)) == ["BAD_DATA"]
    assert parse(rx2, heartbeat(tx2)) == ["HEARTBEAT"]


def test_the_attack_is_real_on_pymavlinks_own_check_signature():
    """What the replacement fixes: with pymavlink's check_signature the same forged packet makes
    every genuine packet after it "old".  (If a pymavlink release fixes it, this fails: then
    eigenquad.signing's replacement may go.)"""
    tx, rx = pair()
    del rx.check_signature  # back to the class's own method
    assert parse(rx, heartbeat(tx)) == ["HEARTBEAT"]
    assert parse(rx, forged_future(tx)) == ["BAD_DATA"]
    assert [t for _ in range(5) for t in parse(rx, heartbeat(tx))] == ["BAD_DATA"] * 5


@pytest.mark.parametrize("message, unsigned", [
    ("set_attitude_target", 12 + 39), ("hil_actuator_controls", 12 + 81),
    ("set_actuator_control_target", 12 + 43),
])
def test_command_message_sizes(message, unsigned):
    assert command_bytes(message, 4, signed=False) == unsigned
    assert command_bytes(message, 4, signed=True) == unsigned + 13
    if message == "set_attitude_target":  # the rates path at 250 Hz: about 130 kbit/s
        assert unsigned * 250 * BITS_PER_BYTE == 127_500


@pytest.mark.parametrize("baud", [921600, 460800, 230400, 115200, 57600, 38400, 19200])
@pytest.mark.parametrize("message", ["set_attitude_target", "hil_actuator_controls"])
def test_command_rate_is_the_fastest_that_fits_the_line(baud, message):
    nbytes = command_bytes(message, 4, signed=True)
    rate = command_rate(baud, 250.0, 1000.0, nbytes)
    budget = COMMAND_SHARE * baud / BITS_PER_BYTE
    k = round(1000.0 / rate)
    assert abs(1000.0 / k - rate) < 1e-9 and rate <= 250.0  # a whole number of IMU periods
    assert nbytes * rate <= budget + 1e-9
    if rate < 250.0:  # and one IMU period shorter would not fit
        assert nbytes * 1000.0 / (k - 1) > budget
    if baud == 921600:  # the default line carries either path at 250 Hz
        assert rate == 250.0
