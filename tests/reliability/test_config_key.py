"""The config key is what changes results: loggers, figures, latency timing and other settings
that do not change a result are outside it; a refusal names the settings that differ; a run
resumes with another logger; a report takes two runs that differ only in a timing as one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from factories import make_cfg
from omegaconf import OmegaConf

from surgact.experiment.config_key import config_key, differing_settings, result_settings
from surgact.experiment.loop import ResumeError, check_folder_record, run
from surgact.experiment.tasks.errors import linear_average
from surgact.reporting.cells import Cell, RowKey, collect_rows

OUTSIDE = [
    "logger=csv",
    "logger=tensorboard",
    "figures=true",
    "latency_windows=500",
    "threads=4",
    "trainer.enable_progress_bar=true",
    "trainer.log_every_n_steps=1",
    "task.datamodule.num_workers=2",
    "fold=C",
]


@pytest.mark.parametrize("override", OUTSIDE)
def test_settings_that_do_not_change_a_result_are_outside_the_key(
    tmp_path: Path, override: str
) -> None:
    assert config_key(make_cfg(tmp_path, override)) == config_key(make_cfg(tmp_path))


@pytest.mark.parametrize("override", ["seed=1", "model.net.d_model=32", "trainer.max_epochs=2"])
def test_settings_that_change_a_result_are_in_the_key(tmp_path: Path, override: str) -> None:
    assert config_key(make_cfg(tmp_path, override)) != config_key(make_cfg(tmp_path))


def _record(cfg, out: Path) -> dict:
    config = OmegaConf.to_container(cfg, resolve=True)
    return {
        "config": config,
        "config_key": config_key(cfg),
        "data_hash": "h" * 64,
        "held_out": "B",
        "metrics": {"acc": 50.0},
    }


def test_a_refusal_names_the_settings_that_differ(tmp_path: Path) -> None:
    first = make_cfg(tmp_path)
    (tmp_path / "folds").mkdir()
    (tmp_path / "folds" / "fold_B.json").write_text(json.dumps(_record(first, tmp_path)))
    other = make_cfg(tmp_path, "seed=3", "model.net.d_model=32", "logger=csv")
    config = OmegaConf.to_container(other, resolve=True)
    with pytest.raises(ResumeError) as error:
        check_folder_record(tmp_path, config_key(other), "h" * 64, True, config)
    message = str(error.value)
    assert "seed: 0 vs 3" in message and "model.net.d_model:" in message, message
    assert "logger" not in message and "\n" not in message  # a logger is no difference


def test_differing_settings_ignores_where_the_folder_lies(tmp_path: Path) -> None:
    a = OmegaConf.to_container(make_cfg(tmp_path / "a", "logger=csv"), resolve=True)
    b = OmegaConf.to_container(make_cfg(tmp_path / "b", "logger=tensorboard"), resolve=True)
    assert differing_settings(a, b) == []


def _cell(path: str, metrics: dict) -> Cell:
    return Cell(
        RowKey("recognition", "k14_c", None, "synthetic"), 0, "B", metrics, "h", "k", Path(path)
    )


def test_a_report_takes_two_runs_that_differ_only_in_a_timing_as_one() -> None:
    rows = collect_rows(
        [
            _cell("a", {"acc": 50.0, "ms_per_window": 0.3}),
            _cell("b", {"acc": 50.0, "ms_per_window": 0.9}),
        ]
    )
    assert len(rows) == 1
    with pytest.raises(Exception, match="two different results"):
        collect_rows([_cell("a", {"acc": 50.0}), _cell("b", {"acc": 51.0})])


@pytest.mark.slow
def test_a_finished_run_resumes_with_another_logger(tmp_path: Path) -> None:
    first = run(make_cfg(tmp_path))
    record = (tmp_path / "folds" / "fold_B.json").read_bytes()
    again = run(make_cfg(tmp_path, "logger=csv", "figures=true", "latency_windows=5"))
    assert again["per_fold"] == first["per_fold"]
    assert (tmp_path / "folds" / "fold_B.json").read_bytes() == record  # reused, not retrained


def test_a_setting_added_later_at_its_default_keeps_the_key_of_runs_from_before_it(
    tmp_path: Path,
) -> None:
    """errors_hgb's model.linear_* (the segment mode's regression) and model.trailing_window
    (the online mode's): at their defaults, the key of a config that lacks them (a run
    recorded before they existed); set, another key."""
    cfg = make_cfg(tmp_path, "task=errors", "model=errors_hgb")
    before = OmegaConf.create(OmegaConf.to_container(cfg))
    for name in ("linear_weight", "linear_stats", "linear", "trailing_window"):
        assert name in cfg.model
        del before.model[name]
    assert config_key(cfg) == config_key(before)
    averaged = make_cfg(tmp_path, "task=errors", "model=errors_hgb", "model.linear_weight=0.3")
    assert config_key(averaged) != config_key(cfg)
    trailing = make_cfg(tmp_path, "task=errors", "model=errors_hgb", "model.trailing_window=30")
    assert config_key(trailing) != config_key(cfg)


def test_errors_hgb_regression_settings_leave_the_key_where_its_weight_is_off(
    tmp_path: Path,
) -> None:
    """errors_hgb's model.linear_stats and model.linear are unused at model.linear_weight 0 (the
    model's default, the task's "off") and leave the key whatever they hold; with a weight, all
    three are in it (the key errors_hgb runs with a weight were recorded under), each changing
    it. One rule, no default repeated: a default changed in the model's config alone keeps the
    key of every run with a weight, and of none at 0 that it would change."""
    base = ("task=errors", "model=errors_hgb")
    off = make_cfg(tmp_path, *base)
    assert linear_average(off) is None
    weighted = make_cfg(tmp_path, *base, "model.linear_weight=0.3")
    assert linear_average(weighted) is not None
    for other in ("model.linear.C=0.1", "model.linear_stats=[thirds]"):
        assert config_key(make_cfg(tmp_path, *base, other)) == config_key(off)
        changed = make_cfg(tmp_path, *base, "model.linear_weight=0.3", other)
        assert config_key(changed) != config_key(weighted)
    kept = result_settings(OmegaConf.to_container(weighted, resolve=True))
    assert {"linear_weight", "linear_stats", "linear"} <= set(kept["model"])
    assert not {"linear_weight", "linear_stats", "linear"} & set(
        result_settings(OmegaConf.to_container(off, resolve=True))["model"]
    )
