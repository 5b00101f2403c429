"""`--set KEY=VALUE` texts as the changes `override` applies."""

from __future__ import annotations

import tomllib
from pathlib import Path

from qdcli.bounded import MAX_DEPTH, MAX_TEXT_BYTES, loads_toml
from qdcli.errors import QdError


def parse_set(items: list[str] | tuple[str, ...]) -> dict[str, object]:
    """`--set KEY=VALUE` texts as `override` changes. VALUE is read as a TOML value
    (`0.95`, `true`, `[1, 2]`, `"text"`); anything that is not one is taken as a plain
    string (`RES_320X240`). A relative path given for a map's `wad` is relative to the
    current folder. Validation is `override`'s, like a file's."""
    changes: dict[str, object] = {}
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise QdError(f"--set {item!r}: expected KEY=VALUE, e.g. --set agent.gamma=0.95")
        if key.count(".") >= MAX_DEPTH:
            raise QdError(f"--set {key[:40]}...: more than {MAX_DEPTH} dotted parts")
        if len(text) > MAX_TEXT_BYTES:
            raise QdError(f"--set {key}: value longer than {MAX_TEXT_BYTES:,} characters")
        try:
            value: object = loads_toml(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        except ValueError as err:  # nested too deeply
            raise QdError(f"--set {key}: {err}") from None
        parts = key.split(".")
        if len(parts) == 3 and parts[0] == "maps" and parts[2] == "wad" and isinstance(value, str):
            value = str(Path(value).resolve()) if value else value
        changes[key] = value
    return changes
