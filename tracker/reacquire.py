"""Re-acquisition of a lost target: search a widening region and then the whole frame with the stored template,
and propose a candidate only when it has held for several frames in a row.
More in docs/module_notes.md (tracker.reacquire).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np

from tracker.config import TrackerConfigError
from tracker.inference import SearchHit
from tracker.motion_gate import box_size_px, overlaps, reach_px
from tracker.types import BoxXYWH, TrackerError

_INT_KEYS = {"crops_per_frame", "confirm_frames", "top_k", "rival_memory_frames"}


class SearchTracker(Protocol):
    """What the re-acquirer needs from a tracker (SGDViTTracker has it)."""

    def search(self, frame_bgr: np.ndarray, center_xy: tuple[float, float], target_wh: tuple[float, float],
               crop_scale: float = 1.0, top_k: int = 3) -> list[SearchHit]: ...

    def search_crop_px(self, target_wh: tuple[float, float], crop_scale: float = 1.0) -> float: ...

    def resume(self, frame_bgr: np.ndarray, box_xywh: BoxXYWH) -> None: ...


@dataclass(frozen=True)
class ReacquireConfig:
    """How the lost target is searched for and when a candidate is proposed."""

    crops_per_frame: int = 3  # search crops run per frame at most (the first always runs)
    budget_ms: float = 0.0  # wall-clock budget per frame for the crops (0 = crops_per_frame alone decides)
    confirm_frames: int = 3  # N: frames in a row a candidate must hold, at consistent positions, to be proposed
    score_min: float = 0.6  # a candidate's confidence (TrackResult.score scale) at least this
    verify_min: float = 0.6  # a candidate's template check (TrackResult.verification) at least this every frame
    verify_margin: float = 0.12  # to be proposed, its mean over the last N frames at least the target's own value
    # while it was tracked (start's reference_verification) minus this (and at least verify_min) ...
    far_verify_extra: float = 0.2  # ... plus this much more at half the frame's diagonal from the predicted position
    core_min: float = 0.7  # and the mean core check (central cells, SearchHit.core_verification) at least this
    # (plus the same distance extra): the full template window is 2/3 context, which a background can match
    rival_margin: float = 0.1  # a farther candidate must beat a nearer one by this; a new one a held one by this
    max_step_frac: float = 0.6  # a held candidate moves at most this times its size (max of w, h) per frame
    tile_step_frac: float = 0.5  # tile spacing, fraction of the search crop's side (its score map spans ~0.56)
    scales: tuple[float, ...] = (1.0,)  # crop sizes searched, relative to the last known target size
    top_k: int = 3  # candidates read from each crop's score map (best first, at least two cells apart)
    predict_horizon_s: float = 3.0  # the predicted position follows the last velocity for at most this long
    reach_base_sizes: float = 2.0  # reach: a candidate within this many target sizes of the predicted position ...
    reach_speed_sizes_s: float = 1.5  # ... plus this many per second lost (the target's largest plausible image
    # speed); needs step timestamps
    ambiguity_margin: float = 0.05  # a rival elsewhere within this of a candidate's template check: not proposed
    rival_memory_frames: int = 15  # rivals seen within this many frames count (the sweep sees a tile now and then)

    def __post_init__(self) -> None:
        ranges: dict[str, tuple[float, float]] = {
            "crops_per_frame": (1, 64), "budget_ms": (0.0, 1000.0), "confirm_frames": (1, 60),
            "score_min": (0.0, 1.0), "verify_min": (-1.0, 1.0), "verify_margin": (0.0, 2.0),
            "far_verify_extra": (0.0, 2.0), "core_min": (-1.0, 1.0), "rival_margin": (0.0, 2.0), "max_step_frac": (0.01, 10.0), "tile_step_frac": (0.1, 1.0),
            "top_k": (1, 16), "predict_horizon_s": (0.0, 60.0), "reach_base_sizes": (0.5, 100.0),
            "reach_speed_sizes_s": (0.0, 100.0), "ambiguity_margin": (0.0, 1.0), "rival_memory_frames": (1, 600),
        }
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "scales":
                _check_scales(value)
                continue
            lo, hi = ranges[f.name]
            integer = f.name in _INT_KEYS
            kind = (int,) if integer else (int, float)
            if isinstance(value, bool) or not isinstance(value, kind) or not math.isfinite(value):
                what = "an integer" if integer else "a number"
                raise TrackerConfigError(f"reacquire.{f.name}={value!r} must be {what} in [{lo}, {hi}]")
            if not lo <= value <= hi:
                raise TrackerConfigError(f"reacquire.{f.name}={value} is out of range; allowed [{lo}, {hi}]")

    @classmethod
    def from_dict(cls, values: dict) -> ReacquireConfig:
        """From a YAML mapping: unknown keys are errors; `scales` may be a list."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise TrackerConfigError(f"unknown reacquire keys {unknown}; allowed: {sorted(known)}")
        kw = dict(values)
        if isinstance(kw.get("scales"), list):
            kw["scales"] = tuple(kw["scales"])
        return cls(**kw)


