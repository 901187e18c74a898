"""Recording of a run: the JSONL flight log (one record per frame and per state change), the annotated video,
the resolved config, and PNG plots drawn from the log at the end (also by `followme report LOG`).
"""
from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

log = logging.getLogger(__name__)

STATE_COLORS_BGR = {
    "DISCONNECTED": (128, 128, 128),
    "CONNECTED": (200, 200, 200),
    "AWAITING_TARGET": (0, 200, 255),
    "TRACKING": (255, 200, 0),
    "FOLLOWING": (0, 220, 0),
    "LOST": (0, 0, 255),
    "HOLDING": (0, 140, 255),
    "DISENGAGED": (255, 0, 255),
}
STATE_ORDER = list(STATE_COLORS_BGR)


def _clean(value: Any) -> Any:
    """JSON-safe: NaN/inf become None, tuples lists, numpy scalars floats."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


class FlightLog:
    """Append-only JSONL writer, thread-safe, flushed per record so a crash keeps everything before it."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", encoding="utf-8")
        self._lock = threading.Lock()
        self.records = 0

    def write(self, record: dict) -> None:
        line = json.dumps(_clean(record), allow_nan=False)
        with self._lock:
            if self._file.closed:
                return
            self._file.write(line + "\n")
            self._file.flush()
            self.records += 1

    def close(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.close()


def read_log(path: str | Path) -> list[dict]:
    """All records of a JSONL flight log (a truncated last line is ignored)."""
    records = []
    with Path(path).open(encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                log.warning("skipping a broken log line in %s", path)
    return records


def annotate(image_bgr: np.ndarray, *, box: Iterable[float] | None, score: float | None, state: str,
             command: dict | None, fps: float | None, latency_ms: float | None,
             truth_box: Iterable[float] | None = None, extra: str = "") -> np.ndarray:
    """Draw box, score, state, command arrows, fps and latency on a copy of the frame."""
    img = image_bgr.copy()
    h, w = img.shape[:2]
    color = STATE_COLORS_BGR.get(state, (255, 255, 255))
    if truth_box is not None:
        x, y, bw, bh = (round(v) for v in truth_box)
        cv2.rectangle(img, (x, y), (x + bw, y + bh), (255, 255, 255), 1, cv2.LINE_AA)
    if box is not None:
        x, y, bw, bh = (round(v) for v in box)
        cv2.rectangle(img, (x, y), (x + bw, y + bh), color, 2, cv2.LINE_AA)
        if score is not None:
            cv2.putText(img, f"{score:.2f}", (x, max(12, y - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1,
                        cv2.LINE_AA)
    cx, cy = w // 2, h // 2
    cv2.drawMarker(img, (cx, cy), (255, 255, 255), cv2.MARKER_CROSS, 16, 1)
    # command arrows: forward/right as a vector from the centre, yaw rate as an arc arrow at the top
    if command:
        fwd = float(command.get("forward_m_s") or 0.0)
        right = float(command.get("right_m_s") or 0.0)
        yaw = float(command.get("yawspeed_deg_s") or 0.0)
        scale = min(w, h) * 0.06
        tip = (int(cx + right * scale), int(cy - fwd * scale))
        if abs(fwd) + abs(right) > 1e-3:
            cv2.arrowedLine(img, (cx, cy), tip, (0, 255, 255), 2, cv2.LINE_AA, tipLength=0.25)
        if abs(yaw) > 1e-3:
            y0 = 28
            end = int(cx + max(-1.0, min(1.0, yaw / 60.0)) * w * 0.25)
            cv2.arrowedLine(img, (cx, y0), (end, y0), (255, 255, 0), 2, cv2.LINE_AA, tipLength=0.2)
    cv2.rectangle(img, (0, h - 22), (w, h), (0, 0, 0), -1)
    parts = [state]
    if fps is not None:
        parts.append(f"{fps:4.1f} fps")
    if latency_ms is not None:
        parts.append(f"lat {latency_ms:5.1f} ms")
    if command:
        parts.append(
            f"fwd {float(command.get('forward_m_s') or 0):+.1f} right {float(command.get('right_m_s') or 0):+.1f} "
            f"down {float(command.get('down_m_s') or 0):+.1f} yaw {float(command.get('yawspeed_deg_s') or 0):+.0f}"
        )
    if extra:
        parts.append(extra)
    cv2.putText(img, " | ".join(parts), (6, h - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.42, color, 1, cv2.LINE_AA)
    return img


class VideoRecorder:
    """Annotated-video writer (mp4v in .mp4; falls back to MJPG .avi when the codec is not available)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = fps
        self._writer: cv2.VideoWriter | None = None
        self.frames = 0
        self._size: tuple[int, int] | None = None

    def write(self, image_bgr: np.ndarray) -> None:
        h, w = image_bgr.shape[:2]
        if self._writer is None:
            self._size = (w, h)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not writer.isOpened():
                self.path = self.path.with_suffix(".avi")
                writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"MJPG"), self.fps, (w, h))
            if not writer.isOpened():
                raise OSError(f"cannot open a video writer at {self.path}")
            self._writer = writer
        if (w, h) != self._size:
            image_bgr = cv2.resize(image_bgr, self._size)
        self._writer.write(image_bgr)
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None


# --- plots --------------------------------------------------------------------------------------------------
def plot_log(records: list[dict], out_dir: str | Path) -> list[Path]:
    """Draw target offset, range, commands and the state timeline from log records; returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frames = sorted((r for r in records if r.get("type") == "frame"), key=lambda r: r.get("t_s") or 0.0)
    states = sorted((r for r in records if r.get("type") == "state"), key=lambda r: r.get("t_s") or 0.0)
    paths: list[Path] = []
    t = np.array([r.get("t_s") if r.get("t_s") is not None else np.nan for r in frames], float)

    def col(key: str, sub: str | None = None) -> np.ndarray:
        vals = []
        for r in frames:
            v = r.get(key)
            if sub is not None:
                v = v.get(sub) if isinstance(v, dict) else None
            vals.append(np.nan if v is None else float(v))
        return np.array(vals, float)

    # 1. target offset from the image centre (normalized)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(t, col("offset_x_norm"), label="horizontal offset (box centre - 0.5)")
    ax.plot(t, col("offset_y_norm"), label="vertical offset")
    truth_x = col("truth_offset_x_norm")
    if np.isfinite(truth_x).any():
        ax.plot(t, truth_x, "--", lw=0.8, label="ground-truth horizontal offset")
    ax.axhspan(-0.15, 0.15, color="g", alpha=0.08, label="within 15 %")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("offset (fraction of image)")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title("target offset from image centre")
    fig.tight_layout()
    paths.append(out / "offset.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    # 2. range (truth when the world knows it) and box height
    fig, ax = plt.subplots(figsize=(9, 3.5))
    rng = col("truth_range_m")
    if np.isfinite(rng).any():
        ax.plot(t, rng, label="range to target (truth, m)")
        ax.set_ylabel("range (m)")
    ax2 = ax.twinx()
    ax2.plot(t, col("box_h_norm"), color="tab:orange", lw=0.8, label="box height (fraction)")
    ax2.set_ylabel("box height")
    ax.set_xlabel("time (s)")
    ax.set_title("range and box size")
    fig.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    paths.append(out / "range.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    # 3. commands
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for key in ("forward_m_s", "right_m_s", "down_m_s"):
        axes[0].plot(t, col("command", key), label=key)
    axes[0].set_ylabel("m/s")
    axes[0].legend(loc="upper right", fontsize=7)
    axes[1].plot(t, col("command", "yawspeed_deg_s"), color="tab:purple", label="yawspeed_deg_s")
    axes[1].set_ylabel("deg/s")
    axes[1].set_xlabel("time (s)")
    axes[1].legend(loc="upper right", fontsize=7)
    axes[0].set_title("velocity setpoints")
    fig.tight_layout()
    paths.append(out / "commands.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    # 4. state timeline
    fig, ax = plt.subplots(figsize=(9, 2.8))
    if states:
        times = [s.get("t_s") or 0.0 for s in states]
        end = max([times[-1]] + [x for x in t.tolist() if np.isfinite(x)]) + 0.5
        for i, s in enumerate(states):
            name = s.get("to", "DISCONNECTED")
            t0 = times[i]
            t1 = times[i + 1] if i + 1 < len(states) else end
            y = STATE_ORDER.index(name) if name in STATE_ORDER else 0
            b, g, r = STATE_COLORS_BGR.get(name, (128, 128, 128))
            ax.barh(y, max(t1 - t0, 0.01), left=t0, color=(r / 255, g / 255, b / 255), height=0.7)
    ax.set_yticks(range(len(STATE_ORDER)))
    ax.set_yticklabels(STATE_ORDER, fontsize=7)
    ax.set_xlabel("time (s)")
    ax.set_title("state timeline")
    fig.tight_layout()
    paths.append(out / "states.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)
    return paths


__all__ = ["FlightLog", "VideoRecorder", "annotate", "plot_log", "read_log"]
