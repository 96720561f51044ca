"""The config house: model options build modules only, recipes compose the same config as the
groups they choose, sub-runs are composed by Hydra, and each setting is declared once."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest
from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf, open_dict

from surgact.config import CONFIG_DIR, compose_config
from surgact.experiment.tasks import inferred_context

RECIPES = {
    "prediction_e2e": ["task=prediction", "features=k14_g", "task.gestures=recognized"],
    "errors_hgb_online": [
        "task=errors",
        "model=errors_hgb",
        "model.online_window=30",
        "model.boundary_jitter=30",
        "model.trailing_window=30",
    ],
}
MODEL_OPTIONS = sorted(p.stem for p in (Path(CONFIG_DIR) / "model").glob("*.yaml"))


def composed(*overrides: str) -> DictConfig:
    cfg = compose_config([*overrides, "output_dir=/unused"])
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


@pytest.mark.parametrize("recipe", sorted(RECIPES))
def test_an_experiment_recipe_is_the_run_of_its_groups(recipe: str) -> None:
    """``experiment=<recipe>`` composes exactly what the groups it names compose, also under
    further command-line settings (they still win)."""
    assert composed(f"experiment={recipe}") == composed(*RECIPES[recipe])
    late = "trainer.max_epochs=3"
    assert composed(f"experiment={recipe}", late) == composed(*RECIPES[recipe], late)


@pytest.mark.parametrize("option", MODEL_OPTIONS)
def test_a_model_option_sets_the_model_and_its_training_recipe_only(option: str) -> None:
    """Choosing a model changes ``model`` and what its training recipe (conf/training/) sets,
    nothing else (no other group's settings hide in the model option)."""
    plain, chosen = composed(), composed(f"model={option}")
    recipe = chosen_recipe(option)
    for key in set(plain) | set(chosen):
        if key == "model":
            continue
        mine = OmegaConf.masked_copy(chosen, [key])
        theirs = OmegaConf.masked_copy(recipe, [k for k in recipe if k == key])
        expected = OmegaConf.merge(OmegaConf.masked_copy(plain, [key]), theirs)
        assert mine == expected, (option, key)


def chosen_recipe(option: str) -> DictConfig:
    choice = compose_config([f"model={option}"]).hydra.runtime.choices.get("training")
    if not choice:
        return OmegaConf.create({})
    recipe = compose_config(name=f"training/{choice}")
    return OmegaConf.masked_copy(recipe, [k for k in recipe if k != "hydra"])


def _targets(node: DictConfig, prefix: str = "model."):
    """(dotted path, class, set keys) of every node of ``node`` that builds a surgact class."""
    target = node.get("_target_")
    if isinstance(target, str) and target.startswith("surgact."):
        keys = [str(k) for k in node if not str(k).startswith("_")]
        yield prefix, get_class(target), keys
    for key in node:
        child = node._get_node(key)
        if isinstance(child, DictConfig):
            yield from _targets(node[key], f"{prefix}{key}.")


@pytest.mark.parametrize("option", MODEL_OPTIONS)
def test_every_setting_of_a_model_option_is_declared_once(option: str) -> None:
    """What the YAML sets has no default in the constructor it goes to (no second value to
    drift), and every setting is a parameter of that constructor."""
    model = composed(f"model={option}").model
    for prefix, cls, keys in _targets(model):
        params = inspect.signature(cls).parameters
        for key in keys:
            if key == "net":
                continue
            assert key in params, f"{prefix}{key}: not a parameter of {cls.__name__}"
            default = params[key].default
            assert default is inspect.Parameter.empty, (
                f"{prefix}{key}: {cls.__name__} also defaults it to {default!r}"
            )


@pytest.mark.parametrize("option", ["recognition_offline", "context_offline"])
def test_the_crop_augmentation_is_declared_once(option: str) -> None:
    """The sequence models' recipes take ``task.datamodule.augmentation`` from
    conf/augmentation/ (every setting off, but speed perturbation);
    its class defaults none of them."""
    node = composed(f"model={option}").task.datamodule.augmentation
    targets = list(_targets(node, "task.datamodule.augmentation."))
    assert [cls.__name__ for _, cls, _ in targets] == ["CropAugmentation"]
    _, cls, keys = targets[0]
    params = inspect.signature(cls).parameters
    assert sorted(keys) == sorted(p for p in params if p != "self")
    assert all(params[k].default is inspect.Parameter.empty for k in keys)
    on = {"speed": 0.15}
    assert {k: node[k] for k in keys} == {k: on.get(k, 0.0) for k in keys}


def test_the_context_recognizer_of_ci_is_composed_like_its_groups(tmp_path: Path) -> None:
    """The ci sub-run (task.context: task=context model=context_offline on the group's k14) is
    what `python train.py task=context model=context_offline features=k14` composes."""
    parent = composed("features=k14_ci")
    sub = inferred_context.context_config(parent, tmp_path)
    alone = composed("task=context", "model=context_offline", "features=k14")
    alone.output_dir = str(tmp_path)
    assert sub == alone


def test_an_unknown_sub_run_option_is_one_line(tmp_path: Path) -> None:
    from surgact.errors import ConfigError

    parent = composed("features=k14_ci", "task.context.model=nope")
    with pytest.raises(ConfigError) as error:
        inferred_context.context_config(parent, tmp_path)
    assert str(error.value).startswith("task.context (task=context model=nope): ")
    assert "\n" not in str(error.value)


def test_a_checkpoint_saved_before_model_net_is_refused_in_one_line(tmp_path: Path) -> None:
    """A checkpoint whose hyper-parameters hold the network's settings flat (no ``net``) is
    refused with one line saying how to get a new one."""
    import torch

    from surgact.errors import DataError
    from surgact.experiment.checkpoints import load_recognition_checkpoint

    flat = {
        "in_dim": 14,
        "n_classes": 10,
        "d_model": 60,
        "n_layers": 3,
        "n_heads": 2,
        "ff_dim": 128,
        "dropout": 0.1,
        "tcn_channels": [64, 64],
        "kernel_size": 5,
        "pool_kernel": 3,
        "pool_stride": 1,
        "scoring": "frame",
        "lr_factor": 1.0,
        "warmup_steps": 400,
        "weight_decay": 0.0,
        "meta": {"task": "recognition"},
    }
    path = tmp_path / "best.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": flat}, path)
    with pytest.raises(DataError) as error:
        load_recognition_checkpoint(path)
    message = str(error.value)
    assert str(path) in message and "train it again" in message and "\n" not in message


