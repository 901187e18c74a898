"""End to end against the real application (pipeline + simulated PX4 autopilot + synthetic world):

- a pymavlink ground-station client selects the target with MAV_CMD_CAMERA_TRACK_RECTANGLE, sees
  CAMERA_TRACKING_IMAGE_STATUS follow the moving target, survives a burst of garbage, and stops tracking with
  MAV_CMD_CAMERA_STOP_TRACKING;
- the web operator page in headless chromium: drag a box around the target, Follow, FOLLOWING, Abort, safe stop.
"""
from __future__ import annotations

import logging
import random
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as m

from app import config as station
from app.eval_oracle import OracleTracker
from app.gcs import GcsConfig, start_ground_station
from app.gcs.client import GcsClient
from app.pipeline import Pipeline
from app.run.simrun import WORLD_FPS, sim_session, takeoff_fn
from app.world.scene import SyntheticWorld, WorldSource

SPEEDUP = 2.0


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _truth_box_norm(world: SyntheticWorld, sim) -> tuple[float, float, float, float] | None:
    _, info = world.render(sim.truth())
    box = info.get("box")
    if box is None:
        return None
    w, h = world.camera.width_px, world.camera.height_px
    return (box[0] / w, box[1] / h, box[2] / w, box[3] / h)


@pytest.mark.timeout(240)
def test_ground_station_selects_follows_and_stops_the_target(tmp_path, caplog) -> None:
    config = station.load(station.station_path("demo"), overrides={
        "tracker": {"name": "oracle"},
        "target": {"box": None, "auto_follow": False},
        "mission": {"takeoff": True, "takeoff_alt_m": 5.0},
        "recording": {"video": False, "plots": False},
        "sim": {"speedup": SPEEDUP, "boot_delay_s": 0.2, "ekf_gps_delay_s": 0.5},
    })
    world = SyntheticWorld(config.world, config.camera.model())
    gcs_cfg = GcsConfig.from_dict({"mavlink": {"gcs_url": "udpin:127.0.0.1:0", "follow_on_track": True},
                                   "web": {"enabled": False}})
    with sim_session(config, SPEEDUP) as session:
        pipe = Pipeline(config, link=session.link, source=None, tracker=OracleTracker(), out_dir=tmp_path,  # type: ignore[arg-type]
                        time_scale=SPEEDUP, auto_box_from_truth=False)
        pipe.source = WorldSource(world, session.sim.truth, pipe.clock, SPEEDUP, fps=WORLD_FPS)
        pipe.sm.add_listener(lambda tr: tr.to_state.value == "FOLLOWING"
                             and world.release_target(session.sim.truth().time_s))
        gcs = start_ground_station(pipe, gcs_cfg)
        client = GcsClient(gcs.mavlink_address)
        stranger = GcsClient(gcs.mavlink_address, system_id=77)
        runner = threading.Thread(target=pipe.run, kwargs={
            "takeoff": takeoff_fn(session, config.mission.takeoff_alt_m), "end_action": "hold"}, daemon=True)
        runner.start()
        try:
            client.heartbeat()
            _wait(lambda: pipe.status().state == "AWAITING_TARGET" and pipe.latest_annotated_frame() is not None,
                  120.0, "take-off and the first frame")
            idle = client.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS", 5.0)
            assert idle is not None and idle.tracking_status == m.CAMERA_TRACKING_STATUS_FLAGS_IDLE

            # a foreign system id is ignored; an out-of-range rectangle is refused with the parameter
            stranger.track_rectangle(0.1, 0.1, 0.3, 0.3)
            assert stranger.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=0.5) is None
            client.track_rectangle(0.1, 0.1, 1.3, 0.3)
            ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE)
            assert ack.result == m.MAV_RESULT_DENIED and ack.result_param2 == 3
            assert pipe.status().state == "AWAITING_TARGET"

            box = _truth_box_norm(world, session.sim)
            assert box is not None, "the target is in view after take-off"
            x, y, w, h = box
            client.track_rectangle(x, y, x + w, y + h)
            ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=5.0)
            assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED, ack
            _wait(lambda: pipe.status().state == "FOLLOWING", 20.0, "FOLLOWING after TRACK_RECTANGLE")

            # the status stream follows the (moving) target; first skip the IDLE ones queued before lock-on
            first = client.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"
                                    and x.tracking_status & m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, 5.0)
            assert first is not None, "no ACTIVE tracking status after lock-on"
            errors, centres = [], []
            deadline = time.monotonic() + 4.0
            while time.monotonic() < deadline:
                for msg in client.poll(0.1):
                    if msg.get_type() != "CAMERA_TRACKING_IMAGE_STATUS":
                        continue
                    assert msg.tracking_status & m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
                    assert msg.tracking_mode == m.CAMERA_TRACKING_MODE_RECTANGLE
                    truth = _truth_box_norm(world, session.sim)
                    if truth is None:
                        continue
                    cx, cy = truth[0] + truth[2] / 2, truth[1] + truth[3] / 2
                    errors.append(max(abs(msg.point_x - cx), abs(msg.point_y - cy)))
                    centres.append((msg.point_x, msg.point_y))
            assert len(errors) >= 20, f"only {len(errors)} status messages in 4 s"
            assert sorted(errors)[len(errors) // 2] < 0.05, errors
            assert max(errors) < 0.2, errors
            moved = max(abs(a[0] - b[0]) + abs(a[1] - b[1]) for a in centres for b in centres)
            assert moved > 0.002, "the reported box never moved although the target drives"

            # garbage on the GCS link: the pipeline keeps running and following
            frames_before = pipe.frames_processed
            rng = random.Random(5)
            for _ in range(300):
                client.send_raw(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120))))
            _wait(lambda: pipe.frames_processed > frames_before + 10, 10.0, "frames after the garbage burst")
            assert pipe.status().state == "FOLLOWING"
            # the component runs in the ground-station process: a handler error would be logged there and reach
            # this process's log
            assert not [r for r in caplog.records if r.name.startswith("app.gcs") and r.levelno >= logging.ERROR]

            client.stop_tracking()
            ack = client.wait_ack(m.MAV_CMD_CAMERA_STOP_TRACKING, timeout_s=5.0)
            assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED
            _wait(lambda: pipe.status().state == "AWAITING_TARGET", 10.0, "AWAITING_TARGET after STOP_TRACKING")
            assert client.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"
                                   and x.tracking_status == m.CAMERA_TRACKING_STATUS_FLAGS_IDLE, 5.0) is not None
            _wait(lambda: session.link.state().flight_mode != "OFFBOARD", 10.0, "the vehicle out of OFFBOARD")
        finally:
            pipe.stop()
            runner.join(timeout=30.0)
            gcs.stop()
            client.close()
            stranger.close()
    assert not runner.is_alive()


