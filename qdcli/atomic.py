"""Writing files so that a crash or a concurrent reader never sees half of one, and never
through a symbolic link: a results folder may be shared, and a link planted in a run
folder (`events.log -> ~/.bashrc`) must not make qd write to its target. Replaced files
are renamed into place (a rename replaces a link, never follows it); the few files qd
appends to or locks are opened with O_NOFOLLOW."""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def temp_beside(path: str | os.PathLike) -> Path:
    """A fresh temporary path in `path`'s folder with its suffix, for writers that need
    a file name (an encoder choosing the format by suffix); `publish` it when done."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    return Path(name)


def publish(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Give a finished temporary file the usual mode and rename it into place."""
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600
    os.replace(tmp, path)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` via a temporary file in the same folder and a rename: a
    failure (a full disk) leaves what was at `path` as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        publish(tmp, path)
    except OSError as err:  # a full or read-only disk: name the file meant, not the temp
        Path(tmp).unlink(missing_ok=True)
        raise OSError(err.errno, err.strerror, str(path)) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def remove_stale_temps(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporaries `write_bytes` leaves behind when killed mid-write
    (`.<name>.<random>.tmp`) in `folder` and its subfolders (not through a linked one);
    only call it while no other writer can be writing there (a run's lock)."""
    folder = Path(folder)
    places = [folder, *(d for d in folder.iterdir() if d.is_dir() and not d.is_symlink())]
    removed = []
    for place in places:
        for path in place.glob(".*.tmp"):
            if path.is_symlink() or path.is_file():  # a link is removed, never followed
                path.unlink(missing_ok=True)
                removed.append(path)
    return removed


def open_no_follow(path: str | os.PathLike, flags: int, mode: int = 0o644) -> int:
    """`os.open` that refuses a symbolic link at `path` (OSError ELOOP, "not followed")."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, mode)
    except OSError as err:
        if err.errno == errno.ELOOP:  # O_NOFOLLOW's answer for a link
            raise OSError(errno.ELOOP, "a symbolic link, not followed", str(path)) from None
        raise


def append_line(path: str | os.PathLike, line: str) -> None:
    """Append `line` and a newline to `path` (created if missing), never through a link."""
    fd = open_no_follow(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
    try:
        os.write(fd, (line + "\n").encode())
    finally:
        os.close(fd)
