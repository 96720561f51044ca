"""The removed causal stream models (model=recognition_stream, model=context_stream): named on
the command line, by a checkpoint or by a run's network, each is refused in one line that names
its replacement, the bounded-future offline network."""

from __future__ import annotations

import pytest
from factories import assert_one_line_error, train_py

from surgact.errors import ConfigError
from surgact.train import removed_option
from surgact.utils.registry import module_class, network_class


@pytest.mark.parametrize(
    ("arg", "replacement"),
    [
        ("model=recognition_stream", "model=recognition_offline model.net.future=30"),
        ("model=context_stream", "model=context_offline"),
        ("task.context.model=context_stream", "task.context.model=context_offline"),
        ("task.recognition.model=recognition_stream", "model=recognition_offline"),
        ("experiment=stream_k14", "model=recognition_offline"),
        ("experiment=context_stream_k14", "model=context_offline"),
    ],
)
def test_a_removed_option_on_the_command_line_names_its_replacement(arg, replacement) -> None:
    problem = removed_option(["features=k14", arg])
    assert problem is not None and "was removed" in problem and replacement in problem
    assert "\n" not in problem


def test_the_options_that_replace_them_are_not_refused() -> None:
    for arg in ("model=recognition_offline", "model=context_offline", "model=recognition"):
        assert removed_option([arg, "task.context.model=context_offline"]) is None


def test_their_checkpoints_and_networks_are_refused_naming_the_replacement() -> None:
    removed = {
        ("surgact.models.recognition_stream.StreamRecognitionModule", "recognition"): "future=30",
        ("surgact.models.context_stream.ContextStreamModule", "context"): "context_offline",
    }
    for (name, task), replacement in removed.items():
        with pytest.raises(ConfigError, match="was removed") as error:
            module_class(name, task, "checkpoint old.ckpt")
        assert replacement in str(error.value) and "\n" not in str(error.value)
    with pytest.raises(ConfigError, match="model=recognition_stream was removed"):
        network_class("surgact.models.stream_network.StreamEnsemble", "model.net._target_")


def test_train_py_refuses_model_recognition_stream_in_one_line() -> None:
    proc = train_py("model=recognition_stream", "features=k14")
    assert proc.returncode == 2
    assert_one_line_error(proc, "model=recognition_stream was removed", "recognition_offline")
