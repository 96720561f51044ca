"""Online segment decoders: causal, fixed lag, grammar learned from label sequences."""

from __future__ import annotations

import numpy as np
import pytest

from surgact.errors import ConfigError
from surgact.models.decoding import Decoder, GestureGrammar, candidate_decoders, hysteresis

RAW = np.array([0] * 10 + [1] * 2 + [0] * 5 + [2] * 12 + [1] * 8)


def test_hysteresis_with_lag_removes_short_runs_and_keeps_boundaries():
    out = hysteresis(RAW, k=3, lag=2)
    expected = np.array([0] * 17 + [2] * 12 + [1] * 8)
    np.testing.assert_array_equal(out, expected)


def test_hysteresis_without_lag_switches_late():
    out = hysteresis(RAW, k=3, lag=0)
    np.testing.assert_array_equal(out[17:19], [0, 0])  # the 2-run starts at 17, confirmed at 19
    assert out[19] == 2 and out[29:31].tolist() == [2, 2] and out[31] == 1


@pytest.mark.parametrize("lag", [0, 4])
def test_hysteresis_label_of_t_is_fixed_once_t_plus_lag_is_seen(lag):
    rng = np.random.default_rng(0)
    raw = rng.integers(0, 3, 200).repeat(3)
    full = hysteresis(raw, k=5, lag=lag)
    for t in range(0, len(raw), 37):
        prefix = hysteresis(raw[: t + lag + 1], k=5, lag=lag)
        assert prefix[t] == full[t]


def make_grammar():
    sequences = [np.array([0] * 30 + [1] * 60 + [2] * 30), np.array([0] * 50 + [1] * 40)]
    return GestureGrammar.fit(sequences, 3)


def test_grammar_counts_transitions_and_durations():
    g = make_grammar()
    assert g.transitions[0, 1] > 0.9 and g.transitions[1, 2] > 0.5
    np.testing.assert_allclose(g.transitions.sum(1), 1.0)
    np.testing.assert_allclose(g.mean_length, [40, 50, 30])
    assert np.all(np.diag(g.transitions) == 0)


def test_hmm_filter_smooths_flicker_and_is_causal():
    g = make_grammar()
    rng = np.random.default_rng(1)
    truth = np.array([0] * 60 + [1] * 60)
    probs = np.full((120, 3), 0.1)
    probs[np.arange(120), truth] = 0.8
    flicker = rng.choice(120, 12, replace=False)
    probs[flicker] = probs[flicker][:, [1, 0, 2]]  # swap classes 0 and 1 on a few frames
    decoder = Decoder("hmm", {"duration": 1.0, "sharpness": 1.0}, g)
    out = decoder.decode(probs)
    assert (out != truth).sum() < (probs.argmax(1) != truth).sum()
    assert len(np.flatnonzero(np.diff(out))) < len(np.flatnonzero(np.diff(probs.argmax(1))))
    changed = probs.copy()
    changed[70:] = changed[70:, ::-1]
    np.testing.assert_array_equal(decoder.decode(changed)[:70], out[:70])
    assert decoder.lag_ms == 0


def test_candidates_and_bad_decoders():
    g = make_grammar()
    assert [d.kind for d in candidate_decoders("none", g)] == ["none"]
    lags = {d.lag_ms for d in candidate_decoders("hysteresis", g)}
    assert 0 in lags and max(lags) == pytest.approx(29 * 1000 / 30)
    kinds = {d.kind for d in candidate_decoders("auto", g)}
    assert kinds == {"hysteresis", "hmm"}
    with pytest.raises(ConfigError, match="decoder"):
        candidate_decoders("viterbi", g)
    with pytest.raises(ConfigError, match="grammar"):
        Decoder("hmm", {"duration": 1.0, "sharpness": 1.0})
