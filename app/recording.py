"""Recording of a run: the JSONL flight log (one record per frame and per state change), the annotated video,
the resolved config, and PNG plots drawn from the log at the end (also by `followme report LOG`).

Both survive a killed process: the log is flushed per record and the video is a fragmented MP4 written to
the OS frame by frame, so either plays / reads up to its last written frame even after SIGKILL.
"""
from __future__ import annotations

import json
import logging
import math
import sys
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.priority import RECORDER_NICE, VIDEO_ENCODER_THREADS, lower_thread_priority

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
    """All records of a JSONL flight log (a truncated last line, or any line that is no JSON record, is
    skipped with one warning; a file that is no log at all therefore gives no records)."""
    records = []
    broken = 0
    with Path(path).open(encoding="utf-8", errors="replace") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                broken += 1
                continue
            if isinstance(record, dict):
                records.append(record)
            else:
                broken += 1
    if broken:
        log.warning("skipped %d line(s) of %s that are no JSON log record", broken, path)
    return records


def unused_out_dir(command: str, wanted: Path) -> Path:
    """The run folder to write: `wanted` when it is new or empty, else the first free `wanted-2`, `wanted-3`, ...
    (said on stderr): a run never overwrites another's log, video or summary."""
    def taken(path: Path) -> bool:
        return path.exists() and (not path.is_dir() or any(path.iterdir()))

    if not taken(wanted):
        return wanted
    n = 2
    while taken(wanted.with_name(f"{wanted.name}-{n}")):
        n += 1
    chosen = wanted.with_name(f"{wanted.name}-{n}")
    print(f"followme {command}: {wanted} already holds a run (kept as it is); this run writes to {chosen}",
          file=sys.stderr, flush=True)
    return chosen


TRACKER_LABEL = "tracker"
TRUTH_LABEL = "ground truth"
TRUTH_COLOR_BGR = (255, 255, 255)


def annotate(image_bgr: np.ndarray, *, box: Iterable[float] | None, score: float | None, state: str,
             command: dict | None, fps: float | None, latency_ms: float | None,
             truth_box: Iterable[float] | None = None, extra: str = "",
             mission_time_s: float | None = None) -> np.ndarray:
    """Draw box, score, state, command arrows, fps, latency and the mission time (the plots' time axis) on a copy
    of the frame. Text scales with the frame (sized for 640 px wide); the status line is white on black with the
    state in its colour."""
    img = image_bgr.copy()
    h, w = img.shape[:2]
    color = STATE_COLORS_BGR.get(state, (255, 255, 255))
    font = cv2.FONT_HERSHEY_SIMPLEX
    k = max(1.0, w / 640.0)  # 1280x720 gets text twice the size of 640x360
    if truth_box is not None:
        x, y, bw, bh = (round(v) for v in truth_box)
        cv2.rectangle(img, (x, y), (x + bw, y + bh), TRUTH_COLOR_BGR, 1, cv2.LINE_AA)
        cv2.putText(img, TRUTH_LABEL, (x, min(h - 26, y + bh + 12)), font, 0.4, TRUTH_COLOR_BGR, 1, cv2.LINE_AA)
    if box is not None:
        x, y, bw, bh = (round(v) for v in box)
        cv2.rectangle(img, (x, y), (x + bw, y + bh), color, 2, cv2.LINE_AA)
        label = TRACKER_LABEL if score is None else f"{TRACKER_LABEL} {score:.2f}"
        cv2.putText(img, label, (x, max(12, y - 4)), font, 0.45, color, 1, cv2.LINE_AA)
    # legend: which box is which, so the video reads without the code
    legend = [(TRACKER_LABEL + " box (thick, state colour)", color)]
    if truth_box is not None:
        legend.append((TRUTH_LABEL + " (thin white)", TRUTH_COLOR_BGR))
    cv2.rectangle(img, (0, 0), (230, 6 + 14 * len(legend)), (0, 0, 0), -1)  # readable on any background
    for i, (text, c) in enumerate(legend):
        cv2.putText(img, text, (6, 14 + 14 * i), font, 0.4, c, 1, cv2.LINE_AA)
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
            y0 = 44
            end = int(cx + max(-1.0, min(1.0, yaw / 60.0)) * w * 0.25)
            cv2.arrowedLine(img, (cx, y0), (end, y0), (255, 255, 0), 2, cv2.LINE_AA, tipLength=0.2)
    bar_h = round(22 * k)
    cv2.rectangle(img, (0, h - bar_h), (w, h), (0, 0, 0), -1)
    thick = max(1, round(k))
    scale = 0.42 * k
    prefix = f"T+{mission_time_s:6.1f} s  " if mission_time_s is not None else ""
    (pw, _), _ = cv2.getTextSize(prefix, font, scale, thick)
    cv2.putText(img, prefix, (round(6 * k), h - round(7 * k)), font, scale, (255, 255, 255), thick, cv2.LINE_AA)
    (sw, _), _ = cv2.getTextSize(state, font, scale, thick)
    x0 = round(6 * k) + pw
    cv2.putText(img, state, (x0, h - round(7 * k)), font, scale, color, thick, cv2.LINE_AA)
    parts = [""]
    if fps is not None:
        parts.append(f"{fps:4.1f} fps")
    parts.append("lat  --   " if latency_ms is None else f"lat {latency_ms:5.1f} ms")
    if command:
        parts.append(
            f"fwd {float(command.get('forward_m_s') or 0):+.1f} right {float(command.get('right_m_s') or 0):+.1f} "
            f"down {float(command.get('down_m_s') or 0):+.1f} yaw {float(command.get('yawspeed_deg_s') or 0):+.0f}"
        )
    if extra:
        parts.append(extra)
    cv2.putText(img, " | ".join(parts), (x0 + sw, h - round(7 * k)), font, scale, (255, 255, 255), thick,
                cv2.LINE_AA)
    return img


