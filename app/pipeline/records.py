"""What a run leaves in its folder: config.yaml, the JSONL flight log (one record per frame, state change and
event, then the end record), the annotated video, the plots and summary.json.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from app.config import StationConfig
from app.ingest import Frame
from app.recording import FlightLog, QueuedVideoRecorder, annotate, plot_log, read_log
from app.summary import summarize
from flight.control.follow_config import FollowConfig
from flight.control.types import VehicleState


def frame_record(frame: Frame, *, state: str, box: list[float] | None, score: float | None,
                 track_ms: float | None, command: dict[str, float] | None, phase: str | None,
                 vehicle: VehicleState) -> dict[str, Any]:
    """The log record of one processed frame (without its latency, known once its setpoint is sent)."""
    h, w = frame.image_bgr.shape[:2]
    record: dict[str, Any] = {
        "type": "frame",
        "t_s": frame.capture_time_s,
        "index": frame.index,
        "stream_time_s": frame.stream_time_s,
        "width_px": w,
        "height_px": h,
        "state": state,
        "box": box,
        "score": score,
        "track_ms": track_ms,
        "command": command,
        "phase": phase,
        "vehicle": {
            "ned_m": list(vehicle.ned_position_m),
            "yaw_deg": vehicle.yaw_deg,
            "alt_m": vehicle.relative_alt_m,
            "mode": vehicle.flight_mode,
            "armed": vehicle.armed,
            "gimbal_pitch_deg": vehicle.gimbal_pitch_deg if math.isfinite(vehicle.gimbal_pitch_deg) else None,
        },
    }
    if box is not None:
        record["offset_x_norm"] = (box[0] + box[2] / 2) / w - 0.5
        record["offset_y_norm"] = (box[1] + box[3] / 2) / h - 0.5
        record["box_h_norm"] = box[3] / h
    if frame.truth is not None:
        tb = frame.truth.get("box")
        record["truth_box"] = tb
        record["truth_range_m"] = frame.truth.get("range_m")
        record["truth_target_ne_m"] = frame.truth.get("target_ned_m")
        if frame.truth.get("twin_boxes"):  # same-kind distractors in view (world.twins)
            record["truth_twin_boxes"] = frame.truth["twin_boxes"]
        if tb is not None:
            record["truth_offset_x_norm"] = (tb[0] + tb[2] / 2) / w - 0.5
    return record


def add_stage_times(record: dict[str, Any], frame: Frame, capture_wall_s: float, taken_wall_s: float) -> None:
    """The first stages of a frame's time (app.summary.TIMING_STAGES): `capture_ms` (rendering or decoding,
    when the source measured it) and `queue_ms` (captured -> taken by the tracking loop), wall ms."""
    if frame.truth is not None and frame.truth.get("render_ms") is not None:
        record["capture_ms"] = float(frame.truth["render_ms"])
    record["queue_ms"] = (taken_wall_s - capture_wall_s) * 1000.0


def setpoint_timing(send_times: list[float], since_wall_s: float | None, rate_hz: float) -> dict[str, Any]:
    """The link sender's timing since follow started: achieved rate against the configured one, and the jitter
    of the intervals between setpoints (|interval - 1 / rate_hz|; p99 and max), in ms. {} before two were sent."""
    if since_wall_s is None:
        return {}
    sent = np.asarray([t for t in send_times if t >= since_wall_s], float)
    if len(sent) < 3 or sent[-1] <= sent[0]:
        return {}
    intervals = np.diff(sent)
    jitter = np.abs(intervals - 1.0 / rate_hz) * 1000.0
    achieved = (len(sent) - 1) / (sent[-1] - sent[0])
    return {
        "configured_hz": rate_hz,
        "achieved_hz": float(achieved),
        "rate_err_frac": float(achieved / rate_hz - 1.0),
        "interval_ms_median": float(np.median(intervals) * 1000.0),
        "jitter_ms_p50": float(np.percentile(jitter, 50)),
        "jitter_ms_p99": float(np.percentile(jitter, 99)),
        "jitter_ms_max": float(jitter.max()),
        # against the stream's own cadence (a per-frame stream with send_on_new_command runs at the frame rate)
        "jitter_vs_median_ms_p99": float(np.percentile(np.abs(intervals - np.median(intervals)), 99) * 1000.0),
        "intervals": len(intervals),
    }


def setpoint_rate_hz(send_times: list[float], since_wall_s: float | None) -> float | None:
    """The rate the link sent setpoints at since follow started (None before two were sent)."""
    if since_wall_s is None:
        return None
    sent = [t for t in send_times if t >= since_wall_s]
    if len(sent) >= 2 and sent[-1] > sent[0]:
        return (len(sent) - 1) / (sent[-1] - sent[0])
    return None


class RunRecords:
    """The run's folder: writes the resolved config at once, then the log, the video and the summary."""

    def __init__(self, out_dir: Path, config: StationConfig, follow_config: FollowConfig) -> None:
        self.out_dir = Path(out_dir)
        self.config = config
        self.follow_config = follow_config
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "config.yaml").write_text(config.to_yaml(), encoding="utf-8")
        self.flog = FlightLog(self.out_dir / "log.jsonl")
        rec = config.recording
        # the encoder runs behind a bounded queue on its own thread: a slow encode drops video frames (counted),
        # it never delays the tracking loop - except offline (a source read as fast as processed), where nothing
        # runs against a clock and the video must hold every frame
        lossless = config.source.pace == "asap"
        self.video = (QueuedVideoRecorder(self.out_dir / "video.mp4", rec.video_fps, lossless=lossless)
                      if rec.video else None)
        self.desired_range_m: float | None = None  # fixed at the first following frame with ground truth
        self.latest_annotated: np.ndarray | None = None

    def with_desired_range(self, record: dict[str, Any], frame: Frame) -> dict[str, Any]:
        """Add the follow mode and the range the controller is asked to keep (synthetic world, while following)."""
        if record["state"] in ("FOLLOWING", "LOST"):
            record["follow_mode"] = self.follow_config.mode
        if frame.truth is not None and record["state"] in ("FOLLOWING", "LOST"):
            if self.desired_range_m is None:
                fc = self.follow_config
                self.desired_range_m = (fc.hold_distance_m if fc.distance_mode == "ground_range"
                                        else frame.truth.get("range_m"))
            record["desired_range_m"] = self.desired_range_m
        return record

    def overlay(self, frame: Frame, record: dict[str, Any], fps: float, latency_ms: float | None,
                wanted: bool) -> None:
        """The annotated frame (for the video, a ground station, or when asked for every frame)."""
        if not (self.video is not None or wanted or self.config.recording.annotate_every_frame):
            return
        image = annotate(
            frame.image_bgr, box=record["box"], score=record["score"], state=record["state"],
            command=record["command"],
            fps=fps,
            # capture -> setpoint latency exists only while a command is flown: none drawn in HOLDING and the like
            latency_ms=latency_ms if record["command"] is not None else None,
            truth_box=frame.truth.get("box") if frame.truth else None,
            mission_time_s=frame.capture_time_s,
        )
        self.latest_annotated = image
        if self.video is not None:
            # the video's clock is the stream's: capture time for live sources and the world, the footage's own
            # time for recorded files (frame.stream_time_s), so it plays in real time whatever was processed
            self.video.write(image, frame.stream_time_s)

    def finish(self, end: dict[str, Any], max_abs_cmd: dict[str, float]) -> dict:
        """Close the video, write the end record (with the video's counts), close the log, plot; returns the
        summary (also summary.json)."""
        if self.video is not None:
            self.video.close()
            end["video_stats"] = self.video.stats()
        self.flog.write(end)
        self.flog.close()
        records = read_log(self.flog.path)
        summary = summarize(records)
        summary["max_abs_command"] = max_abs_cmd
        summary["out_dir"] = str(self.out_dir)
        summary["log"] = str(self.flog.path)
        summary["video"] = None if self.video is None else str(self.video.path)
        if self.config.recording.plots:
            summary["plots"] = [str(p) for p in plot_log(records, self.out_dir)]
        self.write_summary(summary)
        return summary

    def write_summary(self, summary: dict) -> Path:
        path = self.out_dir / "summary.json"
        path.write_text(json.dumps(summary, indent=2, default=str), encoding="utf-8")
        return path
