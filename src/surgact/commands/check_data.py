"""``surgact check-data``: validate a JIGSAWS (+ COMPASS, + video features) root before a sweep.

Every trial of any task is read with the readers training uses, collecting every problem of every
file (bad lines, gestures outside the class list, states outside the task's COMPASS definition,
context not covering the kinematics). Prints a per-trial table, the problems, and what is missing.
Exit status: 0 all clean, 1 problems found, 2 usage errors (bad arguments, no such root).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from surgact.config import MAX_WINDOW, count_arg
from surgact.data import compass, jigsaws_format
from surgact.data.error_labels import read_error_labels
from surgact.data.jigsaws import JigsawsSource
from surgact.data.jigsaws_surgical_tasks import surgical_task_spec
from surgact.data.source import VIDEO_MODALITIES
from surgact.data.trial import UNLABELED, misnamed_trial, trial_name_match
from surgact.errors import SurgactError

TAIL_NOTE_FRAMES = 300  # a transcript ending more than 10 s before the kinematics gets a note
MOD_COLUMNS = ("kin", "ctx", *VIDEO_MODALITIES)


@dataclass
class TrialReport:
    """What check-data found for one trial (a transcript in the transcriptions folder)."""

    name: str
    user: str
    skill: str = "-"
    frames: int | None = None
    labeled: int | None = None
    used: int | None = None  # frames up to the last labelled one: what other files must cover
    segments: int | None = None
    gestures: list[int] = field(default_factory=list)
    context: str = "-"
    modalities: dict[str, str] = field(default_factory=dict)  # column -> yes | - | n/c
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # worth knowing, not problems

    @property
    def surgical_task(self) -> str:
        """The task of the trial name (``make_fold`` groups validation trials by task, user)."""
        return self.name.rsplit("_", 1)[0]

    @property
    def usable(self) -> bool:
        """Transcript and kinematics both present (the loader would use this trial)."""
        return self.modalities.get("kin") == "yes"


@dataclass
class DataReport:
    trials: list[TrialReport]
    notes: list[str]  # missing things that are not errors (named, not counted as problems)
    problems: list[str]  # problems not tied to one trial

    @property
    def n_problems(self) -> int:
        return len(self.problems) + sum(len(t.problems) for t in self.trials)


def _check_video(
    report: TrialReport,
    modality: str,
    root: Path,
    files: dict[str | None, Path | None],
    n_frames: int | None,
    tolerance: int,
) -> None:
    """Read the trial's feature file(s) of one modality (one per V_Seg fold, if any)."""
    from surgact.data.video import FORMATS, read_video_features

    missing = [fold for fold, path in files.items() if path is None]
    if missing:
        where = root if missing == [None] else ", ".join(f"fold_{f}" for f in missing)
        report.problems.append(f"no {modality} feature file under {root} ({where})")
        report.modalities[modality] = "-"
        return
    report.modalities[modality] = "yes"
    for path in files.values():
        assert path is not None
        try:
            rows = read_video_features(modality, path).shape[0]
        except SurgactError as error:
            report.problems.append(str(error))
            continue
        if n_frames is not None and abs(rows - n_frames) > tolerance:
            report.problems.append(
                f"{path}: {modality} has {rows} frames at 30 Hz ({rows // FORMATS[modality].repeat}"
                f" rows) but the kinematics have {n_frames}: differ by more than "
                f"data.video_tolerance={tolerance}"
            )


