"""How a run ends and what it leaves: the command actually in force in the overlay and the log, a video that
survives SIGKILL, readable plots, the end reason, and `report` printing the demo's table."""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.pipeline import Pipeline
from app.recording import annotate, plot_log, read_log
from app.stopping import StopSignal, deferred_signals, signals_end_the_run
from app.summary import summarize, summary_table
from tests.app.test_app_pipeline import BoxTracker, FakeLink, ListSource, _config, _frames, _wait_for_state


# --- case 8: after ABORT nothing is shown as commanded; after Clear target the panel is empty -------------------
def test_overlay_and_log_show_the_command_in_force(tmp_path: Path) -> None:
    link = FakeLink()
    gate, hold = threading.Event(), threading.Event()
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=link,
                    source=ListSource(_frames(40), gate, hold), tracker=BoxTracker(), out_dir=tmp_path)
    seen: dict = {}

    def operator() -> None:
        _wait_for_state(pipe, "FOLLOWING")
        gate.set()
        deadline = 50
        while pipe.frames_processed < 5 and deadline:
            deadline -= 1
            threading.Event().wait(0.05)
        seen["following_cmd"] = pipe.command_in_force()
        pipe.abort()
        seen["abort_cmd"] = pipe.command_in_force()
        seen["abort_state"] = pipe.sm.state.value
        pipe.clear_target()
        seen["status_after_clear"] = pipe.status()
        hold.set()

    t = threading.Thread(target=operator, daemon=True)
    t.start()
    pipe.run(end_action="hold")
    t.join(5)
    assert seen["following_cmd"] is not None and seen["following_cmd"]["yawspeed_deg_s"] > 0
    assert seen["abort_state"] == "HOLDING" and seen["abort_cmd"] is None
    status = seen["status_after_clear"]
    assert status.score is None and status.box_norm is None
    frames = [r for r in read_log(tmp_path / "log.jsonl") if r["type"] == "frame"]
    following = [r for r in frames if r["state"] == "FOLLOWING"]
    after = [r for r in frames if r["state"] in ("HOLDING", "AWAITING_TARGET", "DISENGAGED")]
    assert following and all(r["command"] is not None for r in following)
    assert after and all(r["command"] is None for r in after)


def test_overlay_without_command_draws_no_arrows_and_labels_the_boxes() -> None:
    img = np.zeros((180, 320, 3), np.uint8)
    base = {"box": [100, 60, 40, 40], "score": 0.8, "state": "HOLDING", "fps": 10.0, "latency_ms": None}
    quiet = annotate(img, command=None, **base)
    moving = annotate(img, command={"forward_m_s": 2.7, "right_m_s": 0.0, "down_m_s": 0.0,
                                    "yawspeed_deg_s": -60.0}, **base)
    centre = (slice(60, 120), slice(130, 190))
    assert (moving[centre] != quiet[centre]).any()  # the arrows are drawn only with a command in force
    labelled = annotate(img, command=None, truth_box=[20, 20, 30, 30], **base)
    legend = (slice(0, 32), slice(0, 200))
    assert (labelled[legend] != quiet[legend]).any()  # the legend names the ground-truth box too


# --- case 2 (recording part): the video plays to its last written frame even after SIGKILL -----------------
def test_video_survives_sigkill(tmp_path: Path) -> None:
    path = tmp_path / "video.mp4"
    code = (
        "import os, signal, numpy as np\n"
        "from app.recording import VideoRecorder\n"
        f"rec = VideoRecorder({str(path)!r}, 30.0)\n"
        "for i in range(45):\n"
        "    rec.write(np.full((120, 160, 3), i * 5, np.uint8))\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2], timeout=120,
                          check=False)
    assert proc.returncode == -signal.SIGKILL
    cap = cv2.VideoCapture(str(path))
    n = 0
    last = None
    while True:
        ok, image = cap.read()
        if not ok:
            break
        n += 1
        last = image
    cap.release()
    assert n >= 44, n  # at most the encoder's one frame in flight is lost
    assert last is not None and abs(float(last.mean()) - 5 * (n - 1)) < 6


# --- the end reason, and one stop signal handled once --------------------------------------------------------
def test_run_end_reason_in_log_and_summary(tmp_path: Path) -> None:
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=FakeLink(), source=ListSource(_frames(8)),
                    tracker=BoxTracker(), out_dir=tmp_path)
    summary = pipe.run(end_action="hold")
    assert summary["end_reason"] == "video source ended"
    assert read_log(tmp_path / "log.jsonl")[-1]["reason"] == "video source ended"


