"""surgact's Hydra launchers: submitit's (``hydra/launcher=submitit_local``,
``hydra/launcher=slurm``; ``pip install -e '.[cluster]'``) with a refused job reported in one
line. (Hydra instantiates launchers from the ``hydra_plugins`` package only.)

A job that surgact refuses (bad data or config) prints its ``error: ...`` line and exits 2
without a result, which submitit's ``results()`` turns into a multi-line
``UncompletedJobError`` (a traceback of Hydra's and submitit's frames, then the job's error
stream). These launchers raise the job's own ``error:`` lines instead, with the job's log
folder, as a :class:`~surgact.train.JobRefused` (Hydra prints it without a traceback, exit 1).
A job that crashed (no ``error:`` line of surgact's) keeps submitit's full report.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any


def refused(message: str) -> str | None:
    """The one-line report of a refused job from submitit's error message (None: a crash)."""
    lines = [line for line in message.splitlines() if line.startswith("error: ")]
    if not lines:
        return None
    log = re.search(r"with path (\S+)/[^/\s]+_result\.pkl", message)
    where = f" (job log: {log.group(1)})" if log else ""
    return "\n".join([*lines[:-1], lines[-1] + where])


try:  # the cluster extra
    from hydra_plugins.hydra_submitit_launcher import submitit_launcher
except ImportError:  # pragma: no cover - without the extra the preflight names it
    submitit_launcher = None

if submitit_launcher is not None:

    class _OneLine:
        def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Any:
            from submitit.core.utils import FailedJobError, UncompletedJobError

            try:
                return super().launch(job_overrides, initial_job_idx)  # type: ignore[misc]
            except (UncompletedJobError, FailedJobError) as error:
                line = refused(str(error))
                if line is None:
                    raise
                from surgact.train import JobRefused

                raise JobRefused(line) from None

    class LocalLauncher(_OneLine, submitit_launcher.LocalLauncher):
        """``hydra/launcher=submitit_local``: local processes through submitit."""

    class SlurmLauncher(_OneLine, submitit_launcher.SlurmLauncher):
        """``hydra/launcher=slurm``: a Slurm array through submitit."""
