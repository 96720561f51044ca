"""Executional-error labels of gesture segments: the released CSV files, read and written.

The consensus labels of Hutchinson et al. (2022) mark each transcript segment of a trial normal
(0) or erroneous (1), one file per gesture, and per error mode in ``Error_specific/``. Two
layouts are released, both read here:

* ``,files,label_err1_nor0``: a row index, the path of the segment's video clip
  (``.../<Trial>_<start>_<end>.avi``) and the label; some files have empty trailing columns
  (Suturing);
* ``name,label_err1_nor0``: the clip name and the label (Needle_Passing).

Layout of a labels root: ``<root>/<Task>/error_<X>_G<k>.csv`` and
``<root>/<Task>/Error_specific/error_<X>_G<k>_<mode>.csv`` (``<mode>`` may end in ``_DRAFT``,
which is dropped from the mode's name). ``<start>`` and ``<end>`` are the 1-based inclusive
frames of the transcript line. An empty label in a mode file means "not rated for this mode".
"""

from __future__ import annotations

import csv
import io
import re
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from surgact.data.jigsaws_format import strip_bom
from surgact.data.problems import Problems
from surgact.data.trial import Trial
from surgact.errors import DataError
from surgact.utils.files import read_regular

LABEL_COLUMN = "label_err1_nor0"
NAME_COLUMNS = ("files", "name")
SPECIFIC_DIR = "Error_specific"
_GESTURE_FILE = re.compile(r"^error_[A-Za-z]+_G(\d+)\.csv$")
_MODE_FILE = re.compile(r"^error_[A-Za-z]+_G(\d+)_([A-Za-z]+)(?:_DRAFT)?\.csv$")
_CLIP = re.compile(r"^(?P<trial>.+)_(?P<start>\d+)_(?P<end>\d+)$")


@dataclass(frozen=True)
class SegmentLabel:
    """The error label of one gesture segment (frames 1-based inclusive, as in the transcript).

    ``modes``: error mode -> 0/1 for the modes rated for this segment's gesture (an unrated mode
    is absent). ``where``: the file and line it was read from (for messages).
    """

    trial: str
    gesture: int
    start: int
    end: int
    erroneous: int
    modes: dict[str, int] = field(default_factory=dict, compare=False, hash=False)
    where: str = field(default="", compare=False, hash=False)

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.trial, self.start, self.end)

    @property
    def n_frames(self) -> int:
        return self.end - self.start + 1


@dataclass(frozen=True)
class _Row:
    trial: str
    start: int
    end: int
    label: int | None
    line: int


def _rows(path: Path, problems: Problems, allow_empty: bool) -> list[_Row]:
    """The rows of one label file in either layout; each bad line is a problem."""
    text = strip_bom(read_regular(path, "error labels")).decode("utf-8", "replace")
    lines = list(csv.reader(io.StringIO(text)))
    header = next((i for i, r in enumerate(lines) if any(c.strip() for c in r)), None)
    if header is None:
        problems.add("empty error-label file")
        return []
    names = [c.strip() for c in lines[header]]
    if LABEL_COLUMN not in names or not any(n in names for n in NAME_COLUMNS):
        problems.add(
            f"line {header + 1}: header {','.join(names)!r} has no {LABEL_COLUMN!r} and "
            f"'files' or 'name' column (layouts: ',files,{LABEL_COLUMN}' or 'name,{LABEL_COLUMN}')"
        )
        return []
    label_col = names.index(LABEL_COLUMN)
    name_col = next(names.index(n) for n in NAME_COLUMNS if n in names)
    rows: list[_Row] = []
    for i in range(header + 1, len(lines)):
        cells, where = lines[i], f"line {i + 1}"
        if not any(c.strip() for c in cells):
            continue
        extra = [c for j, c in enumerate(cells) if j >= len(names) and c.strip()]
        if len(cells) <= max(label_col, name_col) or extra:
            problems.add(f"{where}: expected {len(names)} columns, got {len(cells)}")
            continue
        clip = re.split(r"[\\/]", cells[name_col].strip())[-1]
        clip = clip[: -len(".avi")] if clip.lower().endswith(".avi") else clip
        m = _CLIP.match(clip)
        if m is None:
            problems.add(
                f"{where}: clip name {cells[name_col].strip()!r} is not <Trial>_<start>_<end>"
            )
            continue
        start, end = int(m["start"]), int(m["end"])
        if start < 1 or end < start:
            problems.add(f"{where}: frames {start}-{end} are not a segment (1 <= start <= end)")
            continue
        value = cells[label_col].strip()
        if value == "" and allow_empty:
            label = None
        elif value in ("0", "1", "0.0", "1.0"):
            label = int(float(value))
        else:
            problems.add(f"{where}: label {value!r} is not 0 (normal) or 1 (erroneous)")
            continue
        rows.append(_Row(m["trial"], start, end, label, i + 1))
    return rows