def check_trial(
    source: JigsawsSource,
    name: str,
    meta: dict[str, tuple[str, float]],
    classes: Sequence[int],
    window: int,
) -> TrialReport:
    """Kinematics, transcript and context of one trial; every problem of every file is recorded
    (a kinematics file with bad values still gives its frame count to check the others against)."""
    report = TrialReport(name=name, user=name.rsplit("_", 1)[1][0])
    report.skill = meta[name][0] if name in meta else "-"
    kin_path, tr_path = source.kinematics_path(name), source.transcript_path(name)
    report.modalities = {c: "n/c" for c in MOD_COLUMNS}
    report.modalities["kin"] = "yes" if kin_path.is_file() else "-"
    cpath = None
    if source.compass_root is not None:
        cpath = compass.context_path(source.compass_root, source.surgical_task, name)
        report.modalities["ctx"] = "yes" if cpath.is_file() else "-"
    if not kin_path.is_file():
        if kin_path.exists():  # a FIFO, socket, device or folder: refused, never opened
            report.problems.append(f"{kin_path}: not a regular kinematics file, not read")
        return report
    try:
        n_lines, problems = jigsaws_format.kinematics_problems(kin_path)
        report.problems, report.frames = report.problems + problems, n_lines or None
    except SurgactError as error:
        report.problems.append(str(error))
    if report.frames is not None:
        try:
            labels, problems = jigsaws_format.transcript_problems(tr_path, report.frames)
            report.problems += problems
            report.segments = jigsaws_format.transcript_segments(tr_path)
            report.labeled = int((labels != UNLABELED).sum())
            report.gestures = sorted(set(np.unique(labels).tolist()) - {UNLABELED})
            unknown = [g for g in report.gestures if g not in classes]
            if unknown:
                report.problems.append(
                    f"{tr_path}: gesture(s) {[f'G{g}' for g in unknown]} are not classes of "
                    f"{source.surgical_task} ({', '.join(f'G{c}' for c in classes)}; data.classes)"
                )
            if report.labeled < window:
                report.problems.append(
                    f"{tr_path}: {report.labeled} labeled frames, fewer than one window ({window})"
                )
            end = int(np.flatnonzero(labels != UNLABELED)[-1]) + 1 if report.labeled else 0
            report.used = end
            if report.labeled and report.frames - end > TAIL_NOTE_FRAMES:
                report.notes.append(
                    f"{tr_path}: the transcript ends at frame {end} of "
                    f"{report.frames} (the last {report.frames - end} unlabeled)"
                )
        except SurgactError as error:
            report.problems.append(str(error))
    if meta and name not in meta:  # a missing meta file is one note, not 38 problems
        report.problems.append(f"{source.meta_path}: no row for {name} (skill unknown)")
    if cpath is not None:
        if not cpath.is_file():
            report.problems.append(f"{cpath}: context file for trial {name} not found")
        elif report.frames is not None:
            try:
                problems = compass.context_problems(
                    cpath, report.frames, source.surgical_task, report.used
                )
                report.problems += problems
                if not problems:
                    rows, last = compass.context_rows(cpath)
                    report.context = f"{rows}/{min(report.frames, last + compass.ROW_STEP)}"
            except SurgactError as error:
                report.problems.append(str(error))
    return report


def check_root(
    source: JigsawsSource,
    classes: Sequence[int] | None = None,
    window: int = 30,
) -> DataReport:
    """Validate every trial of ``source``; raises DataError only when the root does not exist.

    ``classes``: the gesture classes every transcript is checked against (default: the task's,
    ``surgact.data.jigsaws_surgical_tasks``).
    """
    classes = (
        surgical_task_spec(source.surgical_task).classes if classes is None else tuple(classes)
    )
    source.require_root()
    notes: list[str] = []
    problems: list[str] = []
    tdir = source.surgical_task_dir / "transcriptions"
    kdir = source.kinematics_path("x").parent
    if not source.surgical_task_dir.is_dir():
        problems.append(
            f"{source.surgical_task_dir}: task folder {source.surgical_task!r} not found in the "
            "data root"
        )
        return DataReport([], notes, problems)
    if not tdir.is_dir():
        problems.append(f"{tdir}: transcriptions folder not found")
        return DataReport([], notes, problems)
    meta: dict[str, tuple[str, float]] = {}
    if source.meta_path.is_file():
        try:
            meta = jigsaws_format.read_meta(source.meta_path)
        except SurgactError as error:
            problems.append(str(error))
    else:
        notes.append(f"{source.meta_path}: meta file not found (skill levels unknown)")

    def pattern(name: str) -> bool:
        return trial_name_match(name, source.surgical_task) is not None

    names = sorted(p.stem for p in tdir.glob("*.txt") if pattern(p.stem))
    for path in sorted(tdir.glob("*.txt")):
        if misnamed_trial(path.stem):
            problems.append(
                f"{path}: not an ASCII trial name (JIGSAWS names are "
                f"{source.surgical_task}_<letter A-Z><3 digits 0-9>); rename or remove the file"
            )
        elif not pattern(path.stem):
            notes.append(f"{path}: not a {source.surgical_task} trial name (ignored)")
    if source.compass_root is not None:
        cdir = compass.context_dir(source.compass_root, source.surgical_task)
        if not cdir.is_dir():
            problems.append(f"{cdir}: COMPASS context folder not found (check --compass-root)")
            source.compass_root = None
    trials = [check_trial(source, n, meta, classes, window) for n in names]
    notes += [n for t in trials for n in t.notes]

    for t in trials:
        if not t.usable:
            notes.append(
                f"{t.name}: transcript but no kinematics ({source.kinematics_path(t.name)}); "
                "skipped by the loader"
            )
    kin_names = sorted(p.stem for p in kdir.glob("*.txt")) if kdir.is_dir() else []
    for name in kin_names:
        if name not in names and pattern(name):
            official = "listed in the meta file" if name in meta else "not an official trial"
            notes.append(f"{name}: kinematics but no transcript (ignored, {official})")
    if not kdir.is_dir():
        problems.append(f"{kdir}: kinematics folder not found")
    for name in sorted(set(meta) - set(names)):
        notes.append(f"{name}: in the meta file but no transcript")
    usable = [t for t in trials if t.usable]
    kinematics = [source.kinematics_path(t.name) for t in usable]
    problems += jigsaws_format.duplicate_kinematics(kinematics)  # one recording, two names
    users_all = sorted({t.user for t in trials})
    for user in users_all:
        if not any(t.user == user and not t.problems for t in usable):
            problems.append(f"user {user}: no usable trial (LOUO would lose this user)")
    if not usable:
        problems.append(f"{tdir}: no usable trial (transcript + kinematics) found")
    else:
        _check_splits(usable, notes, problems)
    if source.compass_root is None:
        notes.append("context (c): not configured (--compass-root not given)")
    _check_videos(source, usable, notes, problems)
    if source.errors_root is not None:
        _check_error_labels(source, usable, notes, problems)
    return DataReport(trials, notes, problems)


