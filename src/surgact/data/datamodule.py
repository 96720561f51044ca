"""The LightningDataModule shared by recognition and prediction: one LOUO fold at a time."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import lightning as L
import numpy as np
import torch
from sklearn.preprocessing import StandardScaler
from torch.utils.data import DataLoader, TensorDataset

from surgact.data import windows
from surgact.data.features import GESTURE_PART, frame_features, validate_parts
from surgact.data.folds import Fold, make_fold
from surgact.data.trial import Trial
from surgact.errors import ConfigError, DataError

TASKS = ("recognition", "prediction")


@dataclass
class PreparedTrial:
    """A trial restricted to its labeled frames, features selected, labels as class indices."""

    name: str
    user: str
    features: np.ndarray  # [T, D] float32 (normalized once the fold's scaler is fit)
    labels: np.ndarray  # [T] int64 class indices
    source: str  # file the trial came from, for messages


@dataclass
class TestTrial:
    """Where a test trial's evaluation windows sit, so outputs can be stitched back."""

    name: str
    starts: np.ndarray
    n_frames: int
    labels: np.ndarray  # [n_frames] class indices on the (task's) timeline


def prepare_trials(
    trials: Sequence[Trial], parts: Sequence[str], classes: Sequence[int]
) -> list[PreparedTrial]:
    """Drop unlabeled frames, select features, map gesture ids to class indices."""
    class_index = {g: i for i, g in enumerate(classes)}
    frame_parts = [p for p in validate_parts(parts) if p != GESTURE_PART]
    prepared = []
    for trial in trials:
        source = trial.sources.get("gestures", trial.sources.get("kinematics", trial.name))
        keep = trial.labeled_mask()
        gestures = trial.gestures[keep]
        unknown = sorted(set(np.unique(gestures).tolist()) - set(class_index))
        if unknown:
            raise DataError(
                source,
                f"gesture(s) {['G%d' % g for g in unknown]} not in data.classes "
                f"{['G%d' % g for g in classes]}",
            )
        labels = np.array([class_index[g] for g in gestures.tolist()], dtype=np.int64)
        features = frame_features(trial, frame_parts)[keep]
        prepared.append(PreparedTrial(trial.name, trial.user, features, labels, str(source)))
    return prepared


class LOUODataModule(L.LightningDataModule):
    """Windows of one leave-one-user-out fold.

    The scaler is fit on the training split only (never on validation or test users' frames).
    Recognition: windows of ``window`` frames at 30 Hz, training stride ``train_stride``
    (= ``window`` for tumbling), tumbling evaluation windows stitched back per trial.
    """

    def __init__(
        self,
        trials: Sequence[Trial],
        parts: Sequence[str],
        classes: Sequence[int],
        test_user: str,
        task: str = "recognition",
        window: int = 30,
        train_stride: int = 30,
        batch_size: int = 10,
        val: str = "trial",
        seed: int = 0,
        num_workers: int = 0,
    ) -> None:
        super().__init__()
        if task not in TASKS:
            raise ConfigError(f"task={task!r}: choose one of {TASKS}")
        self.task = task
        self.parts = validate_parts(parts)
        self.classes = list(classes)
        self.window = window
        self.train_stride = train_stride
        self.batch_size = batch_size
        self.seed = seed
        self.num_workers = num_workers
        self.fold: Fold = make_fold(trials, test_user, val)
        self._trials = {t.name: t for t in trials}
        self.scaler: StandardScaler | None = None
        self.test_trials: list[TestTrial] = []
        self._built = False

    @property
    def test_user(self) -> str:
        return self.fold.test_user

    def _prepared(self, names: Sequence[str]) -> list[PreparedTrial]:
        return prepare_trials([self._trials[n] for n in names], self.parts, self.classes)

    def setup(self, stage: str | None = None) -> None:
        if self._built:
            return
        train = self._prepared(self.fold.train)
        val = self._prepared(self.fold.val)
        test = self._prepared(self.fold.test)
        for t in (*train, *val, *test):
            if len(t.labels) < self.window:
                raise DataError(
                    t.source,
                    f"{t.name} has {len(t.labels)} labeled frames, fewer than one window "
                    f"({self.window}); remove it or shorten the window",
                )
        self.scaler = StandardScaler().fit(np.concatenate([t.features for t in train]))
        for t in (*train, *val, *test):
            t.features = self.scaler.transform(t.features).astype(np.float32)
        self.train_set = self._recognition_set(train, self.train_stride)
        self.val_set = self._recognition_set(val, self.window) if val else None
        self.test_set, self.test_trials = self._recognition_eval_set(test)
        self._built = True

    @property
    def n_features(self) -> int:
        return int(self.train_set.tensors[0].shape[-1])

    def _recognition_set(self, trials: Sequence[PreparedTrial], stride: int) -> TensorDataset:
        xs, ys = [], []
        for t in trials:
            starts = windows.train_starts(len(t.labels), self.window, stride)
            xs.append(windows.cut(t.features, starts, self.window))
            ys.append(windows.cut(t.labels, starts, self.window))
        return TensorDataset(torch.from_numpy(np.concatenate(xs)), torch.from_numpy(np.concatenate(ys)))

    def _recognition_eval_set(
        self, trials: Sequence[PreparedTrial]
    ) -> tuple[TensorDataset, list[TestTrial]]:
        xs, ys, index = [], [], []
        for t in trials:
            starts = windows.eval_starts(len(t.labels), self.window)
            xs.append(windows.cut(t.features, starts, self.window))
            ys.append(windows.cut(t.labels, starts, self.window))
            index.append(TestTrial(t.name, starts, len(t.labels), t.labels))
        dataset = TensorDataset(torch.from_numpy(np.concatenate(xs)), torch.from_numpy(np.concatenate(ys)))
        return dataset, index

    def _loader(self, dataset: TensorDataset, shuffle: bool) -> DataLoader:
        generator = torch.Generator().manual_seed(self.seed) if shuffle else None
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=shuffle,
            generator=generator,
            num_workers=self.num_workers,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.train_set, shuffle=True)

    def val_dataloader(self) -> DataLoader | list:
        return self._loader(self.val_set, shuffle=False) if self.val_set is not None else []

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_set, shuffle=False)

    def predict_dataloader(self) -> DataLoader:
        return self.test_dataloader()

    def stitch_test(self, window_outputs: np.ndarray) -> dict[str, np.ndarray]:
        """Split the test windows' outputs (in loader order) by trial and stitch each back."""
        out, offset = {}, 0
        for t in self.test_trials:
            n = len(t.starts)
            out[t.name] = windows.stitch(window_outputs[offset : offset + n], t.starts, t.n_frames)
            offset += n
        if offset != len(window_outputs):
            raise ValueError(f"stitch_test: got {len(window_outputs)} windows, expected {offset}")
        return out
