"""``python -m surgact.commands.bench latency|train|data ...`` (as ``surgact bench``)."""

from surgact.commands.bench.cli import main

raise SystemExit(main())
