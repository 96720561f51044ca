"""What tests build their inputs from: paths, the composed config, the tiny run, small Trials.

- :func:`compose_cfg` composes ``conf/train.yaml`` as ``python train.py`` does (the one place
  that does); :func:`make_cfg` composes the tiny run, and the ``tiny_cfg`` fixture of
  ``tests/conftest.py`` is that with the output in the test's temporary folder.
- :data:`TINY_RUN` (= :data:`TINY_DATA` + :data:`TINY_TRAINING`) is the one recipe of a tiny
  training run; a test that needs more data or epochs adds its overrides after it (a later
  override of a key wins).
- :func:`train_py` runs ``python train.py`` in a subprocess; :func:`assert_one_line_error` checks
  that a refused run says so in exactly one line.
- :func:`recorded_accuracy` and :func:`assert_latency_row` are what a test asserts about a short
  run's accuracy and a benchmark row's timing: facts that can fail (the metric is the one of
  the recorded predictions; percentiles ordered over the windows timed), never a bound such as
  ``acc >= 0`` or ``p50 > 0`` that any number meets.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
from hydra import compose, initialize_config_dir
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig

from surgact.config import compose_config, model_settings
from surgact.data.trial import Trial

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
FIXTURES = REPO / "tests" / "fixtures"
# The mini JIGSAWS fixture: real file formats, users B, C, E (``JIGSAWS/`` and ``COMPASS/``).
MINI = FIXTURES / "jigsaws_mini"

# The tiny run, in two halves: the data (3 synthetic users x 2 trials of about 10 s, fold B) and
# the training (one epoch; no loggers, figures or latency measurement). A test on other data
# (data=jigsaws, several tasks) takes TINY_TRAINING alone. ``~logger`` comes last: a test that
# picks loggers drops it.
TINY_DATA = [
    "++data.users=BCD",
    "++data.trials_per_user=[2,2]",
    "++data.mean_duration_s=10",
    "fold=B",
]
TINY_TRAINING = [
    "trainer.max_epochs=1",
    "trainer.enable_progress_bar=false",
    "latency_windows=0",
    "figures=false",
    "~logger",
]
TINY_RUN = [*TINY_DATA, *TINY_TRAINING]
# The window recognizer (model=recognition) at a size that trains in a second.
SMALL_NET = [
    "model.net.d_model=16",
    "model.net.n_layers=1",
    "model.net.ff_dim=32",
    "model.net.tcn_channels=[16]",
]
# End-to-end prediction (gestures recognized by the fold's recognizer), one short epoch.
TINY_END_TO_END = [
    "features=k14_g",
    "task.gestures=recognized",
    "trainer.max_epochs=1",
    "figures=false",
    "task.datamodule.train_stride=5",
]
# A bounded-future offline recognizer (model=recognition_offline) that trains in seconds: frame
# step 3, future 6 (two model frames of future: a window's labels 6 frames late).
SMALL_BOUNDED = [
    "model=recognition_offline",
    "model.net.channels=8",
    "model.net.n_layers=5",
    "model.net.n_stages=2",
    "model.net.frame_step=3",
    "model.net.future=6",
]


def compose_cfg(*overrides: str, out: Path | None = None) -> DictConfig:
    """``conf/train.yaml`` composed with ``overrides`` (and ``output_dir=out`` first)."""
    first = [f"output_dir={out}"] if out is not None else []
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("train", overrides=[*first, *overrides])


def make_cfg(out: Path, *overrides: str, tiny: bool = True) -> DictConfig:
    """:func:`compose_cfg` of the tiny run (:data:`TINY_RUN`, unless ``tiny=False``)."""
    return compose_cfg(*(TINY_RUN if tiny else ()), *overrides, out=out)


def train_py(*args: str, cwd: Path = REPO, env: dict[str, str] | None = None):
    """``python train.py args`` in a subprocess (its output captured, two minutes at most)."""
    return subprocess.run(
        [sys.executable, str(REPO / "train.py"), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "HYDRA_FULL_ERROR": "0", **(env or {})},
    )


def fold_record(out: Path, key: str) -> dict[str, Any]:
    """The fold JSON ``<out>/folds/fold_<key>.json`` a run wrote."""
    return json.loads((out / "folds" / f"fold_{key}.json").read_text())


def recorded_accuracy(out: Path, key: str) -> float:
    """Frame accuracy (percent) of the test predictions fold ``key`` records, recomputed from its
    ``pred`` / ``target`` timelines (padding, a negative target, left out)."""
    timelines = fold_record(out, key)["predictions"].values()
    pred = np.concatenate([np.asarray(t["pred"]) for t in timelines])
    target = np.concatenate([np.asarray(t["target"]) for t in timelines])
    keep = target >= 0
    assert keep.any(), f"fold {key}: no labeled test frame recorded"
    return float((pred[keep] == target[keep]).mean() * 100)


def assert_latency_row(row: dict[str, Any], n: int | None = None) -> None:
    """A benchmark row timed ``n`` windows (at least one) and its percentiles are in order."""
    count = row["n"] if "n" in row else row["n_runs"]
    assert count == n if n is not None else count >= 1, row
    top = row.get("max_ms", row["p99_ms"])
    assert 0 < row["p50_ms"] <= row["p90_ms"] <= row["p99_ms"] <= top, row


def assert_one_line_error(proc: subprocess.CompletedProcess[str], *needles: str) -> str:
    """Non-zero exit, exactly one ``error: ...`` line holding every needle, no traceback."""
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, proc.stderr
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


def streamed_errors(results: list[Any], tail: Any, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """The error probabilities and gesture ids ``[T]`` a replay gave over a whole recording
    (its windows, then the flushed tail), the recording's ``n_frames`` checked."""
    done = [*results, *([tail] if tail is not None else [])]
    streamed = np.concatenate([r.error_probs for r in done])
    ids = np.concatenate([r.gesture_ids for r in done])
    assert len(streamed) == n_frames
    return streamed, ids


