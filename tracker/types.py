"""Types shared by every tracker in the project: boxes, results, the two-call tracker protocol.

Boxes are in pixels, top-left corner plus size, unless a name says otherwise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class TrackerError(Exception):
    """Bad input to a tracker or model (wrong frame, box, shape, dtype, checkpoint)."""


class DatasetError(TrackerError):
    """A dataset (training or evaluation) is missing, empty or malformed; the message names the file (and line)."""


MAX_LISTED_PROBLEMS = 12


def state_problems(given: dict, expected: dict, source: str = "checkpoint") -> list[str]:
    """Missing keys, unexpected keys and shape mismatches between two state dicts (anything with `.shape`)."""
    problems = []
    for key, value in given.items():
        if key not in expected:
            problems.append(f"unexpected key {key!r} with shape {list(value.shape)}: the model has no such entry")
        elif tuple(value.shape) != tuple(expected[key].shape):
            problems.append(f"key {key!r}: {source} shape {list(value.shape)} != model shape "
                            f"{list(expected[key].shape)}")
    for key, tensor in expected.items():
        if key not in given:
            problems.append(f"missing key {key!r}: model shape {list(tensor.shape)}, {source} shape absent")
    return problems


def raise_key_problems(what: str, problems: list[str]) -> None:
    """Raise one TrackerError listing `problems` (missing / unexpected keys, wrong shapes); nothing if none."""
    if not problems:
        return
    listed = problems[:MAX_LISTED_PROBLEMS]
    more = f"\n  ... and {len(problems) - len(listed)} more" if len(problems) > len(listed) else ""
    raise TrackerError(f"{what}: {len(problems)} problem(s):\n  " + "\n  ".join(listed) + more)


@dataclass(frozen=True)
class BoxXYWH:
    """Axis-aligned box in pixels: top-left x, y and width, height."""

    x: float
    y: float
    w: float
    h: float

    @property
    def center(self) -> tuple[float, float]:
        return self.x + self.w / 2.0, self.y + self.h / 2.0

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.x, self.y, self.w, self.h)

    @classmethod
    def from_any(cls, box: BoxXYWH | tuple[float, float, float, float] | list[float] | np.ndarray) -> BoxXYWH:
        if isinstance(box, BoxXYWH):
            return box
        values = [float(v) for v in box]
        if len(values) != 4:
            raise TrackerError(f"a box needs 4 values x,y,w,h; got {len(values)}: {values}")
        return cls(*values)


@dataclass(frozen=True)
class TrackResult:
    """One frame's tracking output.

    `box` is None when the frame failed (e.g. the network produced a non-finite value); `ok` says so.
    `score` is the tracker's confidence (see each tracker's docs for its range).
    `verification` is an independent check that the box still holds the selected target: the similarity of the
    box's features to the initial template's, in [-1, 1]; NaN where the tracker has none.
    """

    box: BoxXYWH | None
    score: float
    frame_index: int
    timestamp_s: float | None = None
    ok: bool = True
    reason: str = ""
    verification: float = math.nan


@runtime_checkable
class Tracker(Protocol):
    """The two-call contract every tracker (SGDViT, Nano, MIL) implements."""

    name: str

    def initialize(self, frame_bgr: np.ndarray, box_xywh: BoxXYWH | tuple[float, float, float, float]) -> None: ...

    def track(self, frame_bgr: np.ndarray, timestamp_s: float | None = None) -> TrackResult: ...
