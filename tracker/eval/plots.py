"""Success, precision and normalised-precision plots in the style of the paper's figures.

All compared trackers share one figure; each legend entry carries the tracker's score ([AUC] or [value@20px]).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: the toolkit only writes files
import matplotlib.pyplot as plt

from tracker.eval.metrics import (
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS_PX,
    SUCCESS_THRESHOLDS,
    AggregateScores,
)


def _plot(
    curves: dict[str, tuple[float, list[float]]],
    x: list[float],
    xlabel: str,
    ylabel: str,
    title: str,
    path: Path,
    score_fmt: str,
) -> Path:
    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=100)
    # Best first in the legend, as in the paper's figures.
    for label, (score, curve) in sorted(curves.items(), key=lambda kv: -kv[1][0]):
        ax.plot(x, curve, linewidth=2, label=f"{label} [{score:{score_fmt}}]")
    ax.set_xlim(min(x), max(x))
    ax.set_ylim(0, 1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower left" if "Success" in title else "lower right", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_all(
    results: dict[str, AggregateScores], out_dir: Path, dataset: str, suffix: str = ""
) -> list[Path]:
    """Write success, precision and normalised-precision PNGs for the given trackers; return the paths."""
    out_dir = Path(out_dir)
    tag = f" - {suffix}" if suffix else ""
    stem = f"_{suffix}" if suffix else ""
    return [
        _plot(
            {k: (v.success_auc, list(v.success)) for k, v in results.items()},
            list(SUCCESS_THRESHOLDS),
            "Overlap threshold",
            "Success rate",
            f"Success plots of OPE on {dataset}{tag}",
            out_dir / f"success_plot{stem}.png",
            ".3f",
        ),
        _plot(
            {k: (v.precision_20px, list(v.precision)) for k, v in results.items()},
            list(PRECISION_THRESHOLDS_PX),
            "Location error threshold (px)",
            "Precision",
            f"Precision plots of OPE on {dataset}{tag}",
            out_dir / f"precision_plot{stem}.png",
            ".3f",
        ),
        _plot(
            {k: (v.norm_precision_020, list(v.norm_precision)) for k, v in results.items()},
            list(NORM_PRECISION_THRESHOLDS),
            "Normalized location error threshold",
            "Normalized precision",
            f"Normalized precision plots of OPE on {dataset}{tag}",
            out_dir / f"norm_precision_plot{stem}.png",
            ".3f",
        ),
    ]
