"""The fuzz tests' parts (test_fuzz.py): mutations of a run's files and how a command's
outcome is judged. A seeded `random.Random` of our own makes the cases: the same list
every time, countable, with no dependency and no time spent shrinking.

A mutation is (name, apply): `apply(path)` changes the file at `path` in place (or puts
something else there). An outcome is "ok" (exit 0), "refused" (exit 2 with exactly one
`qd: error:` line on stderr) or "plays" (it got as far as starting an engine, which the
engine-free part does not have: the data was trusted). Anything else fails the test.
"""

from __future__ import annotations

import io
import json
import random
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

Mutation = tuple[str, Callable[[Path], None]]


class WouldPlay(BaseException):
    """Raised where an engine would start. A BaseException, so that no `except
    Exception` of qd's (nor CliRunner's) turns it into an outcome of its own."""


# ------------------------------------------------------------------ any file's bytes


def byte_mutations(rng: random.Random, outside: Path) -> list[Mutation]:
    """What can happen to any file: cut, flipped, replaced, a link, a folder, gone."""

    def truncate(fraction: float):
        return lambda p: p.write_bytes(p.read_bytes()[: int(len(p.read_bytes()) * fraction)])

    def flip(n: int, seed: int):
        def apply(p: Path) -> None:
            data = bytearray(p.read_bytes())
            r = random.Random(seed)
            for _ in range(n):
                if data:
                    data[r.randrange(len(data))] ^= 1 << r.randrange(8)
            p.write_bytes(bytes(data))

        return apply

    def link(target: Path):
        def apply(p: Path) -> None:
            p.unlink()
            p.symlink_to(target)

        return apply

    def folder(p: Path) -> None:
        p.unlink()
        p.mkdir()

    cuts = [round(rng.uniform(0.05, 0.95), 3) for _ in range(3)]
    flips = [(n, rng.randrange(2**32)) for n in (1, 8, 64)]
    noise = rng.randrange(2**32)
    return [
        ("empty", lambda p: p.write_bytes(b"")),
        *((f"truncate@{c}", truncate(c)) for c in cuts),
        *((f"flip{n}", flip(n, s)) for n, s in flips),
        ("noise", lambda p: p.write_bytes(random.Random(noise).randbytes(len(p.read_bytes())))),
        ("link-outside", link(outside / "target.txt")),
        ("link-dangling", link(outside / "not-there")),
        ("link-dev-zero", link(Path("/dev/zero"))),
        ("folder", folder),
        ("missing", lambda p: p.unlink()),
    ]


# ----------------------------------------------------------------------- Parquet logs


def _table_mutation(change: Callable[[pa.Table], pa.Table]) -> Callable[[Path], None]:
    def apply(p: Path) -> None:
        pq.write_table(change(pq.read_table(p)), p)

    return apply


def _set(table: pa.Table, name: str, values) -> pa.Table:
    i = table.schema.get_field_index(name)
    return table.set_column(i, name, pa.array(values))


def parquet_mutations(counter: str) -> list[Mutation]:
    """Columns dropped, renamed or of another type; zero rows; NaN and negative values.
    counter: a count column of the table (step_end, eval_index)."""
    out: list[Mutation] = []
    for col in ("score", "seed", "phase", "map", counter):
        out.append((f"drop-{col}", _table_mutation(lambda t, c=col: t.drop_columns([c]))))
    out += [
        ("rename-score", _table_mutation(
            lambda t: t.rename_columns(["Score" if n == "score" else n for n in t.column_names]))),
        ("score-as-string", _table_mutation(
            lambda t: _set(t, "score", [str(v) for v in t["score"].to_pylist()]))),
        ("seed-as-float", _table_mutation(
            lambda t: _set(t, "seed", pc.cast(t["seed"], pa.float64())))),
        (f"{counter}-as-string", _table_mutation(
            lambda t: _set(t, counter, [str(v) for v in t[counter].to_pylist()]))),
        ("zero-rows", _table_mutation(lambda t: t.slice(0, 0))),
        ("nan-score", _table_mutation(lambda t: _set(t, "score", [float("nan")] * t.num_rows))),
        ("inf-score", _table_mutation(lambda t: _set(t, "score", [float("inf")] * t.num_rows))),
        (f"negative-{counter}", _table_mutation(lambda t: _set(t, counter, [-5] * t.num_rows))),
        ("null-seed", _table_mutation(
            lambda t: _set(t, "seed", pa.array([None] * t.num_rows, pa.int64())))),
        ("extra-column", _table_mutation(
            lambda t: t.append_column("x", pa.array([1] * t.num_rows)))),
        ("rows-reversed", _table_mutation(lambda t: t.take(list(range(t.num_rows))[::-1]))),
        ("foreign-schema", _table_mutation(lambda t: pa.table({"a": [1, 2], "b": ["x", "y"]}))),
    ]  # fmt: skip
    return out


