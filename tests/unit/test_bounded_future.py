"""``model.net.future`` of the offline recognizer: a label sees at most ``future`` frames past the
end of its frame block; ``null`` is the whole-trial network as before."""

from __future__ import annotations

import json

import pytest
import torch
from test_recognition_offline import SMALL, offline_run

from surgact.commands.cli import main as cli_main
from surgact.errors import ConfigError
from surgact.experiment.checkpoints import load_module
from surgact.models.recognition_offline import (
    OfflineEnsemble,
    OfflineRecognitionModule,
    OfflineRecognizer,
    layer_futures,
    stage_futures,
)
from surgact.runtime.bounded_stream import stream_trial
from surgact.runtime.pipeline import StreamingPipeline
from surgact.runtime.run_folder import load_bounded_step


def make_net(
    future: int | None, frame_step: int, spread: str = "even", n_stages: int = 3
) -> OfflineRecognizer:
    torch.manual_seed(0)
    settings = {**SMALL, "n_layers": 5, "n_stages": n_stages, "frame_step": frame_step}
    net = OfflineRecognizer(5, 4, **settings, future=future, future_spread=spread)
    return net.eval()


def last_frame_seen(net: OfflineRecognizer, x: torch.Tensor, t: int) -> int:
    """The last input frame the label of frame ``t`` depends on (its gradient is not 0)."""
    x = x.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(net.predict(x)[0, t].sum(), x)
    return int((grad[0].abs().sum(dim=1) > 0).nonzero().max())


def test_the_budget_is_spent_on_the_first_layers_of_the_stages():
    assert layer_futures(6, 3, 5) == [1, 2, 2, 0, 0, 0]  # centred 1, 2, then 2 of 4 left
    assert layer_futures(3, 5, 100) == [2, 4, 8]  # capped at centred kernels
    assert stage_futures(4, 6, 3, 5, "even") == [[1, 1, 0, 0, 0, 0]] + [[1, 0, 0, 0, 0, 0]] * 3
    assert stage_futures(3, 6, 3, 5, "first") == [[1, 2, 2, 0, 0, 0]] + [[0] * 6] * 2
    with pytest.raises(ConfigError, match="future_spread"):
        stage_futures(2, 3, 3, 1, "last")


