"""Re-acquisition on seeded synthetic episodes (issue 17's targets): the target hidden behind an occluder
(3-5 s), out of the frame (2-4 s), and hidden with a same-kind distractor in view; 30 fps.

`python -m tracker.eval.reacquire --episodes 20 --seed 0 [--json FILE]` prints, per scenario, the share of
episodes re-acquired within 2 s of the target being visible again, and the share with a wrong re-acquisition.
Each episode: track from the first frame's true box; declare LOST when the tracker's signal stays low for the
coast time; run the Reacquirer; take (auto) its first proposal and resume tracking with the original template.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from tracker.bench_tracker import passive_omp_wait
from tracker.config import TrackerConfigError
from tracker.eval.metrics import iou
from tracker.inference import SGDViTTracker
from tracker.loss_episodes import LOSS_SCENARIOS, LossEpisode
from tracker.reacquire import ReacquireConfig, Reacquirer
from tracker.types import BoxXYWH, TrackerError

logger = logging.getLogger(__name__)

FPS = 30.0
WITHIN_S = 2.0  # re-acquired this soon after the target is visible again (the target)
# The eval's loss rule: over the last COAST_S of tracking (the controller's default coast_s), the median score
# below LOST_SCORE, or the median verification below the target's own (its median before the first loss) less
# LOST_VERIFY_DROP, and at least LOST_VERIFY_MIN. A box left on the target's context still matches the
# template at about 0.55-0.6 with a confident score, so an absolute or score-only rule rarely lets go.
LOST_SCORE = 0.5
LOST_VERIFY_DROP = 0.12
LOST_VERIFY_MIN = 0.5
COAST_S = 0.5
HOLD_S = 1.0  # after a re-acquisition, follow on this long to see whether the track holds
ON_TARGET_IOU = 0.3  # a proposal on the target: IoU with its true box at least this, or its centre inside it


@dataclass
class EpisodeResult:
    scenario: str
    seed: int
    lost_s: float  # how long the target was out of view (less than half its box visible)
    declared_lost_frame: int | None  # when the loss rule fired (None: the tracker never let go)
    reacquired_frame: int | None  # first accepted proposal on the target once it was out of view
    early_recoveries: int  # accepted proposals on the target before it went out of view (after a false loss)
    reacquire_delay_s: float | None  # from the target visible again to that proposal (negative: before)
    within_2s: bool
    wrong_proposals: int  # accepted proposals not on the target
    held_after: float | None  # fraction of HOLD_S frames after the re-acquisition still on the target
    verification: float | None  # the accepted proposal's template check
    crops: int  # network runs: tracking steps and search crops
    search_ms: list[float]  # wall time of each search crop (SGDViTTracker.search)
    frames: int


def _on_target(box: BoxXYWH, truth: BoxXYWH | None, visible_frac: float) -> bool:
    if truth is None or visible_frac < 0.25:
        return False
    cx, cy = box.center
    inside = truth.x <= cx <= truth.x + truth.w and truth.y <= cy <= truth.y + truth.h
    return inside or float(iou(np.array([box.as_tuple()]), np.array([truth.as_tuple()]))[0]) >= ON_TARGET_IOU


def run_episode(tracker, scenario: str, seed: int, config: ReacquireConfig) -> EpisodeResult:
    """One episode with the default SGDViT tracker (or any tracker with search / resume)."""
    ep = LossEpisode(seed, scenario, fps=FPS)
    first = ep.frame(0)
    tracker.initialize(first.image, first.target_box)
    reacq = Reacquirer(tracker, config)
    search_ms: list[float] = []
    coast = round(COAST_S * FPS)
    end = min(ep.n_frames, ep.loss_end + round((WITHIN_S + 0.5) * FPS))
    window: list[tuple[float, float]] = []  # (score, verification) of the tracked frames, the last `coast`
    good_boxes, good_verif = [(0, first.target_box)], []
    declared = reacquired = None
    wrong, early, crops, verification, hold_until, hold_on, hold_n = 0, 0, 0, None, -1, 0, 0
    i = 0
    for i in range(1, end):
        f = ep.frame(i)
        t = i / FPS
        if reacq.active:
            proposal = reacq.step(f.image, t)
            crops += reacq.last_stats.crops
            search_ms.append(reacq.last_stats.elapsed_ms / max(reacq.last_stats.crops, 1))
            if proposal is None:
                continue
            reacq.accept(f.image, proposal)
            window.clear()
            if _on_target(proposal.box, f.target_box, f.target_visible_frac):
                if i < ep.loss_start:
                    early += 1
                elif reacquired is None:
                    reacquired, verification = i, proposal.verification
                    hold_until = i + round(HOLD_S * FPS)
            else:
                wrong += 1
                logger.info("%s seed %d frame %d: wrong proposal %s (v %.3f)", scenario, seed, i,
                            proposal.box, proposal.verification)
            continue
        r = tracker.track(f.image, t)
        crops += 1
        if reacquired is not None and i <= hold_until:
            hold_n += 1
            hold_on += r.box is not None and _on_target(r.box, f.target_box, f.target_visible_frac)
        if reacquired is not None and i >= hold_until:
            break
        # the target's own level: from the frames before the first loss (later ones may be on a wrong object)
        ref = float(np.nanmedian(good_verif)) if good_verif else math.nan
        floor = LOST_VERIFY_MIN if not math.isfinite(ref) else max(LOST_VERIFY_MIN, ref - LOST_VERIFY_DROP)
        if r.box is not None and r.score >= LOST_SCORE and not (r.verification < floor):
            good_boxes.append((i, r.box))
            if declared is None:
                good_verif.append(r.verification)
        window = (window + [(r.score if r.box is not None else 0.0, r.verification)])[-coast:]
        if len(window) < coast:
            continue
        med_score, med_verif = np.nanmedian(np.array(window), axis=0)
        if med_score < LOST_SCORE or med_verif < floor:
            declared = i if declared is None else declared
            window.clear()
            before = [gb for gb in good_boxes if gb[0] <= i - coast] or good_boxes
            last_i, last_box = before[-1]
            velocity = _velocity(before)
            reacq.start(last_box, (ep.width_px, ep.height_px), reference_verification=ref,
                        velocity_px_s=velocity, timestamp_s=last_i / FPS)
    delay = None if reacquired is None else (reacquired - ep.loss_end) / FPS
    return EpisodeResult(
        scenario, seed, round((ep.loss_end - ep.loss_start) / FPS, 3), declared, reacquired, early,
        None if delay is None else round(delay, 3),
        delay is not None and delay <= WITHIN_S, wrong,
        None if hold_n == 0 else round(hold_on / hold_n, 3),
        None if verification is None else round(verification, 3), crops, [round(v, 2) for v in search_ms], i + 1,
    )


def _velocity(good_boxes: list[tuple[int, BoxXYWH]], window_s: float = 0.5) -> tuple[float, float]:
    """Image velocity (px/s) of the target's centre over the last trusted boxes."""
    last_i = good_boxes[-1][0]
    recent = [(i, b) for i, b in good_boxes if i >= last_i - window_s * FPS]
    if len(recent) < 2 or recent[-1][0] == recent[0][0]:
        return (0.0, 0.0)
    (i0, b0), (i1, b1) = recent[0], recent[-1]
    dt = (i1 - i0) / FPS
    return ((b1.center[0] - b0.center[0]) / dt, (b1.center[1] - b0.center[1]) / dt)


