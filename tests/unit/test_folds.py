import numpy as np
import pytest
from factories import make_dataset, make_trial, module_kwargs

from surgact.data.folds import fold_keys, make_fold, resolve_fold_users
from surgact.data.recognition_data import RecognitionDataModule
from surgact.errors import ConfigError, DataError

CLASSES = [1, 2, 3]


def test_louo_fold_keeps_the_test_user_out_of_train_and_validation():
    trials = make_dataset("BCDE", 3)
    for user in "BCDE":
        fold = make_fold(trials, user, "trial")
        assert all(name.split("_")[1][0] == user for name in fold.test)
        assert len(fold.test) == 3
        assert not any(name.split("_")[1][0] == user for name in fold.train + fold.val)
        assert set(fold.train).isdisjoint(fold.val)
        assert len(fold.train) + len(fold.val) + len(fold.test) == len(trials)


def test_val_strategies():
    trials = make_dataset("BCD", 3)
    by_trial = make_fold(trials, "B", "trial")
    assert by_trial.val == ("Suturing_C003", "Suturing_D003")
    by_user = make_fold(trials, "B", "user")
    assert by_user.val == ("Suturing_C001", "Suturing_C002", "Suturing_C003")
    assert make_fold(trials, "B", "none").val == ()
    with pytest.raises(ConfigError, match="datamodule.val"):
        make_fold(trials, "B", "random")


def test_unknown_fold_user_is_a_config_error():
    trials = make_dataset("BC", 2)
    with pytest.raises(ConfigError, match="fold=.*Z"):
        resolve_fold_users(trials, "Z")
    assert resolve_fold_users(trials, "all") == ["B", "C"]
    assert resolve_fold_users(trials, "C") == ["C"]


def _datamodule(trials, user="B", **kwargs):
    dm = RecognitionDataModule(trials, ["k14"], CLASSES, user, **kwargs)
    dm.setup()
    return dm


def test_no_test_user_window_in_training_or_validation():
    trials = make_dataset("BCD", 3)
    dm = _datamodule(trials, "C")
    # user offset is encoded in the features: C's raw mean is 2, B 1, D 3
    raw = {t.name: t.kinematics[:, 38:41].mean() for t in trials}
    assert all(abs(raw[n] - 2.0) < 0.3 for n in dm.fold.test)
    assert not set(dm.fold.test) & set(dm.fold.train + dm.fold.val)
    n_train_frames = sum(120 for _ in dm.fold.train)
    assert len(dm.train_set) == n_train_frames // 30


def test_scaler_is_fit_on_training_split_only():
    trials = make_dataset("BCD", 3)
    dm = _datamodule(trials, "B")
    train = [t for t in trials if t.name in dm.fold.train]
    from surgact.data.jigsaws_format import K14

    expected = np.concatenate([t.kinematics[:, list(K14)] for t in train]).mean(0)
    np.testing.assert_allclose(dm.scaler.mean_, expected, rtol=1e-5)
    # changing the test user's data does not change the scaler
    changed = [
        make_trial(t.name, 120, [(0, 120, 1)], seed=99, offset=100.0) if t.user == "B" else t
        for t in trials
    ]
    dm2 = _datamodule(changed, "B")
    np.testing.assert_array_equal(dm.scaler.mean_, dm2.scaler.mean_)
    np.testing.assert_array_equal(dm.scaler.scale_, dm2.scaler.scale_)


def test_unlabeled_frames_are_excluded_and_test_windows_stitch_back():
    trials = make_dataset("BC", 2, n_frames=100)
    trials[0].gestures[:7] = 0  # unlabeled head
    dm = _datamodule(trials, "B", val="none")
    lengths = {t.name: t.n_frames for t in dm.test_trials}
    assert lengths == {"Suturing_B001": 93, "Suturing_B002": 100}
    labels = np.concatenate([y.numpy() for _, y in dm.test_dataloader()])
    stitched = dm.stitch_test(labels)
    for t in dm.test_trials:
        np.testing.assert_array_equal(stitched[t.name], t.labels)


