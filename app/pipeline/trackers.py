"""The tracker a station names (app.config.TrackerSection): SGDViT, NanoTrack, MIL, or the synthetic world's
ground truth (evaluation only). The NanoTrack folder comes from the station, --nano-model or the environment, else the one shipped.
"""
from __future__ import annotations

import os
from typing import Any

from app.config import TrackerSection
from app.eval_oracle import OracleTracker
from tracker.baselines import NANO_MODEL_ENV, SHIPPED_NANO_MODEL_DIR, make_tracker
from tracker.types import Tracker, TrackerError

# what building a tracker raises when its weights, model files or libraries are missing or broken
TRACKER_LOAD_ERRORS: tuple[type[Exception], ...] = (TrackerError, OSError, ImportError, ValueError, RuntimeError)
NANO_MODEL_SETTINGS = (f"tracker.nano_model_dir in the station file, --nano-model DIR or ${NANO_MODEL_ENV} (none of "
                       "them: the NanoTrack v2 shipped with the package)")


def nano_model_dir(configured: str | None = None) -> str:
    """The NanoTrack model folder: the station's (or --nano-model's) setting, else $FOLLOWME_NANO_MODEL, else the
    NanoTrack v2 the package ships (tracker/weights/nanotrack_v2)."""
    return configured or os.environ.get(NANO_MODEL_ENV) or str(SHIPPED_NANO_MODEL_DIR)


def set_tracking_threads(section: TrackerSection) -> int | None:
    """Apply the section's `threads` to the library its tracker computes with (process-wide); the value set, or
    None when the section leaves the library's own choice."""
    if section.threads is None or section.name == "oracle":
        return None
    if section.name == "sgdvit":
        import torch

        torch.set_num_threads(section.threads)
    else:
        import cv2

        cv2.setNumThreads(section.threads)
    return section.threads


def build_tracker(section: TrackerSection) -> Tracker:
    """The tracker named by the section (raises with a clear message if weights or the model folder are missing),
    with the section's tracking threads applied."""
    set_tracking_threads(section)
    if section.name == "oracle":
        return OracleTracker()
    if section.name == "sgdvit":
        kwargs: dict[str, Any] = {"device": section.device, "precision": section.precision,
                                  **section.postprocess}
        if section.checkpoint:
            kwargs["checkpoint"] = section.checkpoint
        from tracker.inference import SGDViTTracker  # torch (~1.5 s): only when the station picks SGDViT

        return SGDViTTracker(**kwargs)

    if section.name == "nano":
        return make_tracker("nano", model_dir=nano_model_dir(section.nano_model_dir))
    return make_tracker(section.name)