@pytest.mark.parametrize(
    ("overrides", "datamodule"),
    [
        (["task=recognition"], "RecognitionDataModule"),
        (
            ["task=recognition", "model=recognition_offline", "model.net.future=0"],
            "SequenceDataModule",
        ),
        (["task=recognition", "model=recognition_offline"], "SequenceDataModule"),
        (["task=context", "features=k14"], "ContextDataModule"),
        (["task=context", "model=context_offline", "features=k14"], "ContextSequenceDataModule"),
        (["task=prediction"], "PredictionDataModule"),
        (["task=errors", "model=errors"], "ErrorDataModule"),
    ],
)
def test_each_learning_task_names_its_own_data_module(overrides, datamodule) -> None:
    """One data module class per learning task (and per sequence recipe), declaring the task it
    serves; no data module takes the task as a setting."""
    cfg = composed(*overrides)
    cls = get_class(cfg.task.datamodule._target_)
    assert cls.__name__ == datamodule and cls.task == cfg.task.name
    assert "task" not in cfg.task.datamodule
    assert "task" not in inspect.signature(cls).parameters


def test_a_data_module_of_another_task_is_refused(tmp_path: Path) -> None:
    from factories import make_dataset

    from surgact.errors import ConfigError
    from surgact.experiment.tasks.common import build_datamodule

    cfg = composed(
        "task=prediction",
        "task.datamodule._target_=surgact.data.recognition_data.RecognitionDataModule",
        "~task.datamodule.downsample",
        "~task.datamodule.obs",
        "~task.datamodule.pred",
        "~task.datamodule.trajectory_target",
    )
    with pytest.raises(ConfigError, match="RecognitionDataModule is the data of task=recognition"):
        build_datamodule(cfg, make_dataset("BCD", 2), "B", "prediction")


# ----- the data source, declared once -------------------------------------------------------------
DATA_OPTIONS = sorted(p.stem for p in (Path(CONFIG_DIR) / "data").glob("*.yaml"))
ROOTED = ("data.root=/data/jigsaws",)


