"""The live pipeline: frames -> tracker -> follow controller -> flight link. The one place that joins the
tracker and flight packages (tests/test_architecture.py keeps it so); each unit is a module of its own
(docs/module_notes.md lists them, app.pipeline).
"""
from app.errors import PipelineError
from app.pipeline.engagement import Engagement
from app.pipeline.facade import Pipeline
from app.pipeline.ports import MissionClock, PipelineLink, Tracker
from app.pipeline.trackers import TRACKER_LOAD_ERRORS, build_tracker, nano_model_dir

__all__ = ["TRACKER_LOAD_ERRORS", "Engagement", "MissionClock", "Pipeline", "PipelineError", "PipelineLink", "Tracker",
           "build_tracker", "nano_model_dir"]
