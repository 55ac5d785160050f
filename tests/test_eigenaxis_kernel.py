"""The desired thrust and attitude compiled from the same source (companion.eigenaxis_kernel) give
the Python functions' floats exactly.

Every desired thrust, attitude and heading-frame conversion of ``tumble``, ``flip`` and ``upset``
flights on three airframes is computed again by the Python functions and the compiled ones
(``==``).  Random arguments follow: both compositions and both thrust laws (through the integer
codes too), every attitude, accelerations from free fall to straight up (the opposite branch of
the tilt), and the thrust gate's whole range.  As physics: Q_d's body +z points along
``g e3 − a``, and its heading is ψ.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import recorded

from companion import eigenaxis
from companion import eigenaxis_kernel as ek
from eigenquad_core import quaternion as quat


@pytest.mark.parametrize("airframe,scenario", recorded.flights())
def test_flown_calls_give_the_same_floats(airframe, scenario):
    counts = dict.fromkeys(("desired_thrust", "desired_attitude"), 0)
    compiled = {"desired_thrust": ek.desired_thrust, "desired_attitude": ek.desired_attitude,
                "heading_frame": ek.heading_frame}
    for name, args, result in recorded.calls(airframe, scenario):
        if name not in compiled:
            continue
        python = getattr(eigenaxis, name)(*args)
        assert recorded.identical(python, result)
        assert recorded.identical(compiled[name](*args), python), (name, args)
        counts[name] = counts.get(name, 0) + 1
    assert counts["desired_thrust"] > 900  # every tick
    assert counts["desired_attitude"] > 0  # the ticks the recovery law does not fly


def _accelerations(rng, count, gravity):
    for _ in range(count):
        kind = rng.integers(5)
        if kind == 0:  # free fall asked for, or nearly
            yield (rng.normal() * 1e-7, rng.normal() * 1e-7, gravity + rng.normal() * 1e-7)
        elif kind == 1:  # straight up harder than gravity: body +z must point up
            yield (0.0, 0.0, gravity + rng.uniform(0.0, 20.0))
        else:
            yield tuple(rng.normal(size=3) * rng.choice([0.1, 1.0, 10.0, 100.0]))


def test_random_arguments_give_the_same_floats():
    rng = np.random.default_rng(12)
    gravity, mass = 9.80665, 1.5
    for accel in _accelerations(rng, 40000, gravity):
        yaw = float(rng.uniform(-4.0, 4.0))
        q = quat.normalize(tuple(rng.normal(size=4)))
        min_cos = float(rng.choice([0.3, 0.1, 0.7]))
        for composition in eigenaxis.COMPOSITIONS:
            python = eigenaxis.desired_attitude(accel, yaw, gravity, composition)
            assert recorded.identical(ek.desired_attitude(accel, yaw, gravity, composition), python)
        command = eigenaxis.heading_frame(accel, yaw)
        assert recorded.identical(ek.heading_frame(accel, yaw), command)
        for composition, code in ek.COMPOSITION_CODES.items():
            python = eigenaxis.desired_attitude(command if composition == "yaw_tilt" else accel,
                                                yaw, gravity, composition)
            assert recorded.identical(ek.attitude_for(code, *accel, yaw, gravity), python)
        for law, code in ek.THRUST_LAW_CODES.items():
            python = eigenaxis.desired_thrust(accel, gravity, mass, q, law, min_cos)
            assert recorded.identical(ek.desired_thrust(accel, gravity, mass, q, law, min_cos),
                                      python)
            assert recorded.identical(ek.thrust_for(code, *accel, gravity, mass, *q, min_cos),
                                      python)
        alignment = float(rng.uniform(-1.5, 1.5))
        assert recorded.identical(ek.thrust_gate(alignment), eigenaxis.thrust_gate(alignment))


def test_the_desired_attitude_points_the_thrust_and_keeps_the_heading():
    rng = np.random.default_rng(3)
    gravity = 9.80665
    for accel in _accelerations(rng, 2000, gravity):
        yaw = float(rng.uniform(-3.0, 3.0))
        want = np.array([-accel[0], -accel[1], gravity - accel[2]])
        if np.linalg.norm(want) < 1e-6:
            continue
        for code in ek.COMPOSITION_CODES.values():
            q = ek.attitude_for(code, *accel, yaw, gravity)
            np.testing.assert_allclose(quat.body_z(q), want / np.linalg.norm(want), atol=1e-12)
            # The heading: body x, taken off the tilt, points at ψ (where ψ is defined).
            if want[2] > 0.2 * np.linalg.norm(want):
                tilt = quat.from_two_vectors((0.0, 0.0, 1.0), tuple(want))
                rest = quat.mul(quat.conj(tilt), q)
                assert math.remainder(quat.as_euler(rest)[2] - yaw, 2 * math.pi) == \
                    pytest.approx(0.0, abs=1e-9)
