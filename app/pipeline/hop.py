"""The hop detector of re-acquisition (app.pipeline.reacquire): a tracker box that jumps more than HOP_JUMP_SIZES
target sizes off the constant-velocity track of its last HOP_WINDOW_S is a hop onto something else; a `Hop`
remembers the track it left, the look-alike it is on (avoided by the search while known) and whether the box comes
back onto the track it left (a false alarm). Pure values and functions; the unit decides what a hop does, and
logs it (docs/module_notes.md, app.pipeline.reacquire).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from tracker.motion_gate import is_jump
from tracker.types import BoxXYWH

HOP_WINDOW_S = 0.5  # the hop detector's prediction: a constant-velocity fit of the tracker's boxes of this span
HOP_JUMP_SIZES = 0.25  # a hop: farther than this many target sizes from it (normal tracking: under 0.13, 99.9 % under
# 0.1 on the bench's episodes; a same-kind twin 5-8 m beside the target: 0.4-0.9)
HOP_ACCEL_SIZES_S2 = 4.0  # the gate widens by 0.5 a dt^2 over the time since the last box (frames dropped)
HOP_MIN_BOXES = 3  # the detector needs this many boxes within the window
HOP_VERIFY_DROP = 0.35  # one frame's template check this far below the follow's own is not trusted (normal: > -0.22)
HOP_RECOVER_S = 1.0  # a hop is a false alarm when, this soon, the box is back on the track it left ...
HOP_RECOVER_FRAMES = 2  # ... for this many frames in a row
DECOY_KEEP_S = 2.0  # the look-alike the tracker hopped onto stays avoided this long after the tracker leaves it


def jumped(track: deque[tuple[float, BoxXYWH]], t_s: float, box: BoxXYWH) -> bool:
    """Whether `box` at capture `t_s` jumps off `track` [(capture s, box)], which is first trimmed to HOP_WINDOW_S."""
    while track and track[0][0] < t_s - HOP_WINDOW_S:
        track.popleft()
    if len(track) < HOP_MIN_BOXES:
        return False
    return is_jump(track, t_s, box, HOP_JUMP_SIZES, HOP_ACCEL_SIZES_S2)


@dataclass
class Hop:
    """The tracker hopped off the target at `t_s` (see the module docstring)."""

    t_s: float
    before: tuple[tuple[float, BoxXYWH], ...]  # the track it left (empty: hopped while lost, no false alarm)
    decoy: BoxXYWH | None = None  # the look-alike it is on (or was on, until left_s)
    left_s: float | None = None  # when the tracker left the look-alike
    back: list[tuple[float, BoxXYWH]] = field(default_factory=list)  # results in a row back on the track it left

    def avoid(self, t_s: float) -> tuple[BoxXYWH, ...]:
        """The look-alike's box, while it is known."""
        if self.decoy is None or (self.left_s is not None and t_s - self.left_s > DECOY_KEEP_S):
            return ()
        return (self.decoy,)

    def back_on_track(self, t_s: float, box: BoxXYWH, checks_as_the_target: bool) -> bool:
        """Whether the box is back on the track the hop left (a false alarm), for HOP_RECOVER_FRAMES frames;
        `checks_as_the_target`: its template check is the follow's own, near enough."""
        ok = (len(self.before) >= HOP_MIN_BOXES and t_s - self.t_s <= HOP_RECOVER_S and checks_as_the_target
              and not is_jump(self.before, t_s, box, HOP_JUMP_SIZES, 0.0))
        self.back = [*self.back, (t_s, box)] if ok else []
        return len(self.back) >= HOP_RECOVER_FRAMES

    def follow_decoy(self, t_s: float, box: BoxXYWH, on_it: bool) -> None:
        """The look-alike moves with the tracker's box until the tracker jumps off it or loses it (`on_it` False:
        its score under the threshold; a template check that wavers on it does not matter: it is not the target
        either way)."""
        if self.decoy is None or self.left_s is not None:
            return
        if on_it:
            self.decoy = box
        else:
            self.left_s = t_s


__all__ = ["DECOY_KEEP_S", "HOP_RECOVER_FRAMES", "HOP_RECOVER_S", "HOP_VERIFY_DROP", "Hop", "jumped"]
