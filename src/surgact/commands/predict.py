"""``surgact predict``: label recordings without transcripts with a finished recognition run.

    surgact predict --run RUN --kinematics FILE_OR_DIR --out DIR [--fold U | --ensemble]

Every kinematics file (JIGSAWS format, 76 values a line; a folder: its ``*.txt``) gets, in
``--out``: ``<name>.txt``, the recognized gestures as a JIGSAWS transcript (``start end Gk``,
1-based inclusive frames, every frame labelled), ``<name>_probabilities.csv`` (a row per frame:
``frame`` and one column per gesture class) and ``<name>.png`` (the timeline, with the
probability of the chosen gesture, and the ground truth above it when the JIGSAWS layout holds
the recording's transcript, ``<task>/transcriptions/<name>.txt``); ``predict.json`` records
the run, the folds used, the decoder and the files. The labels are those the run printed as
``decoded_*``: the probabilities (the fold models' mean, ``--ensemble``, the default, or one
fold's, ``--fold U``) through the online decoder the run's folds chose (``model.decoder``);
``--raw``: their argmax, undecoded (also a run without a decoder). A run with inferred
context (``ci``) infers it with each fold's own context model; a run that reads the annotated
COMPASS context (``c``) or video features is refused in one line. ``--errors-run``: a
``model=errors_online`` run (or errors_hgb online run) of the same folds detects executional
errors from the recognized gestures: P(the current gesture is erroneous) at every frame (the
fold detectors' mean with ``--ensemble``) goes into the CSV as column ``error`` and onto the
timeline as a band.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from surgact.errors import ConfigError
from surgact.utils.files import check_folder, clean_temporaries, make_folder, write_atomic

if TYPE_CHECKING:  # imported where used: ``surgact predict --help`` loads no torch
    from surgact.models.decoding import Decoder
    from surgact.runtime.trained_run import FoldModel, Recording, Run

FPS = 30


def kinematics_files(path: str | Path) -> list[Path]:
    """The file, or a folder's ``*.txt`` files (sorted); ConfigError when there is none."""
    path = Path(path)
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(p for p in path.glob("*.txt") if p.is_file())
        if files:
            return files
        raise ConfigError(f"--kinematics {path}: no *.txt kinematics files in this folder")
    raise ConfigError(f"--kinematics {path}: no such file or folder")


