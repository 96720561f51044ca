"""The file rules every reader and writer of surgact follows.

- Reading from a data root: only regular files (:func:`read_regular`). A FIFO, socket or device
  named like a data file is refused in one line instead of blocking the reader.
- Writing: every file is written atomically (:func:`write_atomic`: a temporary file in the same
  folder, flushed, then ``os.replace``), so a crash or a full disk never leaves half a file; it
  gets the mode a plain ``open`` would give it (0644 under umask 022), not ``mkstemp``'s 0600.
- File names taken from settings or JSON fields stay inside their folder (:func:`inside`,
  :func:`plain_name`).
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
from pathlib import Path

from surgact.errors import ConfigError, DataError

_UNSAFE = re.compile(r"[^A-Za-z0-9_.+-]")


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISDIR, "a folder"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def umask_mode() -> int:
    """``0o666`` less the process umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def normal_mode(target: int | str | Path) -> None:
    """Give an open file descriptor or a path the umask's default mode."""
    if isinstance(target, int):
        os.fchmod(target, umask_mode())
    else:
        os.chmod(target, umask_mode())


def read_regular(path: str | Path, what: str = "data") -> bytes:
    """The bytes of the regular file ``path``; DataError (path + problem) when it is missing or
    is anything else (folder, FIFO, socket, device). Opened non-blocking: a FIFO never hangs."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise DataError(path, f"{what} file not found") from None
    except IsADirectoryError:
        raise DataError(path, f"expected a {what} file, found a folder") from None
    except OSError as error:
        raise DataError(path, f"cannot open the {what} file ({error.strerror})") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise DataError(path, f"expected a regular {what} file, found {_kind(mode)}")
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=False) as handle:
            return handle.read()
    finally:
        os.close(fd)


def check_regular(path: str | Path, what: str = "data") -> None:
    """DataError unless ``path`` is a regular file (symlinks followed); never opens it."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise DataError(path, f"{what} file not found") from None
    if not stat.S_ISREG(mode):
        raise DataError(path, f"expected a regular {what} file, found {_kind(mode)}")


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``:
    readers (and a resumed run) see the old file or the whole new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        normal_mode(fd)
        with os.fdopen(fd, "wb") as handle:
            handle.write(data.encode("utf-8") if isinstance(data, str) else data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def plain_name(text: str) -> str:
    """``text`` as one safe file-name part: characters other than letters, digits and ``_.+-``
    become ``_``, and a leading dot is dropped (no ``..``, no hidden files, no separators)."""
    name = _UNSAFE.sub("_", str(text)).lstrip(".")
    return name or "_"


def inside(folder: str | Path, name: str | Path, setting: str) -> Path:
    """``folder / name`` when it stays inside ``folder`` (after resolving ``..`` and links);
    ConfigError naming ``setting`` otherwise."""
    base = Path(folder).resolve()
    target = (base / name).resolve()
    if target != base and base not in target.parents:
        raise ConfigError(f"{setting}={str(name)!r}: leads outside its folder {folder}")
    return target


def probe_writable(folder: str | Path, setting: str) -> None:
    """ConfigError unless a file can really be created in ``folder`` (the nearest existing
    parent when it does not exist yet). Tried, not asked: ``os.access`` says yes to root even on
    a read-only mount or an immutable folder."""
    path = Path(folder)
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{setting}={path}: {existing} is a file, not a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".surgact-probe-", dir=existing)
    except OSError as error:
        raise ConfigError(
            f"{setting}={path}: cannot write into {existing} ({error.strerror})"
        ) from None
    os.close(fd)
    os.unlink(tmp)
