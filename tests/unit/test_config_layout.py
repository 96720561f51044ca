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
