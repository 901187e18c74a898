"""Helpers for the application's closed-loop sim tests: a small fast station config (oracle tracker, 320x180
frames, fixed speed-up), a fault script run against mission time, and checks on logs and setpoints.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app.config import config_dir, load
from app.pipeline import build_tracker
from app.recording import read_log
from app.run.simrun import run_world
from flight.control.checks import merge
from flight.sim.faults import parse_fault

SPEEDUP = 2.0

FAST = {
    "camera": {"width_px": 320, "height_px": 180},
    "tracker": {"name": "oracle"},
    "recording": {"video": False, "plots": False, "annotate_every_frame": False},
    "sim": {"speedup": SPEEDUP, "boot_delay_s": 0.2, "ekf_gps_delay_s": 0.5},
    "world": {"distractors": 2},
    "mission": {"takeoff_alt_m": 12.0},
}


@dataclass
class ScenarioResult:
    summary: dict
    records: list[dict]
    sim: Any
    pipe: Any
    events: dict = field(default_factory=dict)
    error: BaseException | None = None

    def states(self) -> list[tuple[str, str]]:
        return [(r["to"], r["reason"]) for r in self.records if r.get("type") == "state"]

    def state_names(self) -> list[str]:
        return [to for to, _ in self.states()]

    def frames(self) -> list[dict]:
        return sorted((r for r in self.records if r.get("type") == "frame"), key=lambda r: r["t_s"])


def station(overrides: dict | None = None) -> Any:
    return load(config_dir() / "demo.yaml", merge(FAST, overrides or {}))


Script = Callable[[Any, Any, float, dict], None]  # (pipeline, session, seconds since follow start, events)


def run_scenario(out: Path, seconds: float, overrides: dict | None = None, script: Script | None = None,
                 stall: Callable[[float], float] | None = None, land: bool = False,
                 faults: tuple[str, ...] = (), speedup: float = SPEEDUP) -> ScenarioResult:
    """Run the closed loop; `script` is called ~every 20 ms of wall time once following has started; `faults`
    are the simulated autopilot's scheduled faults ('AT_S:KIND[:ARG]', flight.sim.faults.parse_fault)."""
    config = station(overrides)
    tracker = build_tracker(config.tracker)
    holder: dict = {}
    events: dict = {}
    stop = threading.Event()

    def on_pipeline(pipe: Any, session: Any, world: Any) -> None:
        holder.update(pipe=pipe, session=session, world=world)
        if script is None:
            return

        def watcher() -> None:
            while not stop.is_set():
                t0 = pipe.follow_started_mission_s
                if t0 is not None:
                    try:
                        script(pipe, session, pipe.clock() - t0, events)
                    except Exception as exc:  # noqa: BLE001 - surfaced by the test through `events`
                        events.setdefault("script_errors", []).append(repr(exc))
                time.sleep(0.02)

        threading.Thread(target=watcher, name="scenario", daemon=True).start()

    error = None
    summary: dict = {}
    try:
        sim_overrides = {"faults": tuple(parse_fault(text) for text in faults)} if faults else None
        summary = run_world(config, out, tracker, seconds=seconds, speedup=speedup, on_pipeline=on_pipeline,
                            stall=stall, land=land, sim_overrides=sim_overrides)
    except Exception as exc:  # noqa: BLE001 - some scenarios expect the run to fail; the test checks which
        error = exc
    finally:
        stop.set()
    pipe = holder.get("pipe")
    if pipe is not None and not summary:
        summary = pipe.summary
    records = read_log(out / "log.jsonl") if (out / "log.jsonl").exists() else []
    return ScenarioResult(summary, records, holder.get("session").sim if holder.get("session") else None, pipe,
                          events, error)


def setpoint_violations(sim: Any, config: Any) -> list[str]:
    """Every setpoint the simulated autopilot received, against the station's limits (body-frame velocity)."""
    link = config.link
    follow = config.follow_config().limits
    max_fwd = min(link.max_forward_m_s, follow.max_forward_m_s) + 1e-6
    max_back = min(link.max_backward_m_s, follow.max_backward_m_s) + 1e-6
    max_lat = min(link.max_lateral_m_s, follow.max_lateral_m_s) + 1e-6
    max_vert = link.max_vertical_m_s + 1e-6
    max_yaw = math.radians(min(link.max_yawspeed_deg_s, follow.max_yaw_rate_deg_s)) + 1e-6
    bad = []
    for rec in sim.setpoints:
        f = rec.fields
        vx, vy, vz = f.get("vx"), f.get("vy"), f.get("vz")
        yr = f.get("yaw_rate")
        values = [v for v in (vx, vy, vz, yr) if v is not None]
        if not all(math.isfinite(v) for v in values):
            bad.append(f"non-finite setpoint {f}")
            continue
        if rec.frame in (8, 9):  # MAV_FRAME_BODY_NED / BODY_OFFSET_NED: vx forward, vy right
            if vx is not None and not (-max_back <= vx <= max_fwd):
                bad.append(f"forward {vx}")
            if vy is not None and abs(vy) > max_lat:
                bad.append(f"lateral {vy}")
        elif vx is not None and vy is not None and math.hypot(vx, vy) > max(max_fwd, max_lat) * 1.5:
            bad.append(f"horizontal {vx},{vy}")
        if vz is not None and abs(vz) > max_vert:
            bad.append(f"vertical {vz}")
        if yr is not None and abs(yr) > max_yaw:
            bad.append(f"yaw rate {math.degrees(yr):.1f} deg/s")
    return bad


def command_violations(records: list[dict], config: Any) -> list[str]:
    """Every command in the flight log against the controller's and the link's limits."""
    link = config.link
    lim = config.follow_config().limits
    bad = []
    for r in records:
        c = r.get("command") if r.get("type") == "frame" else None
        if not c:
            continue
        if not (-min(lim.max_backward_m_s, link.max_backward_m_s) - 1e-6 <= c["forward_m_s"]
                <= min(lim.max_forward_m_s, link.max_forward_m_s) + 1e-6):
            bad.append(f"t={r['t_s']:.2f} forward {c['forward_m_s']}")
        if abs(c["right_m_s"]) > min(lim.max_lateral_m_s, link.max_lateral_m_s) + 1e-6:
            bad.append(f"t={r['t_s']:.2f} right {c['right_m_s']}")
        if abs(c["yawspeed_deg_s"]) > min(lim.max_yaw_rate_deg_s, link.max_yawspeed_deg_s) + 1e-6:
            bad.append(f"t={r['t_s']:.2f} yaw {c['yawspeed_deg_s']}")
        if abs(c["down_m_s"]) > max(lim.max_up_m_s, lim.max_down_m_s) + 1e-6:
            bad.append(f"t={r['t_s']:.2f} down {c['down_m_s']}")
    return bad
