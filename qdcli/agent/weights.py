"""Weights files: per-module weight matrices plus what is needed to reuse them safely.

A weights file (`.npz`) holds, for each module, its (actions x features) matrix and a
JSON header: the action names, each module's feature layout (grid shape, bias) and a
fingerprint of its grid config. Loading into a config whose grids differ is refused
with one clear line instead of producing a silently wrong agent.

A monolithic agent's file (qdcli.agent.arbitrators) has the same layout: its one weight
vector split into the per-module blocks, Q(s, a) = Σ_j w_j[a] · x_j(s). The header's
`joint` flag says so: the blocks are parts of one Q, not each module's value, so only a
monolithic agent may start from or play them (`load_init_weights` refuses the others).

The learned arbitrations (w_learning, arbi_q) add per module its arbitration weights, a
(rows, features) matrix over the module's features (`a_<name>`, its shape in the
module's header entry), and the header names their `arbitrator`. A file holds them only
when one agent learned all of its modules together (a pretraining file, five agents of
one module each, has none); an agent of that arbitrator and those modules built from
the file gets them back (`load_arbitration_weights`), every other agent ignores them.
Files without them (every other arbitrator's, and every older file) are unchanged.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from qdcli.agent.modular_agent import normalise_bias_index
from qdcli.agent.modules import Module
from qdcli.atomic import write_bytes
from qdcli.config import Config, ModuleConfig
from qdcli.errors import QdError

FORMAT = "qd-weights/1"


def module_fingerprint(actions: tuple[str, ...], module: ModuleConfig) -> str:
    """Short stable hash of what fixes a module's weight layout: actions and grid."""
    blob = json.dumps(
        {"actions": list(actions), "module": module.name, "grid": asdict(module.grid)},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class ModuleWeights:
    name: str
    weights: np.ndarray  # (n_actions, n_features), float64
    bias: bool  # the last column is the constant feature's
    fingerprint: str
    arbitration: np.ndarray | None = None  # (rows, n_features) float64 (module docstring)


@dataclass(frozen=True)
class WeightsFile:
    actions: tuple[str, ...]
    modules: dict[str, ModuleWeights]
    joint: bool = False  # blocks of one monolithic Q (absent in the header: False)
    arbitrator: str | None = None  # whose arbitration weights the modules hold, if any


def save_weights(
    path: Path,
    actions: tuple[str, ...],
    modules: list[ModuleWeights],
    *,
    joint: bool = False,
    arbitrator: str | None = None,
) -> None:
    """arbitrator: names the modules' arbitration weights; required with them."""
    extra = [m for m in modules if m.arbitration is not None]
    if extra and (arbitrator is None or len(extra) != len(modules)):
        raise ValueError("arbitration weights need every module's and the arbitrator's name")
    header = {
        "format": FORMAT,
        "actions": list(actions),
        "modules": [
            {
                "name": m.name,
                "bias": m.bias,
                "fingerprint": m.fingerprint,
                "shape": list(m.weights.shape),
                **(
                    {"arbitration_shape": list(m.arbitration.shape)}
                    if m.arbitration is not None
                    else {}
                ),  # fmt: skip
            }
            for m in modules
        ],
    }
    if joint:  # only then: every other file stays byte-identical to the format's first form
        header["joint"] = True
    if extra:  # likewise
        header["arbitrator"] = arbitrator
    arrays = {f"w_{m.name}": np.asarray(m.weights, dtype=np.float64) for m in modules}
    for m in extra:
        arrays[f"a_{m.name}"] = np.asarray(m.arbitration, dtype=np.float64)
    write_bytes(path, archive_bytes(header, arrays))


def archive_bytes(header: dict, arrays: dict[str, np.ndarray]) -> bytes:
    """An `.npz` of plain arrays plus `header` as a JSON entry: the on-disk form of
    weights files and checkpoints. Loading one never unpickles anything."""
    buf = io.BytesIO()
    np.savez(buf, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)
    return buf.getvalue()


MAX_ENTRY_BYTES = 256 * 2**20
"""The most data one archive entry may declare. A qd agent's largest array is one
module's (actions x features) float64 matrix: the thesis's 6 x 72 is 3.4 kB, and even a
grid of a million features with 32 actions is 256 MB. An entry declaring more is not
one of ours; a deflated `.npz` can declare gigabytes in a few kB, so the bound is checked
on the entry's header, before any of its data is read."""

MAX_HEADER_BYTES = 16 * 2**20  # the JSON header entry: a checkpoint's is a few kB

_KINDS = "biuf"  # bool, signed and unsigned integers, floats: all an archive holds


def _read_entry(zf: zipfile.ZipFile, member: str) -> np.ndarray:
    """One `.npy` member, its header checked (version, dtype, shape, size) first."""
    with zf.open(member) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"entry {member!r}: .npy version {version} not supported")
        if dtype.hasobject:
            raise ValueError("allow_pickle")  # named as a pickled entry below
        if dtype.kind not in _KINDS or dtype.fields is not None:
            raise ValueError(f"entry {member!r}: dtype {dtype} is not a plain number type")
        limit = MAX_HEADER_BYTES if member == "header.npy" else MAX_ENTRY_BYTES
        size = dtype.itemsize * math.prod(shape)
        if size > limit:
            raise ValueError(
                f"entry {member!r}: shape {list(shape)} of {dtype} is {size:,} bytes, "
                f"more than the {limit:,} bytes qd allows"
            )
        f.seek(0)  # read_array reads the header again, then exactly `size` bytes
        arr = np.lib.format.read_array(f, allow_pickle=False)
    if arr.shape != tuple(shape):
        raise ValueError(f"entry {member!r}: truncated")
    return arr


