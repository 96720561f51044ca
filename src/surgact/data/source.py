"""What every dataset source offers the rest of surgact."""

from __future__ import annotations

from collections.abc import Collection
from typing import Protocol

from surgact.data.trial import Trial

# Modalities a source may be asked for. Kinematics are always loaded. ``errors``: the
# executional-error labels of the gesture segments (task=errors).
MODALITIES = ("kinematics", "context", "vres", "vspatial", "vseg", "errors")
VIDEO_MODALITIES = ("vres", "vspatial", "vseg")


class TrialSource(Protocol):
    """A dataset: loads Trials with the requested modalities, or fails before training.

    ``load`` must raise ``surgact.errors.DataError`` / ``ConfigError`` naming what is missing and
    where it was looked for, before any training starts. ``fingerprint`` returns a sha256 hex
    digest of every input the loaded trials depend on (file bytes, or generator settings).
    """

    def load(self, modalities: Collection[str]) -> list[Trial]: ...

    def fingerprint(self, modalities: Collection[str]) -> str: ...
