"""The streaming form of a bounded-future offline recognizer: block by block from ring buffers,
the same log-probabilities as the whole-trial forward (eager, ``torch.export``, ONNX)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_recognition_offline import SMALL

from surgact.errors import ConfigError
from surgact.models.recognition_offline import OfflineEnsemble
from surgact.runtime.backends import OnnxRunner, to_exported, to_onnx
from surgact.runtime.bounded_stream import (
    NOT_ENDED,
    BlockRing,
    BlockRunner,
    BoundedFutureStep,
    StepFromTaps,
    stream_trial,
)


def make_ensemble(future: int | None, frame_step: int, n_models: int = 1) -> OfflineEnsemble:
    torch.manual_seed(0)
    settings = {**SMALL, "n_layers": 5, "n_stages": 3, "frame_step": frame_step}
    settings["feature_dropout"] = 0.2
    ensemble = OfflineEnsemble(
        5, 4, n_models=n_models, **settings, future=future, future_spread="even"
    )
    return ensemble.eval()


def whole_trial(net: OfflineEnsemble, x: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return net.predict(x[None])[0]


@pytest.mark.parametrize(
    ("future", "frame_step", "n_models"), [(30, 6, 1), (0, 6, 1), (13, 1, 1), (12, 3, 2)]
)
def test_streaming_gives_the_whole_trial_forward(future, frame_step, n_models):
    net = make_ensemble(future, frame_step, n_models)
    x = torch.randn(97, 5)  # not a whole number of blocks: the tail block is padded
    step = BoundedFutureStep(net)
    assert step.delay == future // frame_step and step.future_frames == step.delay * frame_step
    torch.testing.assert_close(stream_trial(step, x), whole_trial(net, x), rtol=0, atol=1e-5)


def _example(step: BoundedFutureStep) -> list[np.ndarray]:
    return step.example_inputs(5)


@pytest.mark.slow
def test_the_exported_step_streams_the_same():
    net = make_ensemble(12, 3)
    step = BoundedFutureStep(net)
    x = torch.randn(50, 5)
    reference = whole_trial(net, x)
    program = to_exported(step, _example(step), dynamic_batch=False).module()
    torch.testing.assert_close(stream_trial(step, x, program), reference, rtol=0, atol=1e-5)
    onnx = OnnxRunner(to_onnx(step, _example(step), dynamic_batch=False, export_forms=False))

    def run(*inputs: torch.Tensor) -> list[torch.Tensor]:
        outputs = onnx(*(np.ascontiguousarray(t.numpy()) for t in inputs))
        return [torch.from_numpy(np.asarray(o)) for o in outputs]

    torch.testing.assert_close(stream_trial(step, x, run), reference, rtol=0, atol=1e-4)


def test_a_whole_trial_network_does_not_stream():
    with pytest.raises(ConfigError, match="model.net.future=null"):
        BoundedFutureStep(make_ensemble(None, 6))


def _onnx_ops(step: BoundedFutureStep) -> list[str]:
    import onnx

    model = to_onnx(step, step.example_inputs(5), dynamic_batch=False)
    return [node.op_type for node in onnx.load_from_string(model).graph.node]


@pytest.mark.slow
def test_an_ensemble_is_one_pass_of_the_graph():
    """The members' channels side by side: a 3-member ensemble has the matrix products of one
    member (block-diagonal weights), not three times as many, and streams its mean."""
    one, three = make_ensemble(12, 3), make_ensemble(12, 3, n_models=3)
    step = BoundedFutureStep(three)
    assert step.n_members == 3 and step.tap_weight.shape[-1] == 3 * SMALL["channels"]
    ops = {name: _onnx_ops(BoundedFutureStep(net)) for name, net in (("1", one), ("3", three))}
    assert ops["3"].count("Gemm") == ops["1"].count("Gemm") == 2 * 15 + 2 * 3
    x = torch.randn(40, 5)
    torch.testing.assert_close(stream_trial(step, x), whole_trial(three, x), rtol=0, atol=1e-5)


@pytest.mark.parametrize("length", [1, 4, 7, 30])
def test_the_end_flush_gives_the_tail_whatever_the_flush_blocks(length):
    """Trials shorter and longer than the delay: the flush blocks are not read (garbage in
    gives the same tail), and only the layers with a future whose newest input is past the
    end are masked."""
    net = make_ensemble(30, 3, n_models=2)  # 10 blocks of delay
    step = BoundedFutureStep(net)
    x = torch.randn(length, 5)
    reference = whole_trial(net, x)
    torch.testing.assert_close(stream_trial(step, x), reference, rtol=0, atol=1e-5)
    blocks = -(-length // 3)
    ring = BlockRing(step, 5)
    garbage = np.random.default_rng(1).standard_normal(ring.x.shape) * 100
    for n in range(blocks + step.delay):
        end = NOT_ENDED if n < blocks else blocks
        padded = np.concatenate([x.numpy(), x[-1:].expand(-length % 3, -1).numpy()])
        ring.x[0] = padded[3 * n : 3 * n + 3] if n < blocks else garbage[0]
        ring.gather(n, end)
        offsets = np.asarray([step.layers[i][3] for i in step.with_future])
        assert ring.keep[:, 0].tolist() == (n - offsets < end).tolist()
        log_probs, _, inputs = step(*(torch.from_numpy(a.copy()) for a in ring.feeds))
        ring.write(n, end, inputs.numpy())
        if n >= step.delay:
            torch.testing.assert_close(
                log_probs[0, 0], reference[3 * (n - step.delay)], rtol=0, atol=1e-5
            )


def test_the_mask_is_needed_and_the_ring_starts_as_padding():
    """Without the end mask (``keep`` left at 1) the tail differs: the test above can fail;
    ``reset`` refills the ring with each layer's folded zero, so a second trial streams as
    the first."""
    net = make_ensemble(30, 6)
    step = BoundedFutureStep(net)
    x = torch.randn(50, 5)
    reference = whole_trial(net, x)

    class Unmasked(torch.nn.Module):
        def forward(self, x, past, res, keep):
            return step(x, past, res, torch.ones_like(keep))

    tail = stream_trial(step, x, Unmasked())
    assert not torch.allclose(tail[-6:], reference[-6:], atol=1e-3)
    runner = BlockRunner(step, "eager", 5)
    labels = []
    for _ in range(2):
        runner.reset()
        out = []
        for n in range(50 // 6):
            runner.x[0] = x[6 * n : 6 * n + 6].numpy()
            if (classes := runner()) is not None:
                out.append(classes.copy())
        out += runner.finish()
        labels.append(np.concatenate(out))
    np.testing.assert_array_equal(labels[0], labels[1])
    np.testing.assert_array_equal(labels[0], whole_trial(net, x[:48]).argmax(-1).numpy())


@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_the_ring_work_done_ahead_gives_the_same_labels(backend):
    """``prepare`` (the pipeline's call on a push that completes no block: the last step's
    inputs written, the next step's taps gathered and summed) changes nothing, however often
    it runs; the runner's two graphs (the tap sums, the rest of the step) give the step's
    labels on every backend."""
    net = make_ensemble(12, 3, n_models=2)
    step = BoundedFutureStep(net)
    x = torch.randn(40, 5).numpy()
    labels = []
    for ahead in (0, 1, 3):
        runner = BlockRunner(step, backend, 5)
        out = []
        for n in range(40 // 3):
            for _ in range(ahead):
                runner.prepare()
            runner.x[0] = x[3 * n : 3 * n + 3]
            if (classes := runner()) is not None:
                out.append(classes.copy())
        out += runner.finish()
        labels.append(np.concatenate(out))
    np.testing.assert_array_equal(labels[0], labels[1])
    np.testing.assert_array_equal(labels[0], labels[2])
    np.testing.assert_array_equal(labels[0], whole_trial(net, torch.from_numpy(x[:39])).argmax(-1))


@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_the_runner_graphs_are_the_step(backend):
    """The runner's graphs, the tap sums then the rest of the step (unmasked while the trial
    runs, masked in the end flush), one tensor a row in and out, bound to rows of the runner's
    buffers, give the step's outputs: eager bit for bit."""
    step = BoundedFutureStep(make_ensemble(30, 6))
    runner = BlockRunner(step, backend, 5)
    ring = runner.ring
    rng = np.random.default_rng(3)
    ring.ring[...] = rng.standard_normal(ring.ring.shape)
    ring.x[...] = rng.standard_normal(ring.x.shape)
    for n, end in ((40, NOT_ENDED), (41, 38)):
        runner.end = end
        runner.prepare(n)  # the taps gathered and summed into the runner's buffer
        with torch.no_grad():
            want = step(*(torch.from_numpy(a.copy()) for a in ring.feeds))
        got = (runner._run if n < end else runner._flush)()
        assert got[2].base is runner.inputs  # the rows of the ring's next write, in place
        tolerance = 0 if backend == "eager" else 1e-5
        log_probs, classes, inputs = (w.numpy() for w in want)
        np.testing.assert_allclose(got[0], log_probs[:, 0], rtol=0, atol=tolerance)
        np.testing.assert_allclose(runner.inputs, inputs, rtol=0, atol=tolerance)
        np.testing.assert_array_equal(got[1], classes[:, 0])  # the model frame's
        np.testing.assert_array_equal(runner._classes, classes[0])  # every frame's
        assert (log_probs == log_probs[:, :1]).all()  # the step repeats the model frame's
        runner._gathered = None
    assert not ring.keep.all()  # the flush step above masked a newest input


