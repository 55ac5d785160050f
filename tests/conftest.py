"""Suite-wide setup: the gain cache of this test session lives in a temporary directory; the
``sitl`` fixture (a booted real ArduPilot SITL, tests/ardupilot_sitl.py) for the tests that fly it.

Every process the tests start (companion, plant, ``fly``) inherits it, so the suite neither reads
a design cached by an older version in the user's ``~/.cache`` nor leaves files there; the first
design of each airframe in a session is made cold, as on a fresh machine.
"""

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def gain_cache_home(tmp_path_factory):
    path = tmp_path_factory.mktemp("xdg-cache")
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(path)
    yield path
    if old is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = old


@pytest.fixture
def sitl(tmp_path):
    """A booted ArduPilot Copter SITL (EKF on GPS, real time) in this test's tmp_path, always
    stopped at teardown; tests using it carry ``ardupilot_sitl.needs_ardupilot``."""
    from ardupilot_sitl import ArduPilotSITL

    s = ArduPilotSITL(tmp_path / "sitl")
    try:
        s.boot()
        yield s
    finally:
        s.stop()
