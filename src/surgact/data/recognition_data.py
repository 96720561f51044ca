"""The data of ``task=recognition`` and ``task=context`` with a window model: windows of one
fold's trials, a label for every frame (a gesture; context: the five COMPASS states)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import TensorDataset

from surgact.data import windows
from surgact.data.datamodule import FoldDataModule, PreparedTrial, TestTrial, check_windows
from surgact.data.trial import Trial


class RecognitionDataModule(FoldDataModule):
    """Windows of ``window`` frames at 30 Hz of one fold (:class:`FoldDataModule`), training
    stride ``train_stride`` (= ``window`` for tumbling); tumbling evaluation windows of the
    validation and test trials, stitched back per trial."""

    task = "recognition"

    def __init__(
        self,
        trials: Sequence[Trial],
        parts: Sequence[str],
        classes: Sequence[int],
        held_out: str,
        window: int = 30,
        train_stride: int = 30,
        batch_size: int = 10,
        eval_batch_size: int = 256,
        val: str = "trial",
        seed: int = 0,
        num_workers: int = 0,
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
        self.window = window
        self.train_stride = train_stride

    def build(
        self,
        train: list[PreparedTrial],
        val: list[PreparedTrial],
        test: list[PreparedTrial],
    ) -> None:
        check_windows([*train, *val, *test], self.window)
        self.scaler = self._fit_scaler(train)
        self._standardize(train, val, test)
        self.train_set = self._window_set(train, self.train_stride)
        self.val_set = self._window_set(val, self.window) if val else None
        # the validation trials cut like the test ones, to score them the same way (val_* metrics)
        self.val_eval_set, self.val_trials = self._eval_set(val) if val else (None, [])
        self.test_set, self.test_trials = self._eval_set(test)

    def _window_set(self, trials: Sequence[PreparedTrial], stride: int) -> TensorDataset:
        xs, ys = [], []
        for t in trials:
            starts = windows.train_starts(len(t.labels), self.window, stride)
            xs.append(windows.cut(t.features, starts, self.window))
            ys.append(windows.cut(t.labels, starts, self.window))
        return TensorDataset(
            torch.from_numpy(np.concatenate(xs)), torch.from_numpy(np.concatenate(ys))
        )

    def _eval_set(self, trials: Sequence[PreparedTrial]) -> tuple[TensorDataset, list[TestTrial]]:
        xs, ys, index = [], [], []
        for t in trials:
            starts = windows.eval_starts(len(t.labels), self.window)
            xs.append(windows.cut(t.features, starts, self.window))
            ys.append(windows.cut(t.labels, starts, self.window))
            index.append(TestTrial(t.name, starts, len(t.labels), t.labels))
        dataset = TensorDataset(
            torch.from_numpy(np.concatenate(xs)), torch.from_numpy(np.concatenate(ys))
        )
        return dataset, index


class ContextDataModule(RecognitionDataModule):
    """The same windows labeled with the COMPASS states ``[T, 5]`` of every frame (the index
    space ``context_classes`` of the data's surgical tasks)."""

    task = "context"
    context_labels = True