class VideoRecorder:
    """Annotated-video writer: a fragmented MP4 (MPEG-4 part 2, one fragment per frame, flushed to the OS as
    written) through PyAV, so the file plays up to its last written frame even when the process is killed."""

    CODEC = "mpeg4"
    BIT_RATE = 2_000_000
    ENCODER_THREADS = VIDEO_ENCODER_THREADS

    TIME_BASE_S = 0.001  # timestamps in ms: a variable frame rate, each frame at its own time

    def __init__(self, path: Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = fps
        self._container: Any = None
        self._stream: Any = None
        self.frames = 0
        self._size: tuple[int, int] | None = None
        self._t0_s: float | None = None  # the first frame's time: the video starts at 0
        self._last_pts = -1

    def _open(self, w: int, h: int) -> None:
        from fractions import Fraction

        import av

        self.path.parent.mkdir(parents=True, exist_ok=True)
        options = {"movflags": "frag_keyframe+empty_moov+default_base_moof+frag_every_frame",
                   "flush_packets": "1"}
        try:
            container = av.open(str(self.path), "w", format="mp4", options=options)
        except (OSError, av.FFmpegError) as exc:
            raise OSError(f"cannot open a video writer at {self.path}: {exc}") from exc
        rate = Fraction(self.fps).limit_denominator(1001)
        stream = container.add_stream(self.CODEC, rate=rate)
        stream.codec_context.time_base = stream.time_base = Fraction(1, round(1 / self.TIME_BASE_S))
        stream.width, stream.height = w - w % 2, h - h % 2  # yuv420p needs even sizes
        stream.pix_fmt = "yuv420p"
        stream.bit_rate = self.BIT_RATE
        stream.codec_context.gop_size = max(1, round(self.fps))
        stream.codec_context.max_b_frames = 0  # every frame leaves the encoder at once
        stream.codec_context.thread_count = self.ENCODER_THREADS  # budgeted: the tracker has the other core
        self._container, self._stream, self._size = container, stream, (w, h)

    def write(self, image_bgr: np.ndarray, time_s: float | None = None) -> None:
        """Append a frame shown at `time_s` (the capture clock, s; the video starts at the first frame's), held
        on screen until the next one: the video plays in real time however many frames were processed. Without
        `time_s`, 1 / fps after the previous frame."""
        from fractions import Fraction

        import av

        h, w = image_bgr.shape[:2]
        if self._container is None:
            self._open(w, h)
        assert self._size is not None
        if (w, h) != self._size:
            image_bgr = cv2.resize(image_bgr, self._size)
        sw, sh = self._stream.width, self._stream.height
        if (sw, sh) != self._size:
            image_bgr = image_bgr[:sh, :sw]
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image_bgr), format="bgr24")
        if time_s is None:
            pts = self._last_pts + max(1, round(1.0 / (self.fps * self.TIME_BASE_S)))
        else:
            if self._t0_s is None:
                self._t0_s = time_s
            pts = max(self._last_pts + 1, round((time_s - self._t0_s) / self.TIME_BASE_S))
        frame.pts, frame.time_base = pts, Fraction(1, round(1 / self.TIME_BASE_S))
        self._last_pts = pts
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and finish the file (idempotent)."""
        if self._container is None:
            return
        container, self._container = self._container, None
        try:
            for packet in self._stream.encode(None):
                container.mux(packet)
        finally:
            container.close()


class QueuedVideoRecorder:
    """A VideoRecorder on its own (lower-priority) thread behind a bounded queue: `write()` never waits. When the
    encoder falls `queue_frames` behind, the newest frame is dropped and counted (`frames_dropped`) rather than
    the caller - the control loop - being delayed. `lossless=True` (offline runs: a source read as fast as it is
    processed, where no clock waits) makes `write()` wait for room instead, so every frame is recorded."""

    def __init__(self, path: Path, fps: float, queue_frames: int = 8, nice: int = RECORDER_NICE,
                 lossless: bool = False) -> None:
        import queue

        self.recorder = VideoRecorder(path, fps)
        self.path = self.recorder.path
        self.frames_dropped = 0
        self.error = ""
        self._nice = nice
        self._lossless = lossless
        self._queue: queue.Queue[tuple[np.ndarray, float | None] | None] = queue.Queue(maxsize=max(1, queue_frames))
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="video-recorder", daemon=True)
        self._thread.start()

    @property
    def frames(self) -> int:
        """Frames written to the file so far."""
        return self.recorder.frames

    def write(self, image_bgr: np.ndarray, time_s: float | None = None) -> bool:
        """Queue a frame shown at `time_s` (VideoRecorder.write; the caller must not modify it afterwards); False
        when it was dropped (the previous frame stays on screen meanwhile)."""
        import queue

        if self._closed or self.error:
            self.frames_dropped += 1
            return False
        try:
            if self._lossless:
                self._queue.put((image_bgr, time_s), timeout=30.0)
            else:
                self._queue.put_nowait((image_bgr, time_s))
        except queue.Full:
            self.frames_dropped += 1
            return False
        return True

    def _run(self) -> None:
        lower_thread_priority(self._nice)
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self.error:
                continue
            image, time_s = item
            try:
                if time_s is None:
                    self.recorder.write(image)
                else:
                    self.recorder.write(image, time_s)
            except Exception as exc:  # noqa: BLE001 - the run goes on without its video; reported in stats
                self.error = f"{type(exc).__name__}: {exc}"
                log.error("video recording failed, the run continues without it: %s", self.error)

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, then finish the file (idempotent)."""
        if not self._closed:
            self._closed = True
            self._queue.put(None)
        self._thread.join(timeout=timeout_s)
        self.recorder.close()

    def stats(self) -> dict[str, Any]:
        return {"video_frames": self.frames, "video_frames_dropped": self.frames_dropped,
                "video_error": self.error or None}


