"""A fold's fitted ``model=errors_hgb`` classifier in its run folder, for the live stream.

``folds/fold_<U>/errors_hgb.skops``: the fitted HistGradientBoostingClassifier in skops' format
(no pickle: loading builds only the types named in :data:`TRUSTED` besides skops' own
scikit-learn and numpy defaults, and refuses a file naming any other before building
anything); ``folds/fold_<U>/errors_hgb.json``: what the stream needs beside it (features,
gestures with a head, the training-split scaler, the push window, fold and data). Both are
written atomically and read through the run folder's door (regular file, size cap, inside the
run folder; a link, a FIFO or a folder in their place is refused in one line naming it).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from surgact.errors import ConfigError, DataError
from surgact.experiment.run_folder import RunFolder
from surgact.utils.files import read_json, read_regular, write_atomic

MODEL_FILE, META_FILE = "errors_hgb.skops", "errors_hgb.json"
# The one type a fitted HistGradientBoostingClassifier holds beyond skops' trusted defaults.
TRUSTED = ("sklearn.ensemble._hist_gradient_boosting.predictor.TreePredictor",)
MAX_MODEL_BYTES = 64 * 2**20
META_KEYS = ("task", "model", "online_window", "features", "gestures", "held_out")


def save_hgb(fold_dir: str | Path, classifier: Any, meta: Mapping[str, Any]) -> Path:
    """Write a fold's fitted classifier and its meta into ``fold_dir``; the model's path."""
    import skops.io as sio

    folder = Path(fold_dir)
    folder.mkdir(parents=True, exist_ok=True)
    write_atomic(folder / META_FILE, json.dumps(dict(meta)), root=folder)
    return write_atomic(folder / MODEL_FILE, sio.dumps(classifier), root=folder)


def hgb_paths(run_dir: str | Path, fold: str) -> tuple[Path, Path]:
    """The model and meta files of fold ``fold`` of an errors_hgb run (inside the run folder);
    ConfigError (one line naming the file) when either is a link: the run writes both as
    regular files, and a link inside the folder could give the fold another fold's classifier
    (one trained with this fold's test user), which the meta's ``held_out`` would not show."""
    folder = RunFolder(run_dir)
    fold_dir = folder.fold_dir(fold)
    paths = []
    for name, what in ((MODEL_FILE, "errors_hgb model"), (META_FILE, "errors_hgb meta")):
        path = fold_dir / name
        if path.is_symlink():
            raise ConfigError(
                f"{path}: the fold's {what} is a link (to {os.readlink(path)}); refused: a run "
                "writes it as a regular file"
            )
        try:
            paths.append(folder.inside(path, what))
        except DataError as error:
            raise ConfigError(str(error)) from None
    return paths[0], paths[1]


def load_hgb(run_dir: str | Path, fold: str) -> tuple[Any, dict[str, Any]]:
    """The fitted classifier and meta of fold ``fold`` of a ``model=errors_hgb`` online run;
    ConfigError (one line naming the file) when the fold has none or the file is another
    model's."""
    import skops.io as sio
    from sklearn.ensemble import HistGradientBoostingClassifier

    model_path, meta_path = hgb_paths(run_dir, fold)
    if not os.path.lexists(meta_path) or not os.path.lexists(model_path):
        raise ConfigError(
            f"{model_path}: no errors_hgb model (an errors_hgb run with model.online_window "
            f"whose fold {fold} finished?)"
        )
    try:
        meta = read_json(meta_path, "errors_hgb meta", root=run_dir)
        data = read_regular(model_path, "errors_hgb model", MAX_MODEL_BYTES, root=run_dir)
    except DataError as error:
        raise ConfigError(str(error)) from None
    missing = [k for k in META_KEYS if k not in meta]
    if missing or meta.get("model") != "errors_hgb" or not meta.get("online_window"):
        raise ConfigError(f"{meta_path}: not an errors_hgb online fold (keys {missing} missing)")
    if str(meta["held_out"]) != str(fold):
        raise ConfigError(f"{meta_path}: the model of fold {meta['held_out']}, filed as {fold}")
    try:
        untrusted = set(sio.get_untrusted_types(data=data)) - set(TRUSTED)
    except Exception as error:  # noqa: BLE001 - skops raises many kinds on a corrupt file
        raise ConfigError(f"{model_path}: not a readable skops file ({error})") from None
    if untrusted:
        raise ConfigError(f"{model_path}: refused, it holds {sorted(untrusted)}")
    classifier = sio.loads(data, trusted=list(TRUSTED))
    if not isinstance(classifier, HistGradientBoostingClassifier):
        raise ConfigError(f"{model_path}: a {type(classifier).__name__}, not the HGB classifier")
    return classifier, meta
