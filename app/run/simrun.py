"""Running the pipeline against the built-in simulated autopilot: speed-up calibration, sim + link start-up,
and the closed-loop synthetic-world session used by `followme demo` and the sim tests.

Clocking: the simulated autopilot runs `speedup` x wall time. The world renders frame k at sim time t0 + k/30
from the vehicle pose at that instant; the pipeline's mission clock is wall time x speedup, so the controller
sees simulated seconds. `speedup: auto` picks the largest speed-up at which the tracker + renderer keep up
with 30 simulated fps on this machine (measured before the sim starts), so the closed loop is the same on a
fast or a slow machine - only the wall time differs.
"""
from __future__ import annotations

import contextlib
import logging
import math
import statistics
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app import progress
from app.config import StationConfig
from app.pipeline import Pipeline
from app.priority import cpu_budget
from app.recording import annotate
from app.world.process import ProcessWorldSource
from app.world.scene import SyntheticWorld, VehiclePose, WorldSource, through_gimbal
from flight.link.connection import connect
from flight.sim.autopilot import SimAutopilot, SimConfig
from flight.sim.vehicle import VehicleTruth

log = logging.getLogger(__name__)

WORLD_FPS = 30.0


def calibrate_speedup(config: StationConfig, world: SyntheticWorld, tracker: Any, frames: int = 12,
                      margin: float = 1.6, render_in_loop: bool = True) -> tuple[float, dict]:
    """Time render + track + annotate on a few world frames; the speed-up at which 30 sim-fps keeps up.
    `render_in_loop=False` (the world renders in its own process): the render is timed but not counted."""
    sim_cfg = config.sim
    assert sim_cfg is not None
    truth = VehicleTruth(down_m=-config.mission.takeoff_alt_m, armed=True)
    costs = []
    renders = []
    box = None
    for i in range(frames):
        started = time.perf_counter()
        image, info = world.render(truth, 0.0)
        renders.append(time.perf_counter() - started)
        if not render_in_loop:
            started = time.perf_counter()
        if i == 0:
            box = info["box"] or [world.camera.width_px * 0.45, world.camera.height_px * 0.45, 20, 20]
            if hasattr(tracker, "observe_truth"):
                tracker.observe_truth(info)
            tracker.initialize(image, tuple(box))
            continue
        if hasattr(tracker, "observe_truth"):
            tracker.observe_truth(info)
        res = tracker.track(image)
        annotate(image, box=None if res.box is None else list(res.box.as_tuple()), score=res.score,
                 state="FOLLOWING", command={}, fps=30.0, latency_ms=30.0)
        costs.append(time.perf_counter() - started)
    cost_s = statistics.median(costs)
    wanted = (1.0 / WORLD_FPS) / (cost_s * margin)
    speedup = min(sim_cfg.max_speedup, max(sim_cfg.min_speedup, wanted))
    speedup = float(f"{speedup:.2f}")
    return speedup, {"frame_cost_ms_median": cost_s * 1000.0, "render_ms_median": statistics.median(renders) * 1000.0,
                     "render_in_loop": render_in_loop, "speedup_wanted": wanted, "speedup": speedup}


@dataclass
class SimSession:
    """A running simulated autopilot and a link connected to it."""

    sim: Any
    link: Any
    speedup: float
    extras: dict = field(default_factory=dict)


@contextlib.contextmanager
def sim_session(config: StationConfig, speedup: float, connect_timeout_s: float = 30.0,
                sim_overrides: dict | None = None) -> Iterator[SimSession]:
    """Start the simulated autopilot (config.link.autopilot personality) and connect the flight link to it.

    On exit: the link's safe stop (close), then the sim stops - also on exceptions.
    """
    sim_cfg = config.sim
    boot = sim_cfg.boot_delay_s if sim_cfg else 0.3
    ekf = sim_cfg.ekf_gps_delay_s if sim_cfg else 1.0
    kwargs: dict[str, Any] = {"autopilot": config.link.autopilot, "listen": ["udp:127.0.0.1:0"], "speedup": speedup,
                                  "boot_delay_s": boot, "ekf_gps_delay_s": ekf}
    if sim_cfg is not None and sim_cfg.gimbal:
        kwargs["params"] = ({"MNT_MODE_IN": 4, "MNT_MODE_OUT": 2} if config.link.autopilot == "px4"
                            else {"MNT1_TYPE": 1})
    kwargs.update(sim_overrides or {})
    sim = SimAutopilot(SimConfig(**kwargs))
    sim.start()
    link = None
    try:
        backend = config.link.backend or ("mavsdk" if config.link.autopilot == "px4" else "pymavlink")
        url = sim.url(backend=backend)
        link_cfg = config.link.link_config()
        # The sim's HEARTBEAT and telemetry rates are in simulated time: in slow motion they arrive further apart
        # in wall time, so the link's wall-clock loss detection is stretched by the same factor.
        link_cfg = link_cfg.with_overrides(link_loss_s=min(60.0, link_cfg.link_loss_s / min(1.0, speedup)),
                                           mode_change_timeout_s=min(60.0, 3.0 / min(1.0, speedup)))
        link = connect(url, autopilot=config.link.autopilot, backend=backend, config=link_cfg)
        link.wait_ready(timeout_s=connect_timeout_s)
        yield SimSession(sim=sim, link=link, speedup=speedup)
    finally:
        if link is not None:
            link.close()
        sim.stop()


