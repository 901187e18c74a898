"""`followme bench reacquire --episodes 20 --seed 0`: re-acquisition end to end in the application. Each episode
is the demo's closed loop (synthetic world, simulated PX4 over MAVLink, the default SGDViT tracker, the whole
pipeline with `control.follow.lost.reacquire: auto`) in which, 4 s into the follow, the target is lost:
More in docs/module_notes.md (app.bench.reacquire).
"""
from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
from pathlib import Path
from typing import Any

from app.pipeline import build_tracker
from app.recording import read_log
from app.run.fly import load_station
from app.run.simrun import run_world
from app.summary import iou_xywh

LOSS_AT_S = 4.0  # path s (from the follow start) when the target is lost
WITHIN_S = 2.0  # the re-acquisition window from visible again
MIN_IOU = 0.3
HIDDEN_MAX_S = 5.0  # the longest loss drawn (occluder 3-5 s, out of frame 2-4 s)
FOLLOW_S = LOSS_AT_S + HIDDEN_MAX_S + WITHIN_S + 1.5  # every episode has its whole window (and 1.5 s to spare)
KINDS = ("occluder", "leave_frame", "distractor")


def episode_overrides(seed: int, kind: str) -> dict[str, Any]:
    """The station overrides of one seeded episode (see the module docstring)."""
    if kind not in KINDS:
        raise ValueError(f"episode kind must be one of {KINDS}; got {kind!r}")
    rng = random.Random(seed * 7919 + KINDS.index(kind))
    world: dict[str, Any] = {"seed": 100 + seed, "target_speed_m_s": 2.0, "distractors": 2}
    if kind == "leave_frame":
        world["look_away"] = [{"start_s": LOSS_AT_S, "duration_s": round(rng.uniform(2.0, 4.0), 2),
                               "yaw_deg": round(rng.choice((-1, 1)) * rng.uniform(65.0, 80.0), 1)}]
    else:
        hidden_s = round(rng.uniform(3.0, HIDDEN_MAX_S), 2)
        world["occlusions"] = [{"start_s": LOSS_AT_S, "duration_s": hidden_s}]
        if kind == "distractor":
            world["twins"] = [{"start_s": LOSS_AT_S, "duration_s": hidden_s + 3.0,
                               "right_m": round(rng.choice((-1, 1)) * rng.uniform(5.0, 8.0), 1)}]
    return {"world": world, "control": {"follow": {"lost": {"reacquire": "auto"}}}}


def analyse(records: list[dict], within_s: float = WITHIN_S) -> dict[str, Any]:
    """The episode's figures from its log (see the module docstring); times in mission s."""
    frames = sorted((r for r in records if r.get("type") == "frame"), key=lambda r: r["t_s"])
    started = next((i for i, f in enumerate(frames) if f.get("state") == "FOLLOWING"), None)
    out: dict[str, Any] = {"lost_s": None, "visible_again_s": None, "reacquired_s": None, "reacquired": False,
                           "wrong": False, "false_hops": 0}
    if started is None:
        return out
    frames = frames[started:]
    lost = next((i for i, f in enumerate(frames) if "truth_box" in f and f["truth_box"] is None), None)
    if lost is None:
        return out
    out["lost_s"] = frames[lost]["t_s"]
    start_s = frames[0]["t_s"]
    out["false_hops"] = sum(1 for r in records if r.get("event") == "tracker_hop"
                            and start_s <= r.get("t_s", -1.0) < out["lost_s"])  # the target was in view
    back = next((i for i in range(lost, len(frames)) if frames[i].get("truth_box") is not None), None)
    for f in frames[lost:]:
        if not _followed(f):
            continue
        on_target = iou_xywh(f["box"], f.get("truth_box"))
        if any(iou_xywh(f["box"], tb) >= MIN_IOU and iou_xywh(f["box"], tb) > on_target
               for tb in f.get("truth_twin_boxes") or []):
            out["wrong"] = True
    if back is None:
        return out
    t_back = out["visible_again_s"] = frames[back]["t_s"]
    hit = next((f["t_s"] for f in frames[back:] if _followed(f) and iou_xywh(f["box"], f.get("truth_box")) >= MIN_IOU),
               None)
    out["reacquired_s"] = None if hit is None else hit - t_back
    out["reacquired"] = hit is not None and hit - t_back <= within_s
    out["window_s"] = frames[-1]["t_s"] - t_back  # the run's time after the target was visible again
    decisions = [r for r in records if r.get("event") == "reacquire_decision"]
    out["proposals_taken"] = sum(1 for r in decisions if r.get("decision") == "accepted")
    return out


