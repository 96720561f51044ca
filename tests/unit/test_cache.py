"""Kinematics parse cache: cached loads equal uncached ones, edits invalidate, corruption heals."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from factories import compose_cfg

from surgact.data import jigsaws, jigsaws_format
from surgact.data.cache import ArrayCache, cache_key
from surgact.data.jigsaws import JigsawsSource
from surgact.data.jigsaws_format import N_COLUMNS
from surgact.errors import DataError

K, KC = ["kinematics"], ["kinematics", "context"]


def _source(root: Path, cache_dir: Path | None) -> JigsawsSource:
    return JigsawsSource(
        root=str(root / "JIGSAWS"),
        compass_root=str(root / "COMPASS"),
        cache_dir=None if cache_dir is None else str(cache_dir),
    )


def _assert_same(a: list, b: list) -> None:
    assert [t.name for t in a] == [t.name for t in b]
    for x, y in zip(a, b, strict=True):
        assert x.kinematics.dtype == y.kinematics.dtype == np.float32
        np.testing.assert_array_equal(x.kinematics, y.kinematics)
        np.testing.assert_array_equal(x.gestures, y.gestures)
        if x.context is not None or y.context is not None:
            np.testing.assert_array_equal(x.context, y.context)
        assert (x.user, x.skill, x.sources) == (y.user, y.skill, y.sources)


@pytest.fixture
def data(jigsaws_mini: Path, tmp_path: Path) -> Path:
    """A private copy of the mini fixture (tests edit files in it)."""
    root = tmp_path / "data"
    shutil.copytree(jigsaws_mini, root)
    return root


def _entries(cache: Path) -> list[Path]:
    return sorted(cache.glob("*.npz"))


def test_cached_equals_uncached(data: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    plain = _source(data, None).load(KC)
    filled = _source(data, cache).load(KC)  # parses and writes the entries
    assert len(_entries(cache)) == len(plain)
    assert not list(cache.glob("*.tmp"))  # temp files were renamed into place
    reused = _source(data, cache).load(KC)  # read back from the cache
    _assert_same(plain, filled)
    _assert_same(plain, reused)


def test_cache_is_used(data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cache = tmp_path / "cache"
    _source(data, cache).load(K)

    def fail(path: object) -> np.ndarray:
        raise AssertionError(f"parsed {path} despite a cache entry")

    monkeypatch.setattr(jigsaws, "read_kinematics", fail)
    assert len(_source(data, cache).load(K)) == 4


def test_fingerprint_ignores_cache(data: Path, tmp_path: Path) -> None:
    src = _source(data, tmp_path / "cache")
    before = _source(data, None).fingerprint(KC)
    src.load(KC)
    assert src.fingerprint(KC) == before == _source(data, None).fingerprint(KC)


def test_edit_invalidates_entry(data: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    src = _source(data, cache)
    name = src.trial_names()[0]
    kin = src.kinematics_path(name)
    first = src.load(K)[0].kinematics
    old_key = cache_key(kin)
    # new content of the same size (first value's digit changed), mtime moved forward
    text = kin.read_bytes()
    i = next(j for j, c in enumerate(text) if chr(c).isdigit() and chr(c) != "7")
    kin.write_bytes(text[:i] + b"7" + text[i + 1 :])
    st = kin.stat()
    os.utime(kin, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    assert kin.stat().st_size == len(text) and cache_key(kin) != old_key
    edited = src.load(K)[0].kinematics
    np.testing.assert_array_equal(edited, jigsaws_format.read_kinematics(kin))
    assert not np.array_equal(edited, first)
    assert (cache / f"{cache_key(kin)}.npz").is_file()
    _assert_same(_source(data, None).load(K), _source(data, cache).load(K))


def _store(path: Path, array: np.ndarray, **more: np.ndarray) -> None:
    """Overwrite a cache entry with ``array`` (and ``more`` members), as a careless edit would."""
    with open(path, "wb") as handle:
        np.savez(handle, array=array, **more)


def _edit(path: Path, change) -> None:
    """Change an entry's values in place, keeping its shape and its recorded sha256."""
    with np.load(path) as stored:
        array, recorded = stored["array"], stored["sha256"]
    _store(path, np.ascontiguousarray(change(array), dtype=np.float32), sha256=recorded)


@pytest.mark.parametrize(
    "damage",
    [
        pytest.param(lambda p: p.write_bytes(b""), id="empty"),
        pytest.param(lambda p: p.write_bytes(p.read_bytes()[:100]), id="truncated"),
        pytest.param(lambda p: p.write_bytes(b"not an npy file\n" * 10), id="garbage"),
        pytest.param(lambda p: _store(p, np.zeros((3, 5), np.float32)), id="wrong-shape"),
        pytest.param(lambda p: _store(p, np.zeros((3, N_COLUMNS))), id="wrong-dtype"),
        pytest.param(lambda p: _store(p, np.array([{"a": 1}])), id="pickled"),
        pytest.param(lambda p: _edit(p, lambda a: a + 1), id="edited-same-shape"),
        pytest.param(lambda p: _edit(p, lambda a: a[::-1]), id="rows-reordered"),
        pytest.param(lambda p: _edit(p, lambda a: np.round(a, 2)), id="rounded"),
        pytest.param(lambda p: _store(p, np.zeros((3, N_COLUMNS), np.float32)), id="no-hash"),
    ],
)
def test_corrupt_entry_is_rewritten(data: Path, tmp_path: Path, damage) -> None:
    cache = tmp_path / "cache"
    plain = _source(data, None).load(K)
    _source(data, cache).load(K)
    src = _source(data, cache)
    entry = cache / f"{cache_key(src.kinematics_path(plain[0].name))}.npz"
    assert entry.is_file()
    damage(entry)
    _assert_same(plain, src.load(K))  # no crash, the damaged entry not served but parsed again
    with np.load(entry) as stored:  # and rewritten
        np.testing.assert_array_equal(stored["array"], plain[0].kinematics)


def test_parse_errors_are_not_cached(data: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    kin = _source(data, None).kinematics_path("Suturing_B001")
    kin.write_bytes(b"1 2 3\n")
    with pytest.raises(DataError, match="3 columns, expected 76"):
        _source(data, cache).load(K)
    assert not _entries(cache)


def test_missing_source_and_unwritable_cache(tmp_path: Path) -> None:
    cache = ArrayCache(tmp_path / "cache", N_COLUMNS)
    with pytest.raises(DataError, match="kinematics file not found"):
        cache.load(tmp_path / "missing.txt", jigsaws_format.read_kinematics)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    src = tmp_path / "k.txt"
    src.write_text(" ".join(["0.5"] * N_COLUMNS) + "\n")
    with pytest.warns(UserWarning, match="could not write cache entry"):
        out = ArrayCache(blocker / "sub", N_COLUMNS).load(src, jigsaws_format.read_kinematics)
    np.testing.assert_array_equal(out, jigsaws_format.read_kinematics(src))


def test_cache_dir_does_not_change_the_config_key(tmp_path):

    from surgact.experiment.loop import config_key

    base = ["data=jigsaws", "data.root=/data", f"output_dir={tmp_path}"]
    plain = compose_cfg(*base)
    cached = compose_cfg(*base, f"data.cache_dir={tmp_path / 'c'}")
    other = compose_cfg(*base, "seed=1")
    assert config_key(plain) == config_key(cached)
    assert config_key(plain) != config_key(other)