def segments(labels: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs of equal labels as ``(start, end, label)``, 1-based inclusive frames."""
    change = np.flatnonzero(np.diff(labels)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(labels)]])
    return [(int(s) + 1, int(e), int(labels[s])) for s, e in zip(starts, ends, strict=True)]


def transcript_text(labels: np.ndarray, classes: list[int]) -> str:
    """A JIGSAWS transcript (``start end Gk`` lines) of per-frame class indices."""
    return "".join(f"{s} {e} G{classes[c]}\n" for s, e, c in segments(labels))


def probabilities_csv(
    probs: np.ndarray, classes: list[int], error: np.ndarray | None = None
) -> str:
    """A row per frame: ``frame``, one column per class and, with ``error``, its column."""
    header = "frame," + ",".join(f"G{c}" for c in classes) + (",error" if error is not None else "")
    table = probs if error is None else np.concatenate([probs, error[:, None]], axis=1)
    rows = [f"{i + 1}," + ",".join(f"{p:.5f}" for p in row) for i, row in enumerate(table)]
    return "\n".join([header, *rows]) + "\n"


def timeline_png(
    path: Path,
    probs: np.ndarray,
    classes: list[int],
    title: str,
    labels: np.ndarray | None = None,
    truth: np.ndarray | None = None,
    error: np.ndarray | None = None,
) -> None:
    from surgact.utils.figures import prediction_timeline_figure, save_figure

    names = [f"G{c}" for c in classes]
    fig = prediction_timeline_figure(probs, names, title, FPS, labels, truth, error)
    save_figure(fig, path)


def transcript_of(kinematics: Path) -> Path:
    """Where the JIGSAWS layout keeps a kinematics file's transcript:
    ``<task>/transcriptions/<name>.txt`` beside ``<task>/kinematics/AllGestures/<name>.txt``."""
    return kinematics.parent.parent.parent / "transcriptions" / kinematics.name


def ground_truth(kinematics: Path, n_frames: int, classes: list[int]) -> np.ndarray | None:
    """Class indices of the recording's transcript when one exists (-1: unlabelled frames and
    gestures outside the run's classes); None without one, or one that does not parse."""
    from surgact.data.jigsaws_format import read_transcript
    from surgact.errors import SurgactError

    path = transcript_of(kinematics)
    if not path.is_file():
        return None
    try:
        gestures = read_transcript(path, n_frames)
    except SurgactError:
        return None  # the labels do not depend on it; the figure then shows none
    index = {g: i for i, g in enumerate(classes)}
    return np.array([index.get(int(g), -1) for g in gestures], dtype=np.int64)


def outputs_of(out: Path, files: list[Path]) -> dict[Path, list[Path]]:
    """The files ``--out`` receives per input file."""
    names = [f.stem for f in files]
    doubles = sorted({n for n in names if names.count(n) > 1})
    if doubles:
        raise ConfigError(f"--kinematics: several files named {doubles} (outputs would collide)")
    suffixes = (".txt", "_probabilities.csv", ".png")
    return {f: [out / f"{f.stem}{s}" for s in suffixes] for f in files}


def read_recordings(run: Run, files: list[Path]) -> list[Recording]:
    """Every file read and checked (columns, numbers; what the run needs) before any is labelled."""
    from surgact.data.jigsaws_format import read_kinematics
    from surgact.runtime.trained_run import Recording, check_applicable

    recordings = [Recording(f.stem, read_kinematics(f), str(f)) for f in files]
    for recording in recordings:
        check_applicable(run, recording)
    return recordings


def predict(
    run: Run,
    models: list[FoldModel],
    files: list[Path],
    out: Path,
    mode: str,
    decoder: Decoder | None = None,
    errors: list[tuple[Any, dict]] | None = None,
) -> dict[str, Any]:
    """Label every file (all read and checked first; through ``decoder`` if given), then write
    the outputs; ``errors``: error detectors (graph, meta) run on the recognized gestures."""
    from surgact.experiment.identity import model_label
    from surgact.runtime.trained_run import ensemble_probabilities, frame_probabilities
    from surgact.utils.provenance import write_json_atomic

    recordings = read_recordings(run, files)
    task, classes = run.surgical_task, run.classes
    label = f"{run.config['features']['name']} [{model_label(run.model, run.causality)}], {mode}"
    written: dict[str, Any] = {}
    results = []
    for file, recording in zip(files, recordings, strict=True):
        if len(models) == 1:
            probs = frame_probabilities(models[0], recording, task)
        else:
            probs = ensemble_probabilities(models, recording, task)
        results.append((file, recording, probs))
    make_folder(out, "--out")
    clean_temporaries(out, max_depth=0)  # a killed earlier write's
    for file, recording, probs in results:  # each file replaced whole (--overwrite) or new
        transcript, table, png = outputs_of(out, [file])[file]
        labels = probs.argmax(1) if decoder is None else decoder.decode(probs)
        error = None if not errors else error_probabilities(errors, recording, labels, classes)
        write_atomic(transcript, transcript_text(labels, classes), root=out)
        write_atomic(table, probabilities_csv(probs, classes, error), root=out)
        truth = ground_truth(file, len(labels), classes)
        timeline_png(png, probs, classes, f"{recording.name} ({label})", labels, truth, error)
        written[str(file)] = {
            "frames": int(len(labels)),
            "segments": len(segments(labels)),
            "transcript": str(transcript),
            "probabilities": str(table),
            "timeline": str(png),
            "ground_truth": str(transcript_of(file)) if truth is not None else None,
        }
    summary = {
        "run": str(run.path),
        "model": run.model,
        "causality": run.causality,
        "features": run.config["features"]["name"],
        "folds": [m.fold for m in models],
        "mode": mode,
        "decoder": decoder.describe() if decoder is not None else None,
        "classes": [f"G{c}" for c in classes],
        "checkpoints": [str(m.path) for m in models],
        "errors": [m["held_out"] for _, m in errors] if errors else None,
        "files": written,
    }
    write_json_atomic(out / "predict.json", summary)
    return summary


def error_probabilities(
    errors: list[tuple[Any, dict]], recording: Recording, labels: np.ndarray, classes: list[int]
) -> np.ndarray:
    """P(current gesture erroneous) ``[T]`` from the recognized labels: the detectors' mean."""
    from surgact.runtime.error_stream import kinematic_frames, recording_probabilities

    ids = np.asarray(classes, dtype=np.int64)[labels]
    return np.mean(
        [
            recording_probabilities(
                graph, meta, kinematic_frames(meta, recording.kinematics, recording.source), ids
            )
            for graph, meta in errors
        ],
        axis=0,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="surgact predict", description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True, help="output folder of a finished recognition run")
    parser.add_argument(
        "--kinematics", required=True, help="a JIGSAWS kinematics file, or a folder of them (*.txt)"
    )
    parser.add_argument("--out", required=True, help="folder for the transcripts, CSVs, PNGs")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--fold", help="use this fold's model only (e.g. B)")
    which.add_argument(
        "--ensemble",
        action="store_true",
        help="mean of every fold model's probabilities (the default)",
    )
    parser.add_argument(
        "--raw",
        action="store_true",
        help="write the probabilities' argmax, without the run's online decoder",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace files already there")
    parser.add_argument(
        "--errors-run",
        default=None,
        help="a model=errors_online or errors_hgb online run of the same folds: an error column "
        "and band",
    )
    args = parser.parse_args(argv)
    from surgact.experiment.identity import model_label
    from surgact.runtime.decoders import run_decoder
    from surgact.runtime.trained_run import finished_run, fold_models
    from surgact.utils.provenance import refuse_existing

    run = finished_run(args.run)
    files = kinematics_files(args.kinematics)
    out = Path(args.out)
    check_folder(out, "--out")  # not a file, a FIFO or a device, before anything is computed
    if out.resolve() == run.path.resolve() or run.path.resolve() in out.resolve().parents:
        raise ConfigError(f"--out {out}: inside the run folder {run.path}; choose another folder")
    planned = [p for paths in outputs_of(out, files).values() for p in paths]
    if not args.overwrite:
        refuse_existing([*planned, out / "predict.json"])
    read_recordings(run, files)  # bad input refused before the models load
    models = fold_models(run, [args.fold] if args.fold else None)
    mode = f"fold {args.fold}" if args.fold else f"ensemble of {len(models)} folds"
    decoder = None if args.raw else run_decoder(run, [m.fold for m in models])
    if decoder is not None:
        mode += f", decoder {decoder.kind} (lag {decoder.lag_ms:.0f} ms)"
    errors = None
    if args.errors_run:
        from surgact.runtime.error_stream import error_models

        errors = error_models(args.errors_run, [m.fold for m in models])
    summary = predict(run, models, files, out, mode, decoder, errors)
    for name, entry in summary["files"].items():
        print(
            f"{name}: {entry['frames']} frames, {entry['segments']} segments -> "
            f"{entry['transcript']}"
        )
    print(
        f"{mode} of {run.path} ({model_label(run.model, run.causality)}); "
        f"summary: {out / 'predict.json'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