def takeoff_fn(session: SimSession, alt_m: float) -> Callable[[], None]:
    def _takeoff() -> None:
        # timeouts are wall time; the sim climbs in sim time
        session.link.arm_and_takeoff(alt_m, timeout_s=max(60.0, 40.0 / session.speedup))

    return _takeoff


def wait_landed(session: SimSession, timeout_sim_s: float = 60.0) -> bool:
    """Wait (sim time) until the vehicle is on the ground; True when it landed."""
    started = time.monotonic()
    deadline = started + timeout_sim_s / session.speedup
    next_report = started + progress.LANDING_REPORT_S
    while time.monotonic() < deadline:
        truth = session.sim.truth()
        if not truth.in_air:
            log.info("landed after %.0f s", time.monotonic() - started)
            return True
        if time.monotonic() >= next_report:  # a landing takes tens of seconds: never silent
            next_report += progress.LANDING_REPORT_S
            log.info("landing: altitude %.1f m, %.0f s since the land command", -truth.down_m,
                     time.monotonic() - started)
        time.sleep(0.05)
    log.warning("not landed within %.0f simulated s of the land command", timeout_sim_s)
    return False


def run_world(config: StationConfig, out_dir: Path, tracker: Any, *, seconds: float,
              speedup: float | None = None, on_pipeline: Callable[[Any, SimSession, SyntheticWorld], None] | None = None,
              stall: Callable[[float], float] | None = None, land: bool | None = None,
              sim_overrides: dict | None = None, calibration: dict | None = None) -> dict:
    """The closed loop: synthetic world + simulated autopilot + the full pipeline; returns the summary."""
    assert config.world is not None, "a world: section is required"
    camera = config.camera.model()
    world = SyntheticWorld(config.world, camera)
    render_process = config.world.render_process
    cal = dict(calibration or {})
    if speedup is None:
        if config.sim is not None and config.sim.speedup != "auto":
            speedup = float(config.sim.speedup)
        else:
            speedup, cal = calibrate_speedup(config, world, tracker, render_in_loop=not render_process)
            budget = config.sim.wall_budget_s if config.sim is not None else None
            if budget is not None:
                # boot + take-off (~12 sim s) + the follow + landing (~12 sim s) within the wall budget; a tracker
                # too slow for that then drops frames, as it would on a slow companion computer
                needed = (seconds + 25.0 + config.mission.takeoff_alt_m) / budget
                if needed > speedup:
                    cal["speedup_for_wall_budget"] = needed
                    speedup = float(f"{min(config.sim.max_speedup, needed):.2f}")
                    cal["speedup"] = speedup
    log.info("simulation speed-up %.2f (%s)", speedup, cal or "configured")
    with sim_session(config, speedup, sim_overrides=sim_overrides) as session:
        extras = {"calibration": cal, "tracker": getattr(tracker, "name", type(tracker).__name__),
                  "cpu_budget": cpu_budget(render_process)}
        pipe = Pipeline(config, link=session.link, source=None, tracker=tracker, out_dir=out_dir,  # type: ignore[arg-type]
                        time_scale=speedup, auto_box_from_truth=True, extra_summary=lambda: extras)
        source = world_source(config, world, session, pipe.clock, speedup, stall)
        pipe.source = source

        def _release(tr: Any) -> None:
            if tr.to_state.value == "FOLLOWING":
                now_s = session.sim.truth().time_s
                world.release_target(now_s)
                if isinstance(source, ProcessWorldSource):
                    source.release_target(now_s)

        pipe.sm.add_listener(_release)
        if on_pipeline is not None:
            on_pipeline(pipe, session, world)
        takeoff = takeoff_fn(session, config.mission.takeoff_alt_m) if config.mission.takeoff else None
        action = config.mission.end_action if land is None else ("land" if land else "hold")
        summary = pipe.run(duration_s=seconds, takeoff=takeoff, end_action=action)
        if action == "land":
            summary["landed"] = wait_landed(session)
        summary["render_ms_median"] = source.stats().get("render_ms_median")
        summary["world_render_process"] = render_process
        summary["world_frames_dropped"] = source.stats().get("frames_dropped")
        summary["sim_setpoints"] = len(getattr(session.sim, "setpoints", []) or [])
        pipe.write_summary()
        return summary


def world_source(config: StationConfig, world: SyntheticWorld, session: SimSession, clock: Callable[[], float],
                 speedup: float, stall: Callable[[float], float] | None = None) -> Any:
    """The world's frame source: rendered in a child process (world.render_process, frames through shared
    memory) or on a thread of this one."""
    assert config.world is not None

    def truth() -> VehiclePose:  # the vehicle's pose; the camera through the gimbal the link reports
        return through_gimbal(session.sim.truth(), session.link.state().gimbal_pitch_deg)

    if config.world.render_process:
        return ProcessWorldSource(world, truth, clock, speedup, fps=WORLD_FPS, stall=stall)
    return WorldSource(world, truth, clock, speedup, fps=WORLD_FPS, stall=stall)


def finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


__all__ = ["WORLD_FPS", "SimSession", "calibrate_speedup", "run_world", "sim_session", "takeoff_fn", "wait_landed",
           "world_source"]
