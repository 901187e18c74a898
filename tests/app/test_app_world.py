"""The synthetic world: scripted target, ground truth, occlusions, the camera riding on the vehicle pose."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from app.config import WorldSection
from app.ingest import Frame, FrameMailbox
from app.world.scene import SyntheticWorld, TargetPath
from flight.control.types import CameraModel
from flight.sim.vehicle import VehicleTruth

CAM = CameraModel(width_px=160, height_px=90)


@pytest.fixture(scope="module")
def world() -> SyntheticWorld:
    cfg = WorldSection(seed=3, distractors=2, extent_m=120, px_per_m=4, occlusions=[{"start_s": 2.0, "duration_s": 1.0}],
                       leave_at_s=10.0)
    return SyntheticWorld(cfg, CAM)


def test_target_waits_until_released_then_follows_its_path(world: SyntheticWorld) -> None:
    before = world.target_pose(100.0)
    assert before.speed_m_s == 0.0 and before.north_m == pytest.approx(22.0)
    world.release_target(50.0)
    p1 = world.target_pose(51.0)
    assert math.hypot(p1.north_m - before.north_m, p1.east_m - before.east_m) == pytest.approx(3.0, rel=0.02)
    assert world.target_pose(52.5).visible is False  # occluded 2..3 s after release
    assert world.target_pose(53.5).visible is True
    assert world.target_pose(61.0).visible is False  # left for good at 10 s


def test_ground_truth_box_is_centred_when_looking_at_the_target(world: SyntheticWorld) -> None:
    truth = VehicleTruth(time_s=0.0, down_m=-12.0, armed=True)  # at home, looking north
    image, info = world.render(truth, sim_time_s=0.0)
    assert image.shape == (90, 160, 3) and image.dtype == np.uint8
    x, _y, w, _h = info["box"]
    assert abs((x + w / 2) / 160 - 0.5) < 0.05  # straight ahead
    assert info["range_m"] == pytest.approx(22.0) and abs(info["bearing_deg"]) < 1e-6
    turned = VehicleTruth(time_s=0.0, down_m=-12.0, armed=True, yaw_deg=20.0)  # turned right: target moves left
    _, info2 = world.render(turned, sim_time_s=0.0)
    assert info2["box"][0] < x and info2["bearing_deg"] == pytest.approx(-20.0)


def test_paths_are_deterministic_and_turn_as_scripted() -> None:
    a, b = TargetPath("loop", 3.0, 0.0, 0.0), TargetPath("loop", 3.0, 0.0, 0.0)
    assert a.at(30.0) == b.at(30.0)
    n, e, h = TargetPath("straight", 2.0, 0.0, 0.0, 90.0).at(10.0)
    assert (n, h) == (pytest.approx(0.0, abs=1e-9), 90.0) and e == pytest.approx(20.0)
    _, _, h_loop = a.at(10.0)
    assert (h_loop - 90.0) % 360 == pytest.approx(math.degrees(3.0 / 45.0) * 10.0, abs=0.5)


def test_mailbox_source_idle_distinguishes_stall_from_slow_consumer() -> None:
    box = FrameMailbox()
    assert box.source_idle_s() is None
    box.put(Frame(np.zeros((8, 8, 3), np.uint8), 0, 0.0, 0.0))
    time.sleep(0.05)
    assert box.source_idle_s() == 0.0  # a frame waits: the consumer is slow, the source is fine
    box.get(timeout_s=0.1)
    time.sleep(0.05)
    assert box.source_idle_s() >= 0.04  # nothing offered since: the source is idle
