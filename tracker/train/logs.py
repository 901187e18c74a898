"""Training run logs: per-step and per-epoch CSV files (widened when a resume adds columns) and the loss-curve
plot drawn from them; docs/training.md lists what a run writes."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


class CsvLog:
    """Append rows to a CSV, writing the header once; a row with new columns (a resume that adds loss terms)
    rewrites the file once with the wider header, earlier rows left blank there."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fields: list[str] | None = None

    def _read_fields(self) -> list[str]:
        if not self.path.exists():
            return []
        with self.path.open(newline="") as fh:
            return next(csv.reader(fh), [])

    def write(self, row: dict) -> None:
        if self._fields is None:
            self._fields = self._read_fields()
        added = [k for k in row if k not in self._fields]
        if added and self._fields:
            with self.path.open(newline="") as fh:
                old_rows = list(csv.DictReader(fh))
            self._fields = self._fields + added
            with self.path.open("w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=self._fields, restval="")
                writer.writeheader()
                writer.writerows(old_rows)
        elif added:
            self._fields = list(row)
        new = not self.path.exists()
        with self.path.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=self._fields, extrasaction="ignore", restval="")
            if new:
                writer.writeheader()
            writer.writerow(row)


def plot_loss_curve(metrics_csv: Path, out_png: Path) -> None:
    """Loss terms and learning rate against step, smoothed, from metrics.csv."""
    if not metrics_csv.is_file():
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with metrics_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    steps = np.array([float(r["step"]) for r in rows])
    fig, (ax, ax_lr) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    k = max(1, len(rows) // 50)
    for key in ("total", "cls1", "cls2", "iou", "log_size", "distill_map", "distill_box"):
        if key not in rows[-1] or rows[-1][key] in ("", None):
            continue
        kept = [(float(r["step"]), float(r[key])) for r in rows if r.get(key) not in ("", None)]
        if len(kept) < k:
            continue
        steps_k = np.array([p[0] for p in kept])
        vals = np.array([p[1] for p in kept])
        smooth = np.convolve(vals, np.ones(k) / k, mode="valid")
        ax.plot(steps_k[k - 1:], smooth, label=key)
    ax.set_ylabel("loss")
    ax.legend()
    ax.grid(alpha=0.3)
    ax_lr.plot(steps, [float(r["lr"]) for r in rows])
    ax_lr.set_ylabel("lr")
    ax_lr.set_xlabel("optimizer step")
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
