"""Provenance of every file surgact writes: git commit, library versions, machine; atomic JSON."""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from surgact.utils.files import write_atomic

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


def json_safe(value: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, NaN to None."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.floating, float)):
        return None if math.isnan(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json_atomic(path: str | Path, obj: Any) -> Path:
    """Write JSON atomically (:func:`surgact.utils.files.write_atomic`): readers never see half a
    file. NaN is written as ``null`` (JSON has no NaN); :func:`surgact.experiment.results.metrics`
    reads a null metric back as NaN."""
    return write_atomic(path, json.dumps(json_safe(obj), indent=2, sort_keys=False))


def machine() -> dict[str, Any]:
    """CPU model, core count, torch threads, load average, library versions, git commit."""
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = library_versions()
    try:
        import onnxruntime

        versions["onnxruntime"] = onnxruntime.__version__
    except ImportError:
        versions["onnxruntime"] = "not installed"
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "torch_threads": _torch_threads(),
        "load_average": list(os.getloadavg()),
        "versions": versions,
        "git": git_commit(),
    }


def _torch_threads() -> int | None:
    try:
        import torch
    except ImportError:
        return None
    return torch.get_num_threads()


def refuse_existing(paths: list[Path] | list[str], option: str = "--out") -> None:
    """ConfigError naming the files of ``paths`` that already exist (results are never replaced
    silently: the commands take ``--overwrite`` to replace them)."""
    from surgact.errors import ConfigError

    existing = [str(p) for p in paths if Path(p).exists()]
    if existing:
        raise ConfigError(
            f"{option}: {', '.join(existing)} already exist(s); choose another {option}, or pass "
            "--overwrite to replace"
        )
