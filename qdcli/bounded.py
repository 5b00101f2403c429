"""Reading files that qd did not necessarily write (configs, map sources, run.toml) with
a bound: a device (`--config /dev/zero`), a pipe or a huge file is refused before it
is read, and TOML nested too deeply for a recursive reader is refused after parsing."""

from __future__ import annotations

import os
import stat
import tomllib
from typing import Any

MAX_TEXT_BYTES = 4 * 2**20
"""The largest config, map source or run.toml qd reads: the shipped ones are a few kB."""

MAX_DEPTH = 32
"""The deepest nesting of tables and arrays qd accepts in a TOML document or --set
value: a config is 4 levels deep; thousands of levels would exhaust Python's recursion
in the code that walks the values."""


def read_text_bounded(path: str | os.PathLike, limit: int = MAX_TEXT_BYTES) -> str:
    """A regular file's UTF-8 text of at most `limit` bytes. ValueError (one line) for a
    file that is not regular, too large or not UTF-8; OSError if it cannot be read."""
    with open(path, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise ValueError("not a regular file")
        raw = f.read(limit + 1)
    if len(raw) > limit:
        raise ValueError(f"larger than {limit:,} bytes")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text") from None


def nesting_depth(value: Any) -> int:
    """Levels of tables and arrays in a TOML value (a scalar: 0), without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children = item.values()
        elif isinstance(item, list):
            children = item
        else:
            deepest = max(deepest, depth)
            continue
        deepest = max(deepest, depth + 1)
        stack.extend((child, depth + 1) for child in children)
    return deepest


def loads_toml(text: str) -> dict[str, Any]:
    """`tomllib.loads` that refuses nesting deeper than MAX_DEPTH (ValueError, as for
    bad syntax: tomllib.TOMLDecodeError is a ValueError)."""
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise ValueError(f"nested more than {MAX_DEPTH} levels deep") from None
    if nesting_depth(data) > MAX_DEPTH:
        raise ValueError(f"nested more than {MAX_DEPTH} levels deep")
    return data
