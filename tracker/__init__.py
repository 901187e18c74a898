"""SGDViT visual tracking: the network, the tracker, baselines, training and evaluation.

Knows nothing of drones; `app/` connects it to `flight/`.
"""
from __future__ import annotations

from tracker.types import BoxXYWH, Tracker, TrackerError, TrackResult

__all__ = ["BoxXYWH", "SGDViTTracker", "TrackResult", "Tracker", "TrackerError"]


def __getattr__(name: str):
    # Lazy so that `import tracker` stays cheap (no torch import) for tools that only need the types.
    if name == "SGDViTTracker":
        from tracker.inference import SGDViTTracker

        return SGDViTTracker
    raise AttributeError(f"module 'tracker' has no attribute {name!r}")
