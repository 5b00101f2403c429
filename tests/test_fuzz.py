"""Fuzz (issue 22): hostile files in a finished run, hostile configs, --set values, names
and map sources. Every command that reads a mutated file either succeeds, or exits 2
with one `qd: error:` line; never a traceback, never a write outside the run's folders.

The engine-free part (this file's unmarked tests, a few seconds) mutates a run
fabricated through the formats' own writers (fabricated_run.py); where a command would
start an engine (a resume that trusts the data and trains on), `GameSession._start`
raises WouldPlay and that counts as success. The engine part (marked) mutates a real
tiny run and resumes it for real. Case lists come from seeded generators (fuzzing.py)
and are the same every run.
"""

from __future__ import annotations

import os
import random
import shutil
import time
from collections import Counter
from pathlib import Path

import pytest
import tomli_w
from click.testing import CliRunner
from fabricated_run import BUDGET, QUICK, fabricate
from fuzzing import (
    WouldPlay,
    archive_mutations,
    byte_mutations,
    checkpoint_mutations,
    copy_tree,
    judge,
    outside_state,
    parquet_mutations,
    random_text,
    run_toml_mutations,
    weights_mutations,
)
from typer.main import get_command

from qdcli.cli.app import app
from qdcli.run.bench import speed
from qdcli.run.folder import lock
from qdcli.world.session import GameSession

SEED = 22
TIMES: Counter = Counter()
runner = CliRunner()
COMMAND = get_command(app)  # built once: typer's own runner rebuilds it for every call

# Which commands read each file of the run (and so run on its mutations).
ALL = ("status", "summary", "plot", "finetune", "evaluate", "resume", "grid-run")
READERS = {
    "run.toml": ALL,
    "run.lock": ("resume",),
    "seed=0/episodes.parquet": ("status", "summary", "plot", "resume"),
    "seed=0/evals.parquet": ("status", "summary", "plot", "resume"),
    "seed=0/weights.npz": ("status", "finetune", "evaluate", "grid-run"),
    "seed=0/checkpoint.npz": ("status", "resume", "grid-run"),
    "seed=0/events.log": ("resume",),
}


def _mutations(file: str, rng: random.Random, outside: Path):
    found = byte_mutations(rng, outside)
    if file.endswith("episodes.parquet"):
        found += parquet_mutations("step_end")
    elif file.endswith("evals.parquet"):
        found += parquet_mutations("eval_index")
    elif file.endswith(".npz"):
        found += archive_mutations()
        found += checkpoint_mutations() if "checkpoint" in file else weights_mutations()
    elif file == "run.toml":
        found += run_toml_mutations()
    return found


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("pristine")
    fabricate(folder)
    return folder


@pytest.fixture
def no_engine(monkeypatch, tmp_path):
    """No engine (WouldPlay where one would start) and a measured speed for plans."""

    def would_play(self):
        raise WouldPlay(self.map.name)

    monkeypatch.setattr(GameSession, "_start", would_play)
    monkeypatch.setattr(speed, "measure", lambda cfg: 1000.0)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("QD_CACHE_DIR", str(tmp_path / "cache" / "qd"))


def _command(name: str, root: Path) -> list[str]:
    grid, results, run = root / "grid.toml", root / "results", root / "results" / "g" / "pre"
    other = ["--results", str(root / "other")]
    return {
        "status": ["experiment", "status", str(grid), "--results", str(results), *BUDGET],
        "summary": ["summary", str(run)],
        "plot": ["plot", str(run), "--out", str(root / "figures"), "--format", "png"],
        "finetune": ["finetune", "--config", str(QUICK), "--from", str(run), "--dry-run",
                     *other, "--name", "f", *BUDGET],
        "evaluate": ["evaluate", "--config", str(QUICK), "--weights", str(run), "--dry-run",
                     *other, "--name", "e", "--episodes", "1", "--seeds", "2"],
        "resume": ["pretrain", "--config", str(grid), "--resume", "--name", "pre",
                   "--results", str(results / "g"), "--workers", "1", *BUDGET],
        "grid-run": ["experiment", "run", str(grid), "--results", str(results),
                     "--workers", "1", *BUDGET],
    }[name]  # fmt: skip


def _invoke(args: list[str]) -> str:
    try:
        result = runner.invoke(COMMAND, args)
    except WouldPlay:
        return "plays"
    finally:
        for held in list(lock._held):  # this process's run locks, as a new process has none
            lock.release_run_lock(held)
    return judge(result)


