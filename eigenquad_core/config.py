"""Reading TOML descriptions (airframes, scenarios) with one-line errors.

Every problem with a file becomes a :class:`ConfigError` naming the file, the key and what is wrong;
the command line prints it on one line and exits with status 2.  Unknown keys are errors too: a typo
in a key must not silently fall back to a default.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

_MISSING = object()


class ConfigError(Exception):
    """A description file that cannot be used: ``FILE: KEY: problem``."""

    def __init__(self, path: str, key: str, problem: str):
        super().__init__(f"{path}: {key}: {problem}" if key else f"{path}: {problem}")
        self.path, self.key, self.problem = path, key, problem


class UsageError(Exception):
    """A command-line value that cannot be used: printed as one line, exit status 2.

    It lives here rather than in :mod:`eigenquad.cli`: under ``python -m eigenquad.cli`` that
    module runs as ``__main__``, and a class defined there would not be the one others raise.
    """


def resolve(value: str, package: str, folder: str, kind: str) -> Path:
    """Find a shipped description by NAME, or a file by PATH.

    Parameters
    ----------
    value : str
        A name such as ``"default"`` (looked up as ``<package>/<folder>/<name>.toml``) or a path.
    package, folder : str
        Where the shipped files live.
    kind : str
        ``"airframe"`` or ``"scenario"``, for the error message.
    """
    path = Path(value)
    if path.suffix == ".toml" or path.exists() or "/" in value:
        if not path.is_file():
            raise ConfigError(value, "", f"no such {kind} file")
        return path
    shipped = resources.files(package) / folder / f"{value}.toml"
    if not shipped.is_file():
        names = ", ".join(shipped_names(package, folder))
        raise ConfigError(value, "", f"no such {kind} (shipped: {names}; or give a path)")
    return Path(str(shipped))


def shipped_names(package: str, folder: str) -> list[str]:
    """Names of the descriptions shipped in ``<package>/<folder>``."""
    root = resources.files(package) / folder
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning syntax and encoding errors into a ConfigError."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "", f"not valid TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), "", f"cannot read ({exc})") from None


class Table:
    """Typed, checked access to one TOML table; :meth:`done` refuses keys nobody read."""

    def __init__(self, data: dict[str, Any], path: str, prefix: str = ""):
        if not isinstance(data, dict):
            raise ConfigError(path, prefix.rstrip("."), "must be a table")
        self.data, self.path, self.prefix = data, path, prefix
        self.read: set[str] = set()

    def error(self, key: str, problem: str) -> ConfigError:
        return ConfigError(self.path, self.prefix + key, problem)

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str, default: Any) -> Any:
        self.read.add(key)
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise self.error(key, "missing")
        return default

    def number(self, key: str, default: Any = _MISSING, *, minimum: float | None = None,
               positive: bool = False) -> float:
        """A finite real number, optionally > 0 or ≥ minimum."""
        value = self._get(key, default)
        return self._check_number(key, value, minimum, positive)

    def _check_number(self, key, value, minimum, positive) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"must be a number, not {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, "must be finite")
        if positive and value <= 0.0:
            raise self.error(key, f"must be positive, got {value:g}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be at least {minimum:g}, got {value:g}")
        return value

    def integer(self, key: str, default: Any = _MISSING, *, minimum: int | None = None) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, not {type(value).__name__}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be at least {minimum}, got {value}")
        return value

    def vector(self, key: str, n: int, default: Any = _MISSING, *,
               positive: bool = False, minimum: float | None = None) -> tuple[float, ...]:
        """A list of n finite numbers, optionally each > 0 or ≥ minimum."""
        value = self._get(key, default)
        if not isinstance(value, list | tuple) or len(value) != n:
            raise self.error(key, f"must be a list of {n} numbers")
        return tuple(self._check_number(key, v, minimum, positive) for v in value)

    def string(self, key: str, default: Any = _MISSING, *,
               choices: tuple[str, ...] | None = None) -> str:
        value = self._get(key, default)
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, not {type(value).__name__}")
        if choices is not None and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        return self._get(key, default)

    def table(self, key: str, default: Any = _MISSING) -> Table:
        value = self._get(key, {} if default is not _MISSING else default)
        return Table(value, self.path, f"{self.prefix}{key}.")

    def tables(self, key: str) -> list[Table]:
        value = self._get(key, _MISSING)
        if not isinstance(value, list) or not value:
            raise self.error(key, "must be a non-empty array of tables ([[...]])")
        return [Table(v, self.path, f"{self.prefix}{key}[{i}].") for i, v in enumerate(value)]

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.read)
        if unknown:
            raise self.error(unknown[0], "unknown key")