def _check_error_labels(
    source: JigsawsSource, usable: list[TrialReport], notes: list[str], problems: list[str]
) -> None:
    """Every error label (``--errors-root``) against the transcripts: a label whose trial or
    frames match no transcript line is a problem; a trial without any label is named (task=errors
    leaves it out); a summary line counts the labels."""
    assert source.errors_root is not None
    labels, found = read_error_labels(source.errors_root, source.surgical_task, collect=True)
    problems += found
    lines = {}
    for t in usable:
        try:
            lines[t.name] = set(jigsaws_format.transcript_lines(source.transcript_path(t.name)))
        except SurgactError:
            pass  # the transcript's own problems are reported with its trial
    labelled = set()
    skipped: dict[str, int] = {}
    for s in labels:
        if s.trial not in lines and source.transcript_path(s.trial).is_file():
            skipped[s.trial] = skipped.get(s.trial, 0) + 1  # no kinematics: named above
            continue
        if s.trial not in lines:
            problems.append(f"{s.where}: trial {s.trial} has no transcript")
            continue
        labelled.add(s.trial)
        if (s.start, s.end, s.gesture) not in lines[s.trial]:
            same = [ln for ln in lines[s.trial] if ln[:2] == (s.start, s.end)]
            held = f" (the transcript has G{same[0][2]} there)" if same else ""
            problems.append(
                f"{s.where}: {s.trial} {s.start}-{s.end} G{s.gesture} matches no transcript "
                f"line{held}"
            )
    for name, n in sorted(skipped.items()):
        notes.append(f"{name}: {n} error label(s) of a trial the loader skips (not used)")
    for t in usable:
        if t.name not in labelled:
            notes.append(f"{t.name}: no error label (left out of task=errors)")
    labels = [s for s in labels if s.trial in labelled]
    if labels:
        erroneous = sum(s.erroneous for s in labels)
        modes = sorted({m for s in labels for m in s.modes})
        notes.append(
            f"error labels: {len(labels)} segments of {len(labelled)} trials, {erroneous} "
            f"erroneous; modes: {', '.join(modes) or 'none'} ({source.errors_root})"
        )


def _check_splits(usable: list[TrialReport], notes: list[str], problems: list[str]) -> None:
    """Every LOUO fold's validation split (default ``val=trial``), as training would make it."""
    from surgact.data.folds import make_fold

    users = sorted({t.user for t in usable})
    if len(users) < 2:
        return
    single = [u for u in users if sum(t.user == u for t in usable) == 1]
    if single:
        notes.append(f"user(s) {single} have a single trial (no validation trial of their own)")
    for user in users:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                make_fold(usable, user, "trial")
            except SurgactError as error:
                problems.append(str(error))
        notes += [str(w.message) for w in caught]


def _check_videos(
    source: JigsawsSource, usable: list[TrialReport], notes: list[str], problems: list[str]
) -> None:
    """Resolve and read every configured video modality of the usable trials."""
    from surgact.data.video import video_files, vseg_folds

    names = [t.name for t in usable]
    for modality in VIDEO_MODALITIES:
        root = source.video.get(modality)
        if not root:
            notes.append(f"{modality}: not configured (--{modality} DIR not given)")
            continue
        root = Path(root)
        if not root.is_dir():
            for t in usable:
                t.modalities[modality] = "-"
            problems.append(f"{root}: {modality} feature root does not exist")
            continue
        try:
            if modality == "vspatial" and source.vspatial_splits:  # each fold's split folder
                splits = source.vspatial_splits
                per_fold = {u: video_files(modality, root / d, names) for u, d in splits.items()}
            else:
                folds: list[str | None] = list(vseg_folds(root)) if modality == "vseg" else []
                per_fold = {f: video_files(modality, root, names, fold=f) for f in folds or [None]}
        except SurgactError as error:  # e.g. differing V_Spatial copies and no split map
            problems.append(str(error))
            continue
        for t in usable:
            files = {f: found[t.name] for f, found in per_fold.items()}
            _check_video(t, modality, root, files, t.frames, source.video_tolerance)
        missing = [t.name for t in usable if t.modalities[modality] != "yes"]
        if missing:
            notes.append(f"{modality}: feature files missing for {len(missing)} trial(s) in {root}")