def data_overrides(option: str) -> list[str]:
    return [f"data={option}", *(ROOTED if option.startswith("jigsaws") else ())]


@pytest.mark.parametrize("option", DATA_OPTIONS)
def test_the_data_node_is_the_source_it_builds_each_setting_once(option: str) -> None:
    """Every key of a data option is a setting of the source class it names (``_target_``; a
    multi-task source's per-task settings: of its ``per_surgical_task`` class) or one of the
    run's own keys (``name``, ``classes``), and none is a copy of another (``${data.<key>}``)."""
    from surgact.config import DATA_KEYS
    from surgact.experiment.fold_data import config_source

    data = composed(*data_overrides(option)).data
    cls = get_class(data._target_)
    takes = set(inspect.signature(cls).parameters)
    if "per_surgical_task" in takes:  # the multi-task source: the others are each task's source's
        takes |= set(inspect.signature(get_class(data.per_surgical_task)).parameters) - {"task"}
    own = {"_target_", *DATA_KEYS}
    assert set(data) - own <= takes, set(data) - own - takes
    node = OmegaConf.to_container(data, resolve=False)
    copies = [k for k, v in node.items() if isinstance(v, str) and v.startswith("${data.")]
    assert not copies, copies
    assert type(config_source(composed(*data_overrides(option)))) is cls


def test_the_documented_data_settings_reach_the_source() -> None:
    from surgact.experiment.fold_data import config_source

    source = config_source(
        composed(
            "data=jigsaws",
            "data.root=/j",
            "data.compass_root=/c",
            "data.cache_dir=/k",
            "data.surgical_task=Needle_Passing",
            "data.errors_root=/e",
        )
    )
    assert (str(source.root), str(source.compass_root), str(source.cache_dir)) == ("/j", "/c", "/k")
    assert (source.surgical_task, str(source.errors_root)) == ("Needle_Passing", "/e")
    tasks = config_source(
        composed("data=jigsaws_tasks", "data.root=/j", "data.surgical_tasks=[Suturing]")
    )
    assert [str(s.root) for s in tasks.sources.values()] == ["/j"]
    synthetic = config_source(composed("data=synthetic_tasks", "+data.users=BC"))
    assert {s.users for s in synthetic.sources.values()} == {"BC"}


@pytest.mark.parametrize(
    ("override", "line"),
    [
        ("++data.source.users=BCD", "data.source: removed; the source's settings are the data"),
        ("+data.user=BCD", "data.user: SyntheticSource takes no such setting (it takes seed,"),
        ("data.mean_duration_s=1e9", "data.mean_duration_s=1000000000.0: must be <= 3600.0"),
        ("+data.users=BCD data=synthetic_tasks", None),
        (
            "data=synthetic_tasks +data.surgical_task=Suturing",
            "data.surgical_task: a multi-task source takes",
        ),
        ("data=synthetic_tasks data.difficulty=-1", "data.difficulty=-1: must be >= 0.0"),
        ("data=jigsaws data.root=x data.video_tolerance=-1", "data.video_tolerance=-1: must be >="),
    ],
)
def test_a_data_setting_the_source_does_not_take_is_one_line(
    override: str, line: str | None
) -> None:
    from surgact.config import problems

    found = problems(composed(*override.split()))
    if line is None:
        assert found == []
    else:
        assert len(found) == 1 and found[0].startswith(line), found


def test_the_preflight_names_several_problems_at_once() -> None:
    """A config with three problems (an old data key, a bad bound, an unknown objective): one
    message, a line each, before anything is read."""
    from surgact.experiment.preflight import preflight_problems

    found = preflight_problems(
        composed("++data.source.users=BCD", "seed=-1", "objective=foo"), outputs=False
    )
    assert len(found) == 3, found
    assert found[0].startswith("seed=-1: must be >= 0")
    assert found[1].startswith("data.source: removed")
    assert found[2].startswith("objective='foo': not a metric name")


def test_a_recorded_config_of_the_old_data_layout_is_refused_in_one_line() -> None:
    from surgact.errors import ConfigError
    from surgact.utils.registry import build_source

    old = {"name": "synthetic", "source": {"_target_": "surgact.data.synthetic.SyntheticSource"}}
    with pytest.raises(ConfigError, match=r"config.data.source: a config of the old layout") as e:
        build_source(old, "config.data")
    assert "\n" not in str(e.value)
