"""The live pipeline: frames -> tracker -> follow controller -> flight link. The one place that joins the
tracker and flight packages (tests/test_architecture.py keeps it so); each unit is a module of its own:

- tracking.py: target selection, lock-on, frames -> tracker -> Observation
- control.py: the follow controller at a fixed rate (or per frame), the video-stall monitor, the lost action
- link_events.py: pilot takeover and link loss while following
- bookkeeping.py: capture-to-setpoint latency, frame rate, stale frames skipped
- engagement.py: starting and leaving follow, abort, the safe stop, the end-of-run action
- records.py: the run's folder (config, log, video, plots, summary)
- trackers.py: the tracker a station names
- ports.py: the link surface the pipeline uses (a Protocol), the tracker Protocol, the mission clock
- facade.py: Pipeline, which wires them and implements app.operator.OperatorControl
"""
from app.errors import PipelineError
from app.pipeline.engagement import Engagement
from app.pipeline.facade import Pipeline
from app.pipeline.ports import MissionClock, PipelineLink, Tracker
from app.pipeline.trackers import TRACKER_LOAD_ERRORS, build_tracker, nano_model_dir

__all__ = ["TRACKER_LOAD_ERRORS", "Engagement", "MissionClock", "Pipeline", "PipelineError", "PipelineLink", "Tracker",
           "build_tracker", "nano_model_dir"]
