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


# ---------------------------------------------------------------- hostile inputs, one line


def test_bounded_text_refuses_devices_huge_files_and_bytes(tmp_path):
    from qdcli.bounded import read_text_bounded

    with pytest.raises(ValueError, match="not a regular file"):
        read_text_bounded("/dev/zero")
    (tmp_path / "big").write_bytes(b"a" * 11)
    with pytest.raises(ValueError, match="larger than 10 bytes"):
        read_text_bounded(tmp_path / "big", 10)
    (tmp_path / "bin").write_bytes(b"\xff\xfe")
    with pytest.raises(ValueError, match="not UTF-8"):
        read_text_bounded(tmp_path / "bin")
    assert read_text_bounded(tmp_path / "big", 11) == "a" * 11


def test_nesting_depth_by_hand():
    from qdcli.bounded import nesting_depth

    assert nesting_depth(1) == 0
    assert nesting_depth({"a": 1}) == 1
    assert nesting_depth({"a": [1, {"b": [2]}]}) == 4
    assert nesting_depth([[[[[]]]]]) == 5
    deep: list = []
    for _ in range(100_000):  # no recursion: this would overflow a recursive walk
        deep = [deep]
    assert nesting_depth(deep) == 100_001


def test_deep_toml_is_refused(tmp_path):
    from qdcli.bounded import loads_toml

    with pytest.raises(ValueError, match="nested more than 32 levels"):
        loads_toml("a = " + "[" * 5000 + "]" * 5000)
    with pytest.raises(ValueError, match="nested more than 32 levels"):
        loads_toml("a = " + "[" * 40 + "]" * 40)
    assert loads_toml("a = [[1]]") == {"a": [[1]]}


@pytest.mark.parametrize(
    "args, message",
    [
        (["--config", "/dev/zero"], "/dev/zero: not a regular file, not a config file"),
        (["--set", "agent.gamma=" + "[" * 3000 + "]" * 3000],
         "--set agent.gamma: nested more than 32 levels deep"),
        (["--set", ".".join(["a"] * 3000) + "=1"], "more than 32 dotted parts"),
        (["--seeds", "99999999999999999999"], "--seeds: must be <= 10,000"),
        (["--seeds", "2", "--seed-list", "3"], "--seeds 2 and --seed-list '3': give one of them"),
        (["--seed-list", "99999999999"], "--seed-list: at most 10000 seeds, each <= 2147483647"),
        (["--steps", "99999999999999999999"], "--steps: must be <= 1,000,000,000,000"),
        (["--set", "methods.train.steps=1e30"], "methods.train.steps: must be <= 1000000000000"),
        (["--name", "../escape"], "--name: must be one folder name"),
    ],
)  # fmt: skip
def test_hostile_command_lines_are_one_line(tmp_path, args, message):
    from typer.testing import CliRunner

    from qdcli.cli.app import app

    result = CliRunner().invoke(app, ["train", "--dry-run", "--results", str(tmp_path), *args])
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1, result.output
    assert lines[0].startswith("qd: error: ") and message in lines[0]
    assert os.listdir(tmp_path) == []


def test_a_results_path_with_markup_is_printed_as_written(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from qdcli.cli.app import app
    from qdcli.run.bench import speed

    monkeypatch.setattr(speed, "measure", lambda cfg: 1000.0)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    results = tmp_path / "m[/]k [bold red]x"
    result = CliRunner().invoke(app, ["train", "--dry-run", "--results", str(results),
                                      "--name", "r", "--config", "quick"])  # fmt: skip
    assert result.exit_code == 0, result.output
    squeezed = "".join(result.output.split())  # the title wraps
    assert "m[/]k[boldred]x/r" in squeezed


@pytest.mark.parametrize(
    "text, reason",
    [
        (b"\xff\xfe[run]\n", "not UTF-8 text"),
        (b"[run]\nmethod = 42\n", "[run] method = 42"),
        (b'[run]\nseeds = ["a"]\n', "[run] seeds = ['a']"),
        (b"a = " + b"[" * 3000 + b"]" * 3000, "nested more than 32 levels deep"),
    ],
)
def test_a_hostile_run_toml_is_one_line(tmp_path, text, reason):
    from qdcli.run.folder.run_toml import read_run_toml

    (tmp_path / "run.toml").write_bytes(text)
    with pytest.raises(QdError, match="corrupt run.toml") as err:
        read_run_toml(tmp_path)
    assert reason in str(err.value) and "\n" not in str(err.value)


def _evals_log(path: Path, **columns) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns), path)


_EVAL_ROW = dict(run=["r"], method=["train"], seed=[0], phase=["train"], eval_index=[0],
                 train_step=[0], eval_episode=[0], map=["validation"], score=[1.0])  # fmt: skip


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"score": ["12"]}, "column 'score' is string, expected double"),
        ({"score": None}, "no 'score' column"),
        ({"score": [float("nan")]}, "column 'score' holds 1 values that are not finite numbers"),
        ({"eval_index": [-1]}, "column 'eval_index' holds negative or missing counts"),
    ],
)
def test_logs_qd_cannot_have_written_are_refused(tmp_path, change, reason):
    from qdcli.run.folder.logs import EVALS, read_run, verify_log

    row = {k: v for k, v in {**_EVAL_ROW, **change}.items() if v is not None}
    path = tmp_path / "seed=0" / "evals.parquet"
    _evals_log(path, **row)
    with pytest.raises(QdError, match="evals") as err:
        read_run(tmp_path, EVALS, ["seed", "score", "eval_index"])
    assert reason in str(err.value)
    with pytest.raises(QdError) as err:
        verify_log(path, EVALS)
    assert reason in str(err.value)