def _gesture_list(ids: Sequence[int]) -> str:
    return ",".join(str(g) for g in ids) if ids else "-"


def _status(t: TrialReport) -> str:
    if not t.usable:
        return "skipped (no kinematics)"
    return "ok" if not t.problems else f"{len(t.problems)} problem(s)"


def format_report(report: DataReport) -> str:
    """The per-trial table, then problems and missing things."""
    head = (
        "trial",
        "user",
        "skill",
        "frames",
        "labeled",
        "segs",
        "gestures (G)",
        "ctx rows/frames",
        *MOD_COLUMNS,
        "status",
    )

    def cell(value: int | None) -> str:
        return "-" if value is None else str(value)

    rows = [
        (
            t.name.rsplit("_", 1)[1],
            t.user,
            t.skill,
            cell(t.frames),
            cell(t.labeled),
            cell(t.segments),
            _gesture_list(t.gestures),
            t.context,
            *(t.modalities.get(c, "n/c") for c in MOD_COLUMNS),
            _status(t),
        )
        for t in report.trials
    ]
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    lines = [
        "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) for r in [head, *rows]
    ]
    usable = [t for t in report.trials if t.usable]
    clean = [t for t in usable if not t.problems]
    lines.append("")
    lines.append(
        f"{len(report.trials)} transcripts, {len(usable)} usable trials, {len(clean)} clean, "
        f"{report.n_problems} problem(s)"
    )
    if report.problems or any(t.problems for t in report.trials):
        lines.append("problems:")
        lines += [f"  {p}" for p in report.problems]
        lines += [f"  {t.name}: {p}" for t in report.trials for p in t.problems]
    if report.notes:
        lines.append("missing / not checked:")
        lines += [f"  {n}" for n in report.notes]
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="surgact check-data", description=__doc__.split("\n")[0])
    p.add_argument("--root", required=True, help="JIGSAWS root (the folder containing <Task>/)")
    p.add_argument("--compass-root", help="COMPASS root (containing Datasets/dV)")
    p.add_argument(
        "--surgical-task", default="Suturing", help="Suturing, Needle_Passing or Knot_Tying"
    )
    p.add_argument(
        "--classes",
        metavar="1,2,...",
        default=None,
        help="gesture ids every transcript must stay within (default: the task's)",
    )
    for m in VIDEO_MODALITIES:
        p.add_argument(f"--{m}", metavar="DIR", help=f"folder of per-trial {m} features")
    p.add_argument(
        "--vspatial-splits",
        metavar="B=Split_1,...",
        default=None,
        help="V_Spatial split folder of each held-out user (data.vspatial_splits)",
    )
    p.add_argument(
        "--errors-root",
        metavar="DIR",
        help="executional-error labels (holding <Task>/error_*_G<k>.csv; data.errors_root)",
    )
    p.add_argument("--video-tolerance", type=count_arg(0, MAX_WINDOW), default=5)
    p.add_argument(
        "--window", type=count_arg(1, MAX_WINDOW), default=30, help="frames per window (W_obs)"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the check; 0 clean, 1 problems, 2 usage error."""
    try:
        args = parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exit_:
        return int(exit_.code or 0)
    video = {m: getattr(args, m) for m in VIDEO_MODALITIES}
    pairs = [p.split("=", 1) for p in (args.vspatial_splits or "").split(",") if p]
    if any(len(p) != 2 for p in pairs):
        print(
            f"error: --vspatial-splits {args.vspatial_splits!r}: expected B=Split_1,C=Split_2",
            file=sys.stderr,
        )
        return 2
    try:
        source = JigsawsSource(
            args.root,
            args.surgical_task,
            args.compass_root,
            video=video,
            video_tolerance=args.video_tolerance,
            vspatial_splits=dict(pairs) or None,
            errors_root=args.errors_root,
        )
    except SurgactError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    try:
        classes = [int(c) for c in args.classes.split(",")] if args.classes else None
    except ValueError:
        print(
            f"error: --classes {args.classes!r}: expected gesture ids, e.g. 1,2,3", file=sys.stderr
        )
        return 2
    if classes is not None and len(set(classes)) != len(classes):
        print(f"error: --classes {args.classes!r}: a gesture listed twice", file=sys.stderr)
        return 2
    try:
        report = check_root(source, classes, args.window)
    except SurgactError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(format_report(report))
    return 1 if report.n_problems else 0


if __name__ == "__main__":
    sys.exit(main())
