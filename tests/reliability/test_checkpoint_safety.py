"""A crafted checkpoint never runs code (issue 15): every entry that reads one refuses it in one
line, before anything of it executes.

The planted ``best.ckpt`` looks like a Lightning checkpoint, but its meta is an object whose
``__reduce__`` writes a marker file when unpickled (what ``torch.load(weights_only=False)`` did).
"""

from __future__ import annotations

import os
from pathlib import Path

import lightning as L
import pytest
import torch
from factories import (
    REPO,
    TINY_RUN,
    assert_one_line_error,
    compose_cfg,
    make_cfg,
    make_dataset,
    module_kwargs,
    train_py,
)
from lightning.pytorch.callbacks import Callback, ModelCheckpoint

from surgact.commands.cli import main as cli
from surgact.errors import DataError
from surgact.experiment.checkpoints import load_recognition_checkpoint, read_checkpoint
from surgact.experiment.tasks.common import build_datamodule, fit_and_restore_best
from surgact.experiment.tasks.prediction import own_recognition_dir
from surgact.models.recognition import RecognitionModule


class Payload:
    """Unpickling this writes ``marker`` (stands for any code an attacker would run)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def plant(path: Path, marker: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": {}, "hyper_parameters": {"meta": Payload(marker)}}, path)
    return path


def test_the_payload_runs_when_unpickled_unsafely(tmp_path: Path) -> None:
    """The planted file really is dangerous (so the tests below can fail)."""
    marker = tmp_path / "marker"
    torch.load(plant(tmp_path / "best.ckpt", marker), weights_only=False)
    assert marker.read_text() == "ran"


def test_read_checkpoint_refuses_it(tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    path = plant(tmp_path / "best.ckpt", marker)
    for load in (read_checkpoint, load_recognition_checkpoint):
        with pytest.raises(DataError) as err:
            load(path)
        msg = str(err.value)
        assert msg.startswith(str(path)) and "refused" in msg and "weights_only" in msg, msg
        assert "\n" not in msg
    assert not marker.exists()


class PlantAfterFit(Callback):
    """Replaces the best checkpoint with the payload once training ends (before it is reloaded)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def on_fit_end(self, trainer: L.Trainer, module: L.LightningModule) -> None:
        checkpoint = next(c for c in trainer.callbacks if isinstance(c, ModelCheckpoint))
        plant(Path(checkpoint.best_model_path), self.marker)


@pytest.mark.slow
def test_restoring_the_best_epoch_refuses_it(tmp_path: Path) -> None:
    """The fold loop reloads the validation-chosen checkpoint after fit: safely."""
    marker = tmp_path / "marker"
    dm = build_datamodule(make_cfg(tmp_path), make_dataset("BCD", 3, 90), "B", "recognition")
    module = RecognitionModule(
        in_dim=dm.n_features,
        n_classes=len(dm.classes),
        **module_kwargs("recognition", net={"tcn_channels": [8], "ff_dim": 16}),
    )
    trainer = L.Trainer(
        max_epochs=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=[
            ModelCheckpoint(dirpath=tmp_path / "ck", monitor="val/loss"),
            PlantAfterFit(marker),
        ],
    )
    with pytest.raises(DataError, match="refused"):
        fit_and_restore_best(trainer, module, dm)
    assert not marker.exists()


PREDICTION = [
    "task=prediction",
    "features=k14_g",
    "task.gestures=recognized",
    *TINY_RUN,
]


@pytest.mark.slow
def test_end_to_end_prediction_refuses_a_given_recognition_dir(tmp_path: Path) -> None:
    marker, given = tmp_path / "marker", tmp_path / "other" / "folds"
    plant(given / "fold_B" / "checkpoints" / "best.ckpt", marker)
    proc = train_py(
        *PREDICTION, f"task.recognition.dir={given}", f"hydra.run.dir={tmp_path / 'run'}"
    )
    assert_one_line_error(proc, "refused", "best.ckpt")
    assert not marker.exists()


@pytest.mark.slow
def test_resumed_prediction_run_refuses_its_own_planted_checkpoint(tmp_path: Path) -> None:
    """Resuming reuses the run's recognition checkpoints (``<run>/recognition/<k14_...>/folds``)."""
    marker, run = tmp_path / "marker", tmp_path / "run"
    own = own_recognition_dir(compose_cfg(*PREDICTION, f"output_dir={run}"))
    plant(own / "fold_B" / "checkpoints" / "best.ckpt", marker)
    proc = train_py(*PREDICTION, f"hydra.run.dir={run}")
    assert_one_line_error(proc, "refused", "best.ckpt")
    assert not marker.exists()


@pytest.mark.parametrize(
    "command",
    [
        pytest.param(["export", "--out", "{tmp}/exported"], id="export"),
        pytest.param(["stream", "--trial", "Suturing_B001"], id="stream"),
        pytest.param(["bench", "latency", "--n", "5", "--out", "{tmp}/b.json"], id="bench"),
    ],
)
def test_cli_commands_refuse_it(tmp_path: Path, capsys, command: list[str]) -> None:
    marker, run = tmp_path / "marker", tmp_path / "run"
    path = plant(run / "folds" / "fold_B" / "checkpoints" / "best.ckpt", marker)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in command]
    code = cli([*argv, "--run", str(run), "--fold", "B"])
    errors = [line for line in capsys.readouterr().err.splitlines() if line]
    assert code == 2 and len(errors) == 1, errors
    assert errors[0].startswith(f"error: {path}") and "refused" in errors[0]
    assert not marker.exists()
    assert not os.path.exists(tmp_path / "exported") and not (tmp_path / "b.json").exists()


def test_every_checkpoint_read_goes_through_read_checkpoint() -> None:
    """No module unpickles a checkpoint on its own (a new one would bypass weights_only)."""
    src = REPO / "src" / "surgact"
    allowed = {"experiment/checkpoints.py", "extract/resnet.py"}  # resnet: weights_only=True
    offenders = []
    for path in sorted(src.rglob("*.py")):
        rel = path.relative_to(src).as_posix()
        for no, line in enumerate(path.read_text().splitlines(), start=1):
            code = line.split("#")[0]
            if "weights_only=False" in code or (
                ("torch.load(" in code or "load_from_checkpoint(" in code) and rel not in allowed
            ):
                offenders.append(f"{rel}:{no}: {line.strip()}")
    assert offenders == []