def _followed(frame: dict) -> bool:
    """The frame's box reached the controller while following."""
    return frame.get("state") == "FOLLOWING" and bool(frame.get("box")) and not frame.get("untrusted")


def run_episode(seed: int, kind: str, out_dir: Path, tracker_name: str | None = None,
                follow_s: float = FOLLOW_S, speedup: float = 1.0) -> dict[str, Any]:
    """One episode in the closed loop; its figures, with its log in `out_dir`."""
    overrides = episode_overrides(seed, kind)
    overrides["recording"] = {"video": False, "plots": False, "annotate_every_frame": False}
    if tracker_name:
        overrides["tracker"] = {"name": tracker_name}
    config, _ = load_station("demo", "demo", overrides)
    summary = run_world(config, out_dir, build_tracker(config.tracker), seconds=follow_s, speedup=speedup,
                        land=False)
    result = analyse(read_log(out_dir / "log.jsonl"))
    return {"seed": seed, "kind": kind, **result, "reacquire": summary.get("reacquire"),
            "frames_dropped": summary.get("frames_dropped"), "world": overrides["world"]}


def run_bench(episodes: int, seed: int, out_root: Path, tracker_name: str | None = None,
              echo: bool = True) -> dict[str, Any]:
    results = []
    for i in range(episodes):
        for kind in (KINDS[i % 2], "distractor"):
            res = run_episode(seed + i, kind, out_root / f"{kind}-{seed + i}", tracker_name)
            results.append(res)
            if echo:
                print(f"{kind:<12} seed {seed + i}: re-acquired {res['reacquired']} after "
                      f"{res['reacquired_s']} s, wrong {res['wrong']}", flush=True)
    loss = [r for r in results if r["kind"] != "distractor"]
    twin = [r for r in results if r["kind"] == "distractor"]
    return {"episodes": episodes, "seed": seed,
            "reacquired_within_2s_frac": sum(r["reacquired"] for r in loss) / max(len(loss), 1),
            "wrong_reacquisition_frac": sum(r["wrong"] for r in twin) / max(len(twin), 1),
            "false_hops": sum(r.get("false_hops", 0) for r in results),  # hop detector, target in view
            "following_s_before_loss": round(LOSS_AT_S * len(results), 1),
            "results": results}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme bench reacquire", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20, help="loss episodes, and as many distractor ones")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tracker", choices=["sgdvit", "nano", "mil"], help="default: the demo's (sgdvit)")
    parser.add_argument("--out", help="keep the runs here (default: a temp folder)")
    parser.add_argument("--json-out", help="write the figures as JSON to this file")
    args = parser.parse_args(argv)
    if not 1 <= args.episodes <= 500:
        parser.error("--episodes must be in 1..500")
    with tempfile.TemporaryDirectory(prefix="followme-reacquire-") as tmp:
        res = run_bench(args.episodes, args.seed, Path(args.out) if args.out else Path(tmp), args.tracker)
    print(f"re-acquired within {WITHIN_S:g} s of visible again: {res['reacquired_within_2s_frac']:.0%} "
          f"(target >= 90 %); wrong re-acquisition with a same-kind distractor: "
          f"{res['wrong_reacquisition_frac']:.0%} (target <= 5 %); hops flagged while the target was in view: "
          f"{res['false_hops']} in about {res['following_s_before_loss']:g} s of following")
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(res, indent=2, default=str), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
