"""Loading a saved recognition checkpoint safely: readable, complete, and made for this use.

A recognition checkpoint (``fold_<U>/checkpoints/best.ckpt``) carries ``hyper_parameters.meta``
(features, classes, test user, training/validation trials, data hash, scaler, window; see
``surgact.experiment.tasks.recognition.checkpoint_meta``). ``load_recognition_checkpoint``
refuses a file that is missing, corrupt or truncated (``DataError``) or that was trained for
something else: another feature set or width, class set, fold or data (``ConfigError``). Every
message starts with the checkpoint's path.

Safety: every checkpoint surgact reads goes through :func:`read_checkpoint`, which unpickles with
``torch.load(weights_only=True)``: tensors and plain Python values only (surgact's hparams and meta
are plain lists, numbers and strings). A file holding any other pickled object (which could run
code while unpickling) is refused with one line before anything of it executes.
"""

from __future__ import annotations

import inspect
import os
import pickle
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from surgact.config import saved_settings_problems, saved_window_problem
from surgact.errors import ConfigError, DataError
from surgact.experiment.run_folder import OLD_FOLD_KEY, old_fold_key
from surgact.utils.registry import NETWORKS, module_class

if TYPE_CHECKING:
    from surgact.models.recognition import RecognitionModule

# Classes of checkpoints written before a class was merged into another -> the class today.
RENAMED_MODULES = {
    "surgact.models.context.ContextModule": "surgact.models.recognition.RecognitionModule",
}
# Training-only settings that models saved in their hyper-parameters before the setting moved
# elsewhere (the sequence models' aug_noise / aug_scale: task.datamodule.augmentation today);
# dropped on load, as they do not change the trained model.
RETIRED_HPARAMS = ("aug_noise", "aug_scale")
# Settings added after checkpoints were saved without them, by class: the value that is what
# those checkpoints did (the offline recognizer's bounded future and decoder, 2026-12-24).
ADDED_SETTINGS = {
    "surgact.models.recognition_offline.OfflineRecognitionModule": {
        "decoder": "none",
        "decoder_params": None,
        "distill": None,
    },
    "surgact.models.recognition_offline.OfflineEnsemble": {"future": None, "future_spread": "even"},
}
# expect keys compared with the model's hyper-parameters rather than with meta
HPARAM_KEYS = ("in_dim", "n_classes")
META_KEYS = ("task", "features", "classes", "held_out", "data_hash", "window")


