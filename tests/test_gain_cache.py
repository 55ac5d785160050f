"""The gain cache: a cached design is python-control's design bit for bit, flies the identical
flight, keeps python-control out of a warm start, and survives a broken or unwritable cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion import gain_cache
from companion.controller import FlightController
from companion.lqr_axis import AxisWeights, _dlqr, design_attitude
from companion.position import PositionLimits, _lqr, design_position
from eigenquad.sim import fly
from eigenquad_core.scenario import load_scenario
from mixer.airframe import load_airframe

ROOT = Path(__file__).resolve().parent.parent
DT = 0.004


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache directory of its own, nothing held in memory."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    gain_cache.forget_memory()
    yield tmp_path / "eigenquad"
    gain_cache.forget_memory()


def test_cached_gains_are_the_fresh_design_bit_for_bit(cache):
    airframe = load_airframe("quad-x")
    fresh = design_attitude(airframe, DT)  # designed and written
    files = sorted(cache.glob("*.json"))
    assert [f.name.split("-")[0] for f in files] == ["axis", "axis"]  # roll = pitch, yaw
    gain_cache.forget_memory()
    again = design_attitude(airframe, DT)  # read from the files
    for a, b in zip(fresh, again):
        assert a.gains == b.gains and a.poles == b.poles  # == on floats: bit-exact
        direct = _dlqr(a.time_constant, a.direct, DT, AxisWeights())
        assert list(b.gains) == direct["gains"]
    assert design_position(PositionLimits()) == tuple(_lqr(PositionLimits()))


def test_a_cached_design_flies_the_identical_flight(cache):
    scenario, airframe = load_scenario("step"), load_airframe("default")
    cold = fly(scenario, airframe, seed=3)
    assert len(list(cache.glob("*.json"))) == 3  # two axis designs and the position loop
    gain_cache.forget_memory()
    warm = fly(scenario, airframe, seed=3)
    for key in ("time", "position", "attitude", "commands"):
        assert np.array_equal(cold.data[key], warm.data[key]), key


def test_the_key_is_every_input_of_the_design(cache):
    airframe = load_airframe("default")
    design_attitude(airframe, DT)
    n = len(list(cache.glob("*.json")))
    design_attitude(airframe, 0.001)  # another period
    design_attitude(airframe, DT, AxisWeights(angle=0.03))  # another weight
    assert len(list(cache.glob("*.json"))) == n + 4


def test_a_warm_start_imports_neither_python_control_nor_scipy(cache):
    FlightController(load_airframe("default"), DT)  # warms the cache
    code = ("import sys\n"
            "from companion.controller import FlightController\n"
            "from mixer.airframe import load_airframe\n"
            "FlightController(load_airframe('default'), 0.004)\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'control', 'scipy', "
            "'matplotlib', 'sitl_plant'}))\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stderr


def test_a_broken_file_is_designed_again(cache):
    airframe = load_airframe("default")
    fresh = design_attitude(airframe, DT)
    for f in cache.glob("axis-*.json"):
        f.write_text('{"record": ')  # truncated
    gain_cache.forget_memory()
    assert design_attitude(airframe, DT) == fresh
    for f in cache.glob("axis-*.json"):  # and stored right again
        stored = json.loads(f.read_text())
        assert stored["result"]["gains"] in (list(fresh[0].gains), list(fresh[2].gains))
    # A file whose record is not the inputs asked for (edited, or a hash collision) is ignored.
    for f in cache.glob("axis-*.json"):
        stored = json.loads(f.read_text())
        stored["record"]["inputs"]["dt"] = 0.002
        stored["result"]["gains"] = [0.0, 0.0, 0.0, 0.0]
        f.write_text(json.dumps(stored))
    gain_cache.forget_memory()
    assert design_attitude(airframe, DT) == fresh


def test_an_unwritable_cache_still_designs(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    gain_cache.forget_memory()
    try:
        gains = design_attitude(load_airframe("default"), DT)
    finally:
        gain_cache.forget_memory()
    assert all(np.isfinite(g.gains).all() for g in gains)


def test_only_cached_refuses_to_design(cache):
    with gain_cache.only_cached(), pytest.raises(gain_cache.NotCached):
        design_position(PositionLimits(position_scale=0.7))
    design_position(PositionLimits(position_scale=0.7))
    with gain_cache.only_cached():
        design_position(PositionLimits(position_scale=0.7))  # cached now


def test_a_campaign_batch_leaves_no_files_and_flies_as_a_stored_design(cache):
    airframe = load_airframe("quad-x")
    stored = design_attitude(airframe, DT)
    assert len(list(cache.glob("*.json"))) == 2
    for f in cache.glob("*.json"):
        f.unlink()
    gain_cache.forget_memory()
    with gain_cache.not_stored():
        transient = design_attitude(airframe, DT)
    assert not list(cache.glob("*.json"))  # nothing written
    for a, b in zip(stored, transient):
        assert a.gains == b.gains and a.poles == b.poles  # the same JSON round trip: bit-exact
    design_attitude(airframe, DT)
    assert not list(cache.glob("*.json"))  # held in memory, so not designed (nor written) again


def test_memory_holds_only_the_most_recent_designs(cache):
    with gain_cache.not_stored():
        for i in range(gain_cache.MEMORY_SIZE + 40):
            design_position(PositionLimits(position_scale=0.5 + i * 1e-3))
    assert len(gain_cache._memory) == gain_cache.MEMORY_SIZE
    with gain_cache.only_cached():
        design_position(PositionLimits(position_scale=0.5 + (gain_cache.MEMORY_SIZE + 39) * 1e-3))
        with pytest.raises(gain_cache.NotCached):
            design_position(PositionLimits(position_scale=0.5))  # the oldest was dropped
