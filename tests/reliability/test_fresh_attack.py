"""A fresh attack on the five classes of failure, with examples the other reliability tests do
not hold: each is refused at the preflight or the door (one line), or shown harmless."""

from __future__ import annotations

from pathlib import Path

import pytest
from factories import TINY_RUN, compose_cfg, train_py

from surgact.errors import ConfigError
from surgact.experiment.preflight import preflight_problems
from surgact.utils.registry import build_source, module_class, network_class


def _problems(*overrides: str) -> list[str]:
    return preflight_problems(compose_cfg(*TINY_RUN, *overrides), outputs=False)


# class 1: writes outside the run folder
@pytest.mark.slow
def test_log_and_checkpoint_locations_elsewhere_write_nothing_there(tmp_path: Path) -> None:
    elsewhere, run = tmp_path / "elsewhere", tmp_path / "run"
    proc = train_py(
        *TINY_RUN,
        f"hydra.job_logging.handlers.file.filename={elsewhere}/train.log",
        f"+callbacks.model_checkpoint.dirpath={elsewhere}/checkpoints",
        f"hydra.run.dir={run}",
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert not elsewhere.exists()
    assert (run / "train.log").is_file() and (run / "folds" / "fold_B.json").is_file()


@pytest.mark.slow
def test_a_context_model_folder_elsewhere_is_read_never_written(tmp_path: Path) -> None:
    from surgact.experiment.loop import run

    shared = tmp_path / "shared_context"
    cfg = compose_cfg(
        *TINY_RUN, "features=k14_ci", f"task.context.dir={shared}", out=tmp_path / "run"
    )
    with pytest.raises(ConfigError, match="fold_B has no finished context model there"):
        run(cfg)
    assert not shared.exists() and not (tmp_path / "run" / "folds" / "fold_B.json").exists()


# class 2: built from a name by prefix or attribute chain
@pytest.mark.parametrize(
    ("lookup", "name"),
    [
        (lambda n: build_source({"_target_": n}, "data.source"), "surgact.data.synthetic.np.load"),
        (
            lambda n: build_source({"_target_": n}, "data.source"),
            " surgact.data.jigsaws.JigsawsSource",
        ),
        (lambda n: network_class(n, "net"), "surgact.models.recognition.GestureRecognizer.forward"),
        (
            lambda n: module_class(n, "recognition", "meta.module"),
            "surgact.models.recognition.RecognitionModule.load_from_checkpoint",
        ),
    ],
)
def test_names_with_a_tail_are_refused(lookup, name: str) -> None:
    with pytest.raises(ConfigError, match="not a surgact"):
        lookup(name)


# class 3: silently wrong results; class 5: tracebacks (Lightning divides by these) and
# unbounded counts
@pytest.mark.parametrize(
    ("override", "problem"),
    [
        ("+trainer.gradient_clip_val=-1", "trainer.gradient_clip_val=-1: must be >= 0"),
        ("+trainer.overfit_batches=1", "trainer.overfit_batches=1: a debugging fit"),
        ("+trainer.min_steps=1000000000000", "trainer.min_steps=1000000000000: must be <="),
        ("trainer.num_sanity_val_steps=-5", "trainer.num_sanity_val_steps=-5: must be >= -1"),
        ("+trainer.check_val_every_n_epoch=0", "trainer.check_val_every_n_epoch=0: must be >= 1"),
        ("+trainer.val_check_interval=0", "trainer.val_check_interval=0: must be > 0"),
        ("+trainer.accumulate_grad_batches=0", "trainer.accumulate_grad_batches=0: must be >= 1"),
        ("trainer.devices=3", "trainer.devices=3: must be <= 1"),
    ],
)
def test_trainer_counts_are_checked_in_the_preflight(override: str, problem: str) -> None:
    found = _problems(override)
    assert len(found) == 1 and found[0].startswith(problem), found
