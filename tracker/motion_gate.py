"""Motion consistency of a track in the image: where a target can be, from its recent boxes.

Pure functions, shared by the hop detector (app/pipeline/reacquire.py: while following, a box whose centre lands
far from the constant-velocity prediction of the last boxes is not the target; the tracker has hopped onto
something else) and the re-acquisition search (tracker/reacquire.py: a candidate must lie within the target's
reach, a radius that grows with the time lost at the target's largest plausible image speed). The jump gate
widens over a gap in the frames by what a plausible image acceleration can add to the constant-velocity path. Distances are in
units of the target's size (the larger side of its last box), so one gate serves every range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from tracker.types import BoxXYWH

Track = Sequence[tuple[float, BoxXYWH]]  # (capture s, box), oldest first
MIN_FIT_SPAN_S = 0.1  # a velocity is fitted only over at least this span; less: the last centre is the prediction


def box_size_px(box: BoxXYWH) -> float:
    """The size the gates are measured in: the larger side of the box."""
    return max(box.w, box.h)


def predict_center(track: Track, t_s: float) -> tuple[float, float]:
    """The track's centre at `t_s`: a least-squares constant-velocity fit of its centres (the last centre when the
    track spans under MIN_FIT_SPAN_S). ValueError on an empty track."""
    if not track:
        raise ValueError("predict_center: empty track")
    t_last, last = track[-1]
    if t_last - track[0][0] < MIN_FIT_SPAN_S:
        return last.center
    ts = [t - t_last for t, _ in track]
    n = len(ts)
    t_mean = sum(ts) / n
    var = sum((t - t_mean) ** 2 for t in ts)
    out = []
    for axis in (0, 1):
        cs = [b.center[axis] for _, b in track]
        c_mean = sum(cs) / n
        slope = sum((t - t_mean) * (c - c_mean) for t, c in zip(ts, cs)) / var
        out.append(c_mean + slope * (t_s - t_last - t_mean))
    return out[0], out[1]


def jump_sizes(track: Track, t_s: float, box: BoxXYWH) -> float:
    """How far `box`'s centre lies from the track's prediction at `t_s`, in sizes of the track's last box."""
    px, py = predict_center(track, t_s)
    cx, cy = box.center
    return math.hypot(cx - px, cy - py) / max(box_size_px(track[-1][1]), 1.0)


def is_jump(track: Track, t_s: float, box: BoxXYWH, gate_sizes: float, accel_sizes_s2: float) -> bool:
    """Whether `box` is inconsistent with the track: farther from its prediction than `gate_sizes`, widened by
    what an image acceleration of `accel_sizes_s2` can add over the time since the track's last box
    (0.5 a dt^2: a gap in the frames)."""
    dt = max(0.0, t_s - track[-1][0])
    return jump_sizes(track, t_s, box) > gate_sizes + 0.5 * accel_sizes_s2 * dt * dt


def reach_px(size_px: float, elapsed_s: float, base_sizes: float, speed_sizes_s: float) -> float:
    """How far from its predicted position a target lost `elapsed_s` ago can be: `base_sizes` plus
    `speed_sizes_s` for every second lost, in sizes of `size_px`."""
    return size_px * (base_sizes + speed_sizes_s * max(elapsed_s, 0.0))


def overlaps(a: BoxXYWH, b: BoxXYWH, frac: float = 0.5) -> bool:
    """Whether two boxes are (nearly) the same place: centres within `frac` of the larger box's size."""
    (ax, ay), (bx, by) = a.center, b.center
    return math.hypot(ax - bx, ay - by) <= frac * max(box_size_px(a), box_size_px(b))
