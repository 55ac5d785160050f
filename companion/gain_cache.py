"""A disk cache of gain designs, so that python-control stays off the companion's start-up path.

Importing python-control (and with it scipy.signal, matplotlib) takes over a second, several on a
slow machine: far too long for a companion that may take over a falling vehicle.  The designs
themselves are pure functions of a few floats (the axis model, the control period, the weights),
so each is computed once and kept as JSON under ``$XDG_CACHE_HOME/eigenquad`` (or
``~/.cache/eigenquad``), keyed by a hash of exactly those inputs and of the versions of the
libraries that computed it.  JSON writes a float with ``repr``, which reads back bit for bit: a
cached design flies the identical flight as a fresh one.  Files are written atomically (a
temporary file renamed over the target), a file that does not match its inputs or cannot be read
is ignored and designed again, and a cache that cannot be written is only a slower start.

A campaign that varies the airframe designs once per flight, each design its own: inside
:func:`not_stored` designs are kept neither on disk (10,000 flights would leave 40,000 files) nor
beyond the last :data:`MEMORY_SIZE` in memory, yet fly exactly as a stored one would.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

FORMAT = 1  # bump when what a design returns changes
MEMORY_SIZE = 256  # designs held in a process: a companion needs 4, a campaign worker recent ones
_memory: OrderedDict[str, object] = OrderedDict()  # designs made or read here, least recent first
_local = threading.local()  # .only_cached: refuse to design in this thread
_store_on_disk = [True]  # False inside not_stored() (a process-wide switch: designs may run in
                         # a background thread of the flight that asked)


class NotCached(LookupError):
    """A design was asked for inside :func:`only_cached` and is not in the cache."""


@contextlib.contextmanager
def only_cached():
    """Within this block (this thread only) a design that is not cached raises NotCached
    instead of being made: a control loop must not stall on importing python-control."""
    before = getattr(_local, "only_cached", False)
    _local.only_cached = True
    try:
        yield
    finally:
        _local.only_cached = before


@contextlib.contextmanager
def not_stored():
    """Within this block designs made are not written to disk (cached ones are still read):
    a campaign's per-flight airframes would fill the cache with designs never asked for again."""
    before = _store_on_disk[0]
    _store_on_disk[0] = False
    try:
        yield
    finally:
        _store_on_disk[0] = before


def _remember(key: str, result) -> None:
    """Hold a design in memory, dropping the least recently used beyond MEMORY_SIZE."""
    _memory[key] = result
    _memory.move_to_end(key)
    while len(_memory) > MEMORY_SIZE:
        _memory.popitem(last=False)


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/eigenquad``, else ``~/.cache/eigenquad``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "eigenquad"


@functools.cache
def _library_versions() -> dict[str, str]:
    """Versions of the libraries a design depends on (read from their metadata, not imported;
    once per process: reading them is 4 ms, 12 ms of every controller a campaign builds)."""
    from importlib import metadata

    versions = {}
    for name in ("control", "scipy", "numpy"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "-"
    return versions


def key_of(kind: str, inputs: dict) -> tuple[str, dict]:
    """The cache key (hex digest) of a design and the record it is the hash of.

    Parameters
    ----------
    kind : str
        Name of the design (one file-name prefix per design function).
    inputs : dict
        Every input of the design, as JSON-representable values (floats stay exact).
    """
    record = {"kind": kind, "format": FORMAT, "inputs": inputs,
              "libraries": dict(_library_versions())}
    text = json.dumps(record, sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:32], record


def path_of(kind: str, key: str) -> Path:
    """File of one cached design."""
    return cache_dir() / f"{kind}-{key}.json"


def lookup(kind: str, inputs: dict):
    """The cached result of a design, or None (never designs, never imports python-control).

    Parameters
    ----------
    kind : str
        Name of the design.
    inputs : dict
        Its inputs, as given to :func:`cached`.
    """
    key, record = key_of(kind, inputs)
    if key in _memory:
        _memory.move_to_end(key)
        return _memory[key]
    try:
        stored = json.loads(path_of(kind, key).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(stored, dict) or stored.get("record") != record or "result" not in stored:
        return None  # not the design asked for (a collision, an edit): design it again
    _remember(key, stored["result"])
    return stored["result"]


def cached(kind: str, inputs: dict, design: Callable[[], object]):
    """The result of ``design()`` for these inputs: from the cache, or designed and stored.

    Parameters
    ----------
    kind : str
        Name of the design.
    inputs : dict
        Every input ``design`` depends on (JSON values; floats are stored exactly).
    design : callable
        Computes the result (JSON values) when it is not cached.
    """
    result = lookup(kind, inputs)
    if result is not None:
        return result
    if getattr(_local, "only_cached", False):
        raise NotCached(kind)
    result = design()
    key, record = key_of(kind, inputs)
    text = json.dumps({"record": record, "result": result}, sort_keys=True, allow_nan=False)
    result = json.loads(text)["result"]  # exactly what a later start will read
    _remember(key, result)
    if _store_on_disk[0]:
        _store(path_of(kind, key), text)
    return result


def _store(path: Path, text: str) -> None:
    """Write atomically; a cache that cannot be written only costs the next start its speed."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass


def forget_memory() -> None:
    """Drop the designs held in this process (tests: make the next design come from disk)."""
    _memory.clear()
