"""The console of a training run: every line once, no advertisements, no library-internal
deprecations (what is left is worth reading)."""

from __future__ import annotations

import logging
import warnings

# Lightning's advertisement, printed by every Trainer that has no LitLogger.
_TIP = "💡 Tip:"


class _DropLightningTip(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(_TIP)


def quiet_console() -> None:
    """Route Lightning's log lines through the root logger's handlers only, without its tip;
    silence a torch deprecation raised inside Lightning; log warnings as one line each through
    the root logger (so they also reach the run's log file). Call after logging is set up.

    Why lines printed twice: importing ``lightning`` gives the ``lightning`` logger a console
    handler of its own while it still propagates to the root logger, where Hydra's job logging
    (or a fold worker's queue) prints the same record again. Idempotent.
    """
    import lightning  # noqa: F401  (its import attaches that handler; it must exist to go)

    if logging.getLogger().handlers:  # someone prints the root logger: Lightning need not
        own = logging.getLogger("lightning")
        for handler in list(own.handlers):
            if type(handler) is logging.StreamHandler:
                own.removeHandler(handler)
    rank_zero = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _DropLightningTip) for f in rank_zero.filters):
        rank_zero.addFilter(_DropLightningTip())
    # Lightning's own pytree code uses torch's deprecated LeafSpec (nothing to act on here).
    warnings.filterwarnings(
        "ignore",
        message=r"`isinstance\(treespec, LeafSpec\)` is deprecated",
        category=FutureWarning,
        module=r"lightning\.",
    )
    warnings.formatwarning = _one_line
    logging.captureWarnings(True)


def _one_line(
    message: Warning | str, category: type[Warning], filename: str, lineno: int, line=None
) -> str:
    """A warning without the echoed source line."""
    return f"{category.__name__}: {message} ({filename}:{lineno})"
