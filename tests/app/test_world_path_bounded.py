"""A long flight keeps bounded memory: the target path drops points older than 120 s, with the same poses."""
from __future__ import annotations

from app.world import scene as world
from app.world.scene import TargetPath


def test_target_path_stays_bounded_and_unchanged(monkeypatch) -> None:
    pruned = TargetPath("zigzag", 5.0, 0.0, 0.0)
    times = [k * 0.033 for k in range(30_000)]  # 16.5 min at 30 fps
    poses = [pruned.at(t) for t in times]
    assert len(pruned._t) <= 2 * world._PATH_KEEP_STEPS + 1
    monkeypatch.setattr(world, "_PATH_KEEP_STEPS", 10**9)  # the whole path kept: the reference
    whole = TargetPath("zigzag", 5.0, 0.0, 0.0)
    assert [whole.at(t) for t in times] == poses
