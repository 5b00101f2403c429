"""PWAD files: pack named lumps into bytes and read them back.

Layout (Doom WAD format, little-endian): a 12-byte header ("PWAD", lump count,
directory offset), the lump data, then a directory of 16-byte entries (offset,
size, 8-byte zero-padded name). Packing is deterministic: same lumps, same bytes.
"""

from __future__ import annotations

import struct

from qdcli.errors import QdError

_HEADER = struct.Struct("<4sii")
_ENTRY = struct.Struct("<ii8s")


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


def read_wad(data: bytes) -> list[tuple[str, bytes]]:
    """The (name, data) lumps of a PWAD or IWAD, in directory order."""
    if len(data) < _HEADER.size:
        raise QdError("not a WAD: too short")
    magic, count, dir_offset = _HEADER.unpack_from(data, 0)
    if magic not in (b"PWAD", b"IWAD") or dir_offset + count * _ENTRY.size > len(data):
        raise QdError("not a WAD: bad header")
    lumps = []
    for i in range(count):
        offset, size, raw = _ENTRY.unpack_from(data, dir_offset + i * _ENTRY.size)
        if offset + size > len(data) or size < 0:
            raise QdError(f"not a WAD: lump {i} lies outside the file")
        lumps.append((raw.rstrip(b"\0").decode("ascii"), bytes(data[offset : offset + size])))
    return lumps