def read_archive(path: Path, what: str) -> tuple[dict, dict[str, np.ndarray]]:
    """The header and arrays of an `archive_bytes` file whose header format is `what`
    (e.g. "qd-weights/1"); a file that is not one is refused with one line. Each entry's
    header is checked before its data is read (`MAX_ENTRY_BYTES`); nothing unpickles."""
    kind = what.split("/")[0].removeprefix("qd-")
    try:
        with open(path, "rb") as f:
            if f.read(4) != b"PK\x03\x04":  # every .npz is a zip archive
                raise ValueError("not an .npz archive")
        with zipfile.ZipFile(path) as zf:
            members = [n for n in zf.namelist() if n.endswith(".npy")]
            if "header.npy" not in members:
                raise KeyError("header")
            raw = _read_entry(zf, "header.npy")
            if raw.dtype != np.uint8 or raw.ndim != 1:
                raise ValueError("the header entry is not text")
            header = json.loads(raw.tobytes().decode())
            if not isinstance(header, dict) or header.get("format") != what:
                found = header.get("format") if isinstance(header, dict) else None
                raise ValueError(f"format {found!r}, expected {what!r}")
            arrays = {n[:-4]: _read_entry(zf, n) for n in members if n != "header.npy"}
    except OSError as err:
        raise QdError(f"{path}: cannot read the {kind} file ({err.strerror or err})") from None
    except (ValueError, KeyError, zipfile.BadZipFile, EOFError, RecursionError) as err:
        if isinstance(err, KeyError):
            reason = "no header entry"
        elif isinstance(err, json.JSONDecodeError | UnicodeDecodeError | RecursionError):
            reason = "the header is not JSON"
        elif "allow_pickle" in str(err):  # numpy's hint for pickled entries: never taken
            reason = "an entry holds pickled Python objects, which qd never loads"
        else:
            reason = _one_line(str(err))
        raise QdError(f"{path}: corrupt {kind} file ({reason})") from None
    return header, arrays


def _one_line(text: str) -> str:
    first = text.strip().splitlines()[0] if text.strip() else "unreadable"
    return first if len(first) <= 200 else first[:197] + "..."


def load_weights(path: Path) -> WeightsFile:
    path = Path(path)
    if not path.is_file():
        raise QdError(f"{path}: no such weights file")
    header, arrays = read_archive(path, FORMAT)
    try:
        modules = {}
        for m in header["modules"]:
            w = np.asarray(arrays[f"w_{m['name']}"], dtype=np.float64)
            if list(w.shape) != m["shape"] or w.shape[0] != len(header["actions"]):
                raise ValueError(f"module {m['name']}: matrix shape {w.shape} is inconsistent")
            extra = None
            if "arbitration_shape" in m:
                extra = np.asarray(arrays[f"a_{m['name']}"], dtype=np.float64)
                if list(extra.shape) != m["arbitration_shape"] or extra.ndim != 2 or (
                    extra.shape[1] != w.shape[1]
                ):  # fmt: skip
                    raise ValueError(f"module {m['name']}: arbitration shape {extra.shape}")
            modules[m["name"]] = ModuleWeights(
                m["name"], w, bool(m["bias"]), m["fingerprint"], extra
            )
        actions = tuple(header["actions"])
        joint = header.get("joint", False)
        if not isinstance(joint, bool):
            raise ValueError(f"joint must be true or false, got {joint!r}")
        arbitrator = header.get("arbitrator")
        with_extra = [m.arbitration is not None for m in modules.values()]
        if arbitrator is not None and (not isinstance(arbitrator, str) or not all(with_extra)):
            raise ValueError(f"arbitrator {arbitrator!r} without every module's weights")
        if arbitrator is None and any(with_extra):
            raise ValueError("arbitration weights without their arbitrator")
    except (ValueError, KeyError, TypeError) as err:
        raise QdError(f"{path}: corrupt weights file ({err})") from None
    return WeightsFile(actions, modules, joint, arbitrator)