def _files(surgical_task_dir: Path) -> tuple[dict[int, Path], dict[int, dict[str, Path]]]:
    gestures: dict[int, Path] = {}
    modes: dict[int, dict[str, Path]] = {}
    for path in sorted(surgical_task_dir.glob("*.csv")):
        m = _GESTURE_FILE.match(path.name)
        if m:
            gestures[int(m[1])] = path
    for path in sorted((surgical_task_dir / SPECIFIC_DIR).glob("*.csv")):
        m = _MODE_FILE.match(path.name)
        if m:
            modes.setdefault(int(m[1]), {})[m[2].lower()] = path
    return gestures, modes


def label_files(root: str | Path, surgical_task: str) -> list[Path]:
    """Every label file of a task under a labels root (gesture files, then mode files)."""
    gestures, modes = _files(Path(root) / surgical_task)
    return [*gestures.values(), *(p for g in sorted(modes) for p in modes[g].values())]


def read_error_labels(
    root: str | Path, surgical_task: str = "Suturing", collect: bool = False
) -> tuple[list[SegmentLabel], list[str]]:
    """The segment labels of a task under ``root`` (``<root>/<task>/error_*_G<k>.csv``, modes
    from ``Error_specific/``), sorted by trial and start, and the problems found.

    ``collect=False`` raises the first problem as a one-line DataError naming the file and line
    (a missing folder, a malformed line, a label twice, a mode row of no labelled segment);
    ``collect=True`` returns every problem (``surgact check-data``).
    """
    surgical_task_dir = Path(root) / surgical_task
    if not surgical_task_dir.is_dir():
        problem = (
            f"error-label folder of task {surgical_task} not found "
            f"(data.errors_root/{surgical_task})"
        )
        if not collect:
            raise DataError(surgical_task_dir, problem)
        return [], [f"{surgical_task_dir}: {problem}"]
    gestures, modes = _files(surgical_task_dir)
    found: list[str] = []
    if not gestures:
        problem = "no error_<X>_G<k>.csv label file"
        if not collect:
            raise DataError(surgical_task_dir, problem)
        return [], [f"{surgical_task_dir}: {problem}"]
    labels: dict[tuple[str, int, int], SegmentLabel] = {}
    for gesture, path in gestures.items():
        problems = Problems(path, collect)
        for row in _rows(path, problems, allow_empty=False):
            key = (row.trial, row.start, row.end)
            if key in labels:
                problems.add(
                    f"line {row.line}: segment {row.trial} {row.start}-{row.end} labelled twice "
                    f"(also {labels[key].where})"
                )
                continue
            assert row.label is not None
            labels[key] = SegmentLabel(
                row.trial, gesture, row.start, row.end, row.label, {}, f"{path}:{row.line}"
            )
        found += problems.found
    for gesture, by_mode in modes.items():
        for mode, path in by_mode.items():
            problems = Problems(path, collect)
            for row in _rows(path, problems, allow_empty=True):
                key = (row.trial, row.start, row.end)
                segment = labels.get(key)
                if segment is None or segment.gesture != gesture:
                    problems.add(
                        f"line {row.line}: mode label of {row.trial} {row.start}-{row.end} (G"
                        f"{gesture}) has no segment label in {gestures.get(gesture, 'any file')}"
                    )
                    continue
                if row.label is not None:
                    segment.modes[mode] = row.label
            found += problems.found
    ordered = sorted(labels.values(), key=lambda s: (s.trial, s.start))
    return ordered, found


