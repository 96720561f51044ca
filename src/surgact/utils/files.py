"""The door to every file surgact reads or writes: the rules live here, once.

- Reading: only regular files (:func:`read_regular`); a FIFO, socket, device or folder named as
  a file is refused in one line (opened non-blocking: a FIFO never hangs), and so is a file larger
  than the reader's cap (``/dev/zero`` or a huge file never fills memory). Text is strict UTF-8
  (:func:`read_text`); JSON is nested at most :data:`MAX_JSON_DEPTH` deep, gives no key twice
  in one object and, when the reader gives a schema, is typed (:func:`read_json`: a field of
  the wrong type is one line naming the file and the field).
- Roots: a path read or written under a root (a run folder, a data root, an output folder) must
  stay inside it once links are resolved (:func:`within`); names taken from settings or JSON
  fields stay plain (:func:`plain_name`, :func:`inside`).
- Writing: every file is written atomically (:func:`write_atomic`: a temporary ``.<name>.*.tmp``
  in the same folder, flushed, then ``os.replace``; :func:`write_once` links it into place and so
  never replaces an existing file), so a crash or a full disk never leaves half a file; it gets
  the mode a plain ``open`` would give it (0644 under umask 022), not ``mkstemp``'s 0600. The
  temporaries a killed writer left behind are removed when the folder is next opened for writing
  (:func:`clean_temporaries`).
"""

from __future__ import annotations

import json
import os
import re
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from surgact.errors import ConfigError, DataError

_UNSAFE = re.compile(r"[^A-Za-z0-9_.+-]")
# Caps of what one read may take: JSON records and text files, binary data files.
MAX_JSON_BYTES = 256 * 2**20
MAX_FILE_BYTES = 4 * 2**30
MAX_JSON_DEPTH = 64
# Deepest folder a walk below a root descends into.
MAX_WALK_DEPTH = 64
TEMPORARY = re.compile(r"^\..+\.tmp$")  # write_atomic's and the checkpoint writer's temporaries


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


# ----- roots ----------------------------------------------------------------------------------
def within(root: str | Path, path: str | Path, what: str = "file") -> Path:
    """``path`` with its links resolved, when that lies inside ``root`` (links resolved too);
    DataError naming ``path`` and where it leads otherwise (a link to another folder, ``..``).
    A relative ``path`` is a name inside ``root``, unless ``root`` is relative too and ``path``
    was built from it (``root / name``: then both are relative to the working folder, as
    ``--run outputs/x`` and its ``outputs/x/folds/...`` are)."""
    base = Path(root).resolve()
    given, start = Path(path), Path(root)
    if given.is_absolute():
        target = given
    elif not start.is_absolute() and given.parts[: len(start.parts)] == start.parts:
        target = Path(os.path.abspath(given))
    else:
        target = base / given
    real = target.resolve()
    if real != base and base not in real.parents:
        how = "a link" if real != Path(os.path.abspath(target)) else "a path"
        raise DataError(target, f"{what}: {how} that leads outside its folder {base} (to {real})")
    return real


def check_tree(root: str | Path, what: str = "run folder") -> None:
    """DataError when any link below ``root`` (not followed) leads outside it, or the tree is
    deeper than :data:`MAX_WALK_DEPTH`: what is written into the folder stays in it. A hard
    link counts too: a regular file with more names than the tree holds shares its content with
    a file elsewhere, which a file written in place (``train.log``, a logger's ``metrics.csv``,
    ``mlflow.db``) would change."""
    names_of: dict[tuple[int, int], list[Path]] = {}
    for folder, names in walk(root):
        for name in names:
            path = folder / name
            if path.is_symlink():
                within(root, path, f"inside the {what}")
                continue
            info = os.lstat(path)
            if stat.S_ISREG(info.st_mode) and info.st_nlink > 1:
                names_of.setdefault((info.st_dev, info.st_ino), []).append(path)
    for paths in names_of.values():
        links = os.lstat(paths[0]).st_nlink
        if links > len(paths):
            raise DataError(
                paths[0],
                f"inside the {what}: a hard link ({links} names, {len(paths)} of them in "
                f"{Path(root).resolve()}): it shares its content with a file outside the folder; "
                "replace it by a copy",
            )


def walk(
    root: str | Path, max_depth: int = MAX_WALK_DEPTH, deeper: str = "refuse"
) -> Iterator[tuple[Path, list[str]]]:
    """(folder, entry names) of ``root`` and every folder below it, sorted, links not followed,
    without recursion; a folder more than ``max_depth`` below ``root`` is one DataError
    (``deeper="refuse"``) or not entered (``"skip"``)."""
    root = Path(root)
    stack = [(root, 0)]
    while stack:
        folder, depth = stack.pop()
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError as error:
            raise DataError(folder, f"cannot list the folder ({error.strerror})") from None
        yield folder, [e.name for e in entries]
        inner = [Path(e.path) for e in reversed(entries) if e.is_dir(follow_symlinks=False)]
        if inner and depth >= max_depth:
            if deeper == "refuse":
                raise DataError(inner[-1], f"nested more than {max_depth} folders below {root}")
            continue
        stack += [(p, depth + 1) for p in inner]