def test_a_row_graph_has_no_split_nor_concat():
    """The step the runner binds reads each layer's tap sums and writes each layer's input as
    a tensor of its own: no ``Split`` / ``Concat`` of 40 rows in the exported graph."""
    import onnx

    step = BoundedFutureStep(make_ensemble(30, 6))
    runner = BlockRunner(step, "eager", 5)
    rows = [runner.x, *(runner.tap_sums[i] for i in range(len(step.layers)))]
    rows += [r[None] for r in runner.ring.feeds[2]]
    graph = StepFromTaps(step, masked=False)
    model = onnx.load_from_string(to_onnx(graph, rows, dynamic_batch=False))
    ops = {node.op_type for node in model.graph.node}
    assert not ops & {"Split", "Concat", "Gather"}, ops
    assert len(model.graph.input) == 1 + len(step.layers) + len(step.with_future)
    assert len(model.graph.output) == 2 + len(step.layers)


def _error_pipeline(future: int, frame_step: int, backend: str = "eager"):  # noqa: ANN202
    """A pipeline of an untrained bounded recognizer (5 features, 4 classes) and an untrained
    online error detector (heads for gestures 1..3: gesture 4 has none)."""
    from surgact.models.error_detection import OnlineErrorNet
    from surgact.runtime.graphs import ErrorGraph
    from surgact.runtime.pipeline import StreamingPipeline

    net = make_ensemble(future, frame_step, n_models=2)
    step = BoundedFutureStep(net)
    rec_meta = {
        "features": ["toy"],
        "classes": [1, 2, 3, 4],
        "window": 30,
        "scaler_mean": [0.5] * 5,
        "scaler_scale": [2.0] * 5,
        "held_out": "B",
    }
    torch.manual_seed(1)
    detector = OnlineErrorNet(in_dim=5, n_gestures=3, hidden=16, layers=1, dropout=0.0)
    err_meta = {
        "features": ["toy"],
        "gestures": [1, 2, 3],
        "scaler_mean": [-0.2] * 5,
        "scaler_scale": [1.5] * 5,
        "held_out": "B",
    }
    graph = ErrorGraph(detector)
    pipe = StreamingPipeline(step, rec_meta, backend=backend, errors=graph, err_meta=err_meta)
    return pipe, net


