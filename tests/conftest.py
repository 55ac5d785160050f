"""Suite-wide setup: the gain cache of this test session lives in a temporary directory.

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
