"""Figures for TensorBoard: gesture timelines (paper Fig. 3) and trajectories (paper Fig. 2)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


def timeline_figure(
    target: np.ndarray, pred: np.ndarray, class_names: Sequence[str], title: str, fps: float = 30
) -> Figure:
    """Three bars over time: ground truth, prediction, and the frames where they differ."""
    n_classes = len(class_names)
    cmap = ListedColormap(plt.get_cmap("tab20")(np.linspace(0, 1, 20))[:n_classes])
    fig, axes = plt.subplots(3, 1, figsize=(12, 3.0), sharex=True)
    extent = (0, len(target) / fps, 0, 1)
    for ax, row, label in ((axes[0], target, "truth"), (axes[1], pred, "predicted")):
        ax.imshow(
            row[None, :],
            aspect="auto",
            cmap=cmap,
            vmin=-0.5,
            vmax=n_classes - 0.5,
            interpolation="nearest",
            extent=extent,
        )
        ax.set_yticks([])
        ax.set_ylabel(label, rotation=0, ha="right", va="center")
    errors = (target != pred).astype(float)
    axes[2].imshow(
        errors[None, :],
        aspect="auto",
        cmap="Reds",
        vmin=0,
        vmax=1,
        interpolation="nearest",
        extent=extent,
    )
    axes[2].set_yticks([])
    axes[2].set_ylabel("errors", rotation=0, ha="right", va="center")
    axes[2].set_xlabel("time (s)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(n_classes)]
    fig.suptitle(title, fontsize=9)
    fig.legend(handles, class_names, ncol=n_classes, loc="lower center", fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    return fig


def trajectory_figure(
    true: np.ndarray, pred: np.ndarray, names: Sequence[str], title: str, fps: float = 10
) -> Figure:
    """Predicted vs true coordinates over time, one panel per coordinate (values in mm)."""
    fig, axes = plt.subplots(len(names), 1, figsize=(10, 2.0 * len(names)), sharex=True)
    axes = np.atleast_1d(axes)
    time = np.arange(len(true)) / fps
    for i, (ax, name) in enumerate(zip(axes, names, strict=True)):
        ax.plot(time, true[:, i], label="true", lw=1.2)
        ax.plot(time, pred[:, i], label="predicted", lw=1.0, alpha=0.8)
        ax.set_ylabel(f"{name} (mm)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def prediction_timeline_figure(
    probs: np.ndarray,
    class_names: Sequence[str],
    title: str,
    fps: float = 30,
    labels: np.ndarray | None = None,
    truth: np.ndarray | None = None,
    error: np.ndarray | None = None,
) -> Figure:
    """The recognized gestures of a recording (``labels``, class indices; default: the argmax of
    ``probs``, ``[T, C]``), above them the ground truth when a transcript gives it (``truth``,
    class indices, -1 where no segment covers the frame, shown blank), below them a band of
    P(current gesture erroneous) when ``error`` (``[T]``) is given (white 0, red 1) and, last,
    the probability of the chosen gesture over time."""
    n_classes = len(class_names)
    cmap = ListedColormap(plt.get_cmap("tab20")(np.linspace(0, 1, 20))[:n_classes])
    cmap.set_bad("white")
    pred = probs.argmax(1) if labels is None else np.asarray(labels)
    rows = ([("truth", truth)] if truth is not None else []) + [("predicted", pred)]
    if error is not None:
        rows.append(("error", np.asarray(error, dtype=float)))
    fig, axes = plt.subplots(
        len(rows) + 1,
        1,
        figsize=(12, 2.6 + 0.6 * (len(rows) - 1)),
        sharex=True,
        gridspec_kw={"height_ratios": [1] * len(rows) + [1.4]},
    )
    seconds = len(pred) / fps
    for ax, (name, row) in zip(axes, rows, strict=False):
        if name == "error":
            ax.imshow(
                row[None, :],
                aspect="auto",
                cmap="Reds",
                vmin=0.0,
                vmax=1.0,
                interpolation="nearest",
                extent=(0, seconds, 0, 1),
            )
            ax.set_yticks([])
            ax.set_ylabel("P(error)", rotation=0, ha="right", va="center")
            continue
        shown = np.ma.masked_less(np.asarray(row, dtype=float), 0)
        ax.imshow(
            shown[None, :],
            aspect="auto",
            cmap=cmap,
            vmin=-0.5,
            vmax=n_classes - 0.5,
            interpolation="nearest",
            extent=(0, seconds, 0, 1),
        )
        ax.set_yticks([])
        ax.set_ylabel(name, rotation=0, ha="right", va="center")
    axes[-1].plot(np.arange(len(pred)) / fps, probs.max(1), linewidth=0.8, color="black")
    axes[-1].set_ylim(0, 1.02)
    axes[-1].set_ylabel("probability", rotation=0, ha="right", va="center")
    axes[-1].set_xlabel("time (s)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(n_classes)]
    fig.suptitle(title, fontsize=9)
    fig.legend(handles, class_names, ncol=n_classes, loc="lower center", fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.1, 1, 0.95))
    return fig


def save_figure(fig: Figure, path: str | Path) -> None:
    """Write ``fig`` as a PNG (atomically: :func:`surgact.utils.files.write_atomic`) and close
    it."""
    import io

    from surgact.utils.files import write_atomic

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    write_atomic(path, buffer.getvalue())