def _pushes(pipe, x: np.ndarray) -> tuple[list, object]:  # noqa: ANN001
    """(the push index, result) of every window, and the flushed tail."""
    pipe.reset()
    out = [(i, r) for i, f in enumerate(x) if (r := pipe.push(f)) is not None]
    return out, pipe.flush()


@pytest.mark.parametrize(("future", "frame_step"), [(12, 3), (30, 6), (45, 3)])
def test_the_error_detector_streams_beside_a_bounded_recognizer(future, frame_step):
    """Beside a bounded recognizer the error probabilities are the detector's one causal pass
    over the gestures the stream recognized, window ``k`` returned ``lag`` frames late."""
    from surgact.runtime.error_stream import recording_probabilities

    pipe, net = _error_pipeline(future, frame_step)
    x = (np.random.default_rng(0).standard_normal((97, 5)) * 3).astype(np.float32)
    pushes, tail = _pushes(pipe, x)
    assert [i for i, _ in pushes] == [30 * (k + 1) - 1 + pipe.lag for k in range(len(pushes))]
    results = [r for _, r in pushes]
    assert all(r.error_probs is not None and len(r.error_probs) == 30 for r in results)
    assert tail is not None and len(tail.error_probs) == len(tail.gestures)
    done = [*results, tail]
    ids = np.concatenate([r.gesture_ids for r in done])
    labels = whole_trial(net, torch.from_numpy((x - 0.5) / 2.0)).argmax(-1).numpy()
    np.testing.assert_array_equal(ids, np.asarray([1, 2, 3, 4])[labels])
    streamed = np.concatenate([r.error_probs for r in done])
    offline = recording_probabilities(pipe.errors.graph, pipe.errors.meta, x, ids)
    assert len(streamed) == len(x)
    np.testing.assert_allclose(streamed, offline, rtol=0, atol=1e-5)
    assert np.ptp(streamed) > 0
    # reset() between trials: the same trial again gives the same probabilities
    again, tail2 = _pushes(pipe, x)
    np.testing.assert_array_equal(
        np.concatenate([*(r.error_probs for _, r in again), tail2.error_probs]), streamed
    )


