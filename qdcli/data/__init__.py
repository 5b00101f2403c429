"""What ships inside the package: the experiment configs and the maps.

In the source tree these are the top-level folders `experiments/` (configs) and `maps/`
(map sources and built WADs), the layout the project fixes. pyproject.toml maps them onto
the packages `qdcli.data.experiments` and `qdcli.data.maps`, so a wheel carries them
inside `qdcli/data/` and an editable install reads them in place. Code finds them only
through these functions (importlib.resources), never relative to a source file.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

from qdcli.errors import QdError


def _folder(package: str) -> Path:
    found = files(package)
    if not isinstance(found, Path):  # e.g. a zipped install: no real files to hand out
        raise QdError(f"{package}: package data is not a folder on disk ({found})")
    return found


def experiments_dir() -> Path:
    """The shipped experiment configs (`<name>.toml`)."""
    return _folder("qdcli.data.experiments")


def maps_dir() -> Path:
    """The shipped map sources (`<name>.toml`) and their built WADs (`<name>.wad`)."""
    return _folder("qdcli.data.maps")


def data_root() -> Path:
    """The folder holding `experiments/` and `maps/`: the repository root in a source
    checkout, `qdcli/data/` in an installed wheel."""
    return maps_dir().parent


def config_names() -> tuple[str, ...]:
    """Names of the shipped configs (`thesis`, `quick`, ...), sorted."""
    return tuple(sorted(p.stem for p in experiments_dir().glob("*.toml")))


def shipped_config(name: str) -> Path:
    """The file of shipped config `name`; one QdError line listing the names otherwise."""
    path = experiments_dir() / f"{name}.toml"
    if not path.is_file():
        raise QdError(
            f"{name!r}: no such config file or shipped config "
            f"(shipped: {', '.join(config_names())}; or give a path to a .toml file)"
        )
    return path


def map_source_names(folder: Path | None = None) -> tuple[str, ...]:
    """The maps whose sources (`<name>.toml`) are in `folder` (default: the shipped
    maps), sorted: maps are an open set, whatever sources a folder holds."""
    return tuple(sorted(p.stem for p in Path(folder or maps_dir()).glob("*.toml")))


def _shipped_files() -> list[tuple[Path, str]]:
    """(file, its path under a copy's folder) of every config, map source and WAD."""
    out = [(p, f"experiments/{p.name}") for p in sorted(experiments_dir().glob("*.toml"))]
    for pattern in ("*.toml", "*.wad"):
        out += [(p, f"maps/{p.name}") for p in sorted(maps_dir().glob(pattern))]
    return out


def write_copies(dest: Path) -> list[Path]:
    """Copy the shipped configs and maps to dest/experiments/ and dest/maps/ (the same
    layout, so the copied configs' `../maps/` paths find the copied maps). Refuses,
    before writing anything, when any of those files exists, or is a link (even a
    dangling one), or `experiments/` or `maps/` is a link: a copy writes only inside
    DEST. Returns the files written."""
    dest = Path(dest)
    plan = [(src, dest / rel) for src, rel in _shipped_files()]
    for folder in ("experiments", "maps"):
        if (dest / folder).is_symlink():
            raise QdError(f"{dest / folder}: a symbolic link; qd init writes only real folders")
    taken = [to for _, to in plan if to.exists() or to.is_symlink()]
    if taken:
        more = f" (and {len(taken) - 1} more)" if len(taken) > 1 else ""
        raise QdError(f"{taken[0]} already exists{more}; qd init never overwrites a file")
    try:
        for src, to in plan:
            to.parent.mkdir(parents=True, exist_ok=True)
            # O_EXCL: a link planted between the check and the write is not followed.
            fd = os.open(to, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
            with os.fdopen(fd, "wb") as f:
                f.write(src.read_bytes())
    except OSError as err:
        raise QdError(f"{err.filename or dest}: cannot write ({err.strerror})") from None
    return [to for _, to in plan]