def write_error_labels(
    labels: Iterable[SegmentLabel], root: str | Path, surgical_task: str, layout: str = "files"
) -> list[Path]:
    """Write labels in a released layout under ``<root>/<task>/`` (``layout``: ``files`` for
    ``,files,label_err1_nor0``, ``name`` for ``name,label_err1_nor0``); mode files go to
    ``Error_specific/``. Returns the files written. Existing files are refused, not replaced."""
    if layout not in NAME_COLUMNS:
        raise ValueError(f"layout must be one of {NAME_COLUMNS}, got {layout!r}")
    surgical_task_dir = Path(root) / surgical_task
    letter = surgical_task[0].upper()
    by_file: dict[Path, list[tuple[SegmentLabel, int | None]]] = {}
    for s in labels:
        by_file.setdefault(surgical_task_dir / f"error_{letter}_G{s.gesture}.csv", []).append(
            (s, s.erroneous)
        )
        for mode, value in s.modes.items():
            path = surgical_task_dir / SPECIFIC_DIR / f"error_{letter}_G{s.gesture}_{mode}.csv"
            by_file.setdefault(path, []).append((s, value))
    for path in by_file:
        if path.exists():
            raise DataError(path, "exists; error labels are never overwritten")
    for path, rows in by_file.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(
            ["", "files", LABEL_COLUMN] if layout == "files" else ["name", LABEL_COLUMN]
        )
        for index, (s, value) in enumerate(rows):
            clip = f"{s.trial}_{s.start}_{s.end}"
            cell = "" if value is None else str(value)
            if layout == "files":
                writer.writerow(
                    [index, f"Gesture_Clips/{surgical_task}/G{s.gesture}/{clip}.avi", cell]
                )
            else:
                writer.writerow([clip, cell])
        path.write_text(out.getvalue())
    return list(by_file)


def segment_problems(trial: Trial, labels: Sequence[SegmentLabel]) -> list[str]:
    """One line per label of ``trial`` whose frames hold another gesture in the transcript or
    lie beyond the trial."""
    found = []
    for s in labels:
        if s.end > trial.n_frames:
            found.append(
                f"{s.where}: {s.trial} {s.start}-{s.end} ends after the trial's "
                f"{trial.n_frames} frames"
            )
            continue
        frames = trial.gestures[s.start - 1 : s.end]
        if not np.all(frames == s.gesture):
            held = ", ".join(
                f"G{g}" if g else "no gesture" for g in sorted({int(g) for g in frames})
            )
            found.append(
                f"{s.where}: {s.trial} {s.start}-{s.end} (G{s.gesture}) matches no transcript "
                f"line (the transcript has {held} there)"
            )
    return found


def attach_error_labels(trials: Sequence[Trial], labels: Sequence[SegmentLabel]) -> None:
    """Set each trial's ``error_labels`` (its segments' labels, by start frame); DataError (one
    line) for a label of no loaded trial or whose frames hold another gesture. A trial without
    any label keeps ``None`` and is named in a warning: it is left out, not guessed."""
    by_trial: dict[str, list[SegmentLabel]] = {}
    for s in labels:
        by_trial.setdefault(s.trial, []).append(s)
    names = {t.name for t in trials}
    unknown = sorted(set(by_trial) - names)
    if unknown:
        first = by_trial[unknown[0]][0]
        raise DataError(
            None,
            f"{first.where}: error label of trial {unknown[0]} that is not a loaded trial "
            f"({len(unknown)} such trial(s))",
        )
    for trial in trials:
        own = by_trial.get(trial.name)
        if not own:
            continue
        bad = segment_problems(trial, own)
        if bad:
            raise DataError(None, bad[0])
        trial.error_labels = sorted(own, key=lambda s: s.start)
    missing = [t.name for t in trials if t.error_labels is None]
    if missing:
        warnings.warn(
            f"{len(missing)} trial(s) without error labels, left out of task=errors: "
            f"{', '.join(missing)}",
            stacklevel=2,
        )


def error_modes(labels: Iterable[SegmentLabel]) -> list[str]:
    """The error modes rated in ``labels``, sorted."""
    return sorted({m for s in labels for m in s.modes})
