"""The companion against a real ArduPilot Copter SITL over TCP loopback (ArduPilot's own firmware,
../shared/autopilots/ardupilot): spoken in ArduPilot's dialect, nothing is a bad packet and
nothing is lost; an output ArduPilot cannot take is refused at the handshake."""

from __future__ import annotations

import re
import time

import pytest
from ardupilot_sitl import ArduPilotSITL, needs_ardupilot
from test_companion_node import Proc

SPEEDUP = 10  # vehicle time 10x the wall: what is measured here is counts, not timing

pytestmark = needs_ardupilot


@pytest.fixture(scope="module")
def ardupilot(tmp_path_factory):
    """ArduCopter SITL booted (EKF on GPS) in its own folder, then run at SPEEDUP; yields its
    SERIAL0 URL."""
    sitl = ArduPilotSITL(tmp_path_factory.mktemp("arducopter"))
    try:
        sitl.boot()
        sitl.judge.set_param("SIM_SPEEDUP", float(SPEEDUP))
        yield sitl.companion_url
    finally:
        sitl.stop()


def test_output_motors_refused_at_the_handshake(ardupilot):
    """--output motors: one line naming the outputs ArduPilot takes, exit 2, within 5 s of the
    handshake's identification, and nothing after it."""
    comp = Proc("companion", "--connect", ardupilot, "--scenario", "hover-ground",
                "--output", "motors")
    try:
        comp.wait_for(r"companion: vehicle: ardupilot", 60)
        identified = time.monotonic()
        code = comp.wait(60)
        waited = time.monotonic() - identified
    finally:
        comp.kill()
    assert code == 2, comp.text
    assert waited < 5.0, comp.text
    refused = [line for line in comp.lines if "--output motors refused" in line]
    assert len(refused) == 1 and refused[0] == comp.lines[-1], comp.text
    assert refused[0].endswith("the outputs ardupilot takes: rates, attitude"), comp.text


def test_hover_ground_no_bad_packets_nothing_lost(ardupilot):
    """A short hover-ground through GUIDED: 0 bad packets, 0 unknown ids, 0 frames lost for each
    of the vehicle's components over TCP loopback."""
    comp = Proc("companion", "--connect", ardupilot, "--scenario", "hover-ground")
    try:
        comp.wait_for(r"armed in GUIDED: flying the scenario", 300)
        comp.wait_for(r"companion: link quality:", 300)
        comp.wait(60)
    finally:
        comp.kill()
    text = comp.text
    summary = next(line for line in comp.lines if "companion: summary:" in line)
    assert re.search(r" 0 bad packets, 0 unknown id,", summary), text
    quality = next(line for line in comp.lines if "companion: link quality:" in line)
    components = re.findall(r"component (\d+): (\d+) frames, (\d+) lost", quality.split(
        "; routed")[0])
    assert components and components[0][0] == "1", quality  # the autopilot, at least
    assert all(int(frames) > 1000 and lost == "0" for _, frames, lost in components), quality
    assert re.search(r"\d+ frames from the vehicle, 0 lost \(0\.00 %\)", quality), quality
    assert "SET_MESSAGE_INTERVAL" not in text, text  # every stream asked for was accepted
