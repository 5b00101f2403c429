"""Hostile files and names (issue 22), engine-free: links planted in a run folder are
never written through, names never leave --results, a hostile file is one line."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from qdcli.atomic import append_line, write_bytes
from qdcli.errors import QdError
from qdcli.run.folder.event_log import append_event
from qdcli.run.folder.lock import hold_run_lock, release_run_lock
from qdcli.run.folder.logs import make_seed_dir


@pytest.fixture
def outside(tmp_path) -> Path:
    """A file outside the run folder that links will point at."""
    target = tmp_path / "outside.txt"
    target.write_text("precious\n")
    return target


def test_a_linked_run_lock_is_refused_and_its_target_untouched(tmp_path, outside):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.lock").symlink_to(outside)
    with pytest.raises(QdError, match="run.lock: cannot write to the run folder"):
        hold_run_lock(run, ["qd"])
    release_run_lock(run)
    assert outside.read_text() == "precious\n"


def test_a_linked_events_log_is_refused_and_its_target_untouched(tmp_path, outside):
    seed = tmp_path / "seed=0"
    seed.mkdir()
    (seed / "events.log").symlink_to(outside)
    with pytest.raises(OSError, match="symbolic link"):
        append_event(seed, "resuming from checkpoint")
    assert outside.read_text() == "precious\n"


def test_append_line_appends_to_a_plain_file(tmp_path):
    path = tmp_path / "log"
    append_line(path, "a")
    append_line(path, "b")
    assert path.read_text() == "a\nb\n"


def test_a_replaced_file_replaces_a_link_not_its_target(tmp_path, outside):
    link = tmp_path / "episodes.parquet"
    link.symlink_to(outside)
    write_bytes(link, b"new")
    assert not link.is_symlink() and link.read_bytes() == b"new"
    assert outside.read_text() == "precious\n"


def test_a_linked_seed_folder_is_refused(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "seed=0").symlink_to(elsewhere)
    with pytest.raises(QdError, match="a symbolic link, not a seed folder"):
        make_seed_dir(tmp_path / "run", 0)
    assert make_seed_dir(tmp_path / "run", 1).is_dir()
    assert os.listdir(elsewhere) == []


@pytest.mark.parametrize("name", ["../escape", "/abs/path", "a/b", ".", "..", ".hidden", "x" * 201])
def test_name_must_be_one_folder_name(tmp_path, name):
    from qdcli.cli.options import Options

    with pytest.raises(QdError, match="--name: must be one folder name"):
        Options(name=name, results=tmp_path).check()
    assert os.listdir(tmp_path) == []


def test_a_plain_name_passes():
    from qdcli.cli.options import Options

    Options(name="run-1.b_2").check()


def test_init_refuses_a_dangling_link_and_writes_nothing(tmp_path):
    from qdcli.data import write_copies

    (tmp_path / "experiments").mkdir()
    (tmp_path / "experiments" / "quick.toml").symlink_to(tmp_path / "created-outside.toml")
    with pytest.raises(QdError, match="quick.toml already exists"):
        write_copies(tmp_path)
    assert not (tmp_path / "created-outside.toml").exists()
    assert not (tmp_path / "maps").exists()


def test_init_refuses_a_linked_maps_folder(tmp_path):
    from qdcli.data import write_copies

    target = tmp_path / "target"
    target.mkdir()
    (tmp_path / "dest").mkdir()
    (tmp_path / "dest" / "maps").symlink_to(target)
    with pytest.raises(QdError, match="maps: a symbolic link"):
        write_copies(tmp_path / "dest")
    assert os.listdir(target) == []


def _npz_with_entry(path: Path, name: str, shape: tuple[int, ...], data: bytes = b"") -> None:
    """An .npz whose entry `name` declares float64 `shape` but holds only `data`."""
    import io
    import json
    import zipfile

    import numpy as np

    def npy(header_shape, dtype, payload):
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            buf, {"descr": np.dtype(dtype).str, "fortran_order": False, "shape": header_shape}
        )
        return buf.getvalue() + payload

    text = json.dumps({"format": "qd-weights/1", "actions": ["A"], "modules": []}).encode()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("header.npy", npy((len(text),), np.uint8, text))
        zf.writestr(f"{name}.npy", npy(shape, np.float64, data))


def test_an_archive_entry_declaring_gigabytes_is_refused_before_its_data_is_read(tmp_path):
    import tracemalloc

    from qdcli.agent.weights import load_weights

    path = tmp_path / "weights.npz"
    _npz_with_entry(path, "w_ammo", (6, 45_000_000), b"\0" * 4096)
    tracemalloc.start()
    with pytest.raises(QdError, match=r"entry 'w_ammo.npy': shape \[6, 45000000\] of float64 is "
                                      r"2,160,000,000 bytes, more than"):  # fmt: skip
        load_weights(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 20 * 2**20


def test_a_truncated_archive_entry_is_one_line(tmp_path):
    from qdcli.agent.weights import load_weights

    path = tmp_path / "weights.npz"
    _npz_with_entry(path, "w_ammo", (6, 100), b"\0" * 80)
    with pytest.raises(QdError, match=r"weights.npz: corrupt weights file \(") as err:
        load_weights(path)
    assert "\n" not in str(err.value)