# --------------------------------------------------------------- .npz archives (ours)


def read_npz(p: Path) -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(p, allow_pickle=False) as data:
        header = json.loads(bytes(data["header"]).decode())
        return header, {k: np.array(data[k]) for k in data.files if k != "header"}


def write_npz(p: Path, header, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    text = header if isinstance(header, bytes) else json.dumps(header).encode()
    np.savez(buf, header=np.frombuffer(text, dtype=np.uint8), **arrays)
    p.write_bytes(buf.getvalue())


def _npz_mutation(change: Callable[[dict, dict], tuple[object, dict]]) -> Callable[[Path], None]:
    def apply(p: Path) -> None:
        header, arrays = read_npz(p)
        write_npz(p, *change(header, arrays))

    return apply


def _huge_entry(p: Path) -> None:
    """The first array's entry rewritten to declare 2 GB (a deflated zip bomb's header)."""
    _header, arrays = read_npz(p)
    name = sorted(arrays)[0]
    with zipfile.ZipFile(p) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": (6, 45_000_000)}
    )
    members[f"{name}.npy"] = buf.getvalue() + b"\0" * 4096
    with zipfile.ZipFile(p, "w", zipfile.ZIP_DEFLATED) as zf:
        for n, data in members.items():
            zf.writestr(n, data)


def _first(arrays: dict, change) -> dict:
    name = sorted(arrays)[0]
    return {**arrays, name: change(arrays[name])}


def archive_mutations() -> list[Mutation]:
    """What any qd archive can suffer: its header, its arrays' shapes and types."""
    return [
        ("header-not-json", _npz_mutation(lambda h, a: (b"{not json", a))),
        ("header-a-list", _npz_mutation(lambda h, a: ([1, 2], a))),
        ("header-format", _npz_mutation(lambda h, a: ({**h, "format": "qd-other/9"}, a))),
        ("header-deep", _npz_mutation(lambda h, a: (b"[" * 100_000 + b"]" * 100_000, a))),
        ("array-transposed", _npz_mutation(lambda h, a: (h, _first(a, lambda x: x.T.copy())))),
        ("array-as-int", _npz_mutation(lambda h, a: (h, _first(a, lambda x: x.astype(np.int64))))),
        ("array-complex", _npz_mutation(lambda h, a: (h, _first(a, lambda x: x.astype(complex))))),
        ("array-nan", _npz_mutation(
            lambda h, a: (h, _first(a, lambda x: np.full_like(x, np.nan))))),
        ("array-3d", _npz_mutation(lambda h, a: (h, _first(a, lambda x: x[None])))),
        ("arrays-dropped", _npz_mutation(lambda h, a: (h, {}))),
        ("entry-declares-2GB", _huge_entry),
    ]  # fmt: skip


def _field(key: str, value) -> Mutation:
    def change(h: dict, a: dict):
        return {**h, "checkpoint": {**h["checkpoint"], key: value}}, a

    return (f"{key}={value!r}"[:40], _npz_mutation(change))


