"""The plant: ground contact, crashes, command hygiene and the sensor models' statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixer.airframe import load_airframe
from sitl_plant.plant import Plant

AIRFRAME = load_airframe("default")
G = AIRFRAME.gravity


def plant(noise=False, seed=0):
    return Plant(AIRFRAME, noise=noise, seed=seed)


def test_rests_on_the_ground_and_takes_off_when_thrust_exceeds_weight():
    p = plant()
    p.reset((0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), "stopped")
    p.set_commands([0.5] * 4)  # below hover command (0.667): stays down
    for _ in range(1000):
        p.step()
    assert p.on_ground and p.position[2] == 0.0 and p.velocity == (0.0, 0.0, 0.0)
    imu = p.sample_imu()
    assert imu.accel[2] == pytest.approx(-G)  # at rest the accelerometer reads -g along z
    p.set_commands([0.8] * 4)
    for _ in range(1000):
        p.step()
    assert not p.on_ground and p.position[2] < -0.5 and not p.touchdowns


def test_falling_from_5_m_is_a_crash_at_the_free_fall_speed():
    p = plant()
    p.reset((0, 0, -5.0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), "stopped")
    for _ in range(2000):
        p.step()
    assert p.crashed
    (touch,) = p.touchdowns
    assert touch.speed == pytest.approx(math.sqrt(2 * G * 5.0), rel=0.01)
    assert touch.time == pytest.approx(math.sqrt(2 * 5.0 / G), abs=0.002)


def test_a_gentle_touchdown_is_a_landing_not_a_crash():
    p = plant()
    p.reset((0, 0, -0.05), (0, 0, 1.0), (1, 0, 0, 0), (0, 0, 0), "hover")
    for _ in range(300):
        p.step()
    assert p.touchdowns and not p.crashed
    assert p.touchdowns[0].speed < 2.0


def test_commands_are_clipped_and_non_finite_ones_counted_as_zero():
    p = plant()
    p.set_commands([float("nan"), 1.7, -0.3, float("inf")])
    assert p.commands == [0.0, 1.0, 0.0, 0.0]
    assert p.bad_commands == 2


def test_imu_noise_matches_its_densities_and_one_seed_is_one_sequence():
    p = plant(noise=True, seed=3)
    p.reset((0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), "stopped")
    gyro, accel = [], []
    for _ in range(20000):
        s = p.sample_imu()
        gyro.append(s.gyro)
        accel.append(s.accel)
        p.step()
    gyro, accel = np.array(gyro), np.array(accel)
    imu = AIRFRAME.imu
    # White noise per sample: density * sqrt(rate); the bias walk adds far less over 20 s.
    assert gyro.std(axis=0) == pytest.approx([imu.gyro_noise_density * math.sqrt(imu.rate)] * 3,
                                             rel=0.1)
    assert accel.std(axis=0) == pytest.approx(
        [imu.accel_noise_density * math.sqrt(imu.rate)] * 3, rel=0.1)
    # The turn-on bias is a constant offset: the mean differs from the truth by about it.
    assert np.abs(gyro.mean(axis=0)).max() < 4 * imu.gyro_turn_on_bias
    assert accel.mean(axis=0)[2] == pytest.approx(-G, abs=4 * imu.accel_turn_on_bias)
    again = plant(noise=True, seed=3)
    again.reset((0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), "stopped")
    assert again.sample_imu().gyro == tuple(gyro[0])
    other = plant(noise=True, seed=4)
    other.reset((0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), "stopped")
    assert other.sample_imu().gyro != tuple(gyro[0])


def test_sensor_schedules_follow_their_rates():
    p = plant()
    imu = pos = 0
    for _ in range(1000):
        imu += p.imu_due
        pos += p.position_due
        p.step()
    assert imu == 1000 and pos == 50
