"""Checking one TOML table at a time: typed reads with one-line errors that name
the file, the dotted key, the value and the closest valid choice."""

from __future__ import annotations

import difflib
import math
import re
from typing import Any, NoReturn

from qdcli.errors import QdError

# ViZDoom's ScreenResolution names (checked against the installed vizdoom by a test), so
# that a typo fails on load instead of when the first seed starts the engine.
RESOLUTIONS = (
    "RES_160X120", "RES_200X125", "RES_200X150", "RES_256X144", "RES_256X160",
    "RES_256X192", "RES_320X180", "RES_320X200", "RES_320X240", "RES_320X256",
    "RES_400X225", "RES_400X250", "RES_400X300", "RES_512X288", "RES_512X320",
    "RES_512X384", "RES_640X360", "RES_640X400", "RES_640X480", "RES_800X450",
    "RES_800X500", "RES_800X600", "RES_1024X576", "RES_1024X640", "RES_1024X768",
    "RES_1280X720", "RES_1280X800", "RES_1280X960", "RES_1280X1024", "RES_1400X787",
    "RES_1400X875", "RES_1400X1050", "RES_1600X900", "RES_1600X1000", "RES_1600X1200",
    "RES_1920X1080",
)  # fmt: skip
_LUMP_NAME = re.compile(r"[A-Za-z0-9_]{1,8}")  # WAD directory entries hold 8 bytes
_MISSING: Any = object()
NAME = re.compile(r"[a-z][a-z0-9_]*")  # module, map and arbitrator names

MAX_COUNT = 10**12
"""The largest integer a config holds (every one is a count: steps, episodes, tics): a
trillion learning steps is thirty years at 1000 steps/s, so a larger one is a typo
(`steps = 1e30`) whose plan would print an estimate of 10^23 hours."""

MAX_SEEDS = 10_000
"""The most seeds a run may have (the thesis runs 10); seeds are 0..2^31-1."""

MAX_SEED = 2**31 - 1


def _show(value: object) -> str:
    """A value as an error message quotes it: numbers plainly, anything else by repr."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list | tuple):
        return "an array"
    return repr(value)


class _Table:
    """One TOML table being read, with its file and dotted key for one-line errors."""

    def __init__(self, origin: str, path: str, data: object):
        self.origin = origin  # the file name (or "overrides") every error starts with
        self.path = path  # dotted key of this table; "" at the top
        if not isinstance(data, dict):
            self.fail(None, f"must be a table, got {_show(data)}")
        self.data: dict[str, Any] = data

    def key(self, name: str | None) -> str:
        if name is None:
            return self.path
        return f"{self.path}.{name}" if self.path else name

    def fail(self, name: str | None, problem: str) -> NoReturn:
        where = self.key(name)
        raise QdError(
            f"{self.origin}: {where}: {problem}" if where else f"{self.origin}: {problem}"
        )

    def only(self, *allowed: str) -> None:
        """Reject keys other than `allowed` (checked first: a typo explains a 'missing')."""
        for name in self.data:
            if name not in allowed:
                hint = difflib.get_close_matches(name, allowed, n=1)
                self.fail(name, "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else ""))

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        if name in self.data:
            return self.data[name]
        if default is _MISSING:
            self.fail(name, "missing")
        return default

    def _bounds(self, name: str, value: float, lo, hi, above, below) -> None:
        if lo is not None and value < lo:
            self.fail(name, f"must be >= {_show(lo)}, got {_show(value)}")
        if above is not None and value <= above:
            self.fail(name, f"must be > {_show(above)}, got {_show(value)}")
        if hi is not None and value > hi:
            self.fail(name, f"must be <= {_show(hi)}, got {_show(value)}")
        if below is not None and value >= below:
            self.fail(name, f"must be < {_show(below)}, got {_show(value)}")

    def number(self, name, *, lo=None, hi=None, above=None, below=None, default=_MISSING) -> float:
        value = self.raw(name, default)
        # bool is an int in Python, but `true` for a number is a mistake in a config.
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(name, f"must be a number, got {_show(value)}")
        if not math.isfinite(value):
            self.fail(name, f"must be a finite number, got {value}")
        self._bounds(name, value, lo, hi, above, below)
        return float(value)

    def integer(self, name, *, lo=None, hi=None, default=_MISSING) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(name, f"must be an integer, got {_show(value)}")
        if isinstance(value, float):
            # TOML reads 3e6 as a float; a whole number is what the user meant.
            if not (math.isfinite(value) and value.is_integer()):
                self.fail(name, f"must be an integer, got {_show(value)}")
            value = int(value)
        self._bounds(name, value, lo, MAX_COUNT if hi is None else hi, None, None)
        return value

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            self.fail(name, f"must be true or false, got {_show(value)}")
        return value

    def string(self, name: str, *, choices=None, what="value", default=_MISSING) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            self.fail(name, f"must be a string, got {_show(value)}")
        if choices is not None and value not in choices:
            self.fail(name, f"unknown {what} {value!r} (known: {', '.join(choices)})")
        return value

    def name(self, key: str, default: Any = _MISSING) -> str:
        """A name of an open set (a module, a map, an arbitrator): lower-case letters,
        digits and underscores, starting with a letter."""
        value = self.string(key, default=default)
        if not NAME.fullmatch(value):
            self.fail(key, f"{value!r} is not a name (a-z, 0-9, _; starting with a letter)")
        return value

    def name_key(self, key: str) -> None:
        """A key of this table that names a member of an open set (a module, a map)."""
        if not NAME.fullmatch(key):
            self.fail(key, "not a name (a-z, 0-9, _; starting with a letter)")

    def strings(self, name: str, *, choices=None, what="value", nonempty=False) -> tuple[str, ...]:
        value = self.raw(name)
        if not isinstance(value, list | tuple):
            self.fail(name, f"must be an array of strings, got {_show(value)}")
        for i, item in enumerate(value):
            if not isinstance(item, str):
                self.fail(f"{name}[{i}]", f"must be a string, got {_show(item)}")
            if choices is not None and item not in choices:
                self.fail(f"{name}[{i}]", f"unknown {what} {item!r} (known: {', '.join(choices)})")
            if item in value[:i]:
                self.fail(f"{name}[{i}]", f"{item!r} is listed twice")
        if nonempty and not value:
            self.fail(name, "must not be empty")
        return tuple(value)

    def table(self, name: str, default: Any = _MISSING) -> _Table:
        return _Table(self.origin, self.key(name), self.raw(name, default))

    def tables(self, name: str) -> list[_Table]:
        """An array of tables (`[[name]]`); absent = empty."""
        value = self.raw(name, [])
        if not isinstance(value, list | tuple):
            self.fail(name, f"must be an array of tables, got {_show(value)}")
        return [_Table(self.origin, f"{self.key(name)}[{i}]", v) for i, v in enumerate(value)]