# --- plots --------------------------------------------------------------------------------------------------
def plot_log(records: list[dict], out_dir: str | Path) -> list[Path]:
    """Draw target offset, range, commands, the state timeline and the top-down track from log records; returns
    the PNG paths."""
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
    _legend(ax)
    ax.set_title("target offset from image centre")
    _save(fig, out / "offset.png", paths)

    # 2. range (truth when the world knows it) against the desired follow distance, and box height
    fig, ax = plt.subplots(figsize=(9, 3.5))
    rng = col("truth_range_m")
    desired = col("desired_range_m")
    if np.isfinite(rng).any():
        ax.plot(t, rng, label="range to target (truth, m)")
    if np.isfinite(desired).any():
        ax.plot(t, desired, "--", color="tab:green", label="desired follow distance (m)")
    ax.set_ylabel("range (m)")
    ax2 = ax.twinx()
    ax2.plot(t, col("box_h_norm"), color="tab:orange", lw=0.8, label="box height (fraction of image)")
    ax2.set_ylabel("box height (fraction)")
    ax.set_xlabel("time (s)")
    ax.set_title("range to target and box size")
    _legend(ax, extra=ax2)
    _save(fig, out / "range.png", paths)

    # 3. commands
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for key in ("forward_m_s", "right_m_s", "down_m_s"):
        axes[0].plot(t, col("command", key), label=key)
    axes[0].set_ylabel("m/s")
    _legend(axes[0])
    axes[1].plot(t, col("command", "yawspeed_deg_s"), color="tab:purple", label="yawspeed_deg_s")
    axes[1].set_ylabel("deg/s")
    axes[1].set_xlabel("time (s)")
    _legend(axes[1])
    axes[0].set_title("velocity setpoints in force (gaps: nothing commanded)")
    _save(fig, out / "commands.png", paths)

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
    _save(fig, out / "states.png", paths)

    # 5. where the vehicle (and, where known, the target) went, seen from above
    _plot_track(plt, frames, out, paths)
    return paths