def test_a_seed_folder_that_is_no_seed_is_ignored(tmp_path):
    from qdcli.run.folder.logs import EVALS, run_files

    _evals_log(tmp_path / "seed=0" / "evals.parquet", **_EVAL_ROW)
    _evals_log(tmp_path / "seed=x" / "evals.parquet", **_EVAL_ROW)
    assert run_files(tmp_path, EVALS) == [tmp_path / "seed=0" / "evals.parquet"]


def test_stale_temporaries_are_removed_and_nothing_else(tmp_path, outside):
    from qdcli.atomic import remove_stale_temps

    seed = tmp_path / "seed=0"
    seed.mkdir()
    stale = [tmp_path / ".run.toml.abc.tmp", seed / ".episodes.parquet.x1.tmp",
             seed / ".checkpoint.npz.y2.tmp"]  # fmt: skip
    for p in stale:
        p.write_bytes(b"half")
    (seed / ".evals.parquet.z.tmp").symlink_to(outside)
    kept = [seed / "episodes.parquet", seed / "notes.tmp", tmp_path / "run.toml"]
    for p in kept:
        p.write_bytes(b"whole")
    removed = remove_stale_temps(tmp_path)
    assert sorted(removed) == sorted([*stale, seed / ".evals.parquet.z.tmp"])
    assert all(p.exists() for p in kept) and outside.read_text() == "precious\n"


# ------------------------------------------------------- refused starts leave nothing behind


def _plan(tmp_path, **sets):
    from qdcli.config import load_config, override
    from qdcli.run.planning.plan import plan_training

    cfg = load_config("quick")
    if sets:
        cfg = override(cfg, sets)
    return plan_training(cfg, "train", tmp_path / "results" / "r", (0,))


def test_a_wad_that_is_no_wad_is_refused_before_the_run_folder_exists(tmp_path):
    from qdcli.run.planning.plan import check_plan

    bogus = tmp_path / "passwd"
    bogus.write_text("root:x:0:0:root:/root:/bin/sh\n")
    map_name = _plan(tmp_path).tasks[0].phases[0].maps[0]
    plan = _plan(tmp_path, **{f"maps.{map_name}.wad": str(bogus)})
    with pytest.raises(QdError, match="passwd: "):
        check_plan(plan)
    assert not (tmp_path / "results").exists()


def test_a_refused_first_seconds_remove_the_new_run(tmp_path, monkeypatch):
    from qdcli.run.workers import execute

    def refuse(tasks, *args, **kwargs):
        append_event(tasks[0].run_dir / "seed=0", "worker started")
        raise QdError("map 'x': engine refused the map")

    monkeypatch.setattr(execute, "run_tasks", refuse)
    plan = _plan(tmp_path)
    with pytest.raises(QdError, match="engine refused"):
        execute.execute(plan, lambda p: None, resume=False, argv=["qd", "train"])
    assert os.listdir(tmp_path / "results") == []
    with pytest.raises(QdError, match="engine refused"):  # the same command again: no --resume
        execute.execute(plan, lambda p: None, resume=False, argv=["qd", "train"])


def test_a_run_with_results_is_kept_when_a_seed_fails(tmp_path, monkeypatch):
    from qdcli.run.workers import execute

    def fail_late(tasks, *args, **kwargs):
        (tasks[0].run_dir / "seed=0").mkdir()
        (tasks[0].run_dir / "seed=0" / "episodes.parquet").write_bytes(b"rows")
        raise QdError("seed 0 failed")

    monkeypatch.setattr(execute, "run_tasks", fail_late)
    plan = _plan(tmp_path)
    with pytest.raises(QdError, match="seed 0 failed"):
        execute.execute(plan, lambda p: None, resume=False, argv=["qd", "train"])
    assert (plan.run_dir / "run.toml").is_file()


def test_a_failed_run_toml_write_leaves_no_folder(tmp_path, monkeypatch):
    from qdcli.run.planning import run_dir

    def full_disk(*args):
        raise OSError(28, "No space left on device", "run.toml")

    monkeypatch.setattr(run_dir, "write_run_toml", full_disk)
    plan = _plan(tmp_path)
    with pytest.raises(OSError, match="No space"):
        run_dir.prepare_run_dir(plan, resume=False, argv=["qd"])
    assert not plan.run_dir.exists()


@pytest.mark.parametrize(
    "change",
    [
        lambda s: s["rng"]["state"].update(state="x"),
        lambda s: s["rng"].update(state="not a table"),
        lambda s: s.update(action="1"),
        lambda s: s.update(action=99),
        lambda s: s.update(features=[["a"]] * len(s["module_names"])),
    ],
)
def test_a_corrupt_agent_state_is_one_line(change):
    import numpy as np

    from qdcli.agent.build import build_agent
    from qdcli.agent.modules import build_modules
    from qdcli.config import load_config

    cfg = load_config("quick")
    modules = build_modules(cfg.modules, cfg.module_names, cfg.game.fov, False)
    state = build_agent(cfg, modules, np.random.default_rng(0)).state_dict()
    change(state)
    agent = build_agent(cfg, modules, np.random.default_rng(0))
    with pytest.raises(QdError, match="agent checkpoint") as err:
        agent.load_state_dict(state)
    assert "\n" not in str(err.value)