@pytest.mark.parametrize("spread", ["even", "first"])
@pytest.mark.parametrize(
    ("future", "frame_step"), [(0, 1), (0, 6), (6, 6), (13, 6), (30, 6), (30, 1)]
)
def test_a_label_does_not_see_past_its_block_and_future(future, frame_step, spread):
    net = make_net(future, frame_step, spread)
    x = torch.randn(1, 180, 5)
    budget = future // frame_step * frame_step  # what the model-frame budget covers
    with torch.no_grad():
        before = net.predict(x)[0]
    for t in (0, 31, 77, 100):
        end = (t // frame_step + 1) * frame_step - 1 + future  # end of t's block + future
        changed = x.clone()
        changed[:, end + 1 :] = torch.randn_like(changed[:, end + 1 :]) * 5
        with torch.no_grad():
            after = net.predict(changed)[0]
        assert torch.equal(before[t], after[t]), f"frame {t} saw past frame {end}"
        # and the whole budget is used: the label depends on the last frame it may see
        block_end = (t // frame_step + 1) * frame_step - 1
        assert last_frame_seen(net, x, t) == block_end + budget
    assert net.future_frames == budget


def test_no_future_is_the_whole_trial_network():
    whole = make_net(None, 6)
    assert whole.futures is None and whole.future_frames is None
    x = torch.randn(1, 120, 5)
    x_late = x.clone()
    x_late[:, 100:] += 3.0
    with torch.no_grad():
        assert not torch.allclose(whole.predict(x)[0, :10], whole.predict(x_late)[0, :10])
    # the same weights with a budget above every stage's centred span: centred everywhere
    centred = make_net(10_000, 6)
    assert centred.futures == [[1, 2, 4, 8, 16]] * 3
    centred.load_state_dict(whole.state_dict())  # the same parameters: old checkpoints load
    with torch.no_grad():
        torch.testing.assert_close(centred.predict(x), whole.predict(x), rtol=0, atol=1e-6)


def test_a_bounded_future_needs_the_convolutional_first_stage():
    with pytest.raises(ConfigError, match="first_stage=tcn"):
        OfflineRecognizer(5, 4, **{**SMALL, "first_stage": "bigru"}, future=30)
    with pytest.raises(ConfigError, match=">= 0"):
        OfflineRecognizer(5, 4, **SMALL, future=-1)


def test_every_ensemble_member_gets_the_bound():
    settings = {k: v for k, v in SMALL.items()}
    ensemble = OfflineEnsemble(5, 4, n_models=2, **settings, future=2, future_spread="first")
    assert [m.future_frames for m in ensemble.members] == [2, 2]


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Suturing", "Needle_Passing", "Knot_Tying"])
def test_a_bounded_future_run_trains_on_every_task_and_is_labelled(task, tmp_path):
    results = offline_run(
        tmp_path,
        f"data.surgical_task={task}",
        "data.users=BCD",
        "trainer.max_epochs=2",
        "model.net.frame_step=3",
        "model.net.future=6",
    )
    fold = json.loads((tmp_path / "folds" / "fold_B.json").read_text())
    assert results["causality"] == fold["causality"] == "lookahead"
    assert fold["config"]["model"]["net"]["future"] == 6
    assert 0 < results["per_fold"]["B"]["acc"] <= 100
    assert "ms_per_window" not in results["per_fold"]["B"]
    # the trained fold streams block by block as its whole-trial forward
    checkpoint = tmp_path / "folds" / "fold_B" / "checkpoints" / "best.ckpt"
    step, meta = load_bounded_step(checkpoint)
    assert step.delay == 2 and meta["classes"] == fold["classes"]
    x = torch.randn(40, len(meta["scaler_mean"]))
    module = load_module(OfflineRecognitionModule, checkpoint)
    with torch.no_grad():
        whole = module.net.predict(x[None])[0]
    torch.testing.assert_close(stream_trial(step, x), whole, rtol=0, atol=1e-5)
    # a checkpoint saved before model.net.future and model.decoder loads as the whole trial
    state = torch.load(checkpoint, weights_only=False)
    hparams = state["hyper_parameters"]
    for key in ("decoder", "decoder_params"):
        hparams.pop(key)
    for key in ("future", "future_spread"):
        hparams["net"].pop(key)
    older = tmp_path / "older.ckpt"
    torch.save(state, older)
    assert load_module(OfflineRecognitionModule, older).net.members[0].futures is None
    # the live pipeline streams it (tests/e2e/test_bounded_stream_run.py: stream, predict, bench)
    pipe = StreamingPipeline.from_run(tmp_path, "B")
    assert pipe.bounded and pipe.lag == 6
    # surgact export writes its step, parity-checked against eager
    out = tmp_path / "export"
    assert cli_main(["export", "--run", str(tmp_path), "--fold", "B", "--out", str(out)]) == 0
    report = json.loads((out / "meta.json").read_text())
    assert sorted(report["files"]) == ["recognition.b1.onnx", "recognition.pt2"]
    assert report["meta"]["future_frames"] == 6 and report["meta"]["delay_blocks"] == 2
    assert max(d["log_probs"] for d in report["parity"]["recognition"].values()) < 1e-4
    program = torch.export.load(out / "recognition.pt2").module()
    torch.testing.assert_close(stream_trial(step, x, program), whole, rtol=0, atol=1e-5)


@pytest.mark.slow
def test_the_latency_curve_sweep_runs_every_future_on_both_rows():
    from test_sweeps import job_dir, jobs

    cfgs = jobs("latency_curve")
    futures = [0, 6, 15, 30, 60, 150, None]
    assert [(c.features.name, c.model.net.future) for c in cfgs] == [
        (f, n) for f in ("k14", "k14_c") for n in futures
    ]
    assert {c.model._target_.rsplit(".", 1)[-1] for c in cfgs} == {"OfflineRecognitionModule"}
    assert {c.trainer.max_epochs for c in cfgs} == {30} and {c.fold for c in cfgs} == {"all"}
    assert {c.model.decoder for c in cfgs} == {"hysteresis"}
    assert (
        job_dir(cfgs[3])
        == "multirun/latency_curve/synthetic/Suturing/louo/recognition_offline/k14/future_30/seed_0"
    )
