"""The compiled mixer (mixer.kernel) gives the Python mixer's floats exactly, and is a mixer.

Every allocation, forward map and motor-model inverse the controller asked for in flights of
``tumble``, ``flip`` and ``upset`` on three airframes is asked again of a fresh Python mixer and of
the compiled functions: the results must be equal (``==``), and equal to what the flight got.  So
must those of random requests, most of which saturate (roll/pitch scaled, the collective moved,
yaw given up), non-finite and huge ones, both other motor laws and a six-rotor frame.  As
physics: a request that fits comes back from the forward map to 1e-12, and every thrust and
command is inside its limits.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import recorded

from companion.controller import ControllerConfig, FlightController
from mixer import kernel
from mixer.airframe import load_airframe
from mixer.allocation import Mixer


def _controller(name: str) -> FlightController:
    return FlightController(load_airframe(name), recorded.DT, ControllerConfig())


def variant(tmp_path, kind: str):
    """The default airframe with another motor law ("speed" or "thrust")."""
    text = open(load_airframe("default").source, encoding="utf-8").read()
    text, count = re.subn(r'^command = "duty"', f'command = "{kind}"', text, flags=re.M)
    assert count == 1
    path = tmp_path / f"default-{kind}.toml"
    path.write_text(text, encoding="utf-8")
    return load_airframe(str(path))


def hexarotor(tmp_path):
    """A six-rotor frame (60° apart, spins alternating, one arm longer): the allocation's
    pseudo-inverse and six rotors' vertex pairs."""
    text = open(load_airframe("default").source, encoding="utf-8").read()
    head = text[:text.index("[[rotor]]")]
    rotors = []
    for k in range(6):
        arm = 0.3 if k == 1 else 0.25
        angle = math.radians(60.0 * k)
        rotors.append(f"[[rotor]]\nposition = [{arm * math.cos(angle)!r}, "
                      f"{arm * math.sin(angle)!r}, 0.0]\nspin = \"{('ccw', 'cw')[k % 2]}\"\n")
    path = tmp_path / "hex.toml"
    path.write_text(head.replace('name = "quad-plus"', 'name = "hex"') + "".join(rotors),
                    encoding="utf-8")
    return load_airframe(str(path))


def compiled_thrusts(p, n, request):
    out = np.empty(n)
    kernel.thrusts(p, *request, out)
    return list(out)


def compiled_commands(p, thrusts):
    out = np.empty(len(thrusts))
    kernel.commands_for(p, np.array(thrusts, dtype=float), out)
    return list(out)


@pytest.mark.parametrize("airframe,scenario", recorded.flights())
def test_flown_requests_give_the_same_thrusts_moments_and_commands(airframe, scenario):
    mixer = _controller(airframe).mixer
    p = kernel.params(mixer)
    n = mixer.allocation.n
    counts = {"thrusts": 0, "forward": 0, "commands_for": 0}
    saturated = 0
    for name, args, result in recorded.calls(airframe, scenario):
        if name == "thrusts":
            python = mixer.allocation.thrusts(*args)
            assert recorded.identical(python, result)
            assert recorded.identical(compiled_thrusts(p, n, args), python), args
            exact = [sum(c * v for c, v in zip(col, (args[0], *args[1:]))) for col in
                     zip(*mixer.allocation._cols)]
            saturated += any(not 0.0 <= t <= m for t, m in
                             zip(exact, mixer.allocation.max_thrust))
        elif name == "forward":
            python = mixer.allocation.forward(*args)
            assert recorded.identical(python, result)
            assert recorded.identical(kernel.forward(p, np.array(args[0], dtype=float)), python)
        elif name == "commands_for":
            python = mixer.commands_for(*args)
            assert recorded.identical(python, result)
            assert recorded.identical(compiled_commands(p, args[0]), python)
        else:
            continue
        counts[name] += 1
    assert min(counts.values()) > 900  # 4 s at 250 Hz
    assert saturated > 0  # the upsets drive the allocation into its limits


def random_requests(mixer, count: int, seed: int):
    """Wrench requests from inside the limits to far beyond, with non-finite and huge ones."""
    rng = np.random.default_rng(seed)
    total = sum(mixer.allocation.max_thrust)
    mmax = mixer.allocation.max_moments()
    requests = []
    for _ in range(count):
        scale = rng.choice([0.01, 0.1, 0.5, 1.0, 3.0])
        requests.append((rng.uniform(-0.3, 1.3) * total,
                         *(rng.normal() * scale * m for m in mmax)))
    special = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -0.0]
    for v in special:
        for k in range(4):
            r = [0.5 * total, 0.01, -0.02, 0.003]
            r[k] = v
            requests.append(tuple(r))
    return requests


@pytest.mark.parametrize("airframe", ["default", "quad-x", "heavy-x", "px4-fmuv6c-example",
                                      "speed", "thrust", "hex"])
def test_random_and_saturating_requests_give_the_same_floats(airframe, tmp_path):
    if airframe == "hex":
        af = hexarotor(tmp_path)
    elif airframe in ("speed", "thrust"):
        af = variant(tmp_path, airframe)
    else:
        af = load_airframe(airframe)
    mixer = Mixer(af)
    p = kernel.params(mixer)
    n = mixer.allocation.n
    saturated = 0
    for request in random_requests(mixer, 20000, seed=len(airframe)):
        python = mixer.allocation.thrusts(*request)
        compiled = compiled_thrusts(p, n, request)
        assert recorded.identical(compiled, python), request
        assert all(0.0 <= t <= m for t, m in zip(compiled, mixer.allocation.max_thrust))
        assert recorded.identical(kernel.forward(p, np.array(compiled)),
                                  mixer.allocation.forward(python))
        commands = compiled_commands(p, compiled)
        assert recorded.identical(commands, mixer.commands_for(python))
        assert all(0.0 <= c <= 1.0 for c in commands)
        saturated += mixer.allocation.forward(python)[0] != request[0]
    assert saturated > 5000  # most of them hit a limit


@pytest.mark.parametrize("airframe", ["default", "quad-x", "heavy-x"])
def test_a_request_that_fits_comes_back_from_the_forward_map(airframe):
    mixer = Mixer(load_airframe(airframe))
    p = kernel.params(mixer)
    rng = np.random.default_rng(11)
    tmax = np.array(mixer.allocation.max_thrust)
    out = np.empty(mixer.allocation.n)
    for _ in range(2000):
        inside = rng.uniform(0.05, 0.95, mixer.allocation.n) * tmax
        request = kernel.forward(p, inside)
        kernel.thrusts(p, *request, out)
        np.testing.assert_allclose(out, inside, rtol=0, atol=1e-12 * tmax.max())
        np.testing.assert_allclose(kernel.forward(p, out), request, rtol=0,
                                   atol=1e-12 * tmax.sum())


def test_commands_hold_the_thrust_the_motor_model_gives_back():
    """The inverse is an inverse: the steady thrust of each command is the thrust asked for."""
    mixer = Mixer(load_airframe("heavy-x"))
    p = kernel.params(mixer)
    thrusts = np.linspace(0.0, mixer.allocation.max_thrust[0], 4 * 50).reshape(-1, 4)
    out = np.empty(4)
    for row in thrusts:
        kernel.commands_for(p, row, out)
        for j, (t, c) in enumerate(zip(row, out)):
            motor = mixer.motors[j]
            speed = motor.speed_for_command(c)
            assert motor.params.thrust_coefficient * speed**2 == pytest.approx(t, abs=1e-9)