def test_strided_training_windows():
    trials = make_dataset("BC", 2, n_frames=120)
    dm = _datamodule(trials, "B", val="none", train_stride=10)
    assert len(dm.train_set) == 2 * len(range(0, 120 - 30 + 1, 10))


def test_unknown_gesture_and_short_trial_are_data_errors():
    trials = make_dataset("BC", 2)
    trials[1].gestures[5] = 7
    trials[1].sources["gestures"] = "transcriptions/Suturing_B002.txt"
    with pytest.raises(DataError, match="Suturing_B002.txt.*G7"):
        _datamodule(trials)
    short = make_dataset("BC", 2)
    short[2] = make_trial("Suturing_C001", 20, [(0, 20, 1)])
    with pytest.raises(DataError, match="fewer than one window"):
        _datamodule(short)


def test_eval_batch_size_changes_speed_not_predictions():
    import torch

    from surgact.models.recognition import RecognitionModule

    trials = make_dataset("BC", 2, n_frames=300)
    torch.manual_seed(0)
    model = RecognitionModule(in_dim=14, n_classes=3, **module_kwargs("recognition")).eval()
    outputs = []
    for size in (10, 256):
        dm = _datamodule(trials, "B", val="none", eval_batch_size=size)
        with torch.inference_mode():
            outputs.append(torch.cat([model(x) for x, _ in dm.test_dataloader()]))
    torch.testing.assert_close(outputs[0], outputs[1], atol=1e-5, rtol=1e-5)
    assert torch.equal(outputs[0].argmax(-1), outputs[1].argmax(-1))


def _uneven():
    """B has trials 1-3, C trials 1-2, D trial 1 and 3 (no trial 2)."""
    names = ["B001", "B002", "B003", "C001", "C002", "D001", "D003"]
    return [make_trial(f"Suturing_{n}", seed=i) for i, n in enumerate(names)]


def test_loso_holds_out_trial_number_k_of_every_user():
    trials = _uneven()
    assert fold_keys(trials, "loso") == ["1", "2", "3"]
    fold = make_fold(trials, "2", "trial", "loso")
    assert fold.test == ("Suturing_B002", "Suturing_C002")  # D has no trial 2: nothing to test
    assert fold.protocol == "loso"
    assert all(not n.endswith("002") for n in fold.train + fold.val)
    assert fold.val == ("Suturing_B003", "Suturing_D003")  # last of users with two trials left
    assert len(fold.train) + len(fold.val) + len(fold.test) == len(trials)
    by_key = make_fold(trials, "3", "user", "loso")  # validation: the next trial number, 1
    assert by_key.val == ("Suturing_B001", "Suturing_C001", "Suturing_D001")
    assert resolve_fold_users(trials, 1, "loso") == ["1"]
    with pytest.raises(ConfigError, match="no such trial number"):
        resolve_fold_users(trials, "5", "loso")


def test_loto_holds_out_one_task():
    trials = make_dataset("BC", 2) + [
        make_trial(f"Knot_Tying_{n}", seed=i) for i, n in enumerate(["B001", "B002", "C001"])
    ]
    assert fold_keys(trials, "loto") == ["Knot_Tying", "Suturing"]
    fold = make_fold(trials, "Knot_Tying", "trial", "loto")
    assert all(n.startswith("Knot_Tying") for n in fold.test) and len(fold.test) == 3
    assert all(n.startswith("Suturing") for n in fold.train + fold.val)
    assert fold.val == ("Suturing_B002", "Suturing_C002")
    with pytest.raises(ConfigError, match="two surgical tasks or more"):
        resolve_fold_users(make_dataset("BC", 2), "all", "loto")


def test_unknown_protocol_is_a_config_error():
    with pytest.raises(ConfigError, match="fold_protocol='lopo'"):
        make_fold(make_dataset("BC", 2), "B", "trial", "lopo")
