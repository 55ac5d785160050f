"""Sensor samples in SI: what the plant's sensors produce and the companion's estimator consumes.

One vocabulary for both sides of the link: the plant builds these from its models, the companion
from decoded HIL_SENSOR and HIL_GPS messages (:mod:`eigenquad_core.link`), and the estimator reads
them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class ImuSample:
    """One IMU reading, body FRD."""

    time: float  # s, simulated time of the flight
    gyro: tuple[float, float, float]  # rad/s
    accel: tuple[float, float, float]  # m/s², specific force (level at rest: z ≈ -g)
    mag: tuple[float, float, float] | None  # gauss; None: not updated in this sample
    pressure_alt: float  # m, up


@dataclass(slots=True)
class PositionSample:
    """One position/velocity fix, NED."""

    time: float  # s, simulated time of the flight
    position: tuple[float, float, float]  # m
    velocity: tuple[float, float, float]  # m/s
