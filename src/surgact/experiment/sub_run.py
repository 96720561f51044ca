"""The config of a run inside a run: the context recognizer of feature part ``ci``, the
recognizer of end-to-end prediction.

A sub-run is the parent run's config with the ``task`` and ``model`` groups chosen again and
composed by Hydra (the model option's training recipe, ``conf/training/<option>.yaml``, applied
over the parent's trainer, callbacks and data module, as on the command line), its own frame
features and output folder, then the caller's last settings.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf

from surgact.config import compose_config
from surgact.errors import ConfigError

RECIPE_CHOICE = "training"  # the group conf/train.yaml chooses by the model option's name


def sub_run_config(
    parent: DictConfig,
    task: str,
    model: str,
    parts: Sequence[str],
    output_dir: Path,
    *last: Mapping[str, Any] | DictConfig,
    chosen_by: str = "the sub-run",
) -> DictConfig:
    """``parent`` with ``task=<task> model=<model>`` composed in, features ``parts`` (named by
    joining them), ``output_dir``, then each of ``last`` merged over it in order. ``chosen_by``
    names the setting that chose the groups (in the one-line error of an unknown option)."""
    try:
        chosen = compose_config([f"task={task}", f"model={model}"])
    except HydraException as error:
        first = str(error).strip().splitlines()[0]
        raise ConfigError(f"{chosen_by} (task={task} model={model}): {first}") from None
    recipe = chosen.hydra.runtime.choices.get(RECIPE_CHOICE)
    base = OmegaConf.to_container(parent, resolve=False)
    assert isinstance(base, dict)
    base["task"] = OmegaConf.to_container(chosen.task, resolve=False)
    base["model"] = OmegaConf.to_container(chosen.model, resolve=False)
    base["features"] = {"name": "_".join(parts), "parts": list(parts)}
    base["output_dir"] = str(output_dir)
    layers: list[Any] = [OmegaConf.create(base)]
    if recipe:  # what the recipe sets wins over the parent's trainer and callbacks
        trained = compose_config(name=f"training/{recipe}")
        layers.append(OmegaConf.masked_copy(trained, [k for k in trained if k != "hydra"]))
    merged = OmegaConf.merge(*layers, *last)
    assert isinstance(merged, DictConfig)
    return merged
