"""JIGSAWS: the ``JigsawsSource`` trial source (kinematics, transcripts, meta; COMPASS context;
video features). The column map and the file parsers are in :mod:`surgact.data.jigsaws_format`.
"""

from __future__ import annotations

import hashlib
import os
import re
import warnings
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Annotated

from surgact.config import Bounds
from surgact.data import compass
from surgact.data.cache import ArrayCache
from surgact.data.error_labels import attach_error_labels, label_files, read_error_labels
from surgact.data.jigsaws_format import N_COLUMNS, read_kinematics, read_meta, read_transcript
from surgact.data.jigsaws_surgical_tasks import surgical_task_spec
from surgact.data.source import MODALITIES, VIDEO_MODALITIES
from surgact.data.trial import Trial, misnamed_trial, trial_name_match
from surgact.errors import ConfigError, DataError
from surgact.utils.files import check_regular


def _check_splits(splits: Mapping[str, str] | None) -> dict[str, str] | None:
    """``data.vspatial_splits``: one distinct split folder per held-out user."""
    if not splits:
        return None
    splits = {str(k): str(v) for k, v in dict(splits).items()}
    bad = [u for u in splits if not re.fullmatch(r"[A-Z]", u, re.ASCII)]
    if bad:
        raise ConfigError(f"data.vspatial_splits: keys are users (B, C, ...), got {bad}")
    if len(set(splits.values())) != len(splits):
        raise ConfigError(
            f"data.vspatial_splits={splits}: two users share a split, but a split holds out one"
        )
    return splits


def _excluded(exclude: Sequence[str] | Mapping[str, str] | None) -> dict[str, str]:
    """``data.exclude`` as name -> reason (a plain list: the reason is that it was listed)."""
    if exclude is None:
        return {}
    if isinstance(exclude, str):
        raise ConfigError(f"data.exclude={exclude!r}: give a list of trial names, e.g. [{exclude}]")
    if isinstance(exclude, Mapping):
        return {str(k): str(v) for k, v in exclude.items()}
    return {str(name): "listed in data.exclude" for name in exclude}


