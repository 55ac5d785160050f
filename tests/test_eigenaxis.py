"""Desired attitude and thrust (21)-(26) and the eigenaxis error (27), (32)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.eigenaxis import (
    EigenaxisError,
    desired_attitude,
    desired_thrust,
    heading_frame,
    shortest_error,
)
from eigenquad_core import quaternion as quat

G = 9.80665


def random_quaternions(n, seed=0):
    rng = np.random.default_rng(seed)
    for v in rng.standard_normal((n, 4)):
        yield tuple(v / np.linalg.norm(v))


def test_error_axis_and_length_are_those_of_the_shortest_rotation():
    for q, qd in zip(random_quaternions(500, 1), random_quaternions(500, 2)):
        e = np.array(shortest_error(q, qd))
        qe = quat.mul(quat.conj(q), qd)
        assert np.linalg.norm(e) == pytest.approx(quat.angle_between(q, qd), abs=1e-9)
        assert np.linalg.norm(e) <= math.pi + 1e-12
        # The error is the axis of Q^-1 ⊗ Q_d (either sign of the quaternion: same axis line)...
        axis = np.array(qe[1:]) / np.linalg.norm(qe[1:])
        assert abs(abs(axis @ e) - np.linalg.norm(e)) < 1e-9
        # ... and rotating by it in body axes reaches the target: q ⊗ exp(e) = ±q_d.
        reached = quat.mul(q, quat.from_rotation_vector(tuple(e)))
        assert quat.angle_between(reached, qd) < 1e-9


@pytest.mark.parametrize("angle_deg", (170.0, 179.0, 179.9, 180.1, 181.0, 189.0))
def test_near_180_degrees_the_shorter_way_within_the_band(angle_deg):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    q = quat.from_euler(0.2, -0.1, 0.4)
    qd = quat.mul(q, quat.from_rotation_vector(tuple(axis * math.radians(angle_deg))))
    e = np.array(shortest_error(q, qd))
    assert np.linalg.norm(e) == pytest.approx(math.radians(min(angle_deg, 360 - angle_deg)),
                                              abs=1e-9)


def test_hysteresis_keeps_the_direction_until_past_the_band():
    err = EigenaxisError(hysteresis=math.radians(10.0))
    q = quat.IDENTITY
    # Target swept through 180° about z: the error keeps pointing the first way up to 190°.
    signs = []
    for deg in (170.0, 178.0, 182.0, 188.0, 192.0):
        e = err(q, quat.from_rotation_vector((0.0, 0.0, math.radians(deg))))
        signs.append(math.copysign(1.0, e[2]))
        assert abs(abs(e[2]) - math.radians(deg if signs[-1] > 0 else 360 - deg)) < 1e-9
    assert signs == [1.0, 1.0, 1.0, 1.0, -1.0]


@pytest.mark.parametrize("composition", ("tilt_yaw", "yaw_tilt"))
def test_desired_attitude_points_thrust_along_the_commanded_acceleration(composition):
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = rng.uniform(-6, 6, 3)
        yaw = rng.uniform(-math.pi, math.pi)
        command = heading_frame(tuple(a), yaw) if composition == "yaw_tilt" else tuple(a)
        qd = desired_attitude(command, yaw, G, composition)
        thrust_dir = np.array(quat.rotate(qd, (0.0, 0.0, -1.0)))  # body -z in NED
        want = a - np.array([0.0, 0.0, G])
        assert thrust_dir @ want / np.linalg.norm(want) == pytest.approx(1.0, abs=1e-12)


def test_both_compositions_of_24_are_one_attitude_in_their_own_frames():
    """Q_y ⊗ Q_t(R_yᵀ a) = Q_t(a) ⊗ Q_y: the choice is the frame of the command."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        a, yaw = tuple(rng.uniform(-6, 6, 3)), rng.uniform(-math.pi, math.pi)
        ned = desired_attitude(a, yaw, G, "tilt_yaw")
        heading = desired_attitude(heading_frame(a, yaw), yaw, G, "yaw_tilt")
        assert quat.angle_between(ned, heading) < 1e-12
    # Given the same numbers, they differ: heading-relative versus absolute commands.
    a = (4.0, 1.0, 0.0)
    assert quat.angle_between(desired_attitude(a, 1.0, G, "tilt_yaw"),
                              desired_attitude(a, 1.0, G, "yaw_tilt")) > 0.1


def test_thrust_laws_in_newtons():
    m = 1.5
    level = quat.IDENTITY
    assert desired_thrust((0.0, 0.0, 0.0), G, m, level, "norm") == pytest.approx(m * G)
    assert desired_thrust((3.0, 4.0, 0.0), G, m, quat.from_two_vectors(
        (0.0, 0.0, 1.0), (-3.0, -4.0, G)), "norm") == pytest.approx(m * math.hypot(5.0, G))
    tilted = quat.from_euler(math.radians(30.0), 0.0, 0.0)
    # (26): the vertical part m (g - a_z) kept by dividing by cos β.
    t = desired_thrust((0.0, 0.0, -1.0), G, m, tilted, "vertical")
    assert t * math.cos(math.radians(30.0)) == pytest.approx(m * (G + 1.0))
    # Upside down, a rotor cannot pull: no thrust toward the ground.
    assert desired_thrust((0.0, 0.0, 0.0), G, m, quat.from_euler(math.pi, 0, 0), "norm") == 0.0
