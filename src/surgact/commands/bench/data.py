"""``surgact bench data``: time to load the whole task parsing its text files vs. from the
kinematics parse cache (``surgact.data.cache``)."""

from __future__ import annotations

import tempfile
import time
import warnings

import numpy as np

from surgact.utils.provenance import machine


def bench_data(
    root: str,
    compass_root: str | None,
    parts: list[str],
    repeats: int = 3,
    cache_dir: str | None = None,
) -> dict:
    """Seconds to load the whole task parsing the text files vs. with the kinematics parse
    cache (median of ``repeats``); ``cache_dir`` defaults to a fresh temporary folder, filled
    by a first timed load (``cache_fill_s``) before the cached loads are timed."""
    from surgact.data.features import modalities_for
    from surgact.data.jigsaws import JigsawsSource

    modalities = modalities_for(parts)

    def load(cache: str | None) -> float:
        nonlocal n
        started = time.perf_counter()
        n = len(JigsawsSource(root, compass_root=compass_root, cache_dir=cache).load(modalities))
        return time.perf_counter() - started

    n = 0
    with warnings.catch_warnings(record=True) as seen:  # every load warns alike: say it once
        warnings.simplefilter("always")
        parse = [load(None) for _ in range(repeats)]
        with tempfile.TemporaryDirectory(prefix="surgact-cache-") as tmp:
            cache = cache_dir or tmp
            fill = load(cache)
            cached = [load(cache) for _ in range(repeats)]
        data_hash = JigsawsSource(root, compass_root=compass_root).fingerprint(modalities)
    for message in dict.fromkeys(str(w.message) for w in seen):
        warnings.warn(message, stacklevel=2)
    parse_s, cache_s = float(np.median(parse)), float(np.median(cached))
    return {
        "kind": "data",
        "machine": machine(),
        "data_hash": data_hash,
        "modalities": sorted(modalities),
        "trials": n,
        "parse_s": parse_s,
        "parse_runs_s": parse,
        "cache_fill_s": fill,
        "cache_s": cache_s,
        "cache_runs_s": cached,
        "speedup": parse_s / cache_s,
        "note": "cache_s: kinematics from the .npy cache; transcripts, meta and context parsed",
    }
