"""The shared pieces of every learning task's LightningDataModule: one fold of trials (built by
``surgact.data.folds``), its labeled frames prepared, a scaler fit on the training split only,
seeded loaders whose shuffling resumes with a checkpoint, and evaluation windows stitched back
per trial. Each learning task's module builds its datasets from them
(:mod:`surgact.data.recognition_data`, :mod:`surgact.data.prediction_data`,
:mod:`surgact.data.sequences`, :mod:`surgact.data.error_segments`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import lightning as L
import numpy as np
import torch
from sklearn.preprocessing import StandardScaler
from torch.utils.data import DataLoader, TensorDataset

from surgact.data import compass, windows
from surgact.data.features import (
    GESTURE_PART,
    categorical_columns,
    frame_features,
    trajectory_targets,
    validate_parts,
)
from surgact.data.folds import Fold, make_fold
from surgact.data.trial import Trial
from surgact.errors import ConfigError, DataError


@dataclass
class PreparedTrial:
    """A trial restricted to its labeled frames, features selected, labels as class indices."""

    name: str
    user: str
    features: np.ndarray  # [T, D] float32 (normalized once the fold's scaler is fit)
    labels: np.ndarray  # [T] int64 class indices ([T, 5] context state indices for task context)
    source: str  # file the trial came from, for messages
    positions: np.ndarray | None = None  # [T, 6] raw tool-tip positions (metres), not normalized


@dataclass
class TestTrial:
    """Where a test trial's evaluation windows sit, so outputs can be stitched back."""

    name: str
    starts: np.ndarray
    n_frames: int
    labels: np.ndarray  # [n_frames] class indices on the (task's) timeline
    positions: np.ndarray | None = None  # prediction: [n_frames, 6] true positions (metres)


def prepare_trials(
    trials: Sequence[Trial],
    parts: Sequence[str],
    classes: Sequence[int],
    context_labels: bool = False,
    context_classes: compass.Classes = compass.CONTEXT_CLASSES,
) -> list[PreparedTrial]:
    """Drop unlabeled frames, select features, map gesture ids to class indices.

    ``context_labels``: the labels are the COMPASS states' class indices ``[T, 5]`` instead
    (task context), on the same frames (those inside the gesture transcript), in the index space
    ``context_classes`` (``compass.context_classes`` of the data's tasks)."""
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
                f"gesture(s) {[f'G{g}' for g in unknown]} not in data.classes "
                f"{[f'G{g}' for g in classes]}",
            )
        labels = np.array([class_index[g] for g in gestures.tolist()], dtype=np.int64)
        if context_labels:
            if trial.context is None:
                raise ConfigError(f"task=context needs the COMPASS context: {trial.name} has none")
            where = trial.sources.get("context", source)
            labels = compass.context_indices(trial.context[keep], where, context_classes)
        features = frame_features(trial, frame_parts)[keep]
        positions = trajectory_targets(trial)[keep]
        prepared.append(
            PreparedTrial(trial.name, trial.user, features, labels, str(source), positions)
        )
    return prepared