def _no_savefig(monkeypatch):
    """Figures are drawn but not rendered to bytes: rendering trusted data is not what is
    fuzzed here, and it is most of a figure's time."""
    import matplotlib.figure

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda self, f, **kw: f.write(b""))


FAST_STRIDE = 4  # the fast suite takes every fourth mutation of each file (in turn)


def _cases(tmp_path: Path, full: bool):
    """(file, mutation name, apply, the commands run on it, the outside folder).

    full (QD_FUZZ=all): every mutation, each read by every reader of its file. Fast
    (the default, for the engine-free suite): every FAST_STRIDE-th mutation of each file,
    each read by one of the file's readers in turn; a reader's checks are its format
    owner's, shared by every command that reads the file."""
    rng = random.Random(SEED)
    for i, (file, readers) in enumerate(READERS.items()):
        outside = tmp_path / f"outside{i}"
        outside.mkdir()
        (outside / "target.txt").write_text("not qd's\n")
        for j, (name, mutate) in enumerate(_mutations(file, rng, outside)):
            if full:
                yield file, name, mutate, readers, outside
            elif (i + j) % FAST_STRIDE == 0:
                yield file, name, mutate, (readers[(j // FAST_STRIDE) % len(readers)],), outside


def test_every_reader_of_a_mutated_run_file_succeeds_or_says_one_line(
    pristine, tmp_path, no_engine, monkeypatch
):
    _no_savefig(monkeypatch)
    outcomes: Counter[tuple[str, str]] = Counter()
    n_mutations = 0
    full = os.environ.get("QD_FUZZ") == "all"
    for file, name, mutate, commands, outside in _cases(tmp_path, full):
        root = tmp_path / f"case{n_mutations}"
        copy_tree(pristine, root)
        mutate(root / "results" / "g" / "pre" / file)
        n_mutations += 1
        before = outside_state(outside)
        for command in commands:
            try:
                t0 = time.perf_counter()
                outcome = _invoke(_command(command, root))
                TIMES[command] += time.perf_counter() - t0
            except AssertionError as err:
                raise AssertionError(f"{file} {name}, {command}: {err}") from None
            outcomes[command, outcome] += 1
            assert outside_state(outside) == before, f"{file} {name}, {command} wrote outside"
        assert not (root / "other").exists(), f"{file} {name}: a dry run wrote"
        assert {p.name for p in root.iterdir()} <= {"grid.toml", "results", "figures"}
    n_cases = sum(outcomes.values())
    print(f"\nfuzz: {n_mutations} mutations of {len(READERS)} files, {n_cases} cases: "
          f"{dict(sorted(outcomes.items()))}")  # fmt: skip
    print(f"seconds per command: { {k: round(v, 2) for k, v in TIMES.items()} }")
    assert n_mutations >= (190 if full else 45)
    for command in ALL:  # the cases reach every command, and each refuses something
        assert outcomes[command, "refused"] > 0, command


def test_the_pristine_run_is_trusted_by_every_reader(pristine, tmp_path, no_engine, monkeypatch):
    """The baseline of the fuzz: unmutated, every command succeeds (or plays on)."""
    _no_savefig(monkeypatch)
    copy_tree(pristine, tmp_path / "case")
    outcomes = {c: _invoke(_command(c, tmp_path / "case")) for c in ALL}
    assert outcomes == {**{c: "ok" for c in ALL}, "grid-run": "plays"}


# --------------------------------------------------- configs, --set values, names, maps


def _leaves(table: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        out += _leaves(v, key) if isinstance(v, dict) else [key]
    return out


def _hostile_value(rng: random.Random):
    return rng.choice([
        -1, 0, 10**30, 2**63, 1e30, float("nan"), float("inf"), -0.0, True, "", "x" * 300,
        random_text(rng, 12), [], [1, "a"], {"a": 1}, [[[[[[[[1]]]]]]]], "/etc/passwd",
        "../../x", 3.5,
    ])  # fmt: skip


def _set_text(rng: random.Random) -> str:
    return rng.choice([
        "1e30", "nan", "inf", "-1", "true", '"x"', "[1, 2]", "{a = 1}", "[" * 50 + "]" * 50,
        "99999999999999999999999", random_text(rng, 20), "\"unterminated", "0x10", "1979-05-27",
    ])  # fmt: skip


def test_random_configs_and_set_values_are_one_line_or_a_plan(tmp_path, no_engine):
    import tomllib

    rng = random.Random(SEED + 1)
    base = tomllib.loads(QUICK.read_text())
    base.pop("base", None)
    keys = _leaves(base)
    outcomes: Counter[str] = Counter()
    results = tmp_path / "results"
    for i in range(60):  # configs: one or two leaves changed, a key dropped or added
        data = tomllib.loads(QUICK.read_text())
        for _ in range(rng.randint(1, 2)):
            *path, last = rng.choice(keys).split(".")
            node = data
            for part in path:
                node = node[part]
            action = rng.random()
            if action < 0.7:
                node[last] = _hostile_value(rng)
            elif action < 0.85:
                node.pop(last, None)
            else:
                node[last + "_typo"] = 1
        config = tmp_path / f"c{i}.toml"
        config.write_text(tomli_w.dumps(data).replace('"../maps/', f'"{QUICK.parent}/../maps/'))
        args = ["train", "--config", str(config), "--dry-run", "--results", str(results)]
        outcomes["config", _invoke(args)] += 1
    for _ in range(60):  # --set: a real key or a made-up one, a hostile value
        key = rng.choice(keys) if rng.random() < 0.8 else random_text(rng, 8)
        args = ["train", "--config", "quick", "--set", f"{key}={_set_text(rng)}", "--dry-run",
                "--results", str(results)]  # fmt: skip
        outcomes["set", _invoke(args)] += 1
    assert not results.exists()
    print(f"\nfuzz: 120 configs and --set values: {dict(sorted(outcomes.items()))}")
    assert outcomes["config", "refused"] and outcomes["set", "refused"]
    assert outcomes["config", "ok"] + outcomes["set", "ok"] > 0


def test_random_names_stay_inside_results(tmp_path, no_engine):
    from qdcli.config import is_run_name

    rng = random.Random(SEED + 2)
    results = tmp_path / "results"
    names = ["..", ".", "/abs", "a/b", "../x", "x" * 201, "-rf", "a\0b", "ok-name_1.2"]
    names += [random_text(rng, rng.randint(1, 30)) for _ in range(40)]
    outcomes: Counter[str] = Counter()
    for name in names:
        args = ["train", "--config", "quick", "--name", name, "--dry-run", "--results",
                str(results)]  # fmt: skip
        outcome = _invoke(args)
        assert outcome == ("ok" if is_run_name(name) else "refused"), name
        outcomes[outcome] += 1
    assert not results.exists() and not (tmp_path / "abs").exists()
    print(f"\nfuzz: {len(names)} names: {dict(outcomes)}")


def test_random_map_sources_are_one_line_or_built(tmp_path, no_engine):
    import tomllib

    from qdcli.errors import QdError
    from qdcli.world.map_build import MAP_SOURCES_DIR, build_all

    rng = random.Random(SEED + 3)
    shipped = sorted(MAP_SOURCES_DIR.glob("*.toml"))
    outcomes: Counter[str] = Counter()
    for i in range(40):
        src = tmp_path / f"src{i}"
        src.mkdir()
        original = rng.choice(shipped)
        if rng.random() < 0.2:
            (src / original.name).write_bytes(random.Random(i).randbytes(2000))
        else:
            data = tomllib.loads(original.read_text())
            keys = _leaves({k: v for k, v in data.items() if isinstance(v, dict)}) or ["purpose"]
            rooms = data.get("rooms", [])
            if rooms and rng.random() < 0.5:  # geometry: a corner moved anywhere
                room = rng.choice(rooms)
                if "rect" in room:
                    room["rect"][rng.randrange(4)] = rng.choice([-40000, 40000, 16385, 0, 7])
                else:
                    room["polygon"] = [[rng.randint(-50000, 50000)] * 2 for _ in range(3)]
            else:
                *path, last = rng.choice(keys).split(".")
                node = data
                for part in path:
                    node = node[part]
                node[last] = _hostile_value(rng)
            (src / original.name).write_text(tomli_w.dumps(data))
        code = _invoke(["maps", "list", "--src", str(src)])
        try:
            build_all(tmp_path / f"out{i}", src_dir=src)
            built = "ok"
        except QdError as err:
            assert "\n" not in str(err)
            built = "refused"
        outcomes[code, built] += 1
    print(f"\nfuzz: 40 map sources (maps list, build): {dict(outcomes)}")
    assert sum(n for (c, _), n in outcomes.items() if c == "refused") > 0


# ------------------------------------------------------------ the engine part: a real run

ENGINE_TINY = ("--seeds", "1", "--steps", "200", "--eval-every", "0", "--eval-episodes", "1")


@pytest.fixture(scope="module")
def real_run(tmp_path_factory) -> Path:
    """A finished tiny train run, made by the engine (quick.toml, one seed)."""
    results = tmp_path_factory.mktemp("real")
    args = ["train", "--config", str(QUICK), "--results", str(results), "--name", "done",
            "--workers", "1", *ENGINE_TINY]  # fmt: skip
    assert _invoke(args) == "ok"
    return results


def _real_cases(outside: Path) -> list[tuple[str, str, object]]:
    """(file, mutation, apply): a bounded set, each resumed for real."""
    found = (
        *byte_mutations(random.Random(SEED), outside),
        *checkpoint_mutations(),
        *archive_mutations(),
        *parquet_mutations("step_end"),
        *run_toml_mutations(),
    )
    by_name = dict(found)

    def link_seed_folder(p: Path) -> None:  # the seed's files moved outside, linked back
        p.rename(outside / "seed0")
        p.symlink_to(outside / "seed0")

    return [
        ("seed=0/checkpoint.npz", "done=False", by_name["done=False"]),
        ("seed=0/checkpoint.npz", "phase_index=0", by_name["phase_index=0"]),
        ("seed=0/checkpoint.npz", "total_step=1000000000000000000",
         by_name["total_step=1000000000000000000"]),
        ("seed=0/checkpoint.npz", "entry-declares-2GB", by_name["entry-declares-2GB"]),
        ("seed=0/episodes.parquet", "truncate", by_name[next(n for n in by_name
                                                             if n.startswith("truncate"))]),
        ("seed=0/events.log", "link-outside", by_name["link-outside"]),
        ("run.lock", "link-outside", by_name["link-outside"]),
        ("seed=0/weights.npz", "array-transposed", by_name["array-transposed"]),
        ("seed=0/episodes.parquet", "zero-rows", by_name["zero-rows"]),
        ("seed=0/evals.parquet", "nan-score", by_name["nan-score"]),
        ("run.toml", "not-utf8", by_name["not-utf8"]),
        ("seed=0", "folder-linked-outside", link_seed_folder),
    ]  # fmt: skip


@pytest.mark.engine
def test_a_real_run_mutated_and_resumed_succeeds_or_says_one_line(real_run, tmp_path):
    """Each mutation of a real finished run, then `--resume` for real (and an evaluation
    of its weights): one line or success, nothing written outside; a checkpoint that
    only lacks `done` finishes to the same weights as the uninterrupted run."""
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "target.txt").write_text("not qd's\n")
    original = (real_run / "done" / "seed=0" / "weights.npz").read_bytes()
    outcomes: Counter[tuple[str, str]] = Counter()
    for k, (file, name, mutate) in enumerate(_real_cases(outside)):
        results = tmp_path / f"case{k}"
        copy_tree(real_run, results)
        shutil.rmtree(outside / "seed0", ignore_errors=True)
        mutate(results / "done" / file)
        (results / "done" / "seed=0" / ".episodes.parquet.stale.tmp").write_bytes(b"half")
        before = outside_state(outside)
        resume = ["train", "--config", str(QUICK), "--results", str(results), "--name", "done",
                  "--resume", "--workers", "1", *ENGINE_TINY]  # fmt: skip
        evaluate = ["evaluate", "--config", str(QUICK), "--weights",
                    str(results / "done" / "seed=0" / "weights.npz"), "--results",
                    str(results), "--name", "ev", "--episodes", "1"]  # fmt: skip
        for command, args in (("resume", resume), ("evaluate", evaluate)):
            try:
                outcome = _invoke(args)
            except AssertionError as err:
                raise AssertionError(f"{file} {name}, {command}: {err}") from None
            outcomes[command, outcome] += 1
            assert outside_state(outside) == before, (file, name, command)
        if name == "done=False":
            weights = results / "done" / "seed=0" / "weights.npz"
            assert weights.read_bytes() == original  # finished again, to the same weights
            assert not (results / "done" / "seed=0" / ".episodes.parquet.stale.tmp").exists()
    print(f"\nfuzz (engine): {len(_real_cases(outside))} mutations of a real run: "
          f"{dict(sorted(outcomes.items()))}")  # fmt: skip
    assert outcomes["resume", "refused"] and outcomes["resume", "ok"]
