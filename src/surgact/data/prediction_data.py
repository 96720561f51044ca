"""The data of ``task=prediction``: pairs of observed and future steps of one fold's trials."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from surgact.data import forecast
from surgact.data.datamodule import FoldDataModule, PreparedTrial, TestTrial
from surgact.data.trial import Trial
from surgact.errors import ConfigError


class PredictionDataModule(FoldDataModule):
    """Gesture and trajectory prediction pairs of one fold (:class:`FoldDataModule`; see
    ``surgact.data.forecast``).

    Each trial's labeled frames are downsampled by ``downsample`` (30 -> 10 Hz), then cut into
    pairs of ``obs`` observed steps followed by the ``pred`` steps to predict; training pairs
    every ``train_stride`` steps, validation and test pairs every ``pred`` steps (plus one ending
    at the trial's end). Batches are ``forecast.FIELDS``: observed features ``[B, obs, D]``,
    observed gestures ``[B, obs]``, future gestures ``[B, pred]``, normalized regression targets
    ``[B, pred, 6]``, observed and future tool-tip positions in metres ``[B, obs, 6]`` /
    ``[B, pred, 6]``. ``target_scaler`` (training pairs only) normalizes the targets:
    ``trajectory_target`` ``offset`` = future position minus the last observed one,
    ``absolute`` = the position. The scored timeline of a test trial is its 10 Hz steps
    ``obs .. S-1`` (the first ``obs`` steps have no past to predict them from), each predicted
    by exactly one window (``stitch_test``). ``test_observed_gestures`` (trial name -> 30 Hz
    class indices of its labeled frames, or ``forecast.WindowGestures``: labels per observation
    window, e.g. recognized ones) replaces the ground-truth observed gestures of the test trials
    only; targets stay ground truth. ``train_observed_gestures`` (trial name -> 30 Hz class
    indices of its labeled frames, e.g. a recognizer's labels: ``task.training_gestures``) does
    the same for the training and validation trials (the training users'). Trials too short
    for ``obs + pred`` steps are skipped with a warning (``DataError`` if a user loses them
    all).
    """

    task = "prediction"

    def __init__(
        self,
        trials: Sequence[Trial],
        parts: Sequence[str],
        classes: Sequence[int],
        held_out: str,
        downsample: int = 3,
        obs: int = 10,
        pred: int = 10,
        train_stride: int = 30,
        batch_size: int = 10,
        eval_batch_size: int = 256,
        val: str = "trial",
        seed: int = 0,
        num_workers: int = 0,
        trajectory_target: str = "offset",
        test_observed_gestures: Mapping[str, np.ndarray | forecast.WindowGestures] | None = None,
        train_observed_gestures: Mapping[str, np.ndarray] | None = None,
        protocol: str = "louo",
    ) -> None:
        super().__init__(
            trials,
            parts,
            classes,
            held_out,
            batch_size,
            eval_batch_size,
            val,
            seed,
            num_workers,
            protocol,
        )
        self.downsample = int(downsample)
        self.obs = int(obs)
        self.pred = int(pred)
        self.train_stride = train_stride
        self.trajectory_target = trajectory_target  # one of forecast.TARGET_MODES (preflight)
        self.test_observed_gestures = (
            None if test_observed_gestures is None else dict(test_observed_gestures)
        )
        self.train_observed_gestures = (
            None if train_observed_gestures is None else dict(train_observed_gestures)
        )
        self.target_scaler: forecast.TargetScaler | None = None

    def build(
        self,
        train: list[PreparedTrial],
        val: list[PreparedTrial],
        test: list[PreparedTrial],
    ) -> None:
        factor, obs, pred = self.downsample, self.obs, self.pred
        train, val, test = (
            forecast.drop_short(split, factor, obs, pred) for split in (train, val, test)
        )
        self.scaler = self._fit_scaler(train)
        self._standardize(train, val, test)
        override = self.test_observed_gestures
        if override is not None:
            missing = [t.name for t in test if t.name not in override]
            if missing:
                raise ConfigError(
                    f"test_observed_gestures: no gestures for test trial(s) {missing}"
                )
        given = self.train_observed_gestures
        if given is not None:
            missing = [t.name for t in (*train, *val) if t.name not in given]
            if missing:
                raise ConfigError(
                    f"train_observed_gestures: no gestures for training trial(s) {missing}"
                )

        def own(t: PreparedTrial) -> np.ndarray | None:
            return None if given is None else given[t.name]

        train_ft = [forecast.downsample_trial(t, factor, own(t)) for t in train]
        val_ft = [forecast.downsample_trial(t, factor, own(t)) for t in val]
        test_ft = [
            forecast.downsample_trial(t, factor, None if override is None else override[t.name])
            for t in test
        ]
        train_pairs = forecast.build_pairs(train_ft, obs, pred, self.train_stride)
        self.target_scaler = forecast.TargetScaler.fit(train_pairs, self.trajectory_target)
        self.train_set = forecast.to_dataset(train_pairs, self.target_scaler)
        val_pairs = forecast.build_pairs(val_ft, obs, pred, None)
        self.val_set = forecast.to_dataset(val_pairs, self.target_scaler) if val_ft else None
        test_pairs = forecast.build_pairs(test_ft, obs, pred, None)
        self.test_set = forecast.to_dataset(test_pairs, self.target_scaler)
        self.test_trials = [
            TestTrial(t.name, p["starts"], len(t.labels) - obs, t.labels[obs:], t.positions[obs:])
            for t, p in zip(test_ft, test_pairs, strict=True)
        ]
