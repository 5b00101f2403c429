"""PWAD files: pack named lumps into bytes, read them back, and check a map is there.

Layout (Doom WAD format, little-endian): a 12-byte header ("PWAD", lump count,
directory offset), the lump data, then a directory of 16-byte entries (offset,
size, 8-byte zero-padded name). Packing is deterministic: same lumps, same bytes.

A map is a marker lump (MAP01) followed by its data lumps: TEXTMAP ... ENDMAP (UDMF)
or THINGS, LINEDEFS, ... (the binary formats). The engine does not refuse a file that
is not a WAD, is truncated or lacks the asked map: it quietly plays the IWAD's own
MAP01 (docs/engine.md "Failure modes"), so `check_map_lump` reads the directory first.
"""

from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from qdcli.errors import QdError

_HEADER = struct.Struct("<4sii")
_ENTRY = struct.Struct("<ii8s")
_MAP_DATA = ("TEXTMAP", "THINGS")  # the first lump after a map marker: UDMF, binary


@dataclass(frozen=True)
class Lump:
    name: str
    offset: int
    size: int


def pack_wad(lumps: list[tuple[str, bytes]]) -> bytes:
    """A PWAD holding `lumps` (name, data) in order; names are 1-8 ASCII characters."""
    body = bytearray()
    directory = bytearray()
    offset = _HEADER.size
    for name, data in lumps:
        raw = name.upper().encode("ascii")
        if not 1 <= len(raw) <= 8:
            raise QdError(f"lump name {name!r} must be 1-8 characters")
        directory += _ENTRY.pack(offset if data else 0, len(data), raw)
        body += data
        offset += len(data)
    return _HEADER.pack(b"PWAD", len(lumps), offset) + bytes(body) + bytes(directory)


def _directory(f: BinaryIO, size: int) -> list[Lump]:
    """The directory of the WAD open as `f` (`size` bytes); QdError("not a WAD: ...")
    or QdError("truncated WAD: ...") when it is not one or not all of it is there."""
    if size == 0:
        raise QdError("not a WAD: empty file")
    head = f.read(_HEADER.size)
    if len(head) < _HEADER.size or head[:4] not in (b"PWAD", b"IWAD"):
        raise QdError("not a WAD: no PWAD/IWAD header")
    _, count, dir_offset = _HEADER.unpack(head)
    dir_end = dir_offset + count * _ENTRY.size
    if count < 0 or dir_offset < _HEADER.size or dir_end > size:
        raise QdError(
            f"truncated WAD: its directory of {count} lumps ends at byte {dir_end}, "
            f"the file has {size}"
        )
    f.seek(dir_offset)
    raw = f.read(count * _ENTRY.size)
    lumps = []
    for i in range(count):
        offset, length, name = _ENTRY.unpack_from(raw, i * _ENTRY.size)
        text = name.split(b"\0", 1)[0].decode("ascii", errors="replace")
        if length < 0 or offset < 0 or offset + length > size:
            raise QdError(f"truncated WAD: lump {i} ({text}) lies outside the file")
        lumps.append(Lump(text, offset, length))
    return lumps


def read_wad(data: bytes) -> list[tuple[str, bytes]]:
    """The (name, data) lumps of a PWAD or IWAD, in directory order."""
    return [
        (lump.name, bytes(data[lump.offset : lump.offset + lump.size]))
        for lump in _directory(io.BytesIO(data), len(data))
    ]


def read_directory(path: str | os.PathLike) -> list[Lump]:
    """The lump directory of the WAD file at `path`, without reading the lump data."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            return _directory(f, os.fstat(f.fileno()).st_size)
    except QdError as err:
        raise QdError(f"{path}: {err}") from None
    except OSError as err:
        raise QdError(f"{path}: cannot read the map WAD ({err.strerror})") from None


def map_names(lumps: list[Lump]) -> list[str]:
    """The map markers of a directory: lumps followed by a map's first data lump."""
    return [a.name for a, b in zip(lumps, lumps[1:], strict=False) if b.name.upper() in _MAP_DATA]


def check_map_lump(path: str | os.PathLike, lump: str) -> None:
    """Refuse (one line naming the file) a file that is not a WAD, is truncated, or
    holds no map `lump`, before an engine would silently play the IWAD's map instead."""
    maps = map_names(read_directory(path))
    if lump.upper() not in (m.upper() for m in maps):
        has = f"it has {', '.join(maps)}" if maps else "it holds no map"
        raise QdError(f"{path}: no map {lump.upper()} in this WAD ({has})")
