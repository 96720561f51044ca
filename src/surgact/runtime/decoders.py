"""The online decoder of a finished run's folds, as their results recorded it, for the commands
that label with a run after it finished (``predict``, ``evaluate``): the labels they write and
score are those the run itself printed as ``decoded_*``."""

from __future__ import annotations

import json
import os
from typing import Any

from surgact.errors import ConfigError
from surgact.experiment.run_folder import RunFolder
from surgact.models.decoding import Decoder
from surgact.runtime.trained_run import Run


def fold_decoder(run: Run, fold: str) -> Decoder | None:
    """The decoder fold ``fold`` of ``run`` chose (``decoder.chosen`` of its result); None when
    it has none (a model without ``model.decoder``, or ``none`` chosen)."""
    folder = RunFolder(run.path)
    path = folder.fold_record(fold)
    if not os.path.lexists(path):
        return None  # a run whose fold files were not kept: its results.json only
    record = folder.read_fold(fold)  # the guarded door: capped, schema-checked
    decoding: Any = record.get("decoder")
    chosen = decoding.get("chosen") if isinstance(decoding, dict) else None
    if not isinstance(chosen, dict) or chosen.get("kind") in (None, "none"):
        return None
    return Decoder.from_record(chosen, str(path))


def run_decoder(run: Run, folds: list[str]) -> Decoder | None:
    """The one decoder of ``folds`` (an ensemble labels with the decoder its folds share);
    ConfigError when the folds chose different ones."""
    decoders = {fold: fold_decoder(run, fold) for fold in folds}
    kinds = {json.dumps(d.describe() if d else None, sort_keys=True) for d in decoders.values()}
    if len(kinds) > 1:
        raise ConfigError(
            f"{run.path}: its folds chose different decoders; label with one fold (--fold U) "
            "or without decoding (--raw)"
        )
    return next(iter(decoders.values()), None)
