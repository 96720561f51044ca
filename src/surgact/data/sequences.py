"""Whole-trial recognition data: long training chunks, whole validation and test trials.

The sequence mode of one LOUO fold for the models of whole trials
(``model=recognition_offline``). Same trials, folds, labels and scaler as the window models'
(``surgact.data.recognition_data``)
(the scaler is fit on the training split only); what differs is the unit: training samples are
random crops of ``chunk`` frames (``chunk: null``: whole trials), drawn afresh every epoch;
validation and test trials are whole (batch 1). The model labels every frame of a test trial
once, on the trial's own timeline, so its per-frame outputs are the stitched timeline.
:class:`ContextSequenceDataModule` (``model=context_offline``): the labels are the COMPASS
states ``[T, 5]``.

``onehot_context``: the COMPASS columns are category codes, not quantities; they are left
unscaled (scaler mean 0, scale 1) and listed in ``categorical`` for the model to one-hot.

``augmentation`` (``task.datamodule.augmentation``, :mod:`surgact.data.augmentation`): the
training crops are cut from the raw features, augmented, standardized with the fold's scaler
(fit on the training users' raw, un-augmented frames) and given noise; validation and test trials
are never augmented. Off (every setting 0, or None), the crops are those of the standardized
trials.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from sklearn.preprocessing import StandardScaler
from torch.utils.data import DataLoader, Dataset

from surgact.data import windows
from surgact.data.augmentation import CropAugmentation, CropColumns
from surgact.data.compass import N_CONTEXT, context_classes
from surgact.data.datamodule import FoldDataModule, PreparedTrial, TestTrial, check_windows
from surgact.data.features import (
    GESTURE_PART,
    INFERRED_CONTEXT_PART,
    KINEMATIC_PARTS,
    KINEMATIC_WIDTHS,
    categorical_columns,
)
from surgact.data.trial import Trial
from surgact.errors import ConfigError

IGNORE = -100  # label of padding frames (cross-entropy's ignore_index)


CropTransform = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


class TrialCrops(Dataset):
    """``per_trial`` random crops of ``chunk`` frames from every trial (whole trials: None).

    ``augment``: each crop is cut from ``raw`` (the trials' raw features, in ``trials`` order)
    instead and ``augment(raw crop, labels)`` gives the features and labels returned."""

    def __init__(
        self,
        trials: Sequence[PreparedTrial],
        chunk: int | None,
        per_trial: int,
        augment: CropTransform | None = None,
        raw: Sequence[np.ndarray] = (),
    ) -> None:
        self.trials = list(trials)
        self.chunk = chunk
        self.per_trial = per_trial if chunk else 1
        self.augment = augment
        self.raw = list(raw)
        if augment is not None and len(self.raw) != len(self.trials):
            raise ValueError(f"TrialCrops: {len(self.raw)} raw feature arrays for {len(trials)}")

    def __len__(self) -> int:
        return len(self.trials) * self.per_trial

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        k = i % len(self.trials)
        t = self.trials[k]
        if self.augment is None:
            x, y = torch.from_numpy(t.features), torch.from_numpy(t.labels)
            if self.chunk and len(y) > self.chunk:
                start = int(torch.randint(0, len(y) - self.chunk + 1, ()))
                x, y = x[start : start + self.chunk], y[start : start + self.chunk]
            return x, y
        raw, labels = self.raw[k], t.labels
        if self.chunk and len(labels) > self.chunk:
            start = int(torch.randint(0, len(labels) - self.chunk + 1, ()))
            raw, labels = raw[start : start + self.chunk], labels[start : start + self.chunk]
        x, y = self.augment(raw, labels)
        return torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(y)


def _standardized(scaler: StandardScaler, x: np.ndarray) -> np.ndarray:
    """``x`` standardized by the fold's scaler, as the trials are (float32)."""
    return scaler.transform(x).astype(np.float32)


def pad_batch(batch: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad sequences at the end (features 0, labels ``IGNORE``, ``[T]`` or ``[T, V]``): causal
    models are unaffected."""
    length = max(len(y) for _, y in batch)
    xs = torch.zeros(len(batch), length, batch[0][0].shape[1])
    ys = torch.full((len(batch), length, *batch[0][1].shape[1:]), IGNORE, dtype=torch.long)
    for i, (x, y) in enumerate(batch):
        xs[i, : len(y)], ys[i, : len(y)] = x, y
    return xs, ys


class SequenceDataModule(FoldDataModule):
    """One fold of whole trials for recognition (see the module docstring)."""

    task = "recognition"

    def __init__(
        self,
        trials: Sequence[Trial],
        parts: Sequence[str],
        classes: Sequence[int],
        held_out: str,
        window: int = 30,
        chunk: int | None = 1800,
        chunks_per_trial: int = 4,
        batch_size: int = 8,
        val: str = "trial",
        seed: int = 0,
        num_workers: int = 0,
        onehot_context: bool = True,
        train_stride: int | None = None,  # window-mode settings: unused in sequence mode
        eval_batch_size: int | None = None,
        protocol: str = "louo",
        augmentation: CropAugmentation | None = None,
    ) -> None:
        """``augmentation``: of the training crops (None or every setting 0: none)."""
        if chunk is not None and chunk < window:
            raise ConfigError(f"datamodule.chunk={chunk}: at least one window ({window}) or null")
        super().__init__(
            trials, parts, classes, held_out, batch_size, 1, val, seed, num_workers, protocol
        )
        self.window = window
        self.chunk = chunk
        self.chunks_per_trial = int(chunks_per_trial)
        self.onehot_context = onehot_context
        if augmentation is not None:
            augmentation.check_parts(self.parts)
        self.augmentation = (
            augmentation if augmentation is not None and augmentation.active else None
        )
        self.categorical: list[list] = []
        self.val_trials: list[PreparedTrial] = []
        self.test_sequences: list[PreparedTrial] = []

    def _part_offsets(self) -> dict[str, int]:
        """First column of every frame part within the frame features."""
        offsets, offset = {}, 0
        for part in self.parts:
            if part == GESTURE_PART:
                continue
            offsets[part] = offset
            if part in KINEMATIC_WIDTHS:
                offset += KINEMATIC_WIDTHS[part]
            elif part == "c":
                offset += N_CONTEXT
            else:
                offset += self._width_of(part)
        return offsets

    @property
    def position_columns(self) -> list[int]:
        """Columns of the two tool-tip positions (K14: x, y, z of each arm), if present."""
        start = self._part_offsets().get("k14")
        return [] if start is None else [start + i for i in (0, 1, 2, 7, 8, 9)]

    def _context_columns(self) -> list[int]:
        """Column indices of the COMPASS states within the frame features."""
        start = self._part_offsets().get("c")
        return [] if start is None else list(range(start, start + N_CONTEXT))

    def _width_of(self, part: str) -> int:
        first = next(iter(self._trials.values()))
        if part == INFERRED_CONTEXT_PART:  # one-hot over the task's states
            return sum(len(c) for c in context_classes([first.surgical_task]))
        return int(first.video[part].shape[1])

    def build(
        self,
        train: list[PreparedTrial],
        val: list[PreparedTrial],
        test: list[PreparedTrial],
    ) -> None:
        check_windows([*train, *val, *test], self.window)
        raw = [t.features for t in train]  # the augmentation's input
        self.scaler = self._fit_scaler(train)  # ci (one-hot) columns stay unscaled
        columns = self._context_columns()
        if self.onehot_context and columns:
            self.scaler.mean_[columns] = 0.0
            self.scaler.scale_[columns] = 1.0
            self.categorical = [
                [c, list(states)] for c, states in zip(columns, self.context_classes, strict=True)
            ]
        for t in (*train, *val, *test):
            t.features = self.scaler.transform(t.features).astype(np.float32)
        if self.augmentation is None:
            self.train_set = TrialCrops(train, self.chunk, self.chunks_per_trial)
        else:
            self.train_set = TrialCrops(
                train, self.chunk, self.chunks_per_trial, self._augmenter(raw[0].shape[1]), raw
            )
        self.val_trials, self.test_sequences = val, test
        self.val_set = TrialCrops(val, None, 1) if val else None
        self.test_set = TrialCrops(test, None, 1)
        self.test_trials = [
            TestTrial(t.name, windows.eval_starts(n, self.window), n, t.labels)
            for t in test
            for n in [len(t.labels)]
        ]

    def crop_columns(self, width: int) -> CropColumns:
        """The roles of the frame features' columns for the augmentation: the k14 part, and the
        category columns (the COMPASS codes ``c`` and the one-hot ``ci``)."""
        first = self._trials[self.fold.train[0]]
        one_hot = np.flatnonzero(categorical_columns(first, self.parts)).tolist()
        categorical = tuple(sorted({*self._context_columns(), *one_hot}))
        offsets = self._part_offsets()
        kinematic = tuple((p, o) for p, o in offsets.items() if p in KINEMATIC_PARTS)
        return CropColumns(width, offsets.get("k14"), categorical, kinematic)

    def _augmenter(self, width: int) -> CropTransform:
        """Raw crop -> augmented, standardized crop (see the module docstring)."""
        assert self.augmentation is not None and self.scaler is not None
        return functools.partial(
            self.augmentation.crop,
            columns=self.crop_columns(width),
            standardize=functools.partial(_standardized, self.scaler),
        )

    @property
    def n_features(self) -> int:
        return int(self.train_set.trials[0].features.shape[1])

    def model_inputs(self) -> dict[str, Any]:
        """The category-coded columns (one-hot inside the model) and the tool positions."""
        return {"categorical": self.categorical, "position_columns": self.position_columns}

    @torch.inference_mode()
    def predict_trials(
        self, predict: Callable[[torch.Tensor], torch.Tensor], split: str = "test"
    ) -> dict[str, np.ndarray]:
        """``predict`` over each whole test (or validation) trial from its first frame."""
        trials = self.test_sequences if split == "test" else self.val_trials
        return {t.name: predict(torch.from_numpy(t.features)[None])[0].numpy() for t in trials}

    def _loader(self, dataset: Dataset, shuffle: bool) -> DataLoader:
        generator = self._generator(shuffle)
        return DataLoader(
            dataset,
            batch_size=self.batch_size if shuffle else 1,
            shuffle=shuffle,
            generator=generator,
            num_workers=self.num_workers,
            collate_fn=pad_batch,
        )


class ContextSequenceDataModule(SequenceDataModule):
    """The same whole trials labeled with the COMPASS states ``[T, 5]`` (``task=context``)."""

    task = "context"
    context_labels = True