class FoldDataModule(L.LightningDataModule):
    """One fold of trials (``held_out``: the fold key of ``protocol``, a user, trial number or
    surgical task; ``val``: the validation split of the training users) and what every learning
    task does with it: its trials' labeled frames prepared (:func:`prepare_trials`; the class's
    ``context_labels`` picks the labels), a scaler fit on the training split only (never on
    validation or test frames), loaders of ``batch_size`` (training, shuffled by a generator of
    ``seed``) and ``eval_batch_size`` (evaluation: size changes speed, not results).

    A learning task's module declares its ``task`` and builds its datasets in :meth:`build`
    from the prepared splits (called once, by :meth:`setup`)."""

    task: ClassVar[str] = ""
    context_labels: ClassVar[bool] = False  # labels: COMPASS states instead of gestures

    def __init__(
        self,
        trials: Sequence[Trial],
        parts: Sequence[str],
        classes: Sequence[int],
        held_out: str,
        batch_size: int = 10,
        eval_batch_size: int = 256,
        val: str = "trial",
        seed: int = 0,
        num_workers: int = 0,
        protocol: str = "louo",
    ) -> None:
        super().__init__()
        self.parts = validate_parts(parts)  # which parts a task may read: experiment.preflight
        self.classes = list(classes)
        self.batch_size = batch_size
        self.eval_batch_size = eval_batch_size
        self.seed = seed
        self.num_workers = num_workers
        self.fold: Fold = make_fold(trials, held_out, val, protocol)
        self._trials = {t.name: t for t in trials}
        # one context index space for every trial of the data (all of its tasks)
        self.context_classes = compass.context_classes(sorted({t.surgical_task for t in trials}))
        self.scaler: StandardScaler | None = None
        self.test_trials: list[TestTrial] = []
        self.val_trials: list[TestTrial] = []
        self.val_eval_set: TensorDataset | None = None
        self._built = False

    @property
    def held_out(self) -> str:
        return self.fold.held_out

    def _prepared(self, names: Sequence[str]) -> list[PreparedTrial]:
        chosen = [self._trials[n] for n in names]
        return prepare_trials(
            chosen, self.parts, self.classes, self.context_labels, self.context_classes
        )

    def _fit_scaler(self, train: Sequence[PreparedTrial]) -> StandardScaler:
        categorical = categorical_columns(self._trials[train[0].name], self.parts)
        return fit_scaler([t.features for t in train], categorical)

    def _standardize(self, *splits: Sequence[PreparedTrial]) -> None:
        """Every trial's features standardized with the fold's scaler, in place (float32)."""
        assert self.scaler is not None
        for split in splits:
            for t in split:
                t.features = self.scaler.transform(t.features).astype(np.float32)

    def setup(self, stage: str | None = None) -> None:
        if self._built:
            return
        self.build(
            self._prepared(self.fold.train),
            self._prepared(self.fold.val),
            self._prepared(self.fold.test),
        )
        self._built = True

    def build(
        self,
        train: list[PreparedTrial],
        val: list[PreparedTrial],
        test: list[PreparedTrial],
    ) -> None:
        """The datasets of the learning task from the fold's prepared splits."""
        raise NotImplementedError

    @property
    def n_features(self) -> int:
        return int(self.train_set.tensors[0].shape[-1])

    def _generator(self, shuffle: bool) -> torch.Generator | None:
        """The training loader's shuffling generator (seeded; a resumed fit's continues where the
        checkpoint left it, :meth:`load_state_dict`); None for evaluation loaders."""
        if not shuffle:
            return None
        self._train_generator = torch.Generator().manual_seed(self.seed)
        resumed = getattr(self, "_resumed_generator", None)
        if resumed is not None:
            self._train_generator.set_state(resumed)
            self._resumed_generator = None
        return self._train_generator

    def state_dict(self) -> dict[str, Any]:
        """Saved in every Lightning checkpoint: the shuffling generator's state, so a fit resumed
        from the checkpoint shuffles its next epochs as the uninterrupted fit would."""
        generator = getattr(self, "_train_generator", None)
        return {} if generator is None else {"train_generator": generator.get_state()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._resumed_generator = state_dict.get("train_generator")

    def _loader(self, dataset: TensorDataset, shuffle: bool) -> DataLoader:
        """Shuffled training batches of ``batch_size``; evaluation ones of ``eval_batch_size``."""
        generator = self._generator(shuffle)
        return DataLoader(
            dataset,
            batch_size=self.batch_size if shuffle else self.eval_batch_size,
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

    def val_eval_dataloader(self) -> DataLoader | list:
        """The validation trials' evaluation windows (recognition), in :meth:`stitch_val` order."""
        return [] if self.val_eval_set is None else self._loader(self.val_eval_set, shuffle=False)

    def model_inputs(self) -> dict[str, Any]:
        """What a model of this data needs to know about its input columns beyond their number
        (a window model: nothing)."""
        return {}

    @torch.inference_mode()
    def predict_trials(
        self, predict: Callable[[torch.Tensor], torch.Tensor], split: str = "test"
    ) -> dict[str, np.ndarray]:
        """``predict`` (inputs ``[B, T, F]`` -> per-frame outputs ``[B, T, ...]``) over the test
        (``split="val"``: validation) trials, on each trial's timeline: windows stitched."""
        loader = self.test_dataloader() if split == "test" else self.val_eval_dataloader()
        outputs = torch.cat([predict(x) for x, _ in loader]).numpy()
        return self.stitch_test(outputs) if split == "test" else self.stitch_val(outputs)

    def stitch_test(self, window_outputs: np.ndarray) -> dict[str, np.ndarray]:
        """Split the test windows' outputs (in loader order) by trial and stitch each back."""
        return self._stitch(window_outputs, self.test_trials)

    def stitch_val(self, window_outputs: np.ndarray) -> dict[str, np.ndarray]:
        """The same for the validation trials' evaluation windows."""
        return self._stitch(window_outputs, self.val_trials)

    @staticmethod
    def _stitch(window_outputs: np.ndarray, trials: Sequence[TestTrial]) -> dict[str, np.ndarray]:
        out, offset = {}, 0
        for t in trials:
            n = len(t.starts)
            out[t.name] = windows.stitch(window_outputs[offset : offset + n], t.starts, t.n_frames)
            offset += n
        if offset != len(window_outputs):
            raise ValueError(f"stitch: got {len(window_outputs)} windows, expected {offset}")
        return out


def fit_scaler(train_frames: Sequence[np.ndarray], categorical: np.ndarray) -> StandardScaler:
    """Standardize on the training frames; one-hot (``categorical``) columns stay as they are."""
    scaler = StandardScaler().fit(np.concatenate(train_frames))
    scaler.mean_[categorical], scaler.scale_[categorical] = 0.0, 1.0
    return scaler


def check_windows(trials: Sequence[PreparedTrial], window: int) -> None:
    """DataError unless every trial holds at least one window of labeled frames."""
    for t in trials:
        if len(t.labels) < window:
            raise DataError(
                t.source,
                f"{t.name} has {len(t.labels)} labeled frames, fewer than one window "
                f"({window}); remove it or shorten the window",
            )