def find(root: str | Path, pattern: str, max_depth: int = MAX_WALK_DEPTH) -> list[Path]:
    """Every entry below ``root`` (at most ``max_depth`` folders down) whose name matches the
    glob ``pattern``, links not followed, sorted; a deeper tree is refused as in :func:`walk`."""
    import fnmatch

    found = []
    for folder, names in walk(root, max_depth, "refuse" if max_depth else "skip"):
        found += [folder / n for n in names if fnmatch.fnmatchcase(n, pattern)]
    return sorted(found)


def clean_temporaries(root: str | Path, max_depth: int = MAX_WALK_DEPTH) -> list[Path]:
    """Remove the temporaries (``.<name>.*.tmp``) a killed writer left in ``root`` and the
    folders below it (at most ``max_depth`` down); the removed paths. Only regular files are
    removed, links are not followed."""
    removed: list[Path] = []
    if not Path(root).is_dir():
        return removed
    for folder, names in walk(root, max_depth, "refuse" if max_depth else "skip"):
        for name in names:
            path = folder / name
            if TEMPORARY.match(name) and path.is_file() and not path.is_symlink():
                path.unlink(missing_ok=True)
                removed.append(path)
    return removed


# ----- reading --------------------------------------------------------------------------------
def read_regular(
    path: str | Path,
    what: str = "data",
    max_bytes: int = MAX_FILE_BYTES,
    root: str | Path | None = None,
) -> bytes:
    """The bytes of the regular file ``path``; DataError (path + problem) when it is missing, is
    anything else (folder, FIFO, socket, device), is larger than ``max_bytes`` or (``root``
    given) leads outside ``root``. Opened non-blocking: a FIFO never hangs."""
    path = Path(path)
    if root is not None:
        within(root, path, f"{what} file")
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise DataError(path, f"{what} file not found") from None
    except IsADirectoryError:
        raise DataError(path, f"expected a {what} file, found a folder") from None
    except OSError as error:
        raise DataError(path, f"cannot open the {what} file ({error.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise DataError(path, f"expected a regular {what} file, found {_kind(info.st_mode)}")
        if info.st_size > max_bytes:
            raise DataError(path, f"{what} file of {info.st_size} bytes, more than {max_bytes}")
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(max_bytes + 1)
        if len(data) > max_bytes:  # grew while read
            raise DataError(path, f"{what} file of more than {max_bytes} bytes")
        return data
    finally:
        os.close(fd)


def check_regular(path: str | Path, what: str = "data", max_bytes: int = MAX_FILE_BYTES) -> None:
    """DataError unless ``path`` is a regular file (symlinks followed) of at most ``max_bytes``
    (for a library that opens it itself, e.g. ``np.load``); never opens it."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise DataError(path, f"{what} file not found") from None
    if not stat.S_ISREG(info.st_mode):
        raise DataError(path, f"expected a regular {what} file, found {_kind(info.st_mode)}")
    if info.st_size > max_bytes:
        raise DataError(path, f"{what} file of {info.st_size} bytes, more than {max_bytes}")


def decode_utf8(data: bytes, path: str | Path, what: str = "text") -> str:
    """``data`` as strict UTF-8; DataError naming the first bad byte's offset otherwise."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise DataError(
            path, f"{what} file is not UTF-8 text (byte {error.start}: {data[error.start]:#04x})"
        ) from None


def read_text(
    path: str | Path,
    what: str = "text",
    max_bytes: int = MAX_JSON_BYTES,
    root: str | Path | None = None,
) -> str:
    """A regular file's text, strict UTF-8 (see :func:`read_regular`)."""
    return decode_utf8(read_regular(path, what, max_bytes, root), path, what)


_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)


def json_depth(text: str) -> int:
    """How deep ``text``'s arrays and objects nest (strings skipped), counted without recursion."""
    import numpy as np

    codes = np.frombuffer(_JSON_STRING.sub("", text).encode("utf-8"), dtype=np.uint8)
    opens = (codes == ord("[")) | (codes == ord("{"))
    closes = (codes == ord("]")) | (codes == ord("}"))
    steps = opens.astype(np.int32) - closes
    return int(np.cumsum(steps).max(initial=0))