def check_compatible(
    file: WeightsFile, path: Path, actions: tuple[str, ...], module: ModuleConfig
) -> ModuleWeights:
    """The stored weights of `module.name`, refused with one line if the layouts differ."""
    if file.actions != tuple(actions):
        raise QdError(
            f"{path}: weights were trained with actions {list(file.actions)}, "
            f"the config has {list(actions)}"
        )
    if module.name not in file.modules:
        raise QdError(
            f"{path}: no weights for module {module.name!r} "
            f"(it has {', '.join(file.modules) or 'none'})"
        )
    stored = file.modules[module.name]
    if stored.fingerprint != module_fingerprint(actions, module):
        raise QdError(
            f"{path}: module {module.name!r} was trained with a different feature "
            "grid than the config's (incompatible weights)"
        )
    return stored


def transfer_weights(
    src: np.ndarray,
    src_bias_index: int | None,
    dst_n_features: int,
    dst_bias_index: int | None,
    *,
    fill: float = 0.0,
) -> np.ndarray:
    """Re-lay one module's weights from a source feature layout into a destination one.

    Finetuning starts the combined agent from pretrained single-module agents. Both
    layouts are "the module's grid features in the same order, plus optionally one
    constant bias feature at some column"; only the bias differs: pretraining uses it
    (thesis 6.3), the combined agent may not.

    src: (n_actions, n_src) weights; src_bias_index: its bias column or None.
    dst_n_features: the destination's feature count; dst_bias_index: its bias column or None.
    fill: the destination bias weights when the source has no bias column. 0 keeps every
        Q value of the source exactly (a weight on an always-on feature shifts Q).
    Returns a new float64 array (n_actions, dst_n_features): the grid columns copied in
    order, the source's bias column moved to dst_bias_index (kept) or dropped.
    Raises QdError when the grid parts have different sizes.
    """
    src = np.asarray(src, dtype=np.float64)
    if src.ndim != 2:
        raise QdError(f"pretrained weights must be 2-D (actions, features), got shape {src.shape}")
    n_actions, n_src = src.shape
    sb = normalise_bias_index(src_bias_index, n_src, "source weights")
    db = normalise_bias_index(dst_bias_index, dst_n_features, "destination layout")
    src_grid = n_src - (sb is not None)
    dst_grid = dst_n_features - (db is not None)
    if src_grid != dst_grid:
        raise QdError(
            f"pretrained weights have {src_grid} grid features (+bias: {sb is not None}), "
            f"the agent's module expects {dst_grid} (+bias: {db is not None})"
        )
    grid = src if sb is None else np.delete(src, sb, axis=1)
    if db is None:
        return np.ascontiguousarray(grid)
    bias = src[:, sb] if sb is not None else np.full(n_actions, float(fill))
    return np.insert(grid, db, bias, axis=1)


def load_arbitration_weights(
    path: Path, cfg: Config, modules: list[Module], rows: int
) -> list[np.ndarray] | None:
    """The arbitration weights of `modules` from a weights file, converted to each
    module's layout as `load_init_weights` converts its Q weights; None (the agent's
    own start) unless the file holds those of cfg's arbitrator for exactly these modules
    in this order with `rows` rows each (module docstring)."""
    file = load_weights(path)
    names = [m.name for m in modules]
    if file.arbitrator != cfg.agent.arbitrator or list(file.modules) != names:
        return None
    out = []
    for m in modules:
        stored = check_compatible(file, path, cfg.game.actions, cfg.modules[m.name])
        assert stored.arbitration is not None  # load_weights: every module's, or none
        if stored.arbitration.shape[0] != rows:
            return None
        src_bias = stored.weights.shape[1] - 1 if stored.bias else None
        out.append(
            transfer_weights(stored.arbitration, src_bias, m.n_features, m.layout.bias_index)
        )
    return out


def load_init_weights(path: Path, cfg: Config, modules: list[Module]) -> list[np.ndarray]:
    """Weights for `modules` from a weights file, checked against the config and
    converted to each module's layout (the pretrain bias column dropped or kept)."""
    file = load_weights(path)
    if file.joint and cfg.agent.arbitrator != "monolithic":
        raise QdError(
            f"{path}: weights of a monolithic agent (blocks of one joint Q, not per-module "
            f"values); only agent.arbitrator = 'monolithic' can start from or play them, "
            f"the config has {cfg.agent.arbitrator!r}"
        )
    out = []
    for m in modules:
        stored = check_compatible(file, path, cfg.game.actions, cfg.modules[m.name])
        src_bias = stored.weights.shape[1] - 1 if stored.bias else None
        out.append(transfer_weights(stored.weights, src_bias, m.n_features, m.layout.bias_index))
    return out
