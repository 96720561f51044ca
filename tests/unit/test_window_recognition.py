"""End to end without leaks: each observation window is recognized from its own frames and the
past only, for a window model, the streaming recognizer and a bounded-future offline one."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import TINY_END_TO_END, module_kwargs

from surgact.data.prediction_data import PredictionDataModule
from surgact.data.trial import Trial
from surgact.errors import ConfigError
from surgact.experiment.tasks.window_recognition import (
    normalized_trials,
    observed_accuracy,
    recognize_windows,
    timeline,
)
from surgact.models.recognition_offline import OfflineRecognitionModule

CLASSES = [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]
META = {"scaler_mean": [0.0] * 14, "scaler_scale": [1.0] * 14, "window": 30, "features": ["k14"]}


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread (what runs use): small models on a shared machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def label_of(frame):
    return (frame // 7) % 10


class LastFrameRecognizer(torch.nn.Module):
    """A window model that labels its whole window from the window's LAST frame (``label_of``
    its value, the frame index in the trials below): a label that depends on the latest frame."""

    def frame_predictions(self, x: torch.Tensor) -> torch.Tensor:
        label = label_of(x[:, -1, 0].round().long())
        return label[:, None].expand(-1, x.shape[1])


def indexed_trial(name: str, n_frames: int) -> Trial:
    frames = np.arange(n_frames, dtype=np.float32)
    gestures = np.array([CLASSES[(f // 3) % 10] for f in range(n_frames)], dtype=np.int64)
    return Trial(name, name.split("_")[1][0], np.repeat(frames[:, None], 76, axis=1), gestures)


def noise_trial(name: str, n_frames: int, seed: int = 0) -> Trial:
    rng = np.random.default_rng(seed)
    kinematics = rng.normal(size=(n_frames, 76)).astype(np.float32)
    gestures = np.array(CLASSES)[(np.arange(n_frames) // 90) % 10]
    return Trial(name, name.split("_")[1][0], kinematics, gestures)


def changed_after(trial: Trial, frame: int) -> Trial:
    """The trial with every frame from ``frame`` on changed (the future of a window)."""
    kinematics = trial.kinematics.copy()
    kinematics[frame:] += 21.0  # label_of moves by 3 classes
    return Trial(trial.name, trial.user, kinematics, trial.gestures)


def offline_module(future: int | None = 0, seed: int = 0) -> OfflineRecognitionModule:
    """An untrained ``model=recognition_offline`` network (5 Hz blocks of 6 frames), its
    weights tripled so that its labels vary with its input (at their initial scale it gives one
    class to every frame of a noise trial)."""
    torch.manual_seed(seed)
    net = dict(channels=8, n_layers=4, n_stages=2, frame_step=6, future=future)
    module = OfflineRecognitionModule(
        14, 10, meta=META, **module_kwargs("recognition_offline", net=net)
    )
    with torch.no_grad():
        for p in module.parameters():
            p.mul_(3.0)
    return module.eval()


MODELS = {
    "window": lambda: LastFrameRecognizer(),
    "offline_future_0": lambda: offline_module(0),
    "offline_future_12": lambda: offline_module(12),
}


@pytest.mark.parametrize("pred", [5, 10, 20])  # windows every 15 / 30 / 60 frames
@pytest.mark.parametrize("model", list(MODELS))
def test_no_observed_label_uses_a_frame_after_its_window(model, pred):
    module = MODELS[model]()
    make = indexed_trial if model == "window" else noise_trial
    trial = make("Suturing_B001", 300)
    recognized, _ = recognize_windows(module, META, [trial], CLASSES, 3, 10, pred)
    seen = recognized[trial.name]
    assert seen.windows.shape == (len(seen.starts), 30)
    assert len(np.unique(seen.windows)) > 1  # labels that vary, so a change would show
    for i, start in enumerate(seen.starts):
        end = int(start) + 30  # first frame after the observation window
        later = recognize_windows(module, META, [changed_after(trial, end)], CLASSES, 3, 10, pred)
        assert (later[0][trial.name].windows[i] == seen.windows[i]).all(), (i, start)
        if model == "window" and i + 1 < len(seen.starts):  # the next window does see it
            assert (later[0][trial.name].windows[i + 1] != seen.windows[i + 1]).any()


def test_tumbling_labels_would_leak_and_window_labels_do_not():
    """The recognizer above, labeled the old way (tumbling 1 s windows from the trial start),
    gives a 0.5 s-horizon pair labels from up to 1 s after its window; per window it does not."""
    trial = indexed_trial("Suturing_B001", 400)
    recognized, truth = recognize_windows(LastFrameRecognizer(), META, [trial], CLASSES, 3, 10, 5)
    seen = recognized[trial.name]
    start = int(seen.starts[1])  # 15: the window covers frames 15..44
    assert start == 15
    features = trial.kinematics[:, :14]
    old = timeline(LastFrameRecognizer(), features, 30)[start : start + 30]
    assert old[-1] == label_of(59)  # frames 30..44 labeled from frame 59: 0.5 s in the future
    assert (seen.windows[1] == label_of(44)).all()  # from the window's own last frame
    # the recognizer's labels of a window all come from its last frame: right on 1 of 10 steps
    assert 0 < observed_accuracy(recognized, truth) < 100


@pytest.mark.parametrize("model", ["window", "offline_future_0"])
def test_the_datamodule_observes_the_window_labels_and_their_causal_history(model):
    module = MODELS[model]()
    make = indexed_trial if model == "window" else noise_trial
    trials = [make(f"Suturing_{u}001", 400) for u in "BCD"]
    recognized, _ = recognize_windows(module, META, trials[:1], CLASSES, 3, 10, 5)

    def test_tensors(data: list[Trial]):
        observed, _ = recognize_windows(module, META, data[:1], CLASSES, 3, 10, 5)
        dm = PredictionDataModule(
            data,
            ["k14", "g"],
            CLASSES,
            "B",
            pred=5,
            val="none",
            test_observed_gestures=observed,
        )
        dm.setup("fit")
        return [dm.test_set.tensors[i] for i in (1, 7, 8, 9)]  # g_obs, elapsed, past, pace

    g_obs, elapsed, past, pace = test_tensors(trials)
    windows = recognized[trials[0].name].windows
    assert (g_obs.numpy() == windows[:, ::3]).all()
    for i in (2, 7, len(windows) - 2):
        end = int(recognized[trials[0].name].starts[i]) + 30
        g2, e2, p2, pace2 = test_tensors([changed_after(trials[0], end), *trials[1:]])
        assert (g2[i] == g_obs[i]).all() and e2[i] == elapsed[i] and (p2[i] == past[i]).all()
        assert pace2[i] == pace[i]


@pytest.mark.parametrize("future", [0, 12])
def test_offline_window_labels_are_its_own_labels_where_the_window_ends_a_block(future):
    """A window that ends at a block's end (every 30 frames, 5 blocks) gets at ``future=0`` the
    labels of the whole-trial forward (a causal network: the trial's later frames change
    nothing before them); a window that ends inside a block (every other one at 15-frame
    strides) does not wait for the block's missing frames: the whole-trial forward's labels of
    its last frames see frames after its end, and changing them changes those labels."""
    module, trial = offline_module(future, seed=1), noise_trial("Suturing_B001", 600, seed=2)

    def features(t: Trial) -> np.ndarray:  # the recognizer's input (k14, scaled)
        return normalized_trials(META, [t], CLASSES)[0].features

    for pred in (10, 5):
        seen = recognize_windows(module, META, [trial], CLASSES, 3, 10, pred)[0][trial.name]
        assert len(np.unique(seen.timeline)) > 1
        assert (seen.timeline == timeline(module, features(trial), 0)).all()  # whole-trial forward
        leaked = 0
        for start, labels in zip(seen.starts, seen.windows, strict=True):
            end = int(start) + 30
            if end % 6 == 0 and future == 0:
                assert (labels == seen.timeline[start:end]).all(), start
            whole = timeline(module, features(changed_after(trial, end)), 0)[start:end]
            leaked += int((whole != seen.timeline[start:end]).any())
        if future or pred == 5:  # the whole-trial labels of some window see past its end
            assert leaked > 0, (future, pred)
        else:
            assert leaked == 0


@pytest.mark.parametrize(
    ("future", "match"),
    [(None, "model.net.future is null"), (30, "30 frames of future .* at most 25 frames")],
)
def test_an_offline_recognizer_that_would_see_past_the_window_is_refused(future, match):
    trial = noise_trial("Suturing_B001", 300)
    with pytest.raises(ConfigError, match=match):
        recognize_windows(offline_module(future), META, [trial], CLASSES, 3, 10, 10)


def test_a_window_shorter_than_the_recognizers_is_refused():
    with pytest.raises(ConfigError, match="obs \\* downsample = 15 frames"):
        recognize_windows(
            LastFrameRecognizer(), META, [indexed_trial("Suturing_B001", 200)], CLASSES, 3, 5, 5
        )


@pytest.mark.slow
def test_end_to_end_trains_a_bounded_future_offline_recognizer_per_override_list(tmp_path):
    """task.recognition.model=recognition_offline with task.recognition.overrides: the overrides
    reach the recognizer's model, it trains into a folder of its own for that list (another list:
    another folder, so a checkpoint of other settings is never reused) and its window labels
    are observed."""
    from test_prediction import load, make_cfg

    from surgact.experiment.loop import run
    from surgact.experiment.tasks import prediction

    small = ["model.net.channels=8", "model.net.n_layers=3", "model.net.n_stages=2"]

    def cfg_of(future: int):
        overrides = ",".join(f"'{o}'" for o in [*small, f"model.net.future={future}"])
        return make_cfg(
            tmp_path,
            *TINY_END_TO_END,
            "task.recognition.model=recognition_offline",
            f"task.recognition.overrides=[{overrides}]",
            "+task.recognition.trainer.max_epochs=1",
        )

    cfg = cfg_of(0)
    rec_cfg = prediction.recognition_config(cfg, tmp_path / "rec")
    assert rec_cfg.model.net.future == 0 and rec_cfg.model.net.channels == 8
    folds = prediction.own_recognition_dir(cfg)
    assert folds.parent.name.startswith("k14_recognition_offline_")
    assert prediction.own_recognition_dir(cfg_of(6)) != folds
    results = run(cfg)["per_fold"]["B"]
    record = json.loads((folds / "fold_B.json").read_text())
    assert record["config"]["model"]["net"]["future"] == 0
    assert results["recognition_observed_acc"] >= 0
    trials, data_hash = load(cfg)
    _, info = prediction.recognized_gestures(cfg, trials, "B", data_hash)
    assert not info["trained_now"]
    assert info["checkpoint"] == str(folds / "fold_B" / "checkpoints" / "best.ckpt")
