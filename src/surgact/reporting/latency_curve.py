"""The latency-accuracy curve of the bounded-future recognizer: runs of
``model=recognition_offline`` that differ in ``model.net.future``, as a table (markdown) and a
plot (PNG) of accuracy, edit and F1@10 (decoded where the runs have a decoder, raw beside)
against a label's latest input: its frame block plus ``future // frame_step`` blocks, in
seconds (``null``, the whole trial, drawn at the right end).

``surgact report --curve RUN [RUN ...] --out DIR`` writes ``latency_curve.md`` and
``latency_curve.png``; one line per feature group.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from surgact.experiment.run_folder import RunFolder
from surgact.reporting.cells import ReportError

OFFLINE = "surgact.models.recognition_offline.OfflineRecognitionModule"
FPS = 30
METRICS = ("acc", "edit", "f1@10")


def curve_points(runs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """One point per run: features, future (None: the whole trial), latest input (s), folds and
    the mean of each metric (raw, and ``decoded_*`` when recorded)."""
    points = []
    for run in runs:
        folder = RunFolder(run)
        if not folder.results.is_file():
            raise ReportError(f"--curve {run}: no results.json (an unfinished run?)")
        results = folder.read_results()
        model = results["config"].get("model") or {}
        if model.get("_target_") != OFFLINE:
            raise ReportError(f"--curve {run}: not a model=recognition_offline run")
        net = model["net"]
        future, step = net.get("future"), int(net["frame_step"])
        summary = results["summary"]
        point: dict[str, Any] = {
            "run": str(run),
            "features": str(results["config"]["features"]["name"]),
            "future": None if future is None else int(future),
            "latest_s": None if future is None else (step + int(future) // step * step) / FPS,
            "folds": int(summary["acc"]["n"]),
        }
        for metric in METRICS:
            point[metric] = float(summary[metric]["mean"])
            decoded = summary.get(f"decoded_{metric}")
            point[f"decoded_{metric}"] = None if decoded is None else float(decoded["mean"])
        points.append(point)
    keys = [(p["features"], p["future"]) for p in points]
    doubles = sorted({str(k) for k in keys if keys.count(k) > 1})
    if doubles:
        raise ReportError(f"--curve: several runs of the same features and future: {doubles}")
    return sorted(points, key=lambda p: (p["features"], p["future"] is None, p["future"] or 0))


def _cell(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}"


def curve_markdown(points: list[dict[str, Any]]) -> str:
    head = (
        "| features | future (frames) | latest input | folds | acc | edit | F1@10 "
        "| dec. acc / edit / F1@10 |"
    )
    lines = [head, "|" + "---|" * 8]
    for p in points:
        latest = "whole trial" if p["latest_s"] is None else f"{p['latest_s']:.1f} s"
        future = "null" if p["future"] is None else str(p["future"])
        decoded = " / ".join(_cell(p[f"decoded_{m}"]) for m in METRICS)
        raw = " | ".join(_cell(p[m]) for m in METRICS)
        row = f"| {p['features']} | {future} | {latest} | {p['folds']} | {raw} | {decoded} |"
        lines.append(row)
    return "\n".join(lines) + "\n"


def curve_png(points: list[dict[str, Any]], path: str | Path) -> None:
    """Each metric against the latest input, one line per feature group (decoded solid where
    recorded, raw dashed); the whole trial at the right end. The axis is logarithmic: the
    points crowd below 1 s (0.2, 0.4, 0.7 s) and spread to several seconds."""
    from surgact.utils.figures import plt, save_figure  # the Agg backend, set there

    finite = [p["latest_s"] for p in points if p["latest_s"] is not None]
    whole_x = (max(finite) if finite else 1.0) * 2.5  # every latest input is >= one block
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4 * len(METRICS), 3.6), sharex=True)
    for ax, metric in zip(axes, METRICS, strict=True):
        for features in sorted({p["features"] for p in points}):
            mine = [p for p in points if p["features"] == features]
            xs = [whole_x if p["latest_s"] is None else p["latest_s"] for p in mine]
            ax.plot(xs, [p[metric] for p in mine], "o--", label=f"{features} raw")
            if any(p[f"decoded_{metric}"] is not None for p in mine):
                have = [(x, p) for x, p in zip(xs, mine, strict=True) if p[f"decoded_{metric}"]]
                ax.plot(
                    [x for x, _ in have],
                    [p[f"decoded_{metric}"] for _, p in have],
                    "s-",
                    label=f"{features} decoded",
                )
        ax.set_title(metric)
        ax.set_xlabel("a label's latest input (s)")
        ax.grid(alpha=0.3)
    ticks = sorted(set(finite)) + [whole_x]
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xticks(ticks, [f"{t:.1f}" for t in ticks[:-1]] + ["whole"])
        ax.minorticks_off()
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
