"""Devices: ``trainer=gpu`` refused without a GPU, ``trainer.accelerator=auto`` on the CPU, and
the streaming API's ``device`` (the copy-in / copy-out path a GPU runs, here on the CPU)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import recorded_accuracy

from surgact.errors import ConfigError
from surgact.experiment.loop import run

no_gpu = pytest.mark.skipif(
    torch.cuda.is_available() or torch.backends.mps.is_available(), reason="a GPU is present"
)


@no_gpu
@pytest.mark.parametrize("override", ["trainer=gpu", "trainer.accelerator=cuda"])
def test_gpu_trainer_is_refused_in_one_line_before_anything_runs(tmp_path, tiny_cfg, override):
    out = tmp_path / "run"
    with pytest.raises(ConfigError, match="sees no GPU on this machine") as refused:
        run(tiny_cfg(override, out=out))
    assert "\n" not in str(refused.value)
    assert not out.exists()  # nothing read, nothing written


def test_half_precision_on_the_cpu_is_refused(tiny_cfg):
    with pytest.raises(ConfigError, match="half precision needs a GPU"):
        run(tiny_cfg("+trainer.precision=16-mixed"))


def test_gpu_option_composes_with_mixed_precision(tiny_cfg):
    cfg = tiny_cfg("trainer=gpu", "trainer.precision=bf16-mixed")
    assert (cfg.trainer.accelerator, cfg.trainer.devices, cfg.trainer.precision) == (
        "gpu",
        1,
        "bf16-mixed",
    )
    assert cfg.trainer.max_epochs == 1  # the default trainer's settings underneath


@pytest.mark.slow
@no_gpu
def test_accelerator_auto_trains_on_the_cpu(tmp_path, tiny_cfg):
    results = run(tiny_cfg("trainer.accelerator=auto", out=tmp_path))
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    assert fold["model_selection"]["device"] == "cpu"
    assert results["per_fold"]["B"]["acc"] == pytest.approx(recorded_accuracy(tmp_path, "B"))


def _random_pipe(backend: str = "eager", device: str | None = None):
    from surgact.commands.bench import group_graphs
    from surgact.runtime.pipeline import StreamingPipeline

    graphs, in_dim = group_graphs("k14")
    meta = {
        "features": ["k14"],
        "classes": list(range(10)),
        "window": 30,
        "scaler_mean": [0.0] * in_dim,
        "scaler_scale": [1.0] * in_dim,
        "held_out": "-",
    }
    pred_meta = {**meta, "downsample": 3, "obs": 10, "pred": 10}
    return StreamingPipeline(
        graphs["recognition"],
        meta,
        graphs["prediction"],
        pred_meta,
        backend,
        threads=None,
        device=device,
    ), in_dim


def test_streaming_on_a_named_device_matches_the_in_place_cpu_path():
    """``device="cpu"`` moves the graphs, copies the buffers in and the outputs back on every
    window (what ``cuda`` does); its windows equal the default in-place path's."""
    rng = np.random.default_rng(0)
    (pipe, in_dim), (moved, _) = _random_pipe(), _random_pipe(device="cpu")
    frames = rng.standard_normal((30 * 6 + 7, in_dim)).astype(np.float32)
    positions = rng.standard_normal((len(frames), 6)).astype(np.float32)
    got = {"in_place": [], "moved": []}
    for frame, pos in zip(frames, positions, strict=True):
        for name, p in (("in_place", pipe), ("moved", moved)):
            result = p.push({"features": frame, "positions": pos})
            if result is not None:
                got[name].append(result)
    assert len(got["moved"]) == len(got["in_place"]) == 6
    for a, b in zip(got["in_place"], got["moved"], strict=True):
        np.testing.assert_array_equal(a.gestures, b.gestures)
        np.testing.assert_array_equal(a.future_gestures, b.future_gestures)
        np.testing.assert_allclose(a.future_positions, b.future_positions, rtol=0, atol=1e-6)
    tails = pipe.flush(), moved.flush()
    np.testing.assert_array_equal(tails[0].gestures, tails[1].gestures)
    assert moved.device == torch.device("cpu")


def test_streaming_device_refusals():
    with pytest.raises(ConfigError, match="backend=onnx runs on the CPU only"):
        _random_pipe("onnx", device="cuda")
    with pytest.raises(ConfigError, match="not a torch device"):
        _random_pipe(device="abacus")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="sees no CUDA device"):
            _random_pipe(device="cuda")
