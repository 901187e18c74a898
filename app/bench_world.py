"""`followme bench pipeline --world [--seconds S]`: the demo's closed loop at 1x (synthetic world + simulated
autopilot + the tracker), once with the world rendered on a thread of this process and once in its own process
(world.render_process), against track() timed alone on the same world's frames. Prints, per way of rendering:
frames dropped or passed over, capture-to-setpoint latency (median, p95), track() inside the loop against alone,
the per-stage timing and the setpoint rate with its p99 jitter - the figures behind `world.render_process`'s default.
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

from flight.sim.vehicle import VehicleTruth


def track_alone_ms(config: Any, tracker: Any, frames: int = 40) -> float | None:
    """Median track() time on pre-rendered frames of the world, nothing else running (the 'alone' figure)."""
    from app.world import SyntheticWorld

    world = SyntheticWorld(config.world, config.camera.model())
    truth = VehicleTruth(down_m=-config.mission.takeoff_alt_m, armed=True)
    rendered = [world.render(truth, i / 30.0) for i in range(frames)]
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
    return statistics.median(costs[3:]) if len(costs) > 3 else None  # the first calls warm up


def run_world_bench(seconds: float, overrides: dict[str, Any], out_root: Path) -> dict[str, Any]:
    from app.demo import demo_tracker
    from app.fly import load_station
    from app.preflight import run_preflight
    from app.simrun import run_world

    results: dict[str, Any] = {"seconds": seconds, "speedup": 1.0}
    for render_process in (False, True):
        ov = {**overrides, "world": {**overrides.get("world", {}), "render_process": render_process}}
        config, _ = load_station("demo", "demo", ov)
        run_preflight(config, allow_sim=True)
        tracker, name, _ = demo_tracker(config.tracker)
        results["tracker"] = name
        if "track_alone_ms" not in results:
            results["track_alone_ms"] = track_alone_ms(config, tracker)
        key = "render_process" if render_process else "render_thread"
        summary = run_world(config, out_root / key, tracker, seconds=seconds, speedup=1.0, land=False)
        timing = summary.get("timing") or {}
        st = summary.get("setpoint_timing") or {}
        frames = summary.get("frames") or 0
        dropped = (summary.get("frames_dropped") or 0) + (summary.get("frames_skipped_stale") or 0)
        inside = (timing.get("track_ms") or {}).get("median")
        alone = results["track_alone_ms"]
        results[key] = {
            "frames": frames,
            "frames_offered": frames + (summary.get("frames_dropped") or 0),
            "frames_dropped": summary.get("frames_dropped"),
            "frames_skipped_stale": summary.get("frames_skipped_stale"),
            "dropped_or_passed_over_frac": dropped / (frames + (summary.get("frames_dropped") or 0)) if frames else None,
            "latency_ms_median": summary.get("latency_ms_median"),
            "latency_ms_p95": summary.get("latency_ms_p95"),
            "track_ms_median": inside,
            "track_inside_vs_alone": inside / alone if inside and alone else None,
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


def _f(value: Any, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def print_world_bench(res: dict[str, Any]) -> None:
    print(f"closed-loop bench at 1x: tracker {res['tracker']}, {res['seconds']:g} s of following; track() alone "
          f"{_f(res['track_alone_ms'], '.1f')} ms (median)")
    for key in ("render_thread", "render_process"):
        r = res[key]
        print(f"  {key:<15} dropped+passed over {r['frames_dropped']}+{r['frames_skipped_stale']} of "
              f"{r['frames_offered']} ({_f(r['dropped_or_passed_over_frac'] and 100 * r['dropped_or_passed_over_frac'], '.1f')} %)  "
              f"latency median {_f(r['latency_ms_median'], '.1f')} p95 {_f(r['latency_ms_p95'], '.1f')} ms  "
              f"track {_f(r['track_ms_median'], '.1f')} ms ({_f(r['track_inside_vs_alone'], '.2f')}x alone)  "
              f"setpoints {_f(r['setpoint_hz'], '.2f')}/{_f(r['setpoint_configured_hz'], 'g')} Hz "
              f"p99 jitter {_f(r['setpoint_jitter_ms_p99'], '.1f')} ms")
        stages = "  ".join(f"{k[:-3]} {_f(v[0], '.1f')}/{_f(v[1], '.1f')}" for k, v in r["timing"].items())
        print(f"  {'':<15} stages median/p95 ms: {stages}")
    print(f"  lower p95 latency: {res['choice']}")


__all__ = ["print_world_bench", "run_world_bench", "track_alone_ms"]
