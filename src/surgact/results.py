"""Results files: written atomically, with config, git commit, library versions, data hash."""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

LIBRARIES = (
    "torch",
    "lightning",
    "hydra-core",
    "omegaconf",
    "torchmetrics",
    "scikit-learn",
    "numpy",
)


def git_commit() -> dict[str, Any]:
    """The commit of the surgact checkout, and whether it had uncommitted changes."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        return {"commit": commit, "dirty": bool(dirty)}
    except (OSError, subprocess.CalledProcessError):
        return {"commit": "unknown", "dirty": None}


def library_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def provenance() -> dict[str, Any]:
    return {"git": git_commit(), "versions": library_versions(), "platform": platform.platform()}


def _clean(value: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, NaN to None."""
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, (np.floating, float)):
        return None if math.isnan(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json_atomic(path: str | Path, obj: Any) -> Path:
    """Write JSON to a temp file in the same folder, then rename: readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(_clean(obj), handle, indent=2, sort_keys=False)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def summarize(per_fold: Mapping[str, Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Mean and sample standard deviation (ddof=1) over folds of every metric."""
    names = [k for k in next(iter(per_fold.values()))] if per_fold else []
    summary = {}
    for name in names:
        values = np.array([float(m[name]) for m in per_fold.values()], dtype=float)
        std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        summary[name] = {"mean": float(values.mean()), "std": std, "n": int(len(values))}
    return summary


def format_table(
    per_fold: Mapping[str, Mapping[str, float]],
    summary: Mapping[str, Mapping[str, float]],
    columns: Sequence[str] | None = None,
) -> str:
    """A plain-text table: one row per fold, then mean ± std."""
    columns = list(columns or summary)
    width = max(11, *(len(c) + 2 for c in columns))
    lines = ["fold".ljust(6) + "".join(c.rjust(width) for c in columns)]
    for user, metrics in per_fold.items():
        lines.append(user.ljust(6) + "".join(f"{metrics[c]:{width}.2f}" for c in columns))
    cells = [f"{summary[c]['mean']:.2f}±{summary[c]['std']:.2f}" for c in columns]
    lines.append("mean".ljust(6) + "".join(cell.rjust(width) for cell in cells))
    return "\n".join(lines)