@pytest.mark.parametrize(("future", "frame_step"), [(12, 3), (45, 3)])
def test_the_error_probability_never_reads_a_frame_not_yet_pushed(future, frame_step):
    pipe, _ = _error_pipeline(future, frame_step)
    x = (np.random.default_rng(2).standard_normal((130, 5)) * 3).astype(np.float32)
    pushes, tail = _pushes(pipe, x)
    for k in (60 + pipe.lag - 1, 60 + pipe.lag, 95):
        changed = x.copy()
        changed[k + 1 :] = changed[k + 1 :][::-1] * 3.0 + 1.0
        again, tail2 = _pushes(pipe, changed)
        upto = [r.error_probs for i, r in pushes if i <= k]
        assert upto and len(upto) == len([i for i, _ in again if i <= k])
        for want, (_, got) in zip(upto, again, strict=False):
            np.testing.assert_array_equal(got.error_probs, want)
        # the frames after k do reach the probabilities returned after push k
        later = [r.error_probs for i, r in again if i > k] + [tail2.error_probs]
        before = [r.error_probs for i, r in pushes if i > k] + [tail.error_probs]
        assert not np.allclose(np.concatenate(later), np.concatenate(before))


@pytest.mark.parametrize("backend", ["eager", "onnx"])
def test_the_error_stage_runs_on_each_block_as_its_labels_come_out(backend):
    """Beside a bounded recognizer the detector's step is the block: it runs on each block as
    soon as its labels are out, so after a push the newest probability is the newest labeled
    frame's (``lag`` frames behind, one block at a time); a window's probabilities are what the
    window-sized stage gives over the window (within float rounding), the state carried."""
    from surgact.runtime.error_stream import ErrorStage, recording_probabilities

    pipe, _ = _error_pipeline(30, 6, backend)
    assert pipe.errors.frames == pipe.step == 6
    x = (np.random.default_rng(4).standard_normal((97, 5)) * 3).astype(np.float32)
    pipe.reset()
    results, newest = [], []
    for frame in x:
        if (r := pipe.push(frame)) is not None:
            results.append(r)
        newest.append(pipe.newest_error)
    tail = pipe.flush()
    ids = np.concatenate([*(r.gesture_ids for r in results), tail.gesture_ids])
    offline = recording_probabilities(pipe.errors.graph, pipe.errors.meta, x, ids)
    for i, got in enumerate(newest):
        labeled = (i + 1 - pipe.lag) // 6 * 6  # frames whose labels are out after push i
        if labeled <= 0:
            assert got is None
        else:
            assert got[0] == labeled - 1 and got[1] == pytest.approx(offline[labeled - 1], abs=1e-5)
    out = {got for got in newest if got is not None}
    assert len(out) == (len(x) - pipe.lag) // 6  # a new one each block
    assert pipe.newest_error[0] == len(x) - 1  # the flush's last block: the last real frame
    assert pipe.newest_error[1] == pytest.approx(offline[-1], abs=1e-5)
    window = ErrorStage(pipe.errors.graph, pipe.errors.meta, ["toy"], 30, backend)
    for r in results:
        want = window.probabilities(x[r.start : r.start + 30], r.gesture_ids)
        np.testing.assert_allclose(r.error_probs, want, rtol=0, atol=1e-6)


def test_a_block_of_one_gesture_fills_the_detector_as_its_frames_ids():
    """``ErrorStage.labeled`` with one gesture id for the block (the bounded pipeline's call)
    gives what the block's ids give, bit for bit: over gesture changes, runs carried across
    blocks and a gesture without a head (4)."""
    from surgact.runtime.error_stream import ErrorStage

    pipe, _ = _error_pipeline(12, 3)
    stages = [ErrorStage(pipe.errors.graph, pipe.errors.meta, ["toy"], 3) for _ in range(2)]
    raw = (np.random.default_rng(5).standard_normal((3, 5)) * 3).astype(np.float32)
    for gid in (1, 1, 2, 4, 4, 1, 3, 3, 3):
        got = [
            stage.probabilities(raw, arg).copy()
            for stage, arg in zip(stages, (gid, np.full(3, gid, np.int64)), strict=True)
        ]
        np.testing.assert_array_equal(got[0], got[1])
        np.testing.assert_array_equal(stages[0]._e, stages[1]._e)
        assert (stages[0]._last_id, stages[0]._run) == (stages[1]._last_id, stages[1]._run)
    assert stages[0]._e.max() > 0.25  # gesture 3 ran three blocks: its time went on