class _DuplicateKey(Exception):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object as a dict; a key given twice is refused (``json`` would keep the last one
    silently, another reader the first: ``{"folds": [...], "folds": [...]}`` is ambiguous)."""
    value = dict(pairs)
    if len(value) != len(pairs):
        seen: set[str] = set()
        twice = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise _DuplicateKey(twice)
    return value


def parse_json(text: str, path: str | Path, what: str = "JSON", schema: Any = None) -> Any:
    """``text`` parsed as JSON of at most :data:`MAX_JSON_DEPTH` levels and, with ``schema`` (a
    pydantic model or type), checked against it: DataError (path + problem) otherwise."""
    depth = json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise DataError(path, f"{what} file nested {depth} levels deep (at most {MAX_JSON_DEPTH})")
    try:
        value = json.loads(text, object_pairs_hook=_unique_keys)
    except _DuplicateKey as error:
        raise DataError(
            path,
            f"{what} file: key {error.args[0]!r} given twice in one object (which one "
            "counts depends on the reader)",
        ) from None
    except (ValueError, RecursionError) as error:
        raise DataError(path, f"unreadable {what} file ({error})") from None
    if schema is not None:
        check_schema(value, schema, path, what)
    return value


def check_schema(value: Any, schema: Any, path: str | Path, what: str) -> None:
    """DataError naming ``path`` and the first field of ``value`` that does not fit ``schema``."""
    from pydantic import TypeAdapter, ValidationError

    try:
        TypeAdapter(schema).validate_python(value)
    except ValidationError as error:
        first = error.errors()[0]
        got = type(first.get("input")).__name__
        if not first["loc"]:
            raise DataError(
                path, f"not a {what} file (expected a JSON object, found {got})"
            ) from None
        field = ".".join(str(p) for p in first["loc"])
        message = str(first["msg"])
        if first["type"] == "missing":
            raise DataError(path, f"{what} file: field {field!r} is missing") from None
        if message.startswith("Input should be "):
            message = "should be " + message.removeprefix("Input should be ")
        else:
            message = message[0].lower() + message[1:]
        raise DataError(path, f"{what} file: field {field!r} {message} (found {got})") from None


def read_json(
    path: str | Path,
    what: str = "JSON",
    schema: Any = None,
    max_bytes: int = MAX_JSON_BYTES,
    root: str | Path | None = None,
) -> Any:
    """A regular file's JSON: capped in size and depth, strict UTF-8, typed by ``schema``."""
    return parse_json(read_text(path, what, max_bytes, root), path, what, schema)


# ----- writing --------------------------------------------------------------------------------
def _not_a_folder(folder: Path) -> tuple[Path, str] | None:
    """The first of ``folder`` and its parents that exists as something else than a folder (a
    file, a FIFO, a device, a link to one), and what it is; None when there is none."""
    for place in (*reversed(folder.parents), folder):
        if os.path.lexists(place) and not place.is_dir():
            mode = os.lstat(place).st_mode
            kind = "a file" if stat.S_ISREG(mode) else _kind(mode)
            if stat.S_ISLNK(mode):
                kind = "a link to no folder"
            return place, kind
    return None


def _make_folder(folder: Path) -> None:
    """``folder`` and its parents; one that exists as something else (a FIFO, a file) is a
    one-line error naming it."""
    found = _not_a_folder(folder)
    if found is not None:
        raise DataError(found[0], f"should be a folder but is {found[1]}")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise DataError(folder, f"cannot create the folder ({error.strerror})") from None


def check_folder(folder: str | Path, setting: str) -> None:
    """ConfigError naming ``setting`` unless ``folder`` is a folder or can be made one: neither
    it nor a parent exists as a file, a FIFO, a device (``--out /dev/null``, ``--out
    results.json``). Checked before a command computes anything; :func:`make_folder` makes it."""
    found = _not_a_folder(Path(folder))
    if found is not None:
        place, kind = found
        where = "" if place == Path(folder) else f" ({place} is {kind})"
        shown = kind if place == Path(folder) else "not a folder"
        raise ConfigError(f"{setting}={folder}: {shown}{where}; name a folder")


def make_folder(folder: str | Path, setting: str) -> Path:
    """``folder`` (and its parents) created when missing; ConfigError naming ``setting`` when
    it or a parent is something else (:func:`check_folder`) or cannot be created."""
    check_folder(folder, setting)
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"{setting}={folder}: cannot create it ({error.strerror})") from None
    return Path(folder)


def _temporary(path: Path, data: bytes | str) -> str:
    _make_folder(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        normal_mode(fd)
        with os.fdopen(fd, "wb") as handle:
            handle.write(data.encode("utf-8") if isinstance(data, str) else data)
            handle.flush()
            os.fsync(handle.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return tmp


def write_atomic(path: str | Path, data: bytes | str, root: str | Path | None = None) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and ``os.replace``:
    readers (and a resumed run) see the old file or the whole new one, never a part. With
    ``root``, a ``path`` that leads outside it (a link on the way) is refused first."""
    path = Path(path)
    if root is not None:
        within(root, path, "file to write")
    tmp = _temporary(path, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_once(path: str | Path, data: bytes | str, root: str | Path | None = None) -> Path:
    """Like :func:`write_atomic`, but never replaces a file: the temporary is linked into place
    (``os.link`` fails on an existing name), so a record once written stays as it was."""
    path = Path(path)
    if root is not None:
        within(root, path, "file to write")
    tmp = _temporary(path, data)
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise DataError(path, "exists already; a record is written once, never replaced") from None
    finally:
        Path(tmp).unlink(missing_ok=True)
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
