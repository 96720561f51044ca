"""On-disk cache of parsed per-trial arrays (the JIGSAWS kinematics text files).

An entry is ``<cache_dir>/<key>.npz`` where ``key`` is the sha256 of the source file's bytes plus
a format tag: the cache is keyed by content, so any edit of the source (even one that keeps its
size and modification time) gives a new key and a stale entry is never read. The entry records
the sha256 of its own array beside it, checked on every read: an entry edited in place (the same
shape, other values) is never served but reparsed and rewritten. Entries are written atomically
(a temporary file in the cache folder, then ``os.replace``); an unreadable or implausible entry
is ignored and rewritten. The cache only saves parsing time: what it returns is
exactly what the parser returned, and data fingerprints are always computed from the source files.
"""

from __future__ import annotations

import hashlib
import io
import os
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from surgact.errors import DataError
from surgact.utils.files import normal_mode, read_regular

# Bump when the parser's output changes (dtype, layout, validation): old entries are then unused.
FORMAT = "surgact-kinematics-v3"  # v3: .npz entries recording their array's sha256


def _digest(content: bytes) -> str:
    return hashlib.sha256(FORMAT.encode() + b"\0" + content).hexdigest()


def array_digest(array: np.ndarray) -> str:
    """sha256 of an array's dtype, shape and bytes (C order)."""
    array = np.ascontiguousarray(array)
    return hashlib.sha256(f"{array.dtype.str}{array.shape}".encode() + array.tobytes()).hexdigest()


def cache_key(path: str | Path) -> str | None:
    """The cache key of a source file: the digest of its content (None when it cannot be read
    as a regular file; the parser then reports the problem)."""
    try:
        return _digest(read_regular(path, "kinematics"))
    except DataError:
        return None


class ArrayCache:
    """Parsed arrays of source files, stored as ``.npz`` (array and its sha256) under ``root``.

    Args:
        root: cache folder (created on the first write).
        n_columns: expected width of every cached ``[T, n_columns]`` float32 array; an entry of
            another shape or dtype, or holding non-finite values, is treated as corrupt.
    """

    def __init__(self, root: str | Path, n_columns: int) -> None:
        self.root = Path(root)
        self.n_columns = n_columns

    def entry(self, path: str | Path) -> Path | None:
        """Where the entry of ``path`` lives (None when the source cannot be stat-ed)."""
        key = cache_key(path)
        return None if key is None else self.root / f"{key}.npz"

    def _valid(self, array: np.ndarray) -> bool:
        return (
            array.dtype == np.float32
            and array.ndim == 2
            and array.shape[0] > 0
            and array.shape[1] == self.n_columns
            and bool(np.isfinite(array).all())
        )

    def read(self, entry: Path) -> np.ndarray | None:
        """The cached array at ``entry``, or None when it is missing, unreadable or invalid."""
        try:
            data = io.BytesIO(read_regular(entry, "cache entry"))  # a FIFO or /dev/zero: refused
            with np.load(data, allow_pickle=False) as stored:
                array, recorded = stored["array"], str(stored["sha256"])
        except DataError:  # missing, or no regular file within the cap: parsed again
            return None
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, AttributeError):
            return None  # missing, or corrupt (truncated, not .npz, ...): reparsed and rewritten
        if not isinstance(array, np.ndarray) or not self._valid(array):
            return None
        if array_digest(array) != recorded:  # edited after it was written: never served
            return None
        return array

    def write(self, entry: Path, array: np.ndarray) -> None:
        """Store ``array`` at ``entry`` atomically; a failure only warns (the cache is optional)."""
        tmp: str | None = None
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.root, prefix=f".{entry.stem[:16]}-", suffix=".tmp")
            normal_mode(fd)
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, array=array, sha256=np.array(array_digest(array)))
            os.replace(tmp, entry)
            tmp = None
        except OSError as error:
            warnings.warn(f"{entry}: could not write cache entry ({error})", stacklevel=3)
        finally:
            if tmp is not None:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass

    def load(self, path: str | Path, parse: Callable[[Path], np.ndarray]) -> np.ndarray:
        """``parse(path)``, from the cache when an entry of the file's current content exists.

        The parser's errors propagate (nothing is cached for them). An entry is written only
        when the file's content did not change while it was parsed.
        """
        path = Path(path)
        before = cache_key(path)
        if before is None:
            return parse(path)  # missing or not a regular file: the parser reports it
        entry = self.root / f"{before}.npz"
        cached = self.read(entry)
        if cached is not None:
            return cached
        array = parse(path)
        if cache_key(path) == before:
            self.write(entry, array)
        return array
