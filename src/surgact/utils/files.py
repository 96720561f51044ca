"""File modes: what surgact writes through a temporary file gets the mode a plain ``open`` would
give it (0644 under the usual umask 022), not ``mkstemp``'s private 0600."""

from __future__ import annotations

import os
from pathlib import Path


def umask_mode() -> int:
    """``0o666`` less the process umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def normal_mode(target: int | str | Path) -> None:
    """Give an open file descriptor or a path the umask's default mode."""
    if isinstance(target, int):
        os.fchmod(target, umask_mode())
    else:
        os.chmod(target, umask_mode())