def _unpickling_detail(error: Exception) -> tuple[str | None, str]:
    """(the refused global, if any; the informative part) of torch's weights-only error, which
    wraps them in paragraphs of advice."""
    text = str(error)
    refused = re.search(r"GLOBAL ([\w.]+)", text)
    after = re.search(r"WeightsUnpickler error:\s*(\S[^\n]*)", text)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    detail = after.group(1).strip() if after else (lines[0] if lines else type(error).__name__)
    return (refused.group(1) if refused else None), detail


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """``torch.load(weights_only=True)`` a Lightning checkpoint on CPU; DataError (path + problem)
    if unreadable or if it holds pickled objects other than tensors and plain values."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "checkpoint file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        refused, detail = _unpickling_detail(error)
        if refused:  # an object torch's weights-only unpickler does not allow
            raise DataError(
                path,
                f"refused: it holds a pickled {refused}, not only tensors and plain values "
                "(unpickling it could run code; surgact loads checkpoints with weights_only=True)",
            ) from None
        raise DataError(path, f"unreadable checkpoint (corrupt or truncated?): {detail}") from None
    except Exception as error:  # any other unpickling failure means a corrupt file
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise DataError(path, f"unreadable checkpoint (corrupt or truncated?): {first}") from None
    if not isinstance(state, Mapping) or "state_dict" not in state:
        raise DataError(path, "not a Lightning checkpoint (no state_dict)")
    if not isinstance(state.get("hyper_parameters"), Mapping):
        raise DataError(path, "checkpoint has no hyper_parameters (not written by surgact)")
    window = saved_window_problem(state["hyper_parameters"])
    if window:  # every reader sizes its buffers by the window
        raise DataError(path, window)
    meta = state["hyper_parameters"].get("meta")
    if isinstance(meta, Mapping) and OLD_FOLD_KEY in meta:
        raise DataError(path, old_fold_key("checkpoint meta"))
    return dict(state)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's torch checkpoint IO, written atomically: into a temporary file in the same
    folder, then ``os.replace``d, so a crash or a full disk never leaves half a checkpoint (the
    earlier one stays). A failed write is one line (DataError), not a traceback."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None
    ) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        try:
            super().save_checkpoint(checkpoint, tmp, storage_options)
            with open(tmp, "rb") as handle:
                os.fsync(handle.fileno())
            os.replace(tmp, path)
        except OSError as error:
            Path(tmp).unlink(missing_ok=True)
            raise DataError(path, f"could not write the checkpoint ({error})") from None
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def load_module(cls: type, path: str | Path, state: Mapping[str, Any] | None = None) -> Any:
    """A LightningModule of class ``cls`` built from a checkpoint's hyper-parameters and weights
    (``state``, or the file read safely by :func:`read_checkpoint`), in eval mode. Meta is not
    checked here. A checkpoint saved before the network's settings were kept apart
    (``hyper_parameters.net``) is refused with how to get a new one."""
    path = Path(path)
    state = read_checkpoint(path) if state is None else state
    hparams = dict(state["hyper_parameters"])
    if "net" in inspect.signature(cls).parameters and not isinstance(hparams.get("net"), Mapping):
        raise DataError(
            path,
            "saved by an earlier surgact (no network settings under hyper_parameters.net): "
            "train it again, i.e. rerun the command that made it with a new output_dir",
        )
    net = hparams.get("net")
    if isinstance(net, Mapping) and net.get("_target_") not in NETWORKS:
        raise DataError(
            path,
            f"saved by an earlier surgact (hyper_parameters.net._target_={net.get('_target_')!r} "
            f"is no surgact network today: {list(NETWORKS)}): train it again, i.e. rerun the "
            "command that made it with a new output_dir",
        )
    meta = hparams.get("meta")
    if isinstance(meta, Mapping) and meta.get("module") in RENAMED_MODULES:
        hparams["meta"] = {**meta, "module": RENAMED_MODULES[meta["module"]]}
    hparams = {**ADDED_SETTINGS.get(f"{cls.__module__}.{cls.__qualname__}", {}), **hparams}
    net = hparams.get("net")
    if isinstance(net, Mapping) and str(net.get("_target_")) in ADDED_SETTINGS:
        hparams["net"] = {**ADDED_SETTINGS[str(net["_target_"])], **net}
    takes = inspect.signature(cls).parameters
    for key in RETIRED_HPARAMS:
        if key not in takes:
            hparams.pop(key, None)
    bounded = saved_settings_problems(cls, hparams)
    if bounded:  # before anything is allocated: a size out of bounds is refused, not built
        raise DataError(path, f"{bounded[0]} (settings a run cannot make; refusing to build it)")
    try:
        module = cls(**hparams)
    except TypeError as error:
        raise DataError(path, f"hyper_parameters do not fit {cls.__name__}: {error}") from None
    try:
        module.load_state_dict(state["state_dict"])
    except RuntimeError as error:
        detail = " ".join(line.strip() for line in str(error).strip().splitlines()[:2])
        raise DataError(
            path, f"weights do not match the saved hyper-parameters: {detail}"
        ) from None
    return module.eval()


def _norm(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return [_norm(v) for v in value]
    return value


def check_meta(path: Path, hparams: Mapping[str, Any], expect: Mapping[str, Any]) -> None:
    """ConfigError naming the first setting in ``expect`` that the checkpoint does not match."""
    meta = hparams.get("meta")
    if not isinstance(meta, Mapping) or not meta:
        raise ConfigError(f"{path}: checkpoint has no surgact meta (features, classes, fold)")
    unknown = [k for k in expect if k not in (*HPARAM_KEYS, *META_KEYS, *meta)]
    if unknown:
        raise ConfigError(f"load_recognition_checkpoint: unknown expectation(s) {unknown}")
    if meta.get("task", "recognition") != "recognition":
        raise ConfigError(f"{path}: a {meta.get('task')!r} checkpoint, not a recognition one")
    width = len(meta.get("scaler_mean", []))
    if width and width != hparams.get("in_dim"):
        raise DataError(
            path, f"inconsistent: scaler of {width} features, in_dim {hparams['in_dim']}"
        )
    for key, wanted in expect.items():
        have = hparams.get(key) if key in HPARAM_KEYS else meta.get(key)
        if key == "classes" and have is not None:
            have, wanted = [int(c) for c in have], [int(c) for c in wanted]
        if _norm(have) != _norm(wanted):
            what = "feature width (in_dim)" if key == "in_dim" else key
            raise ConfigError(
                f"{path}: checkpoint {what} is {have!r}, this run needs {wanted!r}; "
                "refusing to use it"
            )


def load_recognition_checkpoint(
    path: str | Path, expect: Mapping[str, Any] | None = None
) -> RecognitionModule:
    """The ``RecognitionModule`` of a checkpoint, in eval mode, after validating its meta.

    ``expect`` maps settings to required values: ``in_dim`` (feature width) and ``n_classes``
    are checked against the hyper-parameters; ``features``, ``classes``, ``held_out``,
    ``data_hash``, ``window`` (or any other meta key) against ``hyper_parameters.meta``.
    """
    path = Path(path)
    state = read_checkpoint(path)
    meta = dict(state["hyper_parameters"]).get("meta")
    check_meta(path, dict(state["hyper_parameters"]), dict(expect or {}))
    return load_module(recognition_class(path, meta), path, state)


def recognition_class(path: str | Path, meta: Mapping[str, Any] | None) -> type:
    """The LightningModule class a recognition checkpoint names (meta ``module``: exactly one of
    the registry's recognition modules, :data:`surgact.utils.registry.TASK_MODULES`; checkpoints
    written before it was recorded: ``RecognitionModule``)."""
    from surgact.models.recognition import RecognitionModule

    name = str((meta or {}).get("module") or "")
    if not name:
        return RecognitionModule
    return module_class(name, "recognition", f"checkpoint {path}")


def load_context_checkpoint(path: str | Path) -> RecognitionModule:
    """The context LightningModule of a checkpoint (the registered class its meta ``module``
    names, e.g. ``OfflineContextModule``; none named: the window model, ``RecognitionModule``), in
    eval mode. Its meta is checked by the caller:
    ``surgact.experiment.tasks.inferred_context.check_context_meta``."""
    from surgact.models.recognition import RecognitionModule

    state = read_checkpoint(path)
    name = str((dict(state["hyper_parameters"]).get("meta") or {}).get("module") or "")
    name = RENAMED_MODULES.get(name, name)
    cls = module_class(name, "context", f"checkpoint {path}") if name else RecognitionModule
    return load_module(cls, path, state)
