"""The live pipeline: frames -> tracker -> follow controller -> flight link. The one place that joins the
tracker and flight packages (tests/test_architecture.py keeps it so); each unit is a module of its own:

- tracking.py: target selection, lock-on, frames -> tracker -> Observation
- control.py: the follow controller at a fixed rate (or per frame), the video-stall monitor, the lost action
- link_events.py: pilot takeover and link loss while following
- bookkeeping.py: capture-to-setpoint latency, frame rate, stale frames skipped
- records.py: the run's folder (config, log, video, plots, summary)
- trackers.py: the tracker a station names
- ports.py: the link surface the pipeline uses (a Protocol) and the mission clock
- facade.py: Pipeline, which wires them and implements app.operator.OperatorControl
"""
from app.errors import PipelineError
from app.pipeline.facade import Pipeline
from app.pipeline.ports import MissionClock, PipelineLink
from app.pipeline.trackers import TRACKER_LOAD_ERRORS, build_tracker, nano_model_dir

__all__ = ["TRACKER_LOAD_ERRORS", "MissionClock", "Pipeline", "PipelineError", "PipelineLink", "build_tracker", "nano_model_dir"]
