"""The LightningDataModule of every task (recognition, prediction, context): one LOUO fold at a
time."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import lightning as L
import numpy as np
import torch
from sklearn.preprocessing import StandardScaler
from torch.utils.data import DataLoader, TensorDataset

from surgact.data import compass, forecast, windows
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

TASKS = ("recognition", "prediction", "context")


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


class LOUODataModule(L.LightningDataModule):
    """Windows of one fold: leave-one-user-out, or the ``protocol`` given (``data.folds``), with
    ``test_user`` the fold key (user, trial number or task).

    The scaler is fit on the training split only (never on validation or test users' frames).
    Recognition: windows of ``window`` frames at 30 Hz, training stride ``train_stride``
    (= ``window`` for tumbling), tumbling evaluation windows stitched back per trial.

    Prediction (see ``surgact.data.forecast``): each trial's labeled frames are downsampled by
    ``downsample`` (30 -> 10 Hz), then cut into pairs of ``obs`` observed steps followed by the
    ``pred`` steps to predict; training pairs every ``train_stride`` steps, validation and test
    pairs every ``pred`` steps (plus one ending at the trial's end). Batches are
    ``forecast.FIELDS``: observed features ``[B, obs, D]``, observed gestures ``[B, obs]``,
    future gestures ``[B, pred]``, normalized regression targets ``[B, pred, 6]``, observed and
    future tool-tip positions in metres ``[B, obs, 6]`` / ``[B, pred, 6]``. ``target_scaler``
    (training pairs only) normalizes the targets: ``offset`` = future position minus the last
    observed one, ``absolute`` = the position. The scored timeline of a test trial is its 10 Hz
    steps ``obs .. S-1`` (the first ``obs`` steps have no past to predict them from), each
    predicted by exactly one window (``stitch_test``). ``test_observed_gestures`` (trial name ->
    30 Hz class indices of its labeled frames, or ``forecast.WindowGestures``: labels per
    observation window, e.g. recognized ones) replaces the ground-truth observed gestures of the
    test trials only; targets stay ground truth. Trials too short for
    ``obs + pred`` steps are skipped with a warning (``DataError`` if a user loses them all).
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
        eval_batch_size: int = 256,
        val: str = "trial",
        seed: int = 0,
        num_workers: int = 0,
        downsample: int = 3,
        obs: int = 10,
        pred: int = 10,
        trajectory_target: str = "offset",
        test_observed_gestures: Mapping[str, np.ndarray | forecast.WindowGestures] | None = None,
        protocol: str = "louo",
    ) -> None:
        super().__init__()
        if task not in TASKS:
            raise ConfigError(f"task={task!r}: choose one of {TASKS}")
        self.task = task
        self.parts = validate_parts(parts)  # which parts a task may read: experiment.preflight
        self.classes = list(classes)
        self.window = window
        self.train_stride = train_stride
        self.batch_size = batch_size
        # Validation/test batches only run the model in eval mode: size changes speed, not results
        self.eval_batch_size = eval_batch_size
        self.seed = seed
        self.num_workers = num_workers
        self.downsample = int(downsample)
        self.obs = int(obs)
        self.pred = int(pred)
        self.trajectory_target = trajectory_target  # one of forecast.TARGET_MODES (preflight)
        self.test_observed_gestures = (
            None if test_observed_gestures is None else dict(test_observed_gestures)
        )
        self.target_scaler: forecast.TargetScaler | None = None
        self.fold: Fold = make_fold(trials, test_user, val, protocol)
        self._trials = {t.name: t for t in trials}
        # one context index space for every trial of the data (all of its tasks)
        self.context_classes = compass.context_classes(sorted({t.task for t in trials}))
        self.scaler: StandardScaler | None = None
        self.test_trials: list[TestTrial] = []
        self.val_trials: list[TestTrial] = []
        self.val_eval_set: TensorDataset | None = None
        self._built = False

    @property
    def test_user(self) -> str:
        return self.fold.test_user

    def _prepared(self, names: Sequence[str]) -> list[PreparedTrial]:
        chosen = [self._trials[n] for n in names]
        return prepare_trials(
            chosen, self.parts, self.classes, self.task == "context", self.context_classes
        )

    def _fit_scaler(self, train: Sequence[PreparedTrial]) -> StandardScaler:
        """Standardize on the training frames; one-hot (categorical) columns stay as they are."""
        scaler = StandardScaler().fit(np.concatenate([t.features for t in train]))
        categorical = categorical_columns(self._trials[train[0].name], self.parts)
        scaler.mean_[categorical], scaler.scale_[categorical] = 0.0, 1.0
        return scaler

    def setup(self, stage: str | None = None) -> None:
        if self._built:
            return
        train = self._prepared(self.fold.train)
        val = self._prepared(self.fold.val)
        test = self._prepared(self.fold.test)
        if self.task == "prediction":
            self._setup_prediction(train, val, test)
            self._built = True
            return
        for t in (*train, *val, *test):
            if len(t.labels) < self.window:
                raise DataError(
                    t.source,
                    f"{t.name} has {len(t.labels)} labeled frames, fewer than one window "
                    f"({self.window}); remove it or shorten the window",
                )
        self.scaler = self._fit_scaler(train)
        for t in (*train, *val, *test):
            t.features = self.scaler.transform(t.features).astype(np.float32)
        self.train_set = self._recognition_set(train, self.train_stride)
        self.val_set = self._recognition_set(val, self.window) if val else None
        # the validation trials cut like the test ones, to score them the same way (val_* metrics)
        self.val_eval_set, self.val_trials = self._recognition_eval_set(val) if val else (None, [])
        self.test_set, self.test_trials = self._recognition_eval_set(test)
        self._built = True

    def _setup_prediction(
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
        for t in (*train, *val, *test):
            t.features = self.scaler.transform(t.features).astype(np.float32)
        override = self.test_observed_gestures
        if override is not None:
            missing = [t.name for t in test if t.name not in override]
            if missing:
                raise ConfigError(
                    f"test_observed_gestures: no gestures for test trial(s) {missing}"
                )
        train_ft = [forecast.downsample_trial(t, factor) for t in train]
        val_ft = [forecast.downsample_trial(t, factor) for t in val]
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

    @property
    def n_features(self) -> int:
        return int(self.train_set.tensors[0].shape[-1])

    def _recognition_set(self, trials: Sequence[PreparedTrial], stride: int) -> TensorDataset:
        xs, ys = [], []
        for t in trials:
            starts = windows.train_starts(len(t.labels), self.window, stride)
            xs.append(windows.cut(t.features, starts, self.window))
            ys.append(windows.cut(t.labels, starts, self.window))
        return TensorDataset(
            torch.from_numpy(np.concatenate(xs)), torch.from_numpy(np.concatenate(ys))
        )

    def _recognition_eval_set(
        self, trials: Sequence[PreparedTrial]
    ) -> tuple[TensorDataset, list[TestTrial]]:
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
