"""One compiled plant (physics and sensors) for the single plant and the batch: the same flight.

Six vehicles (three airframes, the duty, speed and thrust motor laws, tumbling in the air, taking
off from the ground, falling onto it) fly 3 s of seeded motor commands changing at 250 Hz,
once each through :class:`Plant` and once together through :class:`PlantBatch`.  Their states
must be equal (``==``, not close) at every step: a batch is the single-flight kernel looped over
vehicles, so a vehicle's flight does not depend on its batch.  With noise on, every IMU sample and
position fix must be equal too: each vehicle draws from its own seeded stream.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from harness import run_cli

from eigenquad_core import quaternion as quat
from mixer.airframe import load_airframe
from sitl_plant.batch import PlantBatch
from sitl_plant.plant import Plant

STEPS = 3000  # 3 s at 1 kHz
EVERY = 4  # physics steps per command change (250 Hz)


def variant(tmp_path, kind: str):
    """The default airframe with another motor law ("speed" or "thrust")."""
    text = open(load_airframe("default").source, encoding="utf-8").read()
    text, count = re.subn(r'^command = "duty"', f'command = "{kind}"', text, flags=re.M)
    assert count == 1
    path = tmp_path / f"default-{kind}.toml"
    path.write_text(text, encoding="utf-8")
    return load_airframe(str(path))


def vehicles(tmp_path):
    """(plant placed at its start, commands of shape (STEPS // EVERY, n)) for six vehicles."""
    rng = np.random.default_rng(7)
    out = []
    tumblers = [load_airframe("default"), load_airframe("quad-x"), load_airframe("heavy-x"),
                variant(tmp_path, "speed")]
    for airframe in tumblers:
        p = Plant(airframe, noise=False)
        q = quat.normalize(tuple(rng.normal(size=4)))
        p.reset((0.0, 0.0, -100.0), tuple(rng.normal(size=3)), q, tuple(rng.uniform(-5, 5, 3)))
        hover = np.array(p.commands)
        out.append((p, hover + rng.uniform(-0.2, 0.2, (STEPS // EVERY, p.n))))
    # On the ground with the motors stopped; the commands rise past hover: it takes off.
    p = Plant(variant(tmp_path, "thrust"), noise=False)
    p.reset((1.0, 2.0, 0.0), (0, 0, 0), quat.from_yaw(0.7), (0, 0, 0), "stopped")
    ramp = np.linspace(0.0, 0.9, STEPS // EVERY)[:, None] * np.ones(p.n)
    out.append((p, ramp))
    # Dropped from 1.5 m with the motors stopped: a touchdown at the free-fall speed.
    p = Plant(load_airframe("default"), noise=False)
    p.reset((0.0, 0.0, -1.5), (0, 0, 0), quat.from_euler(0.1, -0.2, 0.3), (0.5, 0, 0),
            "stopped")
    stopped = np.zeros((STEPS // EVERY, p.n))
    stopped[10, 0], stopped[11, 1] = math.nan, 1.7  # counted and applied as 0, clipped
    out.append((p, stopped))
    return out


def fly_single(plant, commands) -> np.ndarray:
    """States after each step, shape (STEPS, 13 + n)."""
    states = np.empty((STEPS, plant.state.size))
    for k in range(STEPS):
        if k % EVERY == 0:
            plant.set_commands(commands[k // EVERY].tolist())
        plant.step()
        states[k] = plant.state
    return states


def test_single_plant_and_batch_fly_bit_identical_trajectories(tmp_path):
    fleet = vehicles(tmp_path)
    batch = PlantBatch([p for p, _ in fleet])
    commands = np.stack([u for _, u in fleet], axis=1)  # (ticks, N, n)
    batched = np.empty((STEPS, len(fleet), batch.states.shape[1]))
    for k in range(STEPS):
        if k % EVERY == 0:
            batch.set_commands(commands[k // EVERY])
        batch.step()
        batched[k] = batch.states
    worst_rate = []
    for i, (plant, u) in enumerate(fleet):
        single = fly_single(plant, u)
        assert np.array_equal(single, batched[:, i]), f"vehicle {i} ({plant.airframe.name})"
        worst_rate.append(float(np.abs(single[:, 10:13]).max()))
        assert plant.on_ground == batch.on_ground[i]
        assert plant.bad_commands == batch.bad_commands[i]
        assert plant.touchdowns == batch.touchdowns[i]
    # The paths the test is about were flown: tumbles, a take-off, a crash, bad commands.
    take_off, drop = fleet[4][0], fleet[5][0]
    assert not take_off.on_ground and take_off.position[2] < -0.1
    (touch,) = drop.touchdowns
    assert touch.crash and touch.speed == pytest.approx(math.sqrt(2 * 9.80665 * 1.5), rel=0.02)
    assert drop.on_ground and drop.bad_commands == 1
    for i, (plant, _) in enumerate(fleet[:4]):
        assert worst_rate[i] > 1.0 and not plant.touchdowns  # tumbled, in the air


def test_a_vehicle_flies_the_same_alone_and_in_a_batch_stepped_several_steps_a_call(tmp_path):
    """Alone (N = 1) or fourth of six, stepped 4 physics steps a call: the same states."""
    fleet = vehicles(tmp_path)
    alone = PlantBatch([fleet[3][0]])
    together = PlantBatch([p for p, _ in fleet])
    commands = np.stack([u for _, u in fleet], axis=1)
    for tick in range(STEPS // EVERY):
        alone.set_commands(commands[tick, 3:4])
        together.set_commands(commands[tick])
        alone.step(EVERY)
        together.step(EVERY)
        assert np.array_equal(alone.states[0], together.states[3])
    assert alone.time == pytest.approx(STEPS / 1000.0)


def test_a_batch_refuses_vehicles_it_cannot_step_together():
    a = Plant(load_airframe("default"))
    b = Plant(load_airframe("default"), rate=500.0)
    with pytest.raises(ValueError, match="500 Hz"):
        PlantBatch([a, b])
    with pytest.raises(ValueError, match="shape"):
        PlantBatch([a]).set_commands(np.zeros((2, 4)))


def test_drag_of_a_drag_table_flies_in_the_batch_as_alone(tmp_path):
    """A body with a ``[drag]`` table (linear 0.3, 0.4, 0.5 N/(m/s)), level, motors stopped
    (rotor drag 0), thrown north at 4 m/s from rest vertically: v_N = 4 e^(−c_x t/m) and
    v_D = (m g/c_z)(1 − e^(−c_z t/m)), the same bit for bit alone and beside a drag-free body in a
    batch (the batch carries each plant's external load).  A plant with events is refused."""
    text = open(load_airframe("default").source, encoding="utf-8").read()
    path = tmp_path / "dragged.toml"
    path.write_text(text + "\n[drag]\nlinear = [0.3, 0.4, 0.5]\n", encoding="utf-8")
    dragged = load_airframe(str(path))
    plants = []
    for airframe in (dragged, load_airframe("default")):
        p = Plant(airframe, noise=False)
        p.reset((0.0, 0.0, -100.0), (4.0, 0.0, 0.0), quat.IDENTITY, (0, 0, 0), "stopped")
        plants.append(p)
    batch = PlantBatch(plants)
    alone = plants[0]
    for _ in range(STEPS):
        alone.step()
        batch.step()
        assert np.array_equal(alone.state, batch.states[0])
    m, g, t = dragged.mass, dragged.gravity, STEPS / 1000.0
    assert alone.velocity[0] == pytest.approx(4.0 * math.exp(-0.3 * t / m), rel=1e-9)
    assert alone.velocity[2] == pytest.approx(m * g / 0.5 * (1.0 - math.exp(-0.5 * t / m)),
                                              rel=1e-9)
    assert batch.states[1, 3] == 4.0 and batch.states[1, 5] == pytest.approx(g * t)  # no drag
    plants[1].set_events((), 0)
    with pytest.raises(ValueError, match="events"):
        PlantBatch(plants)


def noisy_fleet(tmp_path):
    """Four seeded noisy vehicles (one with a wandering GNSS-like fix, one noise-free), tumbling."""
    text = open(load_airframe("default").source, encoding="utf-8").read()
    text, count = re.subn(r"^position_drift = 0\.0", "position_drift = 0.5", text, flags=re.M)
    assert count == 1
    path = tmp_path / "default-drift.toml"
    path.write_text(text, encoding="utf-8")
    drift = load_airframe(str(path))
    assert drift.position_sensor.position_drift == 0.5
    rng = np.random.default_rng(11)
    out = []
    for airframe, seed, noise in ((load_airframe("default"), 1, True),
                                  (load_airframe("quad-x"), 2, True), (drift, 3, True),
                                  (load_airframe("heavy-x"), 4, False)):
        p = Plant(airframe, seed=seed, noise=noise)
        p.reset((0.0, 0.0, -50.0), (1.0, 0.0, 0.0), quat.normalize(tuple(rng.normal(size=4))),
                tuple(rng.uniform(-5, 5, 3)))
        out.append((p, np.array(p.commands) + rng.uniform(-0.1, 0.1, (STEPS // EVERY, p.n))))
    return out


def test_sensors_of_a_vehicle_read_the_same_alone_and_in_a_batch(tmp_path):
    """IMU every step, a fix every 20: the same numbers through Plant and PlantBatch."""
    steps, fix_every = 2000, 20
    fleet = noisy_fleet(tmp_path)
    single = []
    for plant, u in fleet:
        imu, fixes = [], []
        for k in range(steps):
            if k % EVERY == 0:
                plant.set_commands(u[k // EVERY].tolist())
            m = plant.sample_imu()
            imu.append(m.gyro + m.accel + m.mag + (m.pressure_alt,))
            if k % fix_every == 0:
                f = plant.position_sensor.measure(plant.time, plant.state)
                fixes.append(f.position + f.velocity)
            plant.step()
        single.append((np.array(imu), np.array(fixes)))
    fleet = noisy_fleet(tmp_path)  # the same vehicles and seeds, afresh
    batch = PlantBatch([p for p, _ in fleet])
    commands = np.stack([u for _, u in fleet], axis=1)
    imu = np.empty((steps, len(fleet), 10))
    truth = np.empty((steps, len(fleet), batch.states.shape[1]))
    fixes = np.empty((steps // fix_every, len(fleet), 6))
    for k in range(steps):
        if k % EVERY == 0:
            batch.set_commands(commands[k // EVERY])
        truth[k] = batch.states
        imu[k] = batch.sample_imu()
        if k % fix_every == 0:
            fixes[k // fix_every] = batch.measure_positions()
        batch.step()
    for v, (s_imu, s_fix) in enumerate(single):
        assert np.array_equal(s_imu, imu[:, v]), f"IMU of vehicle {v}"
        assert np.array_equal(s_fix, fixes[:, v]), f"fixes of vehicle {v}"
    # The noise-free vehicle reads the truth; a noisy one scatters about it at its densities.
    assert np.array_equal(imu[:, 3, 0:3], truth[:, 3, 10:13])
    assert np.array_equal(imu[:, 3, 9], -truth[:, 3, 2])
    assert np.array_equal(fixes[:, 3], truth[::fix_every, 3, 0:6])
    params = fleet[0][0].airframe
    gyro_error = imu[:, 0, 0:3] - truth[:, 0, 10:13]
    gyro_error -= gyro_error.mean(axis=0)  # the turn-on bias (its walk is tiny over 2 s)
    assert gyro_error.std(axis=0) == pytest.approx(
        [params.imu.gyro_noise_density * math.sqrt(params.imu.rate)] * 3, rel=0.1)
    fix_error = fixes[:, 0, 0:3] - truth[::fix_every, 0, 0:3]
    assert fix_error.std(axis=0) == pytest.approx([params.position_sensor.position_noise] * 3,
                                                  rel=0.3)
    # Each vehicle its own stream: the two default-like vehicles' gyro noise is uncorrelated.
    other = imu[:, 1, 0:3] - truth[:, 1, 10:13]
    other -= other.mean(axis=0)
    assert abs(np.corrcoef(gyro_error[:, 0], other[:, 0])[0, 1]) < 0.1


def test_a_vehicle_taken_into_a_batch_mid_flight_keeps_its_noise_stream():
    """Flown alone for 0.3 s (its stream refilled on the way), then in a batch of two: the IMU
    reads as if it had flown alone all along."""
    airframe = load_airframe("default")

    def placed(seed):
        p = Plant(airframe, seed=seed)
        p.reset((0.0, 0.0, -20.0), (0, 0, 0), quat.from_euler(0.2, 0.1, 0.0), (1.0, -2.0, 0.5))
        return p

    alone, first, other = placed(5), placed(5), placed(6)
    reference = []
    for _ in range(600):
        m = alone.sample_imu()
        reference.append(m.gyro + m.accel + m.mag + (m.pressure_alt,))
        alone.step()
    for _ in range(300):
        first.sample_imu()
        first.step()
    assert first.imu.noise.buf.size - first.imu.noise.i > PlantBatch.BUFFER  # more than a row
    batch = PlantBatch([first, other])
    later = []
    for _ in range(300):
        later.append(batch.sample_imu()[0].copy())
        batch.step()
    assert np.array_equal(np.array(reference[300:]), np.array(later))


def test_bench_kernel_prints_every_rate_beside_the_closed_loop_baseline():
    run = run_cli("bench", "kernel", "--flights", "1", "--seconds", "0.05", "--sizes", "1,3")
    assert run.returncode == 0, run.stderr
    out = run.stdout
    rates = re.findall(r"(\d+) wall \(\s*([0-9.]+)x\), +(\d+) per CPU-s \(\s*([0-9.]+)x\)", out)
    assert len(rates) == 6  # baseline, single plant, 2 sizes x (physics, physics + sensors)
    base = rates[0]
    assert float(base[1]) == 1.0 and float(base[3]) == 1.0
    for wall, wall_x, cpu, cpu_x in rates[1:]:  # each ratio is its rate over the baseline's
        assert float(wall_x) == pytest.approx(int(wall) / int(base[0]), rel=0.02, abs=0.01)
        assert float(cpu_x) == pytest.approx(int(cpu) / int(base[2]), rel=0.02, abs=0.01)
    for label in ("per-flight closed loop", "single plant, physics only", "batch N = 3, physics "
                  "only", "batch N = 3, physics + sensors", "us CPU a vehicle-step"):
        assert label in out, out
    bad = run_cli("bench", "kernel", "--sizes", "0")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "--sizes" in bad.stderr and "Traceback" not in bad.stderr
