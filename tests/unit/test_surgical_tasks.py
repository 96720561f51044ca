"""Every JIGSAWS surgical task: the per-surgical-task table, classes by config, the class
check, the grammars."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from factories import compose_cfg, make_trial, recorded_accuracy
from omegaconf import OmegaConf

from surgact.data import compass
from surgact.data.jigsaws_surgical_tasks import SURGICAL_TASKS, check_classes, surgical_task_spec
from surgact.data.synthetic import SyntheticSource
from surgact.data.synthetic_grammar import GRAMMARS
from surgact.data.trial import UNLABELED, trial_name_match
from surgact.errors import ConfigError, DataError
from surgact.experiment.fold_data import config_source


def test_table_holds_the_release_facts() -> None:
    assert sum(len(t) for t in SURGICAL_TASKS["Suturing"].trials.values()) == 39
    assert sum(len(t) for t in SURGICAL_TASKS["Needle_Passing"].trials.values()) == 28
    assert sum(len(t) for t in SURGICAL_TASKS["Knot_Tying"].trials.values()) == 36
    assert "G" not in SURGICAL_TASKS["Needle_Passing"].users
    assert SURGICAL_TASKS["Knot_Tying"].classes == (1, 11, 12, 13, 14, 15)
    assert {9, 10} <= set(SURGICAL_TASKS["Needle_Passing"].classes)
    assert (
        5 in SURGICAL_TASKS["Needle_Passing"].objects and 6 in SURGICAL_TASKS["Knot_Tying"].objects
    )
    assert SURGICAL_TASKS["Knot_Tying"].context_names[4] == "knot_state"
    assert (
        3 in SURGICAL_TASKS["Knot_Tying"].fifth_states
        and 3 not in SURGICAL_TASKS["Suturing"].fifth_states
    )
    with pytest.raises(ConfigError, match="not a JIGSAWS task"):
        surgical_task_spec("Peg_Transfer")


@pytest.mark.parametrize(
    ("overrides", "task", "classes"),
    [
        (["data=synthetic"], "Suturing", [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]),
        (
            ["data=synthetic", "data.surgical_task=Knot_Tying"],
            "Knot_Tying",
            [1, 11, 12, 13, 14, 15],
        ),
        (
            ["data=jigsaws", "data.root=x", "data.surgical_task=Needle_Passing"],
            "Needle_Passing",
            [1, 2, 3, 4, 5, 6, 8, 9, 10, 11],
        ),
        (["data=jigsaws_knot_tying", "data.root=x"], "Knot_Tying", [1, 11, 12, 13, 14, 15]),
        (
            ["data=jigsaws_needle_passing", "data.root=x"],
            "Needle_Passing",
            [1, 2, 3, 4, 5, 6, 8, 9, 10, 11],
        ),
        (
            ["data=synthetic", "data.surgical_task=Knot_Tying", "data.classes=[1,12]"],
            "Knot_Tying",
            [1, 12],
        ),
    ],
)
def test_classes_follow_the_task(overrides: list[str], task: str, classes: list[int]) -> None:
    cfg = compose_cfg(*overrides)
    assert cfg.data.surgical_task == task
    assert config_source(cfg).surgical_task == task  # the built source's
    assert list(cfg.data.classes) == classes


def test_synthetic_users_follow_the_task() -> None:
    assert compose_cfg("data.surgical_task=Needle_Passing").data.users == "BCDEFHI"
    assert compose_cfg().data.users == "BCDEFGHI"


def test_wrong_classes_name_every_file_and_gesture() -> None:
    trials = [
        make_trial("Needle_Passing_B001", gestures=[(0, 60, 1), (60, 120, 9)]),
        make_trial("Needle_Passing_C002", gestures=[(0, 60, 10), (60, 120, 2)]),
        make_trial("Needle_Passing_D001", gestures=[(0, 120, 9)]),
        make_trial("Needle_Passing_E001", gestures=[(0, 120, 2)]),
    ]
    with pytest.raises(ConfigError) as err:
        check_classes(trials, [1, 2, 3, 4, 5, 6, 8, 11])
    message = str(err.value)
    assert "\n" not in message
    assert "G9 in Needle_Passing_B001, Needle_Passing_D001" in message
    assert "G10 in Needle_Passing_C002" in message and "E001" not in message
    check_classes(trials, SURGICAL_TASKS["Needle_Passing"].classes)  # the task's default passes


@pytest.mark.parametrize("task", list(SURGICAL_TASKS))
def test_synthetic_generates_the_task_grammar(task: str) -> None:
    spec, grammar = SURGICAL_TASKS[task], GRAMMARS[task]
    source = SyntheticSource(surgical_task=task, users=spec.users[:4], trials_per_user=(2, 3))
    trials = source.load(("kinematics", "context"))
    assert {t.user for t in trials} == set(spec.users[:4])
    assert all(t.name.startswith(f"{task}_") and t.surgical_task == task for t in trials)
    allowed = grammar.allowed_transitions()
    seen: set[int] = set()
    for t in trials:
        labels = t.gestures[t.gestures != UNLABELED]
        seq = [int(g) for i, g in enumerate(labels) if i == 0 or labels[i - 1] != g]
        assert seq[0] in grammar.start_probs and seq[-1] == grammar.end
        assert all(b in allowed[a] for a, b in zip(seq, seq[1:], strict=False)), t.name
        seen |= set(seq)
        for j, states in enumerate(spec.context_states):
            assert set(np.unique(t.context[:, j]).tolist()) <= states, (t.name, j)
    assert seen <= set(spec.classes)
    assert len(seen) >= len(spec.classes) - 3  # the common gestures all occur
    check_classes(trials, spec.classes)


def test_synthetic_tasks_differ_and_suturing_keeps_its_settings() -> None:
    suturing = SyntheticSource()
    assert "surgical_task" not in suturing.settings()  # the v1 data hash of the default data
    knots = SyntheticSource(surgical_task="Knot_Tying")
    assert knots.settings()["surgical_task"] == "Knot_Tying" and "task" not in knots.settings()
    assert knots.fingerprint() != suturing.fingerprint()
    with pytest.raises(ConfigError, match="synthetic dataset has"):
        SyntheticSource(surgical_task="Peg_Transfer")


def _write(path: Path, rows: list[str]) -> Path:
    path.write_text("".join(f"{r}\n" for r in rows))
    return path


@pytest.mark.parametrize(
    ("surgical_task", "recorded"),
    [
        ("Knot_Tying", "355d0ffabad2f58c14a2d9aab7cbfc26ae28b62d8d5822cf145961cb148b44c0"),
        ("Needle_Passing", "577c4d9090262d72c13d3381fc3fd99a6e91fe10796e9a1c0780d3abbf7d5d77"),
    ],
)
def test_the_synthetic_data_hash_of_a_surgical_task_is_the_one_recorded_before_its_rename(
    surgical_task: str, recorded: str
) -> None:
    """The setting is named surgical_task now; the hash still reads it as "task" (its name when
    the hash was first computed), so run folders of this data made before keep resuming."""
    source = SyntheticSource(surgical_task=surgical_task, users="BC", trials_per_user=(1, 1))
    assert source.fingerprint() == recorded


def test_a_trial_name_s_parts_name_the_surgical_task() -> None:
    match = trial_name_match("Knot_Tying_C004", "Knot_Tying")
    assert match is not None and match.groupdict() == {
        "surgical_task": "Knot_Tying",
        "user": "C",
        "number": "004",
    }
    assert trial_name_match("Knot_Tying_C004", "Suturing") is None
    assert compass.jigsaws_to_compass("Needle_Passing_D002") == "Needle_Passing_S04_T02"
    assert compass.compass_to_jigsaws("Needle_Passing_S04_T02") == "Needle_Passing_D002"


def test_the_data_configs_resolver_names_the_surgical_task() -> None:
    cfg = OmegaConf.create(
        {
            "surgical_task": "Needle_Passing",
            "classes": "${surgact_surgical_task:${surgical_task},classes}",
            "users": "${surgact_surgical_task:[Suturing,Needle_Passing],users}",
        }
    )
    assert (
        cfg.classes == list(surgical_task_spec("Needle_Passing").classes)
        and cfg.users == "BCDEFGHI"
    )
    old = OmegaConf.create({"classes": "${surgact_task:Suturing,classes}"})
    with pytest.raises(Exception, match=r"the resolver is now surgact_surgical_task") as refused:
        _ = old.classes
    assert "surgact_task" in str(refused.value)  # names the key to rename


def test_per_task_is_refused_naming_per_surgical_task_and_old_runs_keep_their_key(
    tmp_path: Path,
) -> None:
    """``data.per_task`` (the source class built per surgical task) is ``per_surgical_task``
    now: typed, it is refused in one line naming the new key; a run recorded under the old name
    keeps its config key (it resumes) and its recorded data config still builds its source."""
    from surgact.data.multi_surgical_task import MultiSurgicalTaskSource
    from surgact.experiment.config_key import config_key
    from surgact.experiment.preflight import preflight_problems, renamed_override
    from surgact.utils.registry import build_source

    line = (
        "data.per_task: renamed data.per_surgical_task (the surgical task; task= is the "
        "learning task)"
    )
    assert renamed_override(["data=synthetic_tasks", "data.per_task=x"]) == line
    cfg = compose_cfg("data=synthetic_tasks", "fold_protocol=loto", out=tmp_path)
    assert preflight_problems(cfg, outputs=False) == []
    old = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    old.data.per_task = old.data.pop("per_surgical_task")  # as runs recorded it before
    assert preflight_problems(old, outputs=False) == [line]  # a config of one's own
    assert config_key(old) == config_key(cfg)
    source = build_source(OmegaConf.to_container(old.data, resolve=True), "config.data")
    assert isinstance(source, MultiSurgicalTaskSource)
    assert all(isinstance(s, SyntheticSource) for s in source.sources.values())
    assert list(source.sources) == ["Suturing", "Needle_Passing", "Knot_Tying"]


def test_the_old_multi_task_source_is_refused_naming_the_new_and_old_runs_keep_their_key(
    tmp_path: Path,
) -> None:
    """``surgact.data.multitask.MultiTaskSource`` (several surgical tasks as one source, not
    multi-task learning) is ``multi_surgical_task.MultiSurgicalTaskSource`` now: named in a
    config, it is refused in one line naming the new one; a run recorded under the old name keeps
    its config key and its recorded data config still builds its source."""
    from surgact import config
    from surgact.data.multi_surgical_task import MultiSurgicalTaskSource
    from surgact.experiment.config_key import config_key
    from surgact.experiment.preflight import preflight_problems
    from surgact.utils import registry
    from surgact.utils.registry import build_source

    old_target = "surgact.data.multitask.MultiTaskSource"
    new_target = "surgact.data.multi_surgical_task.MultiSurgicalTaskSource"
    assert config.RENAMED_SOURCES == registry.RENAMED_SOURCES == {old_target: new_target}
    cfg = compose_cfg("data=synthetic_tasks", "fold_protocol=loto", out=tmp_path)
    assert cfg.data._target_ == new_target
    old = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    old.data._target_ = old_target  # as runs recorded it before
    assert preflight_problems(old, outputs=False) == [
        f"data._target_={old_target}: renamed {new_target} (several surgical tasks as one "
        "source; task= is the learning task)"
    ]
    assert config_key(old) == config_key(cfg)
    source = build_source(OmegaConf.to_container(old.data, resolve=True), "config.data")
    assert isinstance(source, MultiSurgicalTaskSource)
    assert list(source.sources) == ["Suturing", "Needle_Passing", "Knot_Tying"]


def test_context_states_come_from_the_task(tmp_path: Path) -> None:
    rows = ["0 0 0 0 0 0", "10 0 5 2 0 1", "20 2 0 2 0 2"]
    path = _write(tmp_path / "Needle_Passing_S02_T01.txt", rows)
    assert compass.read_context(path, 30, "Needle_Passing")[15, 1] == 5
    with pytest.raises(DataError, match="left_contact = 5 is not a known state of Suturing"):
        compass.read_context(path, 30, "Suturing")
    knots = _write(tmp_path / "Knot_Tying_S02_T01.txt", ["0 0 6 3 0 0", "10 3 0 3 0 3"])
    assert compass.read_context(knots, 20, "Knot_Tying")[19, 4] == 3
    with pytest.raises(DataError, match="left_contact = 6 is not a known state of Needle_Passing"):
        compass.read_context(knots, 20, "Needle_Passing")


def test_context_problems_lists_every_problem_of_a_file(tmp_path: Path) -> None:
    rows = ["0 0 0 0 0 0", "10 0 7 0 0 0", "20 0 0 0 0", "30 0 0 0 0 9", "40 0 0 0 0 0"]
    path = _write(tmp_path / "Knot_Tying_S02_T01.txt", rows)
    problems = compass.context_problems(path, 200, "Knot_Tying")
    assert len(problems) == 4, problems
    assert all(p.startswith(str(path)) for p in problems)
    text = "\n".join(problems)
    assert "line 2: left_contact = 7" in text and "line 3: expected 6 columns" in text
    assert "line 4: knot_state = 9" in text and "rows end at frame 40" in text
    clean = _write(tmp_path / "c.txt", ["0 0 0 0 0 0", "10 0 0 0 0 0"])
    assert compass.context_problems(clean, 15, "Knot_Tying") == []


TINY = [
    "latency_windows=2",
    "figures=false",
    "trainer.max_epochs=1",
    "+trainer.limit_val_batches=2",
    "trainer.enable_progress_bar=false",
]


SMALL = [
    "data.users=BCD",
    "data.trials_per_user=[2,3]",
    "data.mean_duration_s=20",
]


def _compose_run(overrides: list[str], out: Path):
    features = [] if any(o.startswith("features=") for o in overrides) else ["features=k14_c"]
    return compose_cfg(*TINY, *features, *overrides, out=out)


@pytest.mark.slow
def test_knot_tying_loso_run_records_task_and_protocol(tmp_path: Path) -> None:
    import json

    from surgact.experiment.loop import run

    cfg = _compose_run(
        [*SMALL, "data.surgical_task=Knot_Tying", "fold_protocol=loso", "fold=2"], tmp_path
    )
    results = run(cfg)
    assert results["fold_protocol"] == "loso" and results["folds"] == ["2"]
    assert results["config"]["data"]["surgical_task"] == "Knot_Tying"
    fold = json.loads((tmp_path / "folds" / "fold_2.json").read_text())
    assert fold["fold_protocol"] == "loso"
    assert sorted(fold["fold"]["test"]) == ["Knot_Tying_B002", "Knot_Tying_C002", "Knot_Tying_D002"]
    assert not any(n.endswith("002") for n in fold["fold"]["train"] + fold["fold"]["val"])
    assert fold["classes"] == [1, 11, 12, 13, 14, 15]
    assert results["per_fold"]["2"]["acc"] == pytest.approx(recorded_accuracy(tmp_path, "2"))


def test_a_wrong_class_list_fails_before_training(tmp_path: Path) -> None:
    from surgact.experiment.loop import run

    cfg = _compose_run(
        [*SMALL, "data.surgical_task=Knot_Tying", "data.classes=[1,12,13,14,15]"], tmp_path
    )
    with pytest.raises(ConfigError, match=r"lacks gesture\(s\) of the data: G11 in synthetic"):
        run(cfg)
    assert not (tmp_path / "folds").exists()


def test_multi_surgical_task_source_and_shared_context() -> None:
    from functools import partial

    from surgact.data.multi_surgical_task import MultiSurgicalTaskSource

    source = MultiSurgicalTaskSource(
        ["Suturing", "Knot_Tying"], partial(SyntheticSource, users="BC", trials_per_user=(2, 2))
    )
    trials = source.load(("kinematics", "context"))
    assert (
        sorted({t.surgical_task for t in trials}) == ["Knot_Tying", "Suturing"] and len(trials) == 8
    )
    assert source.shared_context() == (
        "left_holding",
        "left_contact",
        "right_holding",
        "right_contact",
    )
    both_needles = MultiSurgicalTaskSource(["Suturing", "Needle_Passing"], partial(SyntheticSource))
    assert both_needles.shared_context()[-1] == "needle_state"
    assert source.fingerprint(("kinematics",)) != both_needles.fingerprint(("kinematics",))
    with pytest.raises(ConfigError, match="distinct JIGSAWS tasks"):
        MultiSurgicalTaskSource(["Suturing", "Suturing"], partial(SyntheticSource))


@pytest.mark.slow
def test_leave_one_task_out_run(tmp_path: Path) -> None:
    import json

    from surgact.experiment.loop import run

    overrides = [
        "data=synthetic_tasks",
        "data.surgical_tasks=[Suturing,Needle_Passing]",
        "+data.users=BCD",
        "data.trials_per_user=[2,2]",
        "data.mean_duration_s=20",
        "fold_protocol=loto",
        "fold=Needle_Passing",
    ]
    cfg = _compose_run(overrides, tmp_path)
    assert list(cfg.data.classes) == [1, 2, 3, 4, 5, 6, 8, 9, 10, 11]
    results = run(cfg)
    assert results["folds"] == ["Needle_Passing"] and results["fold_protocol"] == "loto"
    fold = json.loads((tmp_path / "folds" / "fold_Needle_Passing.json").read_text())
    assert all(n.startswith("Needle_Passing_") for n in fold["fold"]["test"])
    assert all(n.startswith("Suturing_") for n in fold["fold"]["train"] + fold["fold"]["val"])


@pytest.mark.slow
def test_context_recognizer_leave_one_task_out(tmp_path: Path) -> None:
    """task=context over the shared COMPASS label space: train on Suturing, test on
    Needle_Passing (its ring state gets a class of its own in the union space)."""
    import json

    from surgact.experiment.loop import run

    overrides = [
        "data=synthetic_tasks",
        "data.surgical_tasks=[Suturing,Needle_Passing]",
        "+data.users=BC",
        "data.trials_per_user=[2,2]",
        "data.mean_duration_s=20",
        "fold_protocol=loto",
        "fold=Needle_Passing",
        "task=context",
        "features=k14",
    ]
    results = run(_compose_run(overrides, tmp_path))
    fold = json.loads((tmp_path / "folds" / "fold_Needle_Passing.json").read_text())
    assert fold["context_classes"][1] == [0, 2, 3, 4, 5]  # union: tissue (Suturing), ring (NP)
    assert all(n.startswith("Needle_Passing_") for n in fold["fold"]["test"])
    acc = recorded_accuracy(tmp_path, "Needle_Passing")  # the five states of every test frame
    assert results["per_fold"]["Needle_Passing"]["acc"] == pytest.approx(acc)


def test_the_preflight_offers_the_tasks_and_protocols_of_the_data_layer() -> None:
    from surgact.data.folds import PROTOCOLS
    from surgact.experiment.preflight import _protocol, _surgical_task

    (task,) = _surgical_task(OmegaConf.create({"data": {"surgical_task": "Sewing"}}))
    assert task.endswith(f"choose one of {list(SURGICAL_TASKS)}")
    (protocol,) = _protocol(OmegaConf.create({"fold_protocol": "lopo"}))
    assert protocol.endswith(f"choose one of {list(PROTOCOLS)}")


def test_inferred_context_is_refused_outside_louo(tmp_path: Path) -> None:
    from surgact.experiment.loop import run

    cfg = _compose_run([*SMALL, "features=k14_ci", "fold_protocol=loso", "fold=1"], tmp_path)
    with pytest.raises(ConfigError, match="feature ci .* per LOUO fold"):
        run(cfg)
    assert not (tmp_path / "folds").exists()