def _check_scales(value: object) -> None:
    ok = isinstance(value, tuple) and 1 <= len(value) <= 4 and all(
        not isinstance(s, bool) and isinstance(s, (int, float)) and 0.25 <= s <= 4.0 for s in value)
    if not ok:
        raise TrackerConfigError(f"reacquire.scales={value!r} must be 1 to 4 numbers, each in [0.25, 4.0]")


@dataclass(frozen=True)
class Proposal:
    """A candidate that has held for `frames_held` frames in a row: where the lost target is thought to be."""

    box: BoxXYWH
    score: float  # the tracker's confidence at the candidate, this frame
    verification: float  # its template check against the ORIGINAL template, mean over the last confirm_frames
    frames_held: int
    distance_px: float  # from the predicted position
    steps: int  # frames since start()


@dataclass(frozen=True)
class StepStats:
    """What the last step() did: for logs and the frame-budget check."""

    crops: int
    elapsed_ms: float
    sweep: int  # index of the current widening sweep (0 = the last position alone)
    ring_max: int  # its radius in tiles (-1 = the whole frame)
    ambiguous: bool = False  # a held candidate was not proposed: a rival matches about as well


def sweep_rings(full_ring: int) -> Iterator[int]:
    """The widening schedule, in tile rings: 0, 1, 2, 4, 8, ... up to the ring that covers the frame, then again."""
    while True:
        ring = 0
        while ring < full_ring:
            yield ring
            ring = 1 if ring == 0 else ring * 2
        yield full_ring


def tile_centres(center_xy: tuple[float, float], frame_wh: tuple[int, int], step_px: float,
                 ring_max: int) -> list[tuple[float, float]]:
    """Crop centres on a grid of spacing `step_px` anchored at `center_xy`, within `ring_max` grid steps of it
    (Chebyshev), nearest first, moved into the frame and de-duplicated."""
    width, height = frame_wh
    out: list[tuple[float, float]] = []
    seen: set[tuple[int, int]] = set()
    cells = [(i, j) for i in range(-ring_max, ring_max + 1) for j in range(-ring_max, ring_max + 1)]
    cells.sort(key=lambda c: (max(abs(c[0]), abs(c[1])), c[0] ** 2 + c[1] ** 2))
    for i, j in cells:
        x = min(max(center_xy[0] + i * step_px, 0.0), float(width))
        y = min(max(center_xy[1] + j * step_px, 0.0), float(height))
        key = (round(x / max(step_px * 0.25, 1.0)), round(y / max(step_px * 0.25, 1.0)))
        if key not in seen:
            seen.add(key)
            out.append((x, y))
    return out


def rings_to_cover(center_xy: tuple[float, float], frame_wh: tuple[int, int], step_px: float) -> int:
    """The ring count whose tiles reach every corner of the frame from `center_xy`."""
    far = max(abs(center_xy[0]), abs(frame_wh[0] - center_xy[0]), abs(center_xy[1]), abs(frame_wh[1] - center_xy[1]))
    return max(1, math.ceil(far / step_px))


@dataclass
class _Candidate:
    box: BoxXYWH
    score: float
    verification: float  # this frame's
    frames_held: int
    seen_step: int
    recent: tuple[tuple[float, float], ...]  # (verification, core verification) of the last confirm_frames frames

    @property
    def mean_verification(self) -> float:
        return sum(v for v, _ in self.recent) / len(self.recent)

    @property
    def mean_core(self) -> float:
        return sum(c for _, c in self.recent) / len(self.recent)


def _centre_dist(a: BoxXYWH, b: BoxXYWH | tuple[float, float]) -> float:
    bx, by = b.center if isinstance(b, BoxXYWH) else b
    ax, ay = a.center
    return math.hypot(ax - bx, ay - by)


