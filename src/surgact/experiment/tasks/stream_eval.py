"""Whole-trial evaluation of a sequence model, and the choice of its online decoder.

The decoder (``surgact.models.decoding``) and its parameters are chosen on the validation
trials of the training users only (the mean of accuracy, edit and F1@10 there); the test
trials are decoded once, with the chosen one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from surgact.data.datamodule import PreparedTrial
from surgact.data.sequences import SequenceDataModule
from surgact.errors import ConfigError
from surgact.metrics import segmentation_metrics
from surgact.models.decoding import Decoder, GestureGrammar, candidate_decoders


@torch.inference_mode()
def trial_probabilities(module: Any, trials: Sequence[PreparedTrial]) -> dict[str, np.ndarray]:
    """Per-frame class probabilities ``[T, C]`` of whole trials (offline, from frame 0)."""
    out = {}
    for t in trials:
        logits = module(torch.from_numpy(t.features)[None])[0]
        out[t.name] = torch.softmax(logits, dim=-1).numpy()
    return out


def selection_score(predictions: dict[str, np.ndarray], targets: dict[str, np.ndarray]) -> float:
    metric = segmentation_metrics()
    for name, target in targets.items():
        metric.update(torch.as_tensor(predictions[name]), torch.as_tensor(target))
    scores = {k: float(v) for k, v in metric.compute().items()}
    return (scores["acc"] + scores["edit"] + scores["f1@10"]) / 3


def choose_decoder(
    kind: str, module: Any, dm: SequenceDataModule, params: dict | None = None
) -> tuple[Decoder, list[dict[str, Any]]]:
    """The candidate of ``kind`` scoring best on the validation trials, and every score.

    ``params`` (``model.decoder_params``) fixes the decoder's parameters instead: no choice,
    what a run without validation trials (``task.datamodule.val=none``) needs."""
    grammar = GestureGrammar.fit([t.labels for t in dm.train_set.trials], len(dm.classes))
    if params:
        return Decoder(kind, dict(params), grammar), []
    candidates = candidate_decoders(kind, grammar)
    if len(candidates) == 1:
        return candidates[0], []
    if not dm.val_trials:
        raise ConfigError(
            f"model.decoder={kind} is chosen on validation trials, and task.datamodule.val=none "
            "leaves none: give its parameters (e.g. model.decoder=hysteresis "
            "'model.decoder_params={k: 30, lag: 29}') or model.decoder=none"
        )
    probs = trial_probabilities(module, dm.val_trials)
    targets = {t.name: t.labels for t in dm.val_trials}
    scored = []
    for decoder in candidates:
        decoded = {name: decoder.decode(p) for name, p in probs.items()}
        scored.append((selection_score(decoded, targets), decoder))
    best = max(scored, key=lambda s: s[0])[1]
    return best, [{**d.describe(), "val_score": s} for s, d in scored]
