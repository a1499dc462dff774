"""The one validator of every config file: a field table read with named, range-aware checks.

Every reader (tuning, robust risk, Pareto, sweep, uncertainty) walks its TOML through a
``Table``; each getter checks one field and, on a bad value, raises ``ConfigError`` naming the
file, the full field path, the value and what is valid, e.g.
``tuning/x.toml: run.iterations = -1: must be an integer >= 1``. Numbers reject bool, NaN and
inf. Standard library only (README "Dependencies" says why no schema library).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

_MISSING = object()


class ConfigError(ValueError):
    """A bad config value: the message names the file, the field, the value and what is valid."""


def where(source: str | Path | None, path: str) -> str:
    """``file: field.path`` (either part may be empty)."""
    src = str(source) if source else ""
    return f"{src}: {path}" if src and path else (src or path)


def range_text(lo: float | None, hi: float | None, lo_open: bool = False,
               hi_open: bool = False) -> str:  # fmt: skip
    """``>= 1``, ``> 0``, ``in [0, 10]``, ``in (0, 1]`` ..."""
    if hi is None:
        return "" if lo is None else f"{'>' if lo_open else '>='} {lo:g}"
    if lo is None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def check_number(name: str, v: Any, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False, hi_open: bool = False, integer: bool = False,
                 error: type[ValueError] = ConfigError) -> Any:  # fmt: skip
    """``v`` if it is a finite number (an int if ``integer``) in the range; else ``error``
    naming ``name``."""
    kind = "an integer" if integer else "a number"
    rng = range_text(lo, hi, lo_open, hi_open)
    want = f"{kind} {rng}".strip()
    ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok_type:
        raise error(f"{name} = {v!r}: must be {want}")
    if not math.isfinite(v):
        raise error(f"{name} = {v!r}: must be finite, {want}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise error(f"{name} = {v!r}: must be {want}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise error(f"{name} = {v!r}: must be {want}")
    return v


def check_choice(name: str, v: Any, choices: Iterable[str],
                 error: type[ValueError] = ConfigError) -> Any:  # fmt: skip
    choices = tuple(choices)
    if v not in choices:
        raise error(f"{name} = {v!r}: must be one of {', '.join(choices)}")
    return v


def check_keys(name: str, table: Any, allowed: Iterable[str],
               error: type[ValueError] = ConfigError) -> dict[str, Any]:  # fmt: skip
    """``table`` if it is a dict with only ``allowed`` keys."""
    allowed = tuple(allowed)
    if not isinstance(table, dict):
        raise error(f"{name} = {table!r}: must be a table")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise error(f"{name + ': ' if name else ''}unknown field(s) {', '.join(unknown)}; "
                    f"valid: {', '.join(allowed)}")  # fmt: skip
    return table


class Table:
    """One table of a config file: its data, the file it came from and its path in the file.

    Getters take the field's key and its default (``required`` if there is none) and return
    the checked value; ``error`` is the exception type raised (a ``ConfigError`` subclass)."""

    def __init__(self, data: Any, source: str | Path | None = None, path: str = "",
                 allowed: Iterable[str] | None = None,
                 error: type[ValueError] = ConfigError) -> None:  # fmt: skip
        self.source, self.path, self.error = source, path, error
        if allowed is not None:
            check_keys(where(source, path), data, allowed, error)
        elif not isinstance(data, dict):
            raise error(f"{where(source, path)} = {data!r}: must be a table")
        self.data: dict[str, Any] = data

    def name(self, key: str) -> str:
        """The full name of field ``key``: ``file: path.key``."""
        return where(self.source, f"{self.path}.{key}" if self.path else key)

    def fail(self, key: str, message: str) -> ValueError:
        return self.error(f"{self.name(key)}{message}")

    def get(self, key: str, default: Any = _MISSING) -> Any:
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise self.fail(key, ": required")
        return default

    def number(self, key: str, default: Any = _MISSING, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
               integer: bool = False) -> Any:  # fmt: skip
        v = self.get(key, default)
        if v is None and default is None:
            return None
        v = check_number(self.name(key), v, lo, hi, lo_open, hi_open, integer, self.error)
        return v if integer else float(v)

    def numbers(self, key: str, default: Any = _MISSING, lo: float | None = None,
                nonempty: bool = False) -> tuple[float, ...]:  # fmt: skip
        v = self.get(key, default)
        if not isinstance(v, list) or (nonempty and not v):
            raise self.fail(key, f" = {v!r}: must be a {'non-empty ' if nonempty else ''}list of "
                                 f"numbers {range_text(lo, None)}".rstrip())  # fmt: skip
        return tuple(float(check_number(f"{self.name(key)}[{i}]", x, lo, error=self.error))
                     for i, x in enumerate(v))  # fmt: skip

    def choice(self, key: str, choices: Iterable[str], default: Any = _MISSING) -> Any:
        choices = tuple(choices)
        if key not in self.data and default is _MISSING:
            raise self.fail(key, f": required; must be one of {', '.join(choices)}")
        return check_choice(self.name(key), self.get(key, default), choices, self.error)

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        v = self.get(key, default)
        if not isinstance(v, bool):
            raise self.fail(key, f" = {v!r}: must be true or false")
        return v

    def string(self, key: str, default: Any = _MISSING) -> Any:
        v = self.get(key, default)
        if v is None and default is None:
            return None
        if not isinstance(v, str):
            raise self.fail(key, f" = {v!r}: must be a string")
        return v

    def table(self, key: str, allowed: Iterable[str] | None = None) -> Table:
        """The sub-table ``key`` (empty if absent)."""
        return Table(self.get(key, {}), self.source, f"{self.path}.{key}" if self.path else key,
                     allowed, self.error)  # fmt: skip

    def tables(self, key: str, allowed: Iterable[str] | None = None) -> list[Table]:
        """An array of tables (``[[key]]``; one table alone counts as one)."""
        v = self.get(key, [])
        v = [v] if isinstance(v, dict) else v
        if not isinstance(v, list):
            raise self.fail(key, f" = {v!r}: must be an array of tables ([[{key}]])")
        base = f"{self.path}.{key}" if self.path else key
        return [Table(t, self.source, f"{base}[{i}]", allowed, self.error) for i, t in enumerate(v)]

    def local_path(self, key: str, default: Any = _MISSING, suffixes: tuple = (".toml",)) -> Any:
        """A string field that may name a file: a value ending in ``suffixes`` is resolved
        against the folder of the file that names it; other strings (bundled names) pass."""
        v = self.string(key, default)
        return resolve_path(v, self.source, suffixes)


def resolve_path(value: Any, source: str | Path | None, suffixes: tuple = (".toml",)) -> Any:
    """``value`` relative to the folder of ``source`` if it is a relative file name with one of
    ``suffixes``; anything else unchanged."""
    if not isinstance(value, str) or not value.endswith(suffixes) or not source:
        return value
    p = Path(value)
    return value if p.is_absolute() else str(Path(source).parent / p)