def test_stop_signal_ends_the_run_through_the_safe_stop(tmp_path: Path) -> None:
    link = FakeLink()
    gate = threading.Event()
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=link,
                    source=ListSource(_frames(30), gate, None), tracker=BoxTracker(), out_dir=tmp_path)

    with signals_end_the_run():
        original = pipe.process_frame

        def process(frame):  # the signal arrives in the main thread while it tracks a frame, as it would
            original(frame)
            if pipe.sm.state.value == "FOLLOWING" and frame.index >= 2:
                signal.raise_signal(signal.SIGTERM)

        pipe.process_frame = process  # type: ignore[method-assign]
        gate.set()
        with pytest.raises(StopSignal) as info:
            pipe.run(end_action="land")
    assert info.value.name == "SIGTERM" and info.value.exit_code == 143
    assert link.calls[-1] == "stop_follow" and "land" not in link.calls  # the safe stop: zero, then hold
    assert link.sent[-1].is_zero()
    records = read_log(tmp_path / "log.jsonl")
    assert records[-1]["type"] == "end" and records[-1]["reason"] == "signal SIGTERM"
    assert records[-1]["final_state"] == "HOLDING"
    assert (tmp_path / "summary.json").is_file()


def test_a_second_signal_does_not_cut_the_safe_stop_short() -> None:
    with signals_end_the_run():
        with pytest.raises(StopSignal), deferred_signals():
            signal.raise_signal(signal.SIGHUP)  # held while the records are written ...
            held = True  # ... and raised once the block ends
        assert held
        with deferred_signals():
            signal.raise_signal(signal.SIGTERM)  # a stop is already under way: logged only


# --- readable plots and the same table in report and demo ----------------------------------------------------
def _records() -> list[dict]:
    recs: list[dict] = [{"type": "state", "t_s": 0.0, "from": "DISCONNECTED", "to": "CONNECTED", "reason": "x"},
                        {"type": "state", "t_s": 0.5, "from": "TRACKING", "to": "FOLLOWING", "reason": "x"}]
    for i in range(40):
        t = i * 0.1
        recs.append({"type": "frame", "t_s": t, "index": i, "width_px": 320, "height_px": 180, "state": "FOLLOWING",
                     "box": [150, 80, 20, 20], "truth_box": [152, 81, 20, 20], "score": 0.9, "track_ms": 12.3456,
                     "latency_ms": 40.0 + i, "offset_x_norm": 0.01, "offset_y_norm": 0.0, "box_h_norm": 0.11,
                     "truth_range_m": 20 + 0.1 * i, "desired_range_m": 22.0, "truth_offset_x_norm": 0.02,
                     "command": {"forward_m_s": 0.5, "right_m_s": 0.0, "down_m_s": 0.0, "yawspeed_deg_s": 3.0}})
    recs.append({"type": "end", "t_s": 4.0, "final_state": "HOLDING", "reason": "video source ended",
                 "setpoint_hz": 19.87654, "wall_s": 4.2, "error": None})
    return recs


def test_plots_show_desired_distance_and_keep_legends_inside(tmp_path: Path, monkeypatch) -> None:
    from matplotlib.figure import Figure

    saved: list[tuple[str, list[str], bool]] = []
    real = Figure.savefig

    def spy(self, fname, *args, **kwargs):
        self.canvas.draw()
        renderer = self.canvas.get_renderer()
        area = self.get_tightbbox(renderer) if kwargs.get("bbox_inches") == "tight" else self.bbox_inches
        inside = True
        labels: list[str] = []
        for ax in self.axes:
            leg = ax.get_legend()
            if leg is None:
                continue
            labels += [t.get_text() for t in leg.get_texts()]
            box = leg.get_window_extent(renderer).transformed(self.dpi_scale_trans.inverted())
            inside &= (box.x0 >= area.x0 - 1e-3 and box.x1 <= area.x1 + 1e-3 and box.y0 >= area.y0 - 1e-3
                       and box.y1 <= area.y1 + 1e-3)
            for other in self.axes:  # never drawn over the data or an axis label
                for artist in (other, other.yaxis.label, other.xaxis.label):
                    extent = artist.get_window_extent(renderer).transformed(self.dpi_scale_trans.inverted())
                    inside &= not box.overlaps(extent)
        saved.append((Path(fname).name, labels, inside))
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    paths = plot_log(_records(), tmp_path)
    assert [p.name for p in paths] == ["offset.png", "range.png", "commands.png", "states.png", "track.png"]
    by_name = {name: (labels, inside) for name, labels, inside in saved}
    assert "desired follow distance (m)" in by_name["range.png"][0]
    assert "box height (fraction of image)" in by_name["range.png"][0]  # one legend for both axes
    assert all(inside for _, inside in by_name.values()), by_name


def test_report_prints_the_demo_table_rounded(tmp_path: Path, capsys) -> None:
    import json

    from app import cli

    (tmp_path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in _records()))
    assert cli.main(["report", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    table = summary_table({**summarize(_records()), "plots": [str(tmp_path / n) for n in
                                                              ("offset.png", "range.png", "commands.png",
                                                               "states.png", "track.png")]})
    assert out[1:] == table
    assert "  setpoint_hz                19.877" in out and "  end_reason                 video source ended" in out
    assert not any("19.87654" in line for line in out)
