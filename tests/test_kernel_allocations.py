"""The compiled controller parts allocate nothing per call: a compiled loop calling each of them
(position loop, heading, recovery law, desired thrust and attitude, mixer) 2 times and 2000 times
makes the same number of allocations (numba's runtime statistics), those of the call from Python.
And ``eigenquad bench parts`` prints each part's Python and compiled cost with their ratio.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
from harness import run_cli
from numba.core.runtime import rtsys

from companion import eigenaxis_kernel as ek
from companion import position_kernel as pk
from companion import recovery_kernel as rk
from companion.controller import ControllerConfig, FlightController
from eigenquad.bench_parts import PARTS
from mixer import kernel as mk
from mixer.airframe import load_airframe


@numba.njit(cache=True)
def _ticks(count, s_pos, p_pos, s_rec, p_rec, p_mix, thrusts, commands):
    total = 0.0
    for k in range(count):
        x = 0.01 * (k % 50)
        a = pk.update(s_pos, p_pos, x, -x, 0.5 * x, 0.1, 0.0, 3.0 * x, 0.0, 0.0, 0.0, 0.0, 0.0,
                      0.0)
        total += rk.heading_update(s_rec, p_rec, 3.0 * x)
        c, sn = np.cos(20.0 * x), np.sin(20.0 * x)
        if rk.recovery_engaged(s_rec, p_rec, c, sn, 0.0, 0.0, -a[0], -a[1], 9.8 - a[2], 5.0 * x,
                               0.0, 1.0):
            v = rk.recovery_update(s_rec, p_rec, c, sn, 0.0, 0.0, -a[0], -a[1], 9.8 - a[2],
                                   5.0 * x, 0.0, 1.0, 0.0, 0.0, 0.0, 0.01)
            total += v[0]
        total += ek.thrust_for(ek.NORM, a[0], a[1], a[2], 9.8, 1.5, c, sn, 0.0, 0.0)
        total += ek.attitude_for(ek.YAW_TILT, a[0], a[1], a[2], x, 9.8)[0]
        mk.thrusts(p_mix, 40.0 * x, x, -x, 0.1 * x, thrusts)  # beyond the limits at times
        total += mk.forward(p_mix, thrusts)[0]
        mk.commands_for(p_mix, thrusts, commands)
    return total


def count_allocations(counts=(2, 2000)) -> list[int]:
    """Allocations of _ticks for each count of ticks (needs NUMBA_NRT_STATS=1 at start-up)."""
    fc = FlightController(load_airframe("heavy-x"), 0.004, ControllerConfig())
    n = fc.mixer.allocation.n
    args = (pk.state(fc.position), pk.params(fc.position), rk.state(fc), rk.params(fc),
            mk.params(fc.mixer), np.zeros(n), np.zeros(n))
    _ticks(2, *args)  # compiled (or loaded) before counting
    out = []
    for count in counts:
        before = rtsys.get_allocation_stats().alloc
        _ticks(count, *args)
        out.append(rtsys.get_allocation_stats().alloc - before)
    return out


def test_the_compiled_parts_allocate_nothing_per_call():
    env = {**os.environ, "NUMBA_NRT_STATS": "1"}  # counted only when set before numba starts
    here = Path(__file__).resolve().parent
    code = (f"import sys; sys.path.insert(0, {str(here)!r}); "
            "import test_kernel_allocations as t; print(*t.count_allocations())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=600, check=True).stdout.split()
    short, long = (int(v) for v in out)
    assert short == long, f"{short} allocations for 2 ticks, {long} for 2000"


def test_bench_parts_prints_each_part_with_its_ratio():
    run = run_cli("bench", "parts", "--vehicles", "2", "--repeat", "1")
    assert run.returncode == 0, run.stderr
    rows = re.findall(r"^(.+?)\s+([0-9.]+)\s+([0-9.]+)\s+([0-9]+)x$", run.stdout, re.M)
    assert [r[0].strip() for r in rows] == [*PARTS, "sum"], run.stdout
    for _, python_us, compiled_ns, ratio in rows:  # the ratio is the two times' quotient
        assert int(ratio) == pytest.approx(float(python_us) * 1e3 / float(compiled_ns), rel=0.05,
                                           abs=1)
    bad = run_cli("bench", "parts", "--vehicles", "0")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "--vehicles" in bad.stderr and "Traceback" not in bad.stderr
