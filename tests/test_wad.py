"""PWAD packing and reading (pure)."""

import struct

import pytest

from qdcli.errors import QdError
from qdcli.world.wad import pack_wad, read_wad

LUMPS = [("MAPINFO", b"gameinfo {}\n"), ("MAP01", b""), ("TEXTMAP", b"x" * 37), ("ENDMAP", b"")]


def test_round_trip_keeps_names_data_and_order():
    assert read_wad(pack_wad(LUMPS)) == LUMPS


def test_layout_is_header_data_directory():
    data = pack_wad(LUMPS)
    magic, count, dir_offset = struct.unpack_from("<4sii", data)
    assert (magic, count) == (b"PWAD", 4)
    assert dir_offset == 12 + sum(len(d) for _, d in LUMPS)
    assert len(data) == dir_offset + 16 * 4
    offset, size, name = struct.unpack_from("<ii8s", data, dir_offset + 2 * 16)
    assert (offset, size, name) == (12 + len(LUMPS[0][1]), 37, b"TEXTMAP\0")


def test_packing_is_deterministic():
    assert pack_wad(LUMPS) == pack_wad(list(LUMPS))


def test_bad_lump_name_and_bad_data_raise_qderror():
    with pytest.raises(QdError, match="1-8 characters"):
        pack_wad([("TOOLONGNAME", b"")])
    with pytest.raises(QdError, match="not a WAD"):
        read_wad(b"JUNKJUNKJUNKJUNK")
    data = bytearray(pack_wad(LUMPS))
    dir_offset = struct.unpack_from("<i", data, 8)[0]
    struct.pack_into("<i", data, dir_offset + 2 * 16 + 4, 10**6)  # TEXTMAP size: too big
    with pytest.raises(QdError, match="outside the file"):
        read_wad(bytes(data))
