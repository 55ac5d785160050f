"""The compiled closed loop (eigenquad.closed_loop) flies the flights `eigenquad sim` flies.

One seed, one flight: a vehicle flown in a batch is bit for bit the same flight as the single
in-process loop (plant, sensors, estimator, controller and mixer), whatever batch it is in, with
either controller and with delayed fixes.  Compared with ``==`` on the whole true state.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from eigenquad.campaign import judge_flight, load_campaign, sample_flight
from eigenquad.closed_loop import batchable, fly_batch
from eigenquad.metrics import tilt_angles
from eigenquad.sim import fly
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

KEYS = ("position", "velocity", "attitude", "rates")


def _single(scenario, airframe, controller, seed):
    return fly(scenario, airframe, controller=controller, seed=seed, control_every=4)


def _same(a, b) -> None:
    for key in KEYS:
        assert np.array_equal(a.data[key], b.data[key]), key
    assert np.array_equal(a.data["time"], b.data["time"])
    assert a.crashed == b.crashed and a.steps == b.steps


def test_campaign_upsets_fly_the_same_in_a_batch_as_alone():
    spec = load_campaign("smoke", flights=4)  # sampled airframes, noise and fix delays
    samples = [sample_flight(spec, i) for i in range(4)]
    flights = [(s.scenario, s.airframe, c, s.seed) for s in samples
               for c in ("eigenaxis", "euler")]
    batch = fly_batch(flights, control_every=4)
    for (scenario, airframe, controller, seed), flown in zip(flights, batch):
        _same(_single(scenario, airframe, controller, seed), flown)
    # Physics, not just equality: every eigenaxis upset is upright by the end.
    for flown in batch[::2]:
        assert math.degrees(tilt_angles(flown.data["attitude"][-1:])[0]) < 10.0


def test_a_flight_does_not_depend_on_its_batch():
    spec = load_campaign("tumble", flights=3)
    samples = [sample_flight(spec, i) for i in range(3)]
    short = [(replace(s.scenario, duration=2.0), s.airframe, "eigenaxis", s.seed)
             for s in samples]
    together = fly_batch(short)
    alone = fly_batch(short[1:2])
    _same(together[1], alone[0])


@pytest.mark.parametrize("name,airframe", [("flip", "default"), ("step", "quad-x"),
                                           ("turn-step", "heavy-x"), ("attitude", "default")])
def test_shipped_scenarios_fly_the_same(name, airframe):
    scenario, frame = load_scenario(name), load_airframe(airframe)
    assert batchable(scenario) is None
    flown = fly_batch([(scenario, frame, "eigenaxis", 7)])[0]
    _same(_single(scenario, frame, "eigenaxis", 7), flown)


def test_the_campaign_row_is_the_single_flights_row():
    spec = load_campaign("smoke", flights=2)
    s = sample_flight(spec, 1)
    row_batch = judge_flight(fly_batch([(s.scenario, s.airframe, "eigenaxis", s.seed)])[0],
                             spec.settings.criteria)
    row_single = judge_flight(_single(s.scenario, s.airframe, "eigenaxis", s.seed),
                              spec.settings.criteria)
    assert row_batch.keys() == row_single.keys()
    for key, value in row_single.items():
        assert row_batch[key] == value or (value != value and row_batch[key] != row_batch[key])


def test_what_cannot_be_batched_says_why():
    assert batchable(load_scenario("mission")) == "it starts on the ground"
    assert batchable(load_scenario("motor-loss")) == "it has events"
    with pytest.raises(ValueError, match="cannot fly in a batch: it has events"):
        fly_batch([(load_scenario("motor-loss"), load_airframe("default"), "eigenaxis", 0)])