class Reacquirer:
    """The search for a lost target, one step() per frame; see the module docstring."""

    def __init__(self, tracker: SearchTracker, config: ReacquireConfig | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.tracker = tracker
        self.config = config or ReacquireConfig()
        self._clock = clock
        self._active = False
        self.crop_ms = math.nan  # running mean cost of one search crop
        self._watch_turn = False  # whether the last step's first free crop watched the predicted neighbourhood
        self.last_stats = StepStats(0, 0.0, 0, 0)

    @property
    def active(self) -> bool:
        return self._active

    def start(self, last_box: BoxXYWH | tuple[float, float, float, float], frame_size: tuple[int, int],
              reference_verification: float | None = None,
              velocity_px_s: tuple[float, float] = (0.0, 0.0), timestamp_s: float | None = None,
              predict: Callable[[float], tuple[float, float]] | None = None) -> None:
        """Begin searching: `last_box` is the target's last trusted box, `frame_size` (width, height) in pixels,
        `reference_verification` its template check while it was tracked (tightens the acceptance),
        `velocity_px_s` its last image velocity (moves the predicted position; needs step timestamps).
        `predict`, where given, replaces that straight line: the target's expected centre (px) at a step's
        timestamp (the application's, which knows how the camera itself turns)."""
        box = BoxXYWH.from_any(last_box)
        if not (box.w > 0 and box.h > 0 and all(math.isfinite(v) for v in box.as_tuple())):
            raise TrackerError(f"reacquire: last_box {box} must be finite with w, h > 0")
        width, height = (int(v) for v in frame_size)
        if width < 8 or height < 8:
            raise TrackerError(f"reacquire: frame_size {frame_size} must be at least 8x8 px")
        self._box = box
        self._frame_wh = (width, height)
        self._ref = reference_verification if reference_verification is not None and math.isfinite(
            reference_verification) else None
        self._velocity = (float(velocity_px_s[0]), float(velocity_px_s[1]))
        self._t0 = timestamp_s
        self._predict = predict
        self._steps = 0
        self._candidate: _Candidate | None = None
        self._sweep = -1
        self._queue: list[tuple[float, float, float]] = []  # (x, y, scale) still to search in this sweep
        self._near: list[tuple[float, float, float]] = []  # the watch on the predicted neighbourhood, still to do
        self._rings = None
        self._ring_max = 0
        self._predicted = box.center
        self._reach = math.inf
        self._rivals: list[tuple[int, BoxXYWH, float]] = []  # (step, box, verification) of hits seen lately
        self._avoid: tuple[BoxXYWH, ...] = ()
        self._active = True

    def stop(self) -> None:
        self._active = False

    def verify_threshold(self, box: BoxXYWH) -> float:
        """The mean template check a candidate at `box` needs to be proposed: verify_min, raised to the target's
        own value less verify_margin, plus up to far_verify_extra with the distance from the predicted position."""
        cfg = self.config
        base = cfg.verify_min if self._ref is None else max(cfg.verify_min, self._ref - cfg.verify_margin)
        return base + self._far_extra(box)

    def _far_extra(self, box: BoxXYWH) -> float:
        half_diag = 0.5 * math.hypot(*self._frame_wh)
        return self.config.far_verify_extra * min(_centre_dist(box, self._predicted) / half_diag, 1.0)

    def predicted_center(self, timestamp_s: float | None = None) -> tuple[float, float]:
        """Where the target is expected: start()'s `predict`, or else the last centre moved by the last velocity
        (for predict_horizon_s); within the frame."""
        cx, cy = self._box.center
        if timestamp_s is None or self._t0 is None:
            return cx, cy
        if self._predict is not None:
            px, py = self._predict(timestamp_s)
        else:
            dt = min(max(timestamp_s - self._t0, 0.0), self.config.predict_horizon_s)
            px, py = cx + self._velocity[0] * dt, cy + self._velocity[1] * dt
        if not (math.isfinite(px) and math.isfinite(py)):
            px, py = cx, cy
        width, height = self._frame_wh
        return min(max(px, 0.0), float(width)), min(max(py, 0.0), float(height))

    def reach_at(self, timestamp_s: float | None) -> float:
        """How far (px) from the predicted position a candidate may be at `timestamp_s` (inf without times)."""
        if timestamp_s is None or self._t0 is None:
            return math.inf
        cfg = self.config
        return reach_px(box_size_px(self._box), timestamp_s - self._t0, cfg.reach_base_sizes, cfg.reach_speed_sizes_s)

    def within_reach(self, box: BoxXYWH, timestamp_s: float | None) -> bool:
        """Whether a target lost at start() could be at `box` by `timestamp_s` (see the module docstring)."""
        return _centre_dist(box, self.predicted_center(timestamp_s)) <= self.reach_at(timestamp_s)

    # -- one frame -------------------------------------------------------------------------------------------
    def step(self, frame_bgr: np.ndarray, timestamp_s: float | None = None,
             avoid: tuple[BoxXYWH, ...] | list[BoxXYWH] = ()) -> Proposal | None:
        """Spend this frame's search budget; a Proposal when a candidate has held for confirm_frames frames
        (and on every later frame it still holds, so a confirm prompt can follow it). `avoid`: boxes of objects
        known not to be the target, this frame."""
        if not self._active:
            raise TrackerError("reacquire: step() called before start() (or after stop() / accept())")
        cfg = self.config
        t_start = self._clock()
        self._steps += 1
        self._predicted = self.predicted_center(timestamp_s)
        self._reach = self.reach_at(timestamp_s)
        self._avoid = tuple(avoid)
        wh = (self._box.w, self._box.h)
        crops = 0
        held: _Candidate | None = None
        found: list[SearchHit] = []
        cand = self._candidate
        # a candidate that has held confirm_frames and still cannot be proposed is followed every other step only:
        # with room for one crop a frame it would otherwise take every crop while the target is elsewhere
        rest = (cand is not None and cand.frames_held >= cfg.confirm_frames and cand.seen_step == self._steps - 1
                and not self._acceptable(cand))
        if rest:
            held = cand
        elif cand is not None:  # follow the candidate first: one crop centred on it
            hits = self._search(frame_bgr, cand.box.center, wh, 1.0)
            crops += 1
            limit = cfg.max_step_frac * max(cand.box.w, cand.box.h) * (self._steps - cand.seen_step)
            near = [h for h in hits if self._passes(h) and _centre_dist(h.box, cand.box) <= limit]
            found = [h for h in hits if self._passes(h) and not any(h is n for n in near)]  # others: rivals
            if near:
                h = max(near, key=lambda h: h.verification)
                recent = (cand.recent + ((h.verification, h.core_verification),))[-cfg.confirm_frames:]
                held = _Candidate(h.box, h.score, h.verification, cand.frames_held + 1, self._steps, recent)
            self._candidate = held
        # the sweep has left the predicted neighbourhood, and no candidate that could be proposed is held there
        watch = self._ring_max not in (0, 1) and (held is None or not self._acceptable(held))
        if watch:  # the watch and the sweep take turns at a step's first free crop (one a frame on a tight budget)
            self._watch_turn = not self._watch_turn
            watch = self._watch_turn
        while crops < cfg.crops_per_frame and self._within_budget(t_start, crops):
            x, y, scale = self._next_watch() if watch else self._next_tile()
            watch = False
            found += [h for h in self._search(frame_bgr, (x, y), wh, scale) if self._passes(h)]
            crops += 1
        if held is not None:
            found = [h for h in found if _centre_dist(h.box, held.box) > max(held.box.w, held.box.h)]
        self._rivals = [r for r in self._rivals if self._steps - r[0] < cfg.rival_memory_frames]
        self._rivals += [(self._steps, h.box, h.verification) for h in found]
        best = self._choose(found)
        if best is not None and (held is None or self._beats(best, held)):
            self._candidate = _Candidate(best.box, best.score, best.verification, 1, self._steps,
                                         ((best.verification, best.core_verification),))
        cand = self._candidate
        ambiguous = cand is not None and self._ambiguous(cand)
        self.last_stats = StepStats(crops, 1000.0 * (self._clock() - t_start), self._sweep, self._ring_max,
                                    ambiguous)
        if cand is None or cand.frames_held < cfg.confirm_frames or not self._acceptable(cand) or ambiguous:
            return None
        return Proposal(cand.box, cand.score, cand.mean_verification, cand.frames_held,
                        _centre_dist(cand.box, self._predicted), self._steps)

    def accept(self, frame_bgr: np.ndarray, proposal: Proposal) -> None:
        """Take the proposal: the tracker goes on from its box with the original template; the search ends."""
        self.tracker.resume(frame_bgr, proposal.box)
        self._active = False

    # -- helpers ---------------------------------------------------------------------------------------------
    def _search(self, frame: np.ndarray, center: tuple[float, float], wh: tuple[float, float],
                scale: float) -> list[SearchHit]:
        t = self._clock()
        hits = self.tracker.search(frame, center, wh, crop_scale=scale, top_k=self.config.top_k)
        ms = 1000.0 * (self._clock() - t)
        self.crop_ms = ms if not math.isfinite(self.crop_ms) else 0.8 * self.crop_ms + 0.2 * ms
        return hits

    def _within_budget(self, t_start: float, crops: int) -> bool:
        budget = self.config.budget_ms
        if crops == 0 or budget <= 0:
            return True
        spent_ms = 1000.0 * (self._clock() - t_start)
        return spent_ms + (self.crop_ms if math.isfinite(self.crop_ms) else 0.0) <= budget

    def _acceptable(self, cand: _Candidate) -> bool:
        """Held long enough is not all: the mean checks over the last confirm_frames must clear the thresholds."""
        if cand.mean_verification < self.verify_threshold(cand.box):
            return False
        # a tracker without a core check (NaN) is judged on the full one alone
        return not math.isfinite(cand.mean_core) or cand.mean_core >= self.config.core_min + self._far_extra(cand.box)

    def _passes(self, hit: SearchHit) -> bool:
        """A hit that may be the target: confident, matching the template, within reach, on no known other."""
        return (hit.score >= self.config.score_min and math.isfinite(hit.verification)
                and hit.verification >= self.config.verify_min
                and _centre_dist(hit.box, self._predicted) <= self._reach
                and not any(overlaps(hit.box, other) for other in self._avoid))

    def _ambiguous(self, cand: _Candidate) -> bool:
        """A rival seen lately, more than a target size from the candidate, matches within ambiguity_margin of the
        candidate's mean check: which one is the target is not known."""
        cfg = self.config
        apart = box_size_px(cand.box)
        for _, box, verification in self._rivals:
            if (_centre_dist(box, cand.box) > apart and not any(overlaps(box, o) for o in self._avoid)
                    and verification >= cand.mean_verification - cfg.ambiguity_margin):
                return True
        return False

    def _choose(self, hits: list[SearchHit]) -> SearchHit | None:
        """The best verification, unless a nearer hit (to the predicted position) is within rival_margin of it."""
        if not hits:
            return None
        top = max(h.verification for h in hits)
        close = [h for h in hits if h.verification >= top - self.config.rival_margin]
        return min(close, key=lambda h: _centre_dist(h.box, self._predicted))

    def _beats(self, new: SearchHit, held: _Candidate) -> bool:
        """A hit elsewhere replaces the held candidate with a clearly better template check, or a better one
        while the held candidate's is too low to be proposed."""
        if new.verification >= held.mean_verification + self.config.rival_margin:
            return True
        return not self._acceptable(held) and new.verification > held.mean_verification

    def _next_watch(self) -> tuple[float, float, float]:
        """While the sweep is farther out, one crop a frame cycles through the tiles within one ring of the
        predicted position (where an occluded target comes back): found there in a few frames, not a sweep."""
        if not self._near:
            for scale in self.config.scales:
                step = self.config.tile_step_frac * self.tracker.search_crop_px((self._box.w, self._box.h), scale)
                self._near += [(x, y, scale) for x, y in tile_centres(self._predicted, self._frame_wh, step, 1)]
        return self._near.pop(0)

    def _next_tile(self) -> tuple[float, float, float]:
        while not self._queue:
            self._new_sweep()
        return self._queue.pop(0)

    def _new_sweep(self) -> None:
        cfg = self.config
        wh = (self._box.w, self._box.h)
        steps = {s: cfg.tile_step_frac * self.tracker.search_crop_px(wh, s) for s in cfg.scales}
        full = max(rings_to_cover(self._predicted, self._frame_wh, st) for st in steps.values())
        if self._rings is None:
            self._rings = sweep_rings(full)
        ring = min(next(self._rings), full)
        self._sweep += 1
        self._ring_max = -1 if ring >= full else ring
        for scale, step in steps.items():
            r = min(ring, rings_to_cover(self._predicted, self._frame_wh, step))
            self._queue += [(x, y, scale) for x, y in tile_centres(self._predicted, self._frame_wh, step, r)]
