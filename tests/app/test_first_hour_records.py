"""A new operator's first hour (issue 26), the run's records: the video plays in real time (each frame at its
capture / stream time, held until the next), the overlay carries the mission time, readable text at 1280x720 and
no frozen latency while nothing is commanded."""
from __future__ import annotations

from pathlib import Path

import av
import numpy as np

from app.recording import QueuedVideoRecorder, VideoRecorder, annotate


def _frame_times(path: Path) -> list[float]:
    with av.open(str(path)) as container:
        return [float(f.pts * f.time_base) for f in container.decode(video=0)]


def test_the_video_clock_is_the_capture_clock(tmp_path: Path) -> None:
    rec = VideoRecorder(tmp_path / "v.mp4", 30.0)
    img = np.zeros((48, 64, 3), np.uint8)
    times = [10.0, 10.033, 10.5, 12.0, 84.0]  # few frames processed, over 74 s of capture
    for t in times:
        rec.write(img, t)
    rec.close()
    got = _frame_times(rec.path)
    assert got == [round(t - 10.0, 3) for t in times]  # 74 s of video, not 5 frames at 30 fps
    with av.open(str(rec.path)) as container:
        container.seek(50 * 1_000_000)  # seeking to 50 s works: the frame held from 2 s on
        assert next(container.decode(video=0)) is not None


def test_the_queued_recorder_keeps_each_frames_time(tmp_path: Path) -> None:
    rec = QueuedVideoRecorder(tmp_path / "v.mp4", 30.0, lossless=True)
    img = np.zeros((48, 64, 3), np.uint8)
    for t in (0.0, 1.0, 3.0):
        assert rec.write(img, t)
    rec.close()
    assert _frame_times(rec.path) == [0.0, 1.0, 3.0]


def test_the_overlay_shows_mission_time_and_scales_its_text() -> None:
    small = annotate(np.zeros((360, 640, 3), np.uint8), box=None, score=None, state="HOLDING", command=None,
                     fps=30.0, latency_ms=None, mission_time_s=12.3)
    large = annotate(np.zeros((720, 1280, 3), np.uint8), box=None, score=None, state="HOLDING", command=None,
                     fps=30.0, latency_ms=None, mission_time_s=12.3)

    def text_rows(img: np.ndarray) -> int:  # rows of the bottom bar holding white text
        return int((img[-60:].min(axis=2) > 200).any(axis=1).sum())

    assert text_rows(small) > 0 and text_rows(large) >= 1.8 * text_rows(small)
    # the status text is white (readable), not the state's colour on black
    assert (small[-22:].min(axis=2) > 200).any()


def test_no_latency_is_drawn_while_nothing_is_commanded(tmp_path: Path) -> None:
    from app.config import validate_dict
    from app.ingest import Frame
    from app.pipeline.records import RunRecords
    from flight.control.follow_config import FollowConfig

    config = validate_dict({"recording": {"video": False}})
    records = RunRecords(tmp_path, config, FollowConfig())
    frame = Frame(np.zeros((360, 640, 3), np.uint8), 0, 5.0, 5.0)
    record = {"box": None, "score": None, "state": "HOLDING", "command": None}
    records.overlay(frame, record, 30.0, 77.0, wanted=True)
    with_latency = annotate(frame.image_bgr, box=None, score=None, state="HOLDING", command=None, fps=30.0,
                            latency_ms=77.0, mission_time_s=5.0)
    without = annotate(frame.image_bgr, box=None, score=None, state="HOLDING", command=None, fps=30.0,
                       latency_ms=None, mission_time_s=5.0)
    assert np.array_equal(records.latest_annotated, without) and not np.array_equal(without, with_latency)
    records.flog.close()


def test_every_run_folder_gets_a_top_down_track(tmp_path: Path) -> None:
    from app.recording import plot_log

    frames = [{"type": "frame", "t_s": i * 0.1, "state": "FOLLOWING" if i > 5 else "TRACKING",
               "vehicle": {"ned_m": [i * 1.0, i * 0.5, -10.0]}, "truth_target_ne_m": [i * 1.0 + 20.0, i * 0.5]}
              for i in range(20)]
    paths = plot_log(frames, tmp_path)
    track = tmp_path / "track.png"
    assert track in paths and track.stat().st_size > 5000
    # a log without truth (a real flight, a replay) still gets it: the vehicle's own track
    (tmp_path / "b").mkdir()
    no_truth = [{k: v for k, v in f.items() if k != "truth_target_ne_m"} for f in frames]
    assert tmp_path / "b" / "track.png" in plot_log(no_truth, tmp_path / "b")


def test_a_run_folder_is_never_overwritten(tmp_path: Path, capsys) -> None:
    from app.recording import unused_out_dir

    wanted = tmp_path / "replay_seq"
    assert unused_out_dir("replay", wanted) == wanted  # new
    wanted.mkdir()
    assert unused_out_dir("replay", wanted) == wanted  # empty: nothing to lose
    (wanted / "log.jsonl").write_text("{}\n")
    second = unused_out_dir("replay", wanted)
    assert second == tmp_path / "replay_seq-2" and "already holds a run" in capsys.readouterr().err
    second.mkdir()
    (second / "log.jsonl").write_text("{}\n")
    assert unused_out_dir("replay", wanted) == tmp_path / "replay_seq-3"
    assert (wanted / "log.jsonl").read_text() == "{}\n"


def test_the_summary_table_does_not_contradict_itself() -> None:
    from app.summary import summary_table

    summary = {"frames": 100, "success_auc": None, "center_within_15pct_frac": 0.8, "range_err_frac": 0.1,
               "setpoint_hz": 26.6, "latency_ms_median": 15.0, "frames_dropped": 3, "frames_skipped_stale": 4,
               "video_frames_dropped": 0, "wall_s": 74.3, "final_state": "HOLDING", "landed": True,
               "setpoint_timing": {"achieved_hz": 26.61, "configured_hz": 20.0, "jitter_ms_p99": 30.0,
                                   "jitter_vs_median_ms_p99": 5.0, "interval_ms_median": 33.3}}
    text = "\n".join(summary_table(summary))
    assert "26.61 of 20" not in text and "floor 20 Hz, plus each new command at once" in text
    assert "HOLDING (follow ended, then the vehicle landed)" in text
    for label in ("frames dropped (busy)", "frames passed over (stale)", "video frames dropped",
                  "run wall time (s)"):
        assert label in text
    open_loop = "\n".join(summary_table({**summary, "open_loop": True}))
    assert "center_within_15pct_frac" not in open_loop and "range_err_frac" not in open_loop
    assert "open loop" in open_loop


def test_a_runs_video_takes_each_frames_stream_time(tmp_path: Path) -> None:
    from app.config import validate_dict
    from app.ingest import Frame
    from app.pipeline.records import RunRecords
    from flight.control.follow_config import FollowConfig

    records = RunRecords(tmp_path, validate_dict({"recording": {"plots": False}}), FollowConfig())
    for index, stream_s in enumerate((4.0, 4.5, 7.0, 9.0)):  # frames tracked far apart (a slow machine)
        frame = Frame(np.zeros((360, 640, 3), np.uint8), index, 100.0 + stream_s, stream_s)
        records.overlay(frame, {"box": None, "score": None, "state": "TRACKING", "command": None}, 2.0, None,
                        wanted=False)
    records.finish({"type": "end", "t_s": 9.0}, {})
    assert _frame_times(tmp_path / "video.mp4") == [0.0, 0.5, 3.0, 5.0]
