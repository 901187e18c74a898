"""`followme bench pipeline --world [--seconds S]`: the demo's closed loop at 1x (synthetic world + simulated
autopilot + the tracker), once with the world rendered on a thread of this process and once in its own process
(world.render_process), against track() and the world's render timed alone on the same frames. Prints, per way
of rendering: frames dropped or passed over, capture-to-setpoint latency (median, p95), track() inside the loop
against alone, the per-stage timing and the setpoint rate with its p99 jitter - the figures behind
`world.render_process`'s default. More in docs/module_notes.md (app.bench.world).
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

from app.preflight import run_preflight
from app.run.demo import demo_tracker
from app.run.fly import load_station
from app.run.simrun import WORLD_FPS, run_world
from app.world.scene import SyntheticWorld
from flight.sim.vehicle import VehicleTruth


def _rendered_alone(config: Any, frames: int) -> tuple[Any, list[tuple[Any, dict]], list[float]]:
    """The world, `frames` of its view from the lock-on pose (the target waiting to be released) and each render's
    time in ms, nothing else running."""
    world = SyntheticWorld(config.world, config.camera.model())
    truth = VehicleTruth(down_m=-config.mission.takeoff_alt_m, armed=True)
    rendered, costs = [], []
    for i in range(frames):
        started = time.perf_counter()
        rendered.append(world.render(truth, i / 30.0))
        costs.append((time.perf_counter() - started) * 1000.0)
    return world, rendered, costs


def render_alone_ms(config: Any, frames: int = 60) -> float:
    """Median time of one world render (the demo's camera at the lock-on pose), nothing else running."""
    return statistics.median(_rendered_alone(config, frames)[2][3:])  # the first renders warm up


def track_alone_ms(config: Any, tracker: Any, frames: int = 40, frame_rate_hz: float | None = None) -> float | None:
    """Median track() time on pre-rendered frames of the world, nothing else running (the 'alone' figure):
    back to back, or with `frame_rate_hz` one call per frame period (idle in between, as in the loop)."""
    world, rendered, _ = _rendered_alone(config, frames)
    image, info = rendered[0]
    box = info["box"] or [world.camera.width_px * 0.45, world.camera.height_px * 0.45, 20, 20]
    if hasattr(tracker, "observe_truth"):
        tracker.observe_truth(info)
    tracker.initialize(image, tuple(box))
    costs = []
    for image, info in rendered[1:]:
        if hasattr(tracker, "observe_truth"):
            tracker.observe_truth(info)
        started = time.perf_counter()
        tracker.track(image)
        costs.append((time.perf_counter() - started) * 1000.0)
        if frame_rate_hz:
            time.sleep(max(0.0, started + 1.0 / frame_rate_hz - time.perf_counter()))
    return statistics.median(costs[3:]) if len(costs) > 3 else None  # the first calls warm up


def _alone_both_ways(config: Any, tracker: Any) -> tuple[float | None, float | None]:
    """track() alone (back to back, at the video's frame rate), ms."""
    return track_alone_ms(config, tracker), track_alone_ms(config, tracker, frame_rate_hz=WORLD_FPS)


def _ratio(inside: float | None, alone: list[float | None]) -> float | None:
    known = [a for a in alone if a]
    return inside / statistics.mean(known) if inside and known else None


def run_world_bench(seconds: float, overrides: dict[str, Any], out_root: Path) -> dict[str, Any]:
    results: dict[str, Any] = {"seconds": seconds, "speedup": 1.0}
    for render_process in (False, True):
        ov = {**overrides, "world": {**overrides.get("world", {}), "render_process": render_process}}
        config, _ = load_station("demo", "demo", ov)
        run_preflight(config, allow_sim=True)
        tracker, name, _ = demo_tracker(config.tracker)
        results["tracker"] = name
        if "render_alone_ms" not in results:
            results["render_alone_ms"] = render_alone_ms(config)
        key = "render_process" if render_process else "render_thread"
        before = _alone_both_ways(config, tracker)
        summary = run_world(config, out_root / key, tracker, seconds=seconds, speedup=1.0, land=False)
        after = _alone_both_ways(config, tracker)
        timing = summary.get("timing") or {}
        st = summary.get("setpoint_timing") or {}
        frames = summary.get("frames") or 0
        dropped = (summary.get("frames_dropped") or 0) + (summary.get("frames_skipped_stale") or 0)
        inside = (timing.get("track_ms") or {}).get("median")
        results[key] = {
            "frames": frames,
            "frames_offered": frames + (summary.get("frames_dropped") or 0),
            "frames_dropped": summary.get("frames_dropped"),
            "frames_skipped_stale": summary.get("frames_skipped_stale"),
            "dropped_or_passed_over_frac": dropped / (frames + (summary.get("frames_dropped") or 0)) if frames else None,
            "latency_ms_median": summary.get("latency_ms_median"),
            "latency_ms_p95": summary.get("latency_ms_p95"),
            "track_ms_median": inside,
            # before and after the run: back to back, and at the video's frame rate
            "track_alone_ms": [before[0], after[0]],
            "track_alone_at_frame_rate_ms": [before[1], after[1]],
            "track_inside_vs_alone": _ratio(inside, [before[0], after[0]]),
            "track_inside_vs_alone_at_frame_rate": _ratio(inside, [before[1], after[1]]),
            "render_ms_median": summary.get("render_ms_median"),
            "setpoint_hz": st.get("achieved_hz"),
            "setpoint_configured_hz": st.get("configured_hz"),
            "setpoint_jitter_ms_p99": st.get("jitter_ms_p99"),
            "timing": {k: (v.get("median"), v.get("p95")) for k, v in timing.items()},
            "error": summary.get("error"),
        }
    thread, proc = results["render_thread"], results["render_process"]
    results["choice"] = ("render_process" if (proc["latency_ms_p95"] or 1e9) <= (thread["latency_ms_p95"] or 1e9)
                         else "render_thread")
    return results


def merge_overrides(base: dict[str, Any], extra: str | None) -> dict[str, Any]:
    """`base` with the station overrides of a benchmark's `--override JSON` merged in (section by section)."""
    import json

    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for key, value in (json.loads(extra) if extra else {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key].update(value)
        else:
            out[key] = value
    return out


def fmt(value: Any, spec: str) -> str:
    """`value` formatted by `spec`, or '-' when not measured (the closed-loop benches' tables)."""
    return "-" if value is None else format(value, spec)




def loop_line(r: dict[str, Any]) -> str:
    """One closed-loop run's control figures: setpoint rate and jitter, latency, track(), frames lost."""
    return (f"setpoints {fmt(r['setpoint_hz'], '.2f')} Hz (p99 jitter {fmt(r['setpoint_jitter_ms_p99'], '.1f')} ms)  "
            f"latency median {fmt(r['latency_ms_median'], '.1f')} p95 {fmt(r['latency_ms_p95'], '.1f')} ms  "
            f"track {fmt(r['track_ms_median'], '.1f')} ms  dropped {r['frames_dropped']}+{r['frames_skipped_stale']} stale")


def print_world_bench(res: dict[str, Any]) -> None:
    print(f"closed-loop bench at 1x: tracker {res['tracker']}, {res['seconds']:g} s of following; a world render "
          f"alone {fmt(res.get('render_alone_ms'), '.1f')} ms (median); track() alone before / after each run")
    for key, r in ((k, res[k]) for k in ("render_thread", "render_process")):
        lost = r["dropped_or_passed_over_frac"]
        stages = "  ".join(f"{k[:-3]} {fmt(v[0], '.1f')}/{fmt(v[1], '.1f')}" for k, v in r["timing"].items())
        alone = " / ".join(fmt(a, ".1f") for a in r["track_alone_ms"])
        paced = " / ".join(fmt(a, ".1f") for a in r["track_alone_at_frame_rate_ms"])
        print(f"  {key:<15} {loop_line(r)} of {r['frames_offered']} ({fmt(lost and 100 * lost, '.1f')} %), "
              f"configured {fmt(r['setpoint_configured_hz'], 'g')} Hz\n"
              f"  {'':<15} track inside {fmt(r['track_inside_vs_alone'], '.2f')}x alone back to back ({alone} ms), "
              f"{fmt(r['track_inside_vs_alone_at_frame_rate'], '.2f')}x alone at the frame rate ({paced} ms)\n"
              f"  {'':<15} stages median/p95 ms: {stages}")
    print(f"  lower p95 latency: {res['choice']}")


__all__ = ["fmt", "loop_line", "merge_overrides", "print_world_bench", "render_alone_ms", "run_world_bench",
           "track_alone_ms"]
