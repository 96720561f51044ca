"""``surgact <command> ...``: one console script for every tool of the framework.

Each command lives in its own module and exposes ``main(argv)``; this file only dispatches, so
importing it stays cheap and a command's heavy imports load only when it runs.
"""

from __future__ import annotations

import importlib
import sys

from surgact.errors import SurgactError, report

COMMANDS: dict[str, tuple[str, str]] = {
    "train": ("surgact.train", "run an experiment (Hydra overrides follow, as for train.py)"),
    "extract": ("surgact.extract", "extract video features: resnet | seg-pca"),
    "report": (
        "surgact.reporting.report",
        "Tables I-III, ours beside the paper, from a results folder",
    ),
    "check-data": (
        "surgact.commands.check_data",
        "validate a JIGSAWS/COMPASS data root, per-trial summary",
    ),
    "stream": ("surgact.commands.stream", "replay a recorded trial through the streaming API"),
    "export": ("surgact.commands.export", "export a run's models (torch.export and ONNX)"),
    "bench": ("surgact.commands.bench", "benchmarks: latency | train | data"),
    "predict": (
        "surgact.commands.predict",
        "label kinematics files without transcripts with a finished run",
    ),
    "evaluate": (
        "surgact.commands.evaluate",
        "score a finished run's checkpoints on another data root",
    ),
}


def version() -> str:
    """The installed distribution's version (the package's own when run from a source tree)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    import surgact

    try:
        return installed("surgact")
    except PackageNotFoundError:
        return surgact.__version__


def usage() -> str:
    lines = ["usage: surgact [--version] <command> [args...]", "", "commands:"]
    lines += [f"  {name:<12} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"surgact {version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"surgact: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    if name == "train":  # Hydra reads sys.argv itself
        sys.argv = [f"surgact {name}", *rest]
        module.main()
        return 0
    try:
        return int(module.main(rest) or 0)
    except SurgactError as error:
        report(error)
        return 2


if __name__ == "__main__":
    sys.exit(main())
