"""The metric names a run records are the ones the preflight checks ``objective`` against
(:mod:`surgact.experiment.metric_names`, read from the metric code)."""

from __future__ import annotations

from pathlib import Path

import pytest
from factories import SMALL_BOUNDED, make_cfg

from surgact.experiment.loop import run
from surgact.experiment.metric_names import recorded_metric_names


@pytest.mark.parametrize(
    "overrides",
    [
        (*SMALL_BOUNDED, "trainer.max_epochs=1"),
        ("task=context", "features=k14"),
        ("task=prediction",),
        ("task=errors", "model=errors_online"),
    ],
    ids=lambda o: o[0],
)
def test_every_recorded_metric_is_a_known_objective_name(
    overrides: tuple[str, ...], tmp_path: Path
) -> None:
    cfg = make_cfg(tmp_path / "run", *overrides)
    recorded = set(run(cfg)["summary"])
    assert recorded and recorded <= recorded_metric_names(cfg), recorded - recorded_metric_names(
        cfg
    )