def _ne_track(frames: list[dict], pick: Any) -> np.ndarray:
    """(north, east) rows of the frames where `pick(record)` gives a finite pair; empty (0, 2) otherwise."""
    rows = []
    for r in frames:
        value = pick(r)
        if isinstance(value, (list, tuple)) and len(value) >= 2 and value[0] is not None and value[1] is not None:
            rows.append((float(value[0]), float(value[1])))
    track = np.array(rows, float).reshape(-1, 2)
    return track[np.isfinite(track).all(axis=1)]


def _plot_track(plt: Any, frames: list[dict], out: Path, paths: list[Path]) -> None:
    """track.png: the vehicle's NED north / east from its telemetry, the target's from the world's truth where
    there is one, equal axes, start and end marked; following frames drawn thick."""
    vehicle = _ne_track(frames, lambda r: (r.get("vehicle") or {}).get("ned_m"))
    target = _ne_track(frames, lambda r: r.get("truth_target_ne_m"))
    following = _ne_track(frames, lambda r: (r.get("vehicle") or {}).get("ned_m")
                          if r.get("state") in ("FOLLOWING", "LOST") else None)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    if len(vehicle):
        ax.plot(vehicle[:, 1], vehicle[:, 0], color="tab:blue", lw=0.8, label="vehicle")
        if len(following):
            ax.plot(following[:, 1], following[:, 0], ".", color="tab:blue", ms=1.5, label="vehicle, following")
        ax.plot(vehicle[0, 1], vehicle[0, 0], "o", color="tab:blue", label="vehicle start")
        ax.plot(vehicle[-1, 1], vehicle[-1, 0], "s", color="tab:blue", label="vehicle end")
    if len(target):
        ax.plot(target[:, 1], target[:, 0], "--", color="tab:red", lw=0.8, label="target (ground truth)")
        ax.plot(target[0, 1], target[0, 0], "o", color="tab:red", mfc="none", label="target start")
    if not len(vehicle) and not len(target):
        ax.text(0.5, 0.5, "no position in the log", ha="center", va="center", transform=ax.transAxes)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, lw=0.3)
    ax.set_title("track seen from above (NED, from the vehicle's telemetry)")
    _legend(ax)
    _save(fig, out / "track.png", paths)


def _legend(ax: Any, extra: Any = None) -> None:
    """One legend beside the axes (never over the data, never cut off: the figure is saved tight)."""
    handles, labels = ax.get_legend_handles_labels()
    if extra is not None:
        more_h, more_l = extra.get_legend_handles_labels()
        handles, labels = handles + more_h, labels + more_l
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.16 if extra is not None else 1.01, 1.0),
                  borderaxespad=0.0, fontsize=7)


def _save(fig: Any, path: Path, paths: list[Path]) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    paths.append(path)


__all__ = ["FlightLog", "QueuedVideoRecorder", "VideoRecorder", "annotate", "plot_log", "read_log", "unused_out_dir"]