@pytest.mark.timeout(240)
@pytest.mark.browser
def test_web_page_drives_the_real_pipeline(tmp_path) -> None:
    from tests.app.test_gcs_browser import CHROMIUM, LAUNCH_ARGS, _need_browser

    sync_playwright = _need_browser()
    config = station.load(station.station_path("demo"), overrides={
        "tracker": {"name": "oracle"},
        "target": {"box": None, "auto_follow": False},
        "mission": {"takeoff": True, "takeoff_alt_m": 5.0},
        "recording": {"video": False, "plots": False},
        "sim": {"speedup": SPEEDUP, "boot_delay_s": 0.2, "ekf_gps_delay_s": 0.5},
    })
    world = SyntheticWorld(config.world, config.camera.model())
    gcs_cfg = GcsConfig.from_dict({"mavlink": {"enabled": False}, "web": {"port": 0}})
    with sim_session(config, SPEEDUP) as session:
        pipe = Pipeline(config, link=session.link, source=None, tracker=OracleTracker(), out_dir=tmp_path,  # type: ignore[arg-type]
                        time_scale=SPEEDUP, auto_box_from_truth=False)
        pipe.source = WorldSource(world, session.sim.truth, pipe.clock, SPEEDUP, fps=WORLD_FPS)
        gcs = start_ground_station(pipe, gcs_cfg)
        runner = threading.Thread(target=pipe.run, kwargs={
            "takeoff": takeoff_fn(session, config.mission.takeoff_alt_m), "end_action": "hold"}, daemon=True)
        runner.start()
        try:
            with sync_playwright() as p:
                context = p.chromium.launch_persistent_context(
                    str(tmp_path / "profile"), executable_path=str(CHROMIUM), headless=True, args=LAUNCH_ARGS,
                    viewport={"width": 1000, "height": 700}, bypass_csp=True)
                context.set_default_timeout(60_000)
                page = context.pages[0] if context.pages else context.new_page()
                try:
                    page.goto(gcs.web_url)
                    page.wait_for_function("document.getElementById('st-state').textContent === 'AWAITING_TARGET'"
                                           " && document.getElementById('video').naturalWidth > 0")
                    box = _truth_box_norm(world, session.sim)
                    assert box is not None, "the target is in view after take-off"
                    bb = page.locator("#overlay").bounding_box()
                    x0, y0 = bb["x"] + bb["width"] * box[0], bb["y"] + bb["height"] * box[1]
                    x1 = bb["x"] + bb["width"] * (box[0] + box[2])
                    y1 = bb["y"] + bb["height"] * (box[1] + box[3])
                    page.mouse.move(x0, y0)
                    page.mouse.down()
                    page.mouse.move(x1, y1, steps=8)
                    page.mouse.up()
                    page.wait_for_function("document.getElementById('st-state').textContent === 'TRACKING'")
                    page.click("#btn-follow")
                    page.wait_for_function("document.getElementById('st-state').textContent === 'FOLLOWING'")
                    _wait(lambda: session.link.state().flight_mode == "OFFBOARD", 10.0, "OFFBOARD while following")
                    page.click("#btn-abort")
                    page.wait_for_function("document.getElementById('st-state').textContent === 'HOLDING'")
                    assert "safe stop" in page.text_content("#st-reason")
                    _wait(lambda: session.link.state().flight_mode != "OFFBOARD", 10.0, "the vehicle holding")
                finally:
                    context.close()
        finally:
            pipe.stop()
            runner.join(timeout=30.0)
            gcs.stop()
    assert not runner.is_alive()
