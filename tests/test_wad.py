"""PWAD packing and reading; files that are not the asked map are refused."""

import os
import struct
from pathlib import Path

import pytest
from typer.testing import CliRunner

from qdcli.agent.weights import save_weights
from qdcli.cli.app import app
from qdcli.errors import QdError
from qdcli.world.engine import check_map, create_game
from qdcli.world.engine_guard import engines_of
from qdcli.world.map_build import MAP_SOURCES_DIR, build_map
from qdcli.world.wad import check_map_lump, map_names, pack_wad, read_directory, read_wad

QUICK = Path(__file__).resolve().parent.parent / "experiments" / "quick.toml"
runner = CliRunner()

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


# -- refusing what is not a map before any engine starts (the engine would quietly play
# the IWAD's own MAP01 instead: docs/engine.md "Failure modes")


def _bad_wads(tmp_path: Path) -> dict[str, tuple[Path, str, str]]:
    """name -> (file, lump asked, the one line it is refused with)."""
    real = build_map("validation")
    text = tmp_path / "notes.wad"
    text.write_text("these are my notes, not a map\n")
    empty = tmp_path / "empty.wad"
    empty.write_bytes(b"")
    cut = tmp_path / "cut.wad"
    cut.write_bytes(real[: len(real) // 2])
    dir_end = struct.unpack_from("<i", real, 8)[0] + 16 * struct.unpack_from("<i", real, 4)[0]
    nomap = tmp_path / "nomap.wad"
    nomap.write_bytes(pack_wad([("MAPINFO", b"gameinfo {}\n"), ("DECORATE", b"")]))
    other = tmp_path / "other.wad"
    other.write_bytes(real)
    return {
        "text": (text, "MAP01", f"{text}: not a WAD: no PWAD/IWAD header"),
        "empty": (empty, "MAP01", f"{empty}: not a WAD: empty file"),
        "truncated": (
            cut,
            "MAP01",
            f"{cut}: truncated WAD: its directory of {len(read_wad(real))} lumps ends at byte "
            f"{dir_end}, the file has {len(real) // 2}",
        ),
        "no map": (nomap, "MAP01", f"{nomap}: no map MAP01 in this WAD (it holds no map)"),
        "other lump": (other, "MAP07", f"{other}: no map MAP07 in this WAD (it has MAP01)"),
    }


CASES = ["text", "empty", "truncated", "no map", "other lump"]


@pytest.mark.parametrize("case", CASES)
def test_a_file_that_is_not_the_asked_map_is_refused_with_one_line(tmp_path, case):
    path, lump, message = _bad_wads(tmp_path)[case]
    with pytest.raises(QdError) as err:
        check_map_lump(path, lump)
    assert str(err.value) == message
    # The engine's own entry points refuse it the same way, before an engine starts.
    before = set(engines_of(os.getpid()))  # what this test process started before
    for start in (lambda: create_game(path, lump), lambda: check_map(path, lump)):
        with pytest.raises(QdError) as err:
            start()
        assert str(err.value) == message
    assert set(engines_of(os.getpid())) <= before


def test_a_real_map_passes_and_lists_its_maps():
    wad = MAP_SOURCES_DIR / "validation.wad"
    check_map_lump(wad, "map01")
    assert map_names(read_directory(wad)) == ["MAP01"]


@pytest.mark.parametrize("case", CASES)
def test_maps_check_and_evaluate_refuse_a_bad_map_file(tmp_path, case):
    path, lump, message = _bad_wads(tmp_path)[case]
    weights = tmp_path / "weights.npz"
    save_weights(weights, ("ATTACK",), [])
    if lump == "MAP01":  # `maps check` checks MAP01
        result = runner.invoke(app, ["maps", "check", str(path)])
        assert (result.exit_code, result.output.strip()) == (2, f"qd: error: {message}")
    args = ["evaluate", "--config", str(QUICK), "--weights", str(weights), "--map", str(path),
            "--lump", lump, "--results", str(tmp_path / "res"), "--episodes", "1"]  # fmt: skip
    result = runner.invoke(app, args)
    assert (result.exit_code, result.output.strip()) == (2, f"qd: error: {message}")
    assert not (tmp_path / "res").exists()
