"""The command line of ``surgact bench``: its arguments, the table it prints and where its JSON
goes. Imports nothing heavy: a benchmark's module (latency, train, data) loads when it runs, so
``surgact bench ... --help`` is instant."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from surgact.config import MAX_COUNT, MAX_THREADS, MAX_TIMED_WINDOWS, count_arg, require_extra
from surgact.errors import ConfigError
from surgact.runtime.backend_names import BACKENDS
from surgact.utils.provenance import refuse_existing, write_json_atomic

DESCRIPTION = "Benchmarks (scripts, not tests): latency | train | data"
GROUPS = ("k14", "k14_c", "k14_vspatial", "k76", "k14_vres")
# What `bench latency` times without --backends: every backend but AOTInductor (minutes to compile).
QUICK_BACKENDS = tuple(b for b in BACKENDS if b != "aoti")


def table(report: dict[str, Any]) -> str:
    m = report["machine"]
    head = f"{m['cpu']} | {m['cores']} cores | load {m['load_average'][0]:.2f}"
    if report["kind"] != "latency":
        keys = [k for k, v in report.items() if isinstance(v, (int, float)) and k != "machine"]
        return head + "\n" + "\n".join(f"{k:<24} {report[k]:.4g}" for k in keys)
    m = max([13, *(len(r["model"]) + 1 for r in report["rows"])])  # model column width
    lines = [
        head,
        f"threads {report['threads']}; ms per 1 s window at batch 1",
        f"{'group':<14}{'model':<{m}}{'backend':<37}{'p50':>8}{'p90':>8}{'p99':>8}{'cpu p50':>9}",
    ]
    for r in report["rows"]:
        lines.append(
            f"{r['group']:<14}{r['model']:<{m}}{r['backend']:<37}"
            f"{r['p50_ms']:8.3f}{r['p90_ms']:8.3f}{r['p99_ms']:8.3f}"
            f"{r.get('cpu_p50_ms', float('nan')):9.3f}"
        )
    return "\n".join(lines)


def default_out(kind: str, run: str | None) -> Path:
    """Where a benchmark's JSON goes without ``--out``: into the run folder it timed, else under
    ``outputs/bench/`` (ignored by git, as training runs' ``outputs/``), never the working
    folder itself."""
    if run:
        return Path(run) / f"bench_{kind}.json"
    return Path("outputs") / "bench" / f"bench_{kind}_{time.strftime('%Y-%m-%d_%H-%M-%S')}.json"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="surgact bench", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="kind", required=True)
    shows = argparse.ArgumentDefaultsHelpFormatter
    lat = sub.add_parser(
        "latency",
        formatter_class=shows,
        help="ms per 1 s window at batch 1, per group, model and backend",
    )
    lat.add_argument("--groups", default=",".join(GROUPS), help="feature groups (comma list)")
    lat.add_argument(
        "--backends",
        default=",".join(QUICK_BACKENDS),
        help=f"comma list of {', '.join(BACKENDS)}; aoti (AOTInductor) compiles each "
        "graph first, about a minute each, so it runs only when named",
    )
    windows, threads = count_arg(1, MAX_TIMED_WINDOWS), count_arg(1, MAX_THREADS)
    lat.add_argument("--n", type=windows, default=300, help="timed windows per row")
    lat.add_argument("--threads", type=threads, default=1, help="torch intra-op threads")
    lat.add_argument("--run", default=None, help="time a trained run's models instead")
    lat.add_argument("--fold", default=None, help="the fold of --run, e.g. B")
    lat.add_argument("--ladder", action="store_true", help="also time each ONNX export step")
    tr = sub.add_parser("train", formatter_class=shows, help="seconds per epoch of one fold")
    tr.add_argument("--row", action="store_true", help="time every fold of the row")
    tr.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. fold=B features=k14")
    da = sub.add_parser(
        "data", formatter_class=shows, help="load time: text parse vs kinematics cache"
    )
    da.add_argument("--root", required=True, help="folder holding <Task>/ (JIGSAWS)")
    da.add_argument("--compass-root", default=None, help="COMPASS root (for context parts)")
    da.add_argument("--parts", default="k14", help="feature parts, e.g. k14_c")
    da.add_argument(
        "--repeats", type=count_arg(1, MAX_COUNT), default=3, help="timed loads of each kind"
    )
    da.add_argument("--cache-dir", default=None, help="parse cache (default: a temporary one)")
    for p in (lat, tr, da):
        p.add_argument(
            "--out",
            default=None,
            help="JSON file (default: <run>/bench_<kind>.json with --run, else "
            "outputs/bench/bench_<kind>_<time>.json)",
        )
        p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = parser.parse_args(argv)
    out = args.out or default_out(args.kind, getattr(args, "run", None))
    if not args.overwrite:
        refuse_existing([out])  # before anything is timed
    unknown = sorted(set(getattr(args, "backends", "eager").split(",")) - set(BACKENDS))
    if unknown:
        raise ConfigError(f"--backends: unknown {unknown}; choose from {list(BACKENDS)}")
    if args.kind == "latency" and "onnx" in args.backends.split(","):
        require_extra("export", "--backends onnx")  # before anything is built or timed
    if args.kind == "latency":
        from surgact.commands.bench.latency import bench_latency

        report = bench_latency(
            args.groups.split(","),
            args.backends.split(","),
            args.n,
            args.threads,
            args.run,
            args.fold,
            args.ladder,
        )
    elif args.kind == "train":
        from surgact.commands.bench.train import bench_train

        report = bench_train(args.overrides, args.row)
    else:
        from surgact.commands.bench.data import bench_data

        report = bench_data(
            args.root, args.compass_root, args.parts.split("_"), args.repeats, args.cache_dir
        )
    print(table(report))
    write_json_atomic(out, report)
    print(f"wrote {out}")
    return 0
