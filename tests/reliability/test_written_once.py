"""Folders claimed atomically; data, video and cache reads through the door's caps; extract
outputs and inferred-context inner records written once."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import pytest

from surgact.data.cache import ArrayCache
from surgact.data.video import _read_npy
from surgact.errors import ConfigError, DataError
from surgact.experiment.output import locked
from surgact.utils.files import check_regular


def test_a_folder_another_process_made_is_not_removed_by_a_failed_run(tmp_path: Path) -> None:
    made = tmp_path / "run"
    with pytest.raises(RuntimeError), locked(made):
        raise RuntimeError("refused")
    assert not made.exists()  # this run made it: removed again, empty
    made.mkdir()  # made by someone else before the run
    with pytest.raises(RuntimeError), locked(made):
        raise RuntimeError("refused")
    assert made.is_dir()


def test_cache_entries_that_are_no_regular_file_are_parsed_again(tmp_path: Path) -> None:
    source = tmp_path / "Suturing_B001.txt"
    source.write_text("1 2\n")
    cache = ArrayCache(tmp_path / "cache", n_columns=2)
    entry = cache.entry(source)
    assert entry is not None
    entry.parent.mkdir()
    parsed = np.ones((1, 2), dtype=np.float32)
    for plant in (lambda p: os.mkfifo(p), lambda p: p.symlink_to("/dev/zero")):
        plant(entry)
        done: list[np.ndarray] = []
        worker = threading.Thread(
            target=lambda got=done: got.append(cache.load(source, lambda _: parsed))
        )
        worker.start()
        worker.join(timeout=20)
        assert done and np.array_equal(done[0], parsed)  # no hang, no endless read
        assert entry.is_file() and not entry.is_symlink()  # replaced by a real entry
        entry.unlink()


def test_video_and_data_files_above_the_cap_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "Suturing_B001.npy"
    np.save(path, np.zeros((10, 4), dtype=np.float32))
    with pytest.raises(DataError, match="more than 100"):
        check_regular(path, "video feature", max_bytes=100)
    os.mkfifo(tmp_path / "Suturing_B002.npy")
    with pytest.raises(DataError, match="found a FIFO"):
        _read_npy(tmp_path / "Suturing_B002.npy")


def test_seg_pca_never_replaces_an_extracted_fold(tmp_path: Path) -> None:
    from surgact.extract import seg_pca

    rng = np.random.default_rng(0)
    masks = tmp_path / "masks"
    masks.mkdir()
    for user in "BCD":
        np.save(masks / f"Suturing_{user}001.npy", rng.integers(0, 4, (6, 40, 60)).astype("u1"))
    out = tmp_path / "vseg"
    assert seg_pca.main([str(masks), "--out", str(out), "--n-components", "2"]) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(ConfigError, match="fold_B: exists already"):
        seg_pca.extract_seg_pca(masks, out, n_components=2)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_feature_sidecar_that_is_a_fifo_is_no_record(tmp_path: Path) -> None:
    from surgact.extract.resnet import _read_sidecar

    os.mkfifo(tmp_path / "Suturing_B001.json")  # read as a record, it would hang
    assert _read_sidecar(tmp_path / "Suturing_B001.json") is None
    (tmp_path / "Suturing_B002.json").write_bytes(b"\xff{}")
    assert _read_sidecar(tmp_path / "Suturing_B002.json") is None