class JigsawsSource:
    """JIGSAWS trials of one task, with optional COMPASS context and video features.

    Args:
        root: folder containing ``<task>/`` (``kinematics/AllGestures``, ``transcriptions``,
            ``meta_file_<task>.txt``).
        task: JIGSAWS task name.
        compass_root: COMPASS root (containing ``Datasets/dV``); needed for ``context``.
        video: video modality -> feature folder (handed to ``surgact.data.video.attach_video``).
        video_tolerance: frames by which video features may differ in length from kinematics.
        cache_dir: folder caching the parsed kinematics as ``.npy`` (``surgact.data.cache``);
            None parses the text files every time. Results and fingerprints do not depend on it.
        vspatial_splits: held-out user -> folder (under the V_Spatial root) of the split whose
            CNN was trained without that user; each fold then reads its split's features.
        exclude: trial names left out (``data.exclude``), e.g. a trial whose files cannot be
            used: a list, or a mapping name -> reason; the reasons go to ``results.json``.
        errors_root: folder holding ``<task>/error_*_G<k>.csv``, the executional-error labels
            of the gesture segments (modality ``errors``; :mod:`surgact.data.error_labels`).

    The trial list comes from the transcriptions folder; a kinematics file without a transcript
    is ignored, a transcript without kinematics is skipped with a warning.
    """

    def __init__(
        self,
        root: str,
        surgical_task: str = "Suturing",
        compass_root: str | None = None,
        video: dict[str, str | None] | None = None,
        video_tolerance: Annotated[int, Bounds(ge=0)] = 5,
        cache_dir: str | None = None,
        vspatial_splits: Mapping[str, str] | None = None,
        exclude: Sequence[str] | Mapping[str, str] | None = None,
        errors_root: str | None = None,
    ) -> None:
        self.root = Path(root)
        self.errors_root = None if errors_root is None else Path(errors_root)
        self.excluded = _excluded(exclude)
        self.vspatial_splits = _check_splits(vspatial_splits)
        self.surgical_task = surgical_task_spec(surgical_task).name
        self.compass_root = None if compass_root is None else Path(compass_root)
        self.video = dict(video or {})
        self.video_tolerance = video_tolerance
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self._cache = None if cache_dir is None else ArrayCache(cache_dir, N_COLUMNS)
        self._warned: set[str] = set()  # each problem is reported once, not per listing

    def _warn_once(self, message: str) -> None:
        if message not in self._warned:
            self._warned.add(message)
            warnings.warn(message, stacklevel=3)

    # -- layout ---------------------------------------------------------------------------
    @property
    def surgical_task_dir(self) -> Path:
        return self.root / self.surgical_task

    def kinematics_path(self, name: str) -> Path:
        return self.surgical_task_dir / "kinematics" / "AllGestures" / f"{name}.txt"

    def transcript_path(self, name: str) -> Path:
        return self.surgical_task_dir / "transcriptions" / f"{name}.txt"

    @property
    def meta_path(self) -> Path:
        return self.surgical_task_dir / f"meta_file_{self.surgical_task}.txt"

    def _check_modalities(self, modalities: Collection[str]) -> list[str]:
        mods = list(dict.fromkeys(modalities))
        unknown = [m for m in mods if m not in MODALITIES]
        if unknown:
            raise ConfigError(f"unknown modality {unknown[0]!r}; known: {', '.join(MODALITIES)}")
        if "context" in mods:
            if self.compass_root is None:
                raise ConfigError(
                    "feature c needs data.compass_root (the COMPASS folder containing "
                    "Datasets/dV); it is not set"
                )
            cdir = compass.context_dir(self.compass_root, self.surgical_task)
            if Path(self.compass_root).is_file():
                raise DataError(
                    self.compass_root, "COMPASS root is a file, not a folder (data.compass_root)"
                )
            if not cdir.is_dir():
                raise DataError(cdir, "COMPASS context folder not found (check data.compass_root)")
        if "errors" in mods:
            if self.errors_root is None:
                raise ConfigError(
                    "task=errors needs data.errors_root (the folder holding "
                    f"{self.surgical_task}/error_*_G<k>.csv); it is not set"
                )
            if not (self.errors_root / self.surgical_task).is_dir():
                raise DataError(
                    self.errors_root / self.surgical_task,
                    "error-label folder not found (check data.errors_root)",
                )
        for m in mods:
            if m in VIDEO_MODALITIES and not self.video.get(m):
                raise ConfigError(
                    f"feature {m} needs data.video.{m} (a folder of per-trial {m} features); "
                    "no video features ship with the JIGSAWS kinematics"
                )
        return mods

    def require_root(self) -> None:
        """DataError unless the data root is an existing folder."""
        if self.root.exists() and not self.root.is_dir():
            raise DataError(self.root, "JIGSAWS data root is a file, not a folder (data.root)")
        if not self.root.is_dir():
            raise DataError(self.root, "JIGSAWS data root not found")

    def trial_names(self) -> list[str]:
        """Names of the usable trials (transcript and kinematics present), sorted."""
        self.require_root()
        if not self.surgical_task_dir.is_dir():
            raise DataError(
                self.surgical_task_dir,
                f"task folder {self.surgical_task!r} not found in the data root",
            )
        tdir = self.surgical_task_dir / "transcriptions"
        if not tdir.is_dir():
            raise DataError(tdir, "transcriptions folder not found")
        names: list[str] = []
        for path in sorted(tdir.glob("*.txt")):
            if trial_name_match(path.stem, self.surgical_task) is None:
                if misnamed_trial(path.stem):  # e.g. Suturing_C + Arabic-Indic digits
                    raise DataError(
                        path,
                        "not an ASCII trial name: JIGSAWS names are "
                        f"{self.surgical_task}_<letter A-Z><3 digits 0-9>; rename or remove the "
                        "file",
                    )
                self._warn_once(f"{path}: not a {self.surgical_task} trial name, ignored")
                continue
            kin = self.kinematics_path(path.stem)
            if kin.exists():  # a FIFO, socket or device in place of a file: refused
                check_regular(kin, "kinematics")
                check_regular(path, "transcript")
            if not kin.is_file():
                self._warn_once(
                    f"{path.stem}: transcript present but kinematics file "
                    f"{self.kinematics_path(path.stem)} missing; trial skipped"
                )
                continue
            names.append(path.stem)
        unknown = sorted(set(self.excluded) - set(names))
        if unknown:
            raise ConfigError(
                f"data.exclude: {unknown} are not usable {self.surgical_task} trials of {tdir}"
            )
        names = [n for n in names if n not in self.excluded]
        if not names:
            raise DataError(tdir, "no usable trial (transcript + kinematics) found")
        return names

    # -- TrialSource ----------------------------------------------------------------------
    def fold_modalities(self, modalities: Collection[str]) -> list[str]:
        """The requested modalities stored per LOUO fold: V_Seg PCA ``fold_<U>/`` folders,
        V_Spatial split folders given by ``vspatial_splits``."""
        from surgact.data.video import vseg_folds

        found = []
        if "vseg" in modalities and self.video.get("vseg"):
            if vseg_folds(Path(str(self.video["vseg"]))):
                found.append("vseg")
        if "vspatial" in modalities and self.video.get("vspatial") and self.vspatial_splits:
            found.append("vspatial")
        return found

    def needs_fold(self, modalities: Collection[str]) -> bool:
        """True when a requested modality is stored per LOUO fold (``fold_modalities``)."""
        return bool(self.fold_modalities(modalities))

    def _video_root(self, modality: str, fold: str | None) -> Path:
        """The folder a modality is read from (a V_Spatial fold: its split's folder)."""
        root = Path(str(self.video[modality]))
        if modality != "vspatial" or not self.vspatial_splits:
            return root
        if fold is None:
            raise ConfigError(
                "data.vspatial_splits is set: V_Spatial features are per fold, load them with "
                "the fold's test user (load(..., fold=<user>))"
            )
        if fold not in self.vspatial_splits:
            raise ConfigError(
                f"fold {fold}: no V_Spatial split for it in data.vspatial_splits "
                f"({self.vspatial_splits})"
            )
        folder = root / self.vspatial_splits[fold]
        if not folder.is_dir():
            raise DataError(folder, f"V_Spatial split folder of fold {fold} not found")
        return folder

    def load(self, modalities: Collection[str], fold: str | None = None) -> list[Trial]:
        """Load and validate every usable trial with the requested modalities, sorted by name.

        ``fold`` (the test user) picks the per-fold V_Seg projection (fit without that user)
        when the V_Seg root holds ``fold_<U>`` folders, and the V_Spatial split that held it out
        when ``vspatial_splits`` is given.
        """
        mods = self._check_modalities(modalities)
        names = self.trial_names()
        meta = read_meta(self.meta_path) if os.path.lexists(self.meta_path) else {}
        trials: list[Trial] = []
        for name in names:
            kin_path, tr_path = self.kinematics_path(name), self.transcript_path(name)
            kin = (
                read_kinematics(kin_path)
                if self._cache is None
                else self._cache.load(kin_path, read_kinematics)
            )
            trial = Trial(
                name=name,
                user=trial_name_match(name, self.surgical_task)["user"],  # type: ignore[index]
                kinematics=kin,
                gestures=read_transcript(tr_path, kin.shape[0]),
                skill=meta[name][0] if name in meta else None,
                sources={"kinematics": str(kin_path), "gestures": str(tr_path)},
            )
            if name in meta:
                trial.sources["meta"] = str(self.meta_path)
            if "context" in mods:
                assert self.compass_root is not None
                cpath = compass.context_path(self.compass_root, self.surgical_task, name)
                if not cpath.is_file():
                    raise DataError(cpath, f"context file for trial {name} not found")
                trial.context = compass.read_context(
                    cpath, trial.n_frames, self.surgical_task, trial.used_frames
                )
                trial.sources["context"] = str(cpath)
            trials.append(trial)
        if "errors" in mods:
            assert self.errors_root is not None
            labels, _ = read_error_labels(self.errors_root, self.surgical_task)
            # labels of a trial skipped above (excluded, or a transcript without kinematics)
            skipped = {s.trial for s in labels if s.trial not in names}
            skipped = {
                n for n in skipped if n in self.excluded or self.transcript_path(n).is_file()
            }
            attach_error_labels(trials, [s for s in labels if s.trial not in skipped])
            for trial in trials:
                if trial.error_labels is not None:
                    trial.sources["errors"] = str(self.errors_root / self.surgical_task)
        for m in mods:
            if m in VIDEO_MODALITIES:
                from surgact.data.video import attach_video

                attach_video(
                    trials,
                    m,
                    self._video_root(m, fold),
                    tolerance=self.video_tolerance,
                    fold=fold if m == "vseg" else None,
                )
        return trials

    def input_files(self, modalities: Collection[str]) -> list[Path]:
        """Every input file the requested modalities read (video features excluded)."""
        mods = self._check_modalities(modalities)
        files: list[Path] = []
        for name in self.trial_names():
            files += [self.kinematics_path(name), self.transcript_path(name)]
            if "context" in mods:
                assert self.compass_root is not None
                files.append(compass.context_path(self.compass_root, self.surgical_task, name))
        if "errors" in mods:
            assert self.errors_root is not None
            files += label_files(self.errors_root, self.surgical_task)
        if os.path.lexists(self.meta_path):  # a FIFO or folder there: refused when read
            files.append(self.meta_path)
        return files

    def fingerprint(self, modalities: Collection[str]) -> str:
        """sha256 over the names and bytes of every input file, in sorted order.

        Names are taken relative to their data root (``jigsaws:``, ``compass:``, ``<video>:``
        prefixes) so the digest does not depend on where the data lives.
        """
        mods = self._check_modalities(modalities)
        entries: list[tuple[str, Path]] = []
        for path in self.input_files(mods):
            if path.is_relative_to(self.root):
                entries.append((f"jigsaws:{path.relative_to(self.root).as_posix()}", path))
            elif self.errors_root is not None and path.is_relative_to(self.errors_root):
                entries.append((f"errors:{path.relative_to(self.errors_root).as_posix()}", path))
            else:
                assert self.compass_root is not None
                entries.append((f"compass:{path.relative_to(self.compass_root).as_posix()}", path))
        video_mods = [m for m in mods if m in VIDEO_MODALITIES]
        if video_mods:
            from surgact.data.video import video_files, vseg_folds

            names = self.trial_names()
            for m in video_mods:
                vroot = Path(str(self.video[m]))
                folds: list[str | None] = [*vseg_folds(vroot)] if m == "vseg" else []
                splits = [vroot]
                if m == "vspatial" and self.vspatial_splits:
                    splits = [self._video_root(m, u) for u in sorted(self.vspatial_splits)]
                for fold, folder in [(f, d) for f in folds or [None] for d in splits]:
                    for name, path in video_files(m, folder, names, fold=fold).items():
                        if path is None:
                            raise DataError(vroot, f"no {m} feature file for trial {name}")
                        entries.append((f"{m}:{path.relative_to(vroot).as_posix()}", path))
        digest = hashlib.sha256()
        for rel, path in sorted(entries):
            try:
                size = path.stat().st_size
            except FileNotFoundError:
                raise DataError(path, "input file not found") from None
            digest.update(f"{rel}\0{size}\0".encode())
            check_regular(path, "input")  # a FIFO or device is refused, never opened
            with path.open("rb") as fh:
                while chunk := fh.read(1 << 20):
                    digest.update(chunk)
        if video_mods:
            digest.update(f"video_tolerance={self.video_tolerance}\0".encode())
        return digest.hexdigest()