def make_trial(
    name: str,
    n_frames: int = 120,
    gestures: list[tuple[int, int, int]] | None = None,
    seed: int = 0,
    offset: float = 0.0,
) -> Trial:
    """A trial whose kinematics are noise plus ``offset``; gestures as (start, end_excl, id)."""
    rng = np.random.default_rng(seed)
    labels = np.zeros(n_frames, dtype=np.int64)
    for start, end, gesture in gestures or [(0, n_frames, 1)]:
        labels[start:end] = gesture
    kinematics = (rng.normal(size=(n_frames, 76)) + offset).astype(np.float32)
    context = rng.integers(0, 3, size=(n_frames, 5)).astype(np.int64)
    user = name.split("_")[1][0]
    return Trial(name=name, user=user, kinematics=kinematics, gestures=labels, context=context)


def make_dataset(users: str = "BCD", trials_per_user: int = 3, n_frames: int = 120) -> list[Trial]:
    """Trials whose kinematics offset encodes the user (B -> 1, C -> 2, ...)."""
    trials = []
    for u, user in enumerate(users):
        for k in range(1, trials_per_user + 1):
            segments = [(0, n_frames // 2, 1), (n_frames // 2, n_frames, 2)]
            trials.append(
                make_trial(
                    f"Suturing_{user}{k:03d}",
                    n_frames,
                    segments,
                    seed=10 * u + k,
                    offset=float(u + 1),
                )
            )
    return trials


def net_kwargs(option: str, **changes: Any) -> dict[str, Any]:
    """The network settings of model option ``conf/model/<option>.yaml`` (its ``net``, as Hydra
    composes it) with ``changes``: what a test passes to the network class itself."""
    settings = model_settings(option)["net"]
    return {**{k: v for k, v in settings.items() if not k.startswith("_")}, **changes}


def member_kwargs(option: str, **changes: Any) -> dict[str, Any]:
    """:func:`net_kwargs` of a seed-ensemble option without ``n_models``: the settings of one
    member (e.g. the ``OfflineRecognizer`` of ``model=recognition_offline``)."""
    return {k: v for k, v in net_kwargs(option, **changes).items() if k != "n_models"}


def module_kwargs(option: str, net: dict[str, Any] | None = None, **changes: Any) -> dict[str, Any]:
    """The LightningModule settings of model option ``<option>`` with ``changes``, its ``net``
    a partial of the option's network with the ``net`` changes."""
    settings = model_settings(option)
    target = get_class(settings["net"]["_target_"])
    built = ("net", "optimizer", "scheduler")
    kept = {k: v for k, v in settings.items() if not k.startswith("_") and k not in built}
    composed = compose_config([f"model={option}"]).model  # its optimizer and schedule resolved
    injected = {
        k: instantiate(composed.get(k), _convert_="all") for k in ("optimizer", "scheduler")
    }
    return {
        **kept,
        "net": functools.partial(target, **net_kwargs(option, **(net or {}))),
        **injected,
        **changes,
    }