def checkpoint_mutations() -> list[Mutation]:
    """A final checkpoint's fields set to what the run's plan cannot hold."""
    values = {
        "done": [False, 1, "yes"],
        "phase_index": [0, 99, -1, 2.5],
        "phase_step": [50, 10**6],
        "total_step": [1e18, 10**18, 0],
        "eval_index": [10**6, 1],
        "episode": [0, 10**9],
        "agent": [{}, {"module_names": ["ammo"]}, [1]],
        "finished": [{}, {"ammo": [1, 2]}, None],
        "n_episode_rows": [-1, 10**6, 0],
        "n_eval_rows": [10**6],
    }
    return [_field(k, v) for k, vs in values.items() for v in vs]


def weights_mutations() -> list[Mutation]:
    """A weights file's header lying about its modules."""

    def modules(change):
        return _npz_mutation(lambda h, a: ({**h, "modules": change(h["modules"])}, a))

    return [
        ("actions-other", _npz_mutation(lambda h, a: ({**h, "actions": ["JUMP"]}, a))),
        ("joint-yes", _npz_mutation(lambda h, a: ({**h, "joint": "yes"}, a))),
        ("modules-none", modules(lambda ms: [])),
        ("fingerprint-other", modules(lambda ms: [{**m, "fingerprint": "0" * 16} for m in ms])),
        ("shape-lies", modules(lambda ms: [{**m, "shape": [6, 1]} for m in ms])),
        ("name-unknown", modules(lambda ms: [{**m, "name": "x" + m["name"]} for m in ms])),
        ("bias-a-string", modules(lambda ms: [{**m, "bias": "no"} for m in ms])),
    ]


# --------------------------------------------------------------------------- run.toml


def run_toml_mutations() -> list[Mutation]:
    def edit(old: str, new: str):
        return lambda p: p.write_text(p.read_text().replace(old, new, 1))

    return [
        ("not-utf8", lambda p: p.write_bytes(b"\xff\xfe" + p.read_bytes())),
        ("method-42", edit('method = "pretrain"', "method = 42")),
        ("method-other", edit('method = "pretrain"', 'method = "train"')),
        ("seeds-strings", edit("seeds = [", 'seeds = ["a", ')),
        ("seeds-huge", edit("seeds = [", "seeds = [99999999999, ")),
        ("name-a-table", edit('name = "pre"', "name = { a = 1 }")),
        ("no-run-table", edit("[run]", "[other]")),
        ("no-config", lambda p: p.write_text(p.read_text().split("[config")[0])),
        ("gamma-a-string", edit("gamma = ", 'gamma = "x" # ')),
        ("unknown-key", lambda p: p.write_text(p.read_text() + "\n[config.agent2]\nx = 1\n")),
        ("deep", lambda p: p.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")),
        ("five-megabytes", lambda p: p.write_text("# " + "x" * 5 * 2**20 + "\n")),
    ]


# ------------------------------------------------------------------------- judging


def outside_state(outside: Path) -> dict[str, bytes | None]:
    """Every path under `outside` with its bytes (None: a folder), links not followed."""
    return {
        str(p.relative_to(outside)): None if p.is_dir() else p.read_bytes()
        for p in sorted(outside.rglob("*"))
    }


def judge(result) -> str:
    """ok, refused or (raising AssertionError) what is wrong with a CliRunner result."""
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        import traceback

        where = traceback.format_exception(result.exception)[-3:-1]
        raise AssertionError(
            f"raised {type(result.exception).__name__}: {result.exception} at {''.join(where)}"
        )
    assert "Traceback" not in result.output, result.output
    if result.exit_code == 0:
        return "ok"
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == 2, f"exit {result.exit_code}: {result.output[-500:]}"
    assert len(lines) == 1 and lines[0].startswith("qd: error: "), result.stderr
    return "refused"


def copy_tree(src: Path, dst: Path) -> None:
    shutil.copytree(src, dst, symlinks=True)


def random_text(rng: random.Random, n: int) -> str:
    alphabet = "abcXYZ019_.-/\\ \t\n\0[]{}=\"'#é√🙂~$`*?" + "." * 4 + "/" * 4
    return "".join(rng.choice(alphabet) for _ in range(n))