def summarise(results: list[EpisodeResult]) -> dict:
    table = {}
    for scenario in LOSS_SCENARIOS:
        rs = [r for r in results if r.scenario == scenario]
        if not rs:
            continue
        delays = [r.reacquire_delay_s for r in rs if r.reacquire_delay_s is not None]
        table[scenario] = {
            "episodes": len(rs),
            "reacquired_within_2s_frac": round(sum(r.within_2s for r in rs) / len(rs), 3),
            "wrong_reacquisition_frac": round(sum(r.wrong_proposals > 0 for r in rs) / len(rs), 3),
            "never_declared_lost": sum(r.declared_lost_frame is None for r in rs),
            "lost_s_range": [min(r.lost_s for r in rs), max(r.lost_s for r in rs)],
            "delay_s_median": None if not delays else round(float(np.median(delays)), 3),
            "delay_s_max": None if not delays else round(max(delays), 3),
            "held_after_mean": _mean([r.held_after for r in rs]),
        }
    return table


def _mean(values: list[float | None]) -> float | None:
    vs = [v for v in values if v is not None]
    return None if not vs else round(float(np.mean(vs)), 3)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m tracker.eval.reacquire", description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20, help="episodes per scenario")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenario", action="append", choices=LOSS_SCENARIOS, help="only these (repeatable)")
    p.add_argument("--precision", default="bf16", choices=("bf16", "fp32"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a ReacquireConfig value, e.g. confirm_frames=4 (repeatable)")
    p.add_argument("--json", type=Path, help="write the episodes and the summary here")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1; got {args.episodes}")
    passive_omp_wait()
    try:
        config = ReacquireConfig.from_dict(_parse_set(args.set))
        tracker = SGDViTTracker(precision=args.precision)
        results = []
        t0 = time.perf_counter()
        for scenario in args.scenario or LOSS_SCENARIOS:
            for k in range(args.episodes):
                seed = args.seed * 1000 + k
                r = run_episode(tracker, scenario, seed, config)
                logger.info("%s", r)
                results.append(r)
        wall_s = time.perf_counter() - t0
    except (TrackerError, TrackerConfigError) as exc:
        print(f"reacquire: {exc}", file=sys.stderr)
        return 1
    table = summarise(results)
    print(f"{'scenario':<12} {'episodes':>8} {'within 2 s':>10} {'wrong':>6} {'never lost':>10} "
          f"{'lost s':>10} {'delay med':>9} {'held':>5}")
    for name, row in table.items():
        lo, hi = row["lost_s_range"]
        med = "-" if row["delay_s_median"] is None else f"{row['delay_s_median']:.2f}"
        held = "-" if row["held_after_mean"] is None else f"{row['held_after_mean']:.2f}"
        print(f"{name:<12} {row['episodes']:>8} {row['reacquired_within_2s_frac']:>10.2f} "
              f"{row['wrong_reacquisition_frac']:>6.2f} {row['never_declared_lost']:>10} "
              f"{f'{lo:.1f}-{hi:.1f}':>10} {med:>9} {held:>5}")
    crops = sum(r.crops for r in results)
    per_crop = [v for r in results for v in r.search_ms]
    crop_ms = {"median": round(float(np.median(per_crop)), 2), "p90": round(float(np.percentile(per_crop, 90)), 2)} \
        if per_crop else None
    print(f"wall {wall_s:.0f} s, {sum(r.frames for r in results)} frames, {crops} network runs; "
          f"search step per crop {crop_ms} ms ({tracker.precision}, torch threads {torch.get_num_threads()})")
    if args.json:
        args.json.write_text(json.dumps({
            "command": "python -m tracker.eval.reacquire " + " ".join(argv),
            "config": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()},
            "loss_rule": {"score_below": LOST_SCORE, "verification_below_own_median_less": LOST_VERIFY_DROP,
                          "verification_floor": LOST_VERIFY_MIN, "median_over_s": COAST_S},
            "fps": FPS, "wall_s": round(wall_s, 1), "summary": table,
            "search_ms_per_crop": crop_ms, "precision": tracker.precision, "torch_threads": torch.get_num_threads(),
            "episodes": [{**asdict(r), "search_ms": None} for r in results],
        }, indent=2) + "\n")
    return 0


def _parse_set(items: list[str]) -> dict:
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise TrackerConfigError(f"--set {item!r}: expected KEY=VALUE")
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        out[key.strip()] = parsed
    return out


if __name__ == "__main__":  # pragma: no cover
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    sys.exit(main(sys.argv[1:]))
