"""Issue 27 in the app: the target outrunning the vehicle said once per episode (STATUSTEXT through the camera
component, the web status), counted in summary.json; the engage's smallest forward command in summary.json; the
controller's range estimate and target velocity in every frame record."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from pymavlink.dialects.v20 import common as mav2

from app.gcs.camera_component import CameraComponent
from app.gcs.camera_messages import OUTRUN_TEXT, outrun_active
from app.gcs.config import MavlinkConfig
from app.pipeline import Pipeline
from app.recording import read_log
from app.summary import engage_min_forward_m_s, summarize
from tests.app.gcs_fakes import FakeControl
from tests.app.test_app_pipeline import BoxTracker, FakeLink, ListSource, _config, _frames


def test_the_component_says_outrun_once_per_episode(monkeypatch) -> None:
    control = FakeControl(state="FOLLOWING")
    component = CameraComponent(control, MavlinkConfig(gcs_url="udpin:127.0.0.1:0"))
    said: list[tuple[int, bytes]] = []

    class _Encoder:
        def statustext_send(self, severity: int, text: bytes) -> None:
            said.append((severity, text))

    class _Link:
        encoder = _Encoder()

    monkeypatch.setattr(component, "_broadcast", lambda send: send(_Link()))
    for active in (False, True, True, True, False, True):
        control._set(extra={"outrun": {"active": active, "text": "", "episodes": 0}})
        component._announce_outrun()
    assert said == [(mav2.MAV_SEVERITY_WARNING, OUTRUN_TEXT.encode("ascii"))] * 2
    assert len(OUTRUN_TEXT) <= 50  # one STATUSTEXT
    assert not outrun_active(replace(control.status(), extra={}))


def _frame(t: float, state: str, forward: float | None) -> dict:
    return {"type": "frame", "t_s": t, "state": state,
            "command": None if forward is None else {"forward_m_s": forward}}


def test_summary_counts_outrun_episodes_and_the_engage_back_off() -> None:
    frames = [_frame(0.0, "TRACKING", None), _frame(1.0, "FOLLOWING", 0.0), _frame(1.5, "FOLLOWING", -0.4),
              _frame(2.9, "FOLLOWING", 0.5), _frame(3.5, "FOLLOWING", -2.0)]  # 3.5: after the 2 s window
    events = [{"type": "event", "t_s": 4.0, "event": "target_outruns_vehicle"},
              {"type": "event", "t_s": 6.0, "event": "target_outrun_ended"},
              {"type": "event", "t_s": 8.0, "event": "target_outruns_vehicle"}]
    summary = summarize(frames + events)
    assert summary["target_outran_vehicle"] == 2
    assert summary["engage_min_forward_m_s"] == -0.4
    assert engage_min_forward_m_s([_frame(0.0, "TRACKING", None)]) is None


def test_frame_records_carry_the_controllers_estimates_and_the_status_the_outrun(tmp_path: Path) -> None:
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=FakeLink(), source=ListSource(_frames(20)),
                    tracker=BoxTracker(), out_dir=tmp_path)
    summary = pipe.run(end_action="hold")
    frames = [r for r in read_log(tmp_path / "log.jsonl") if r["type"] == "frame"]
    following = [r for r in frames if r["state"] == "FOLLOWING"]
    assert following and all("range_est_m" in r and "target_vel_ne_m_s" in r for r in frames)
    assert any(r["range_est_m"] is not None for r in following)
    assert summary["target_outran_vehicle"] == 0
    assert pipe.status().extra["outrun"] == {"active": False, "text": "", "episodes": 0}
