"""Replay a recorded trial through the streaming API and compare it with the offline evaluation.

    surgact stream --run DIR --fold B --trial Suturing_B001 [--backend onnx] [--realtime]
                   [--errors-run DIR]

The trial is loaded through the run's own data config (its data hash must still match), pushed
frame by frame into a ``surgact.runtime.pipeline.StreamingPipeline`` and flushed; the per-window
latency and the agreement of the streamed gestures (and, for a prediction run, future gestures and
positions) with the fold JSONs' stitched offline predictions are printed (``--out``: JSON).
``--errors-run``: a ``model=errors_online`` run (or an errors_hgb online run: its fold's
scikit-learn classifier at each window push) whose fold detects errors beside; the streamed
error probabilities are compared with one causal pass over the whole trial (the same gestures),
and the frames at or above the fold's alarm threshold are counted.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from surgact.config import MAX_THREADS, count_arg, require_extra
from surgact.data.features import GESTURE_PART
from surgact.errors import ConfigError, DataError
from surgact.experiment.run_folder import RunFolder
from surgact.runtime.backend_names import BACKENDS

if TYPE_CHECKING:  # imported where used: ``surgact stream --help`` loads no torch
    from surgact.runtime.pipeline import StreamingPipeline, WindowResult


def load_trial(run_dir: str | Path, fold: str, trial: str) -> tuple[np.ndarray, np.ndarray]:
    """Raw features ``[n, D]`` and tool-tip positions ``[n, 6]`` of a recorded trial's labeled
    frames (the offline evaluation's timeline), loaded through the run's data config."""
    from surgact.data.datamodule import prepare_trials
    from surgact.data.features import modalities_for
    from surgact.runtime.run_folder import run_header
    from surgact.utils.registry import build_source

    header = run_header(run_dir, fold)
    config = header["config"]
    parts = list(config["features"]["parts"])
    # rebuilt from surgact's registry: a run folder's config never reaches instantiate
    source = build_source(config["data"], f"{header['_path']}: config.data")
    modalities = modalities_for(parts)
    if header.get("data_hash") and source.fingerprint(modalities) != header["data_hash"]:
        raise ConfigError(
            f"{run_dir}: its data changed since training (data hash differs): a replay would "
            "not reproduce the offline evaluation"
        )
    if getattr(source, "needs_fold", lambda _: False)(modalities):
        trials = source.load(modalities, fold=fold)
    else:
        trials = source.load(modalities)
    match = [t for t in trials if t.name == trial]
    if not match:
        names = sorted(t.name for t in trials if t.user == fold)
        raise ConfigError(f"no trial {trial!r} in the run's data (fold {fold} trials: {names})")
    frame_parts = [p for p in parts if p != GESTURE_PART]
    prepared = prepare_trials(match, frame_parts, config["data"]["classes"])[0]
    assert prepared.positions is not None
    return prepared.features, prepared.positions


def check_test_trial(run_dir: str | Path, fold: str, trial: str) -> None:
    """ConfigError unless ``trial`` is a test trial of the run's fold ``fold`` (its fold JSON's
    split): any other trial was trained or validated on, so a replay would score seen data."""
    from surgact.runtime.run_folder import run_header

    header = run_header(run_dir, fold)
    test = (header.get("fold") or {}).get("test")
    if not isinstance(test, list):
        raise ConfigError(f"{header['_path']}: records no test trials of fold {fold}")
    if trial not in test:
        raise ConfigError(
            f"--trial {trial}: not a test trial of fold {fold} of {run_dir} "
            f"(its test trials: {sorted(str(t) for t in test)})"
        )


def _fold_record(path: Path) -> dict[str, Any]:
    """A fold record with the predictions a replay is compared with (one line if it has none)."""
    try:
        record = RunFolder.of_folds(path.parent).read_fold_file(path)
    except DataError as error:
        raise ConfigError(str(error)) from None
    if not isinstance(record.get("predictions"), dict):
        raise ConfigError(f"{path}: records no offline predictions to compare with")
    return record


def replay(
    pipe: StreamingPipeline, features: np.ndarray, positions: np.ndarray, realtime: bool = False
) -> tuple[list[WindowResult], WindowResult | None]:
    """Push every frame (at 30 Hz when ``realtime``); return the window results and the tail."""
    pipe.reset()
    results, t0 = [], time.perf_counter()
    for i in range(len(features)):
        if realtime:
            time.sleep(max(0.0, t0 + i / 30.0 - time.perf_counter()))
        result = pipe.push({"features": features[i], "positions": positions[i]})
        if result is not None:
            results.append(result)
    return results, pipe.flush()


def agreement(
    pipe: StreamingPipeline,
    trial: str,
    results: list[WindowResult],
    tail: WindowResult | None,
    run_dir: str | Path,
    features: np.ndarray | None = None,
) -> dict[str, Any]:
    """Stream vs offline evaluation (the fold JSONs' stitched predictions) of the same trial
    (``features``: the replayed raw frames, for the error detector's check)."""
    fold = str(pipe.rec_meta["held_out"])
    rec_json = RunFolder.of_folds(pipe.checkpoints["recognition"].parents[2]).fold_record(fold)
    offline = np.asarray(_fold_record(rec_json)["predictions"][trial]["pred"])
    stream = np.concatenate([r.gestures for r in results]) if results else np.zeros(0, int)
    n = len(stream)
    report: dict[str, Any] = {
        "frames": int(len(offline)),
        "full_window_frames": n,
        "full_window_matches": int((stream == offline[:n]).sum()),
        "tail_frames": int(len(offline) - n),
        "tail_matches": int((tail.gestures == offline[n:]).sum()) if tail else 0,
        "offline_recognition": str(rec_json),
    }
    report["gestures_match"] = report["full_window_matches"] == n
    if pipe.errors is not None and features is not None:
        report["errors"] = error_agreement(pipe, results, tail, features)
    if pipe.has_prediction and "prediction" in pipe.checkpoints:
        entry = _fold_record(RunFolder(run_dir).fold_record(fold))
        report["prediction"] = prediction_agreement(pipe, results, entry, trial, len(offline))
    return report


def error_agreement(
    pipe: StreamingPipeline,
    results: list[WindowResult],
    tail: WindowResult | None,
    features: np.ndarray,
) -> dict[str, Any]:
    """Streamed error probabilities vs one causal pass over the replayed frames with the
    streamed gestures; frames at or above the errors run's alarm threshold."""
    from surgact.runtime.error_stream import alarm_threshold_of

    done = [*results, *([tail] if tail is not None else [])]
    streamed = np.concatenate([r.error_probs for r in done])
    ids = np.concatenate([r.gesture_ids for r in done])
    raw = features[: len(ids)]
    offline = pipe.errors.recording(raw, ids)
    alarm = alarm_threshold_of(pipe.checkpoints["errors"], str(pipe.errors.meta["held_out"]))
    return {
        "frames": int(len(streamed)),
        "max_diff_vs_pass": float(np.abs(streamed - offline).max(initial=0.0)),
        "alarm_threshold": alarm,
        "alarm_frames": None if alarm is None else int((streamed >= alarm).sum()),
        "mean_probability": float(streamed.mean()) if len(streamed) else None,
    }


def prediction_agreement(
    pipe: StreamingPipeline, results: list[WindowResult], entry: dict, trial: str, n: int
) -> dict[str, Any]:
    """Future gestures / positions of every window that the offline evaluation also predicts
    from the same observation (its pair starting at that window's first step)."""
    if trial not in entry.get("predictions", {}):
        return {"compared_windows": 0, "note": f"{trial} not scored by the prediction run"}
    offline = entry["predictions"][trial]
    g_off = np.asarray(offline["pred"])
    p_off = np.asarray(offline["positions_pred_mm"], dtype=float)
    obs, pred = pipe.obs, len(results[0].future_gestures) if results else 0
    steps = -(-n // pipe.downsample)
    compared = g_match = 0
    worst_mm = 0.0
    for r in results:
        s = r.index * obs
        if s % pred or s + obs + pred > steps:
            continue  # no offline pair from this observation (trial end, or another stride)
        compared += 1
        g_match += int((r.future_gestures == g_off[s : s + pred]).all())
        diff = np.abs(r.future_positions * 1000.0 - p_off[s : s + pred]).max()
        worst_mm = max(worst_mm, float(diff))
    return {
        "compared_windows": compared,
        "gesture_windows_match": g_match,
        "max_position_diff_mm": worst_mm,  # offline positions are rounded to 0.001 mm
        "offline_gestures": entry.get("gestures"),
    }


def main(argv: list[str] | None = None) -> int:
    import argparse

    from surgact.utils.provenance import refuse_existing, write_json_atomic

    parser = argparse.ArgumentParser(prog="surgact stream", description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True, help="output_dir of a recognition/prediction run")
    parser.add_argument("--fold", required=True, help="test user of the fold, e.g. B")
    parser.add_argument("--trial", required=True, help="trial to replay, e.g. Suturing_B001")
    parser.add_argument("--backend", default="eager", choices=BACKENDS)
    parser.add_argument("--realtime", action="store_true", help="pace the frames at 30 Hz")
    parser.add_argument("--recognition-run", default=None, help="recognition run to pair with")
    parser.add_argument(
        "--errors-run",
        default=None,
        help="a model=errors_online or errors_hgb online run: detect errors beside",
    )
    parser.add_argument("--threads", type=count_arg(1, MAX_THREADS), default=1)
    parser.add_argument(
        "--device",
        default=None,
        help="torch device of the graphs, e.g. cuda (backend eager, window "
        "models; default: the CPU)",
    )
    parser.add_argument("--out", default=None, help="write the report as JSON here")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = parser.parse_args(argv)
    if args.backend == "onnx":
        require_extra("export", "--backend onnx")  # before the run is read
    if args.out and not args.overwrite:
        refuse_existing([args.out])  # before anything runs
    import torch

    from surgact.runtime.pipeline import StreamingPipeline
    from surgact.runtime.run_folder import run_header
    from surgact.utils.latency import percentiles

    pipe = StreamingPipeline.from_run(
        args.run,
        args.fold,
        args.backend,
        args.threads,
        recognition_run=args.recognition_run,
        device=args.device,
        errors_run=args.errors_run,
    )
    check_test_trial(args.run, args.fold, args.trial)  # before the trial is loaded or replayed
    features, positions = load_trial(args.run, args.fold, args.trial)
    results, tail = replay(pipe, features, positions, args.realtime)
    from surgact.utils.provenance import machine

    report = {
        "trial": args.trial,
        "run": str(args.run),
        "fold": args.fold,
        "checkpoints": {k: str(v) for k, v in pipe.checkpoints.items()},
        "data_hash": run_header(args.run, args.fold).get("data_hash"),
        "machine": machine(),  # CPU, load, library versions, git commit
        "backend": args.backend,
        "threads": torch.get_num_threads(),
        "prediction": pipe.has_prediction,
        "latency": percentiles([r.ms for r in results]),
        "agreement": agreement(pipe, args.trial, results, tail, args.run, features),
    }
    lat, agr = report["latency"], report["agreement"]
    print(
        f"{args.trial}: {len(features)} frames, {len(results)} windows, backend {args.backend}"
        f"{' (+prediction)' if pipe.has_prediction else ''}"
    )
    if lat:
        print(
            "latency per window (ms): "
            + "  ".join(f"{k[:-3]} {lat[k]:.3f}" for k in ("p50_ms", "p90_ms", "p99_ms", "max_ms"))
        )
    print(
        f"gestures vs offline: {agr['full_window_matches']}/{agr['full_window_frames']} frames "
        f"of full windows match; tail (flush) {agr['tail_matches']}/{agr['tail_frames']}"
    )
    if "prediction" in agr:
        p = agr["prediction"]
        print(
            f"prediction vs offline: {p.get('gesture_windows_match', 0)}/"
            f"{p['compared_windows']} windows' gestures match, max position diff "
            f"{p.get('max_position_diff_mm', float('nan')):.4f} mm "
            f"(offline observed gestures: {p.get('offline_gestures')})"
        )
    if "errors" in agr:
        e = agr["errors"]
        print(
            f"errors: {e['frames']} frames, streamed vs one causal pass max diff "
            f"{e['max_diff_vs_pass']:.2e}; frames at or above the alarm threshold "
            f"({e['alarm_threshold']}): {e['alarm_frames']}"
        )
    if args.out:
        write_json_atomic(args.out, report)
    return 0 if agr["gestures_match"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
