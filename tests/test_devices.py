"""Devices: ``trainer=gpu`` refused without a GPU, ``trainer.accelerator=auto`` on the CPU, and
the streaming API's ``device`` (the copy-in / copy-out path a GPU runs, here on the CPU)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from surgact.errors import ConfigError
from surgact.experiment.loop import run

REPO = Path(__file__).resolve().parents[1]
TINY = [
    "data.source.users=BCD",
    "data.source.trials_per_user=[2,2]",
    "data.source.mean_duration_s=15",
    "latency_windows=0",
    "figures=false",
    "~logger",
    "fold=B",
    "trainer.max_epochs=1",
    "trainer.enable_progress_bar=false",
]
no_gpu = pytest.mark.skipif(
    torch.cuda.is_available() or torch.backends.mps.is_available(), reason="a GPU is present"
)


def compose_cfg(overrides: list[str], out: Path):
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        return compose("train", overrides=[*overrides, f"output_dir={out}"])


@no_gpu
@pytest.mark.parametrize("override", ["trainer=gpu", "trainer.accelerator=cuda"])
def test_gpu_trainer_is_refused_in_one_line_before_anything_runs(tmp_path, override):
    out = tmp_path / "run"
    with pytest.raises(ConfigError, match="sees no GPU on this machine") as refused:
        run(compose_cfg([*TINY, override], out))
    assert "\n" not in str(refused.value)
    assert not out.exists()  # nothing read, nothing written


def test_half_precision_on_the_cpu_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="half precision needs a GPU"):
        run(compose_cfg([*TINY, "+trainer.precision=16-mixed"], tmp_path / "run"))


def test_gpu_option_composes_with_mixed_precision(tmp_path):
    cfg = compose_cfg([*TINY, "trainer=gpu", "trainer.precision=bf16-mixed"], tmp_path)
    assert (cfg.trainer.accelerator, cfg.trainer.devices, cfg.trainer.precision) == (
        "gpu",
        1,
        "bf16-mixed",
    )
    assert cfg.trainer.max_epochs == 1  # the default trainer's settings underneath


@no_gpu
def test_accelerator_auto_trains_on_the_cpu(tmp_path):
    results = run(compose_cfg([*TINY, "trainer.accelerator=auto"], tmp_path))
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    assert fold["model_selection"]["device"] == "cpu"
    assert 0 <= results["per_fold"]["B"]["acc"] <= 100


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
        "test_user": "-",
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
