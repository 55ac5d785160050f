"""What a serial link can carry: the bytes of one command message, and the control rate a baud
rate allows.

A UART sends 10 bits a byte (start bit, 8 data bits, stop bit), so ``baud`` bits/s carry
``baud / 10`` bytes/s.  The command stream may use :data:`COMMAND_SHARE` of that; the rest is room
for heartbeats, command and parameter traffic, and for the rate's own jitter.  A command message
is measured by packing the largest one the companion sends (every control at full scale, so
MAVLink 2's trailing-zero truncation takes nothing off), with the 13-byte signature block when the
link signs.  The control period stays a whole number of IMU periods, as ``--control-rate``
requires.
"""

from __future__ import annotations

import math

from eigenquad_core import link, signing

COMMAND_SHARE = 0.8  # of the link's bytes/s the command stream may take
BITS_PER_BYTE = 10  # a UART frame: start bit, 8 data bits, stop bit

_KEY = bytes(32)  # any key: only the signature block's length matters here


def command_bytes(message: str, n_motors: int, signed: bool) -> int:
    """Bytes on the wire of one command message.

    Parameters
    ----------
    message : {"hil_actuator_controls", "set_actuator_control_target", "set_attitude_target"}
        The command message.
    n_motors : int
        Motors the motor messages carry.
    signed : bool
        Whether the link signs (13 more bytes).

    Returns
    -------
    int
        Header, payload (at its longest), CRC and signature, bytes.
    """
    mav = link.make_mav(1, 191)
    if signed:
        signing.enable(mav, _KEY)
    full = [1.0] * n_motors
    if message == "hil_actuator_controls":
        msg = link.hil_actuator_controls(1.0, full, armed=True, lockstep=True)
    elif message == "set_actuator_control_target":
        msg = link.set_actuator_control_target(1.0, full, 1, 1)
    elif message == "set_attitude_target":
        msg = link.mavlink.MAVLink_set_attitude_target_message(
            1000, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 1.0, 1.0, 1.0, 1.0)
    else:
        raise ValueError(f"unknown command message {message!r}")
    return len(link.pack(mav, msg))


def command_rate(baud: int, rate: float, imu_rate: float, nbytes: int) -> float:
    """The highest control rate up to ``rate`` whose command stream fits the link.

    Parameters
    ----------
    baud : int
        Serial line rate, bits/s.
    rate : float
        The control rate asked for, Hz (a whole number of IMU periods).
    imu_rate : float
        IMU rate, Hz.
    nbytes : int
        Bytes of one command message (:func:`command_bytes`).

    Returns
    -------
    float
        ``rate`` when ``nbytes * rate * BITS_PER_BYTE <= COMMAND_SHARE * baud``, else
        ``imu_rate / k`` for the smallest whole ``k`` that fits (at least one command a second
        is not promised: the caller says when the link is too slow to fly).
    """
    budget = COMMAND_SHARE * baud / BITS_PER_BYTE  # bytes/s
    if nbytes * rate <= budget:
        return rate
    k = max(round(imu_rate / rate), math.ceil(nbytes * imu_rate / budget - 1e-9))
    return imu_rate / k
