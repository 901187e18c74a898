"""The shared-memory frame ring and the world rendered in a child process (no timings asserted)."""
from __future__ import annotations

import os
import threading
import time
from multiprocessing import shared_memory

import numpy as np
import pytest

from app.config import WorldSection
from app.frame_ring import FrameRing, FrameRingError
from app.world.process import ProcessWorldSource
from app.world.scene import SyntheticWorld
from flight.control.types import CameraModel
from flight.sim.vehicle import VehicleTruth


def _frame(value: int, shape=(6, 8, 3)) -> np.ndarray:
    return np.full(shape, value % 256, np.uint8)


def _exists(name: str) -> bool:
    try:
        shm = shared_memory.SharedMemory(name=name)
    except FileNotFoundError:
        return False
    shm.close()
    return True


def test_ring_write_read_and_wraparound() -> None:
    with FrameRing((6, 8, 3), slots=3) as ring:
        assert ring.written == 0
        for i in range(7):
            assert ring.write(_frame(i)) == i
        assert ring.written == 7
        # the last `slots` frames are there, older ones were lapped
        for i in (4, 5, 6):
            img = ring.read(i)
            assert img is not None and int(img[0, 0, 0]) == i
        for i in (0, 1, 2, 3):
            assert ring.read(i) is None
        assert ring.read(7) is None  # not written yet


def test_ring_read_is_a_copy_and_another_mapping_sees_it() -> None:
    with FrameRing((6, 8, 3), slots=2) as ring:
        ring.write(_frame(9))
        reader = FrameRing((6, 8, 3), slots=2, name=ring.name)
        try:
            img = reader.read(0)
            assert img is not None and int(img.max()) == 9
            ring.write(_frame(10))
            ring.write(_frame(11))  # laps frame 0
            assert int(img.max()) == 9  # our copy is unchanged
            assert reader.read(0) is None
            assert int(reader.read(2).max()) == 11
        finally:
            reader.close()
        assert _exists(ring.name)  # an attached reader never unlinks


def test_ring_rejects_wrong_shape_and_use_after_close() -> None:
    ring = FrameRing((6, 8, 3), slots=2)
    with pytest.raises(FrameRingError):
        ring.write(np.zeros((5, 8, 3), np.uint8))
    name = ring.name
    ring.close()
    ring.close()  # idempotent
    assert not _exists(name)
    with pytest.raises(FrameRingError):
        ring.write(_frame(1))
    with pytest.raises(FrameRingError):
        FrameRing((6, 8, 3), slots=1)


def test_ring_never_gives_a_torn_frame() -> None:
    """A writer hammering a 2-slot ring while a reader copies: every frame read is uniform (one value)."""
    shape = (120, 160, 3)
    with FrameRing(shape, slots=2) as ring:
        stop = threading.Event()
        seen = {"ok": 0, "none": 0, "torn": 0}

        def writer() -> None:
            i = 0
            while not stop.is_set():
                ring.write(_frame(i, shape))
                i += 1
                if i % 4 == 0:
                    time.sleep(0.0002)  # let the reader in now and then (the GIL)

        t = threading.Thread(target=writer)
        t.start()
        try:
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline or seen["ok"] == 0:
                n = ring.written - 1
                if n < 0:
                    time.sleep(0.001)
                    continue
                img = ring.read(n)
                if img is None:
                    seen["none"] += 1
                elif img.min() != img.max() or int(img[0, 0, 0]) != n % 256:
                    seen["torn"] += 1
                else:
                    seen["ok"] += 1
        finally:
            stop.set()
            t.join()
        assert seen["torn"] == 0
        assert seen["ok"] > 0


def test_a_slot_being_written_or_rewritten_reads_as_none() -> None:
    with FrameRing((6, 8, 3), slots=2) as ring:
        ring.write(_frame(1))
        header = ring._header
        header[1] = 2 * 0 + 1  # the writer is inside frame 0's slot
        assert ring.read(0) is None
        header[1] = 2 * 2 + 2  # frame 2 has replaced it
        assert ring.read(0) is None
        header[1] = 2 * 0 + 2
        assert int(ring.read(0).max()) == 1


class _Truth:
    """A sim clock that runs as fast as it is asked (the source waits on it)."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> VehicleTruth:
        self.t += 0.02
        return VehicleTruth(time_s=self.t, down_m=-12.0, armed=True)


def _children() -> set[int]:
    import multiprocessing

    return {p.pid for p in multiprocessing.active_children()}


def test_process_source_delivers_frames_and_cleans_up() -> None:
    camera = CameraModel(hfov_deg=80, vfov_deg=50, width_px=160, height_px=90, mount_pitch_down_deg=30)
    src = ProcessWorldSource(SyntheticWorld(WorldSection(distractors=1), camera), _Truth(), lambda: 0.0, 1.0, fps=30.0,
                             duration_s=0.5)
    src.start()
    try:
        name = src.ring.name
        pid = src.process.pid
        frames = []
        while True:
            f = src.mailbox.get(timeout_s=10.0)
            if f is None:
                break
            frames.append(f)
        assert frames, src.error
        assert frames[0].image_bgr.shape == (90, 160, 3)
        assert "box" in frames[0].truth and "render_ms" in frames[0].truth
        src.release_target(1.0)
    finally:
        src.stop()
    assert not _exists(name)
    assert pid not in _children()
    assert src.stats()["render_process"] is True and src.error == ""


def test_process_source_cleans_up_when_the_child_dies() -> None:
    camera = CameraModel(hfov_deg=80, vfov_deg=50, width_px=160, height_px=90, mount_pitch_down_deg=30)
    src = ProcessWorldSource(SyntheticWorld(WorldSection(distractors=0), camera), _Truth(), lambda: 0.0, 1.0, fps=30.0)
    src.start()
    name = src.ring.name
    try:
        os.kill(src.process.pid, 9)
        while src.mailbox.get(timeout_s=10.0) is not None:
            pass
        assert "died" in src.error or src.error
    finally:
        src.stop()
    assert not _exists(name)
    assert not src.process.is_alive()


_SCRIPT = """
import signal, sys, time
from app.config import WorldSection
from app.world.scene import SyntheticWorld
from app.world.process import ProcessWorldSource
from flight.sim.vehicle import VehicleTruth
from flight.control.types import CameraModel

def _term(*_):
    raise SystemExit(3)

if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _term)
    clock = {"t": 0.0}
    def truth():
        clock["t"] += 0.01
        return VehicleTruth(time_s=clock["t"], down_m=-12.0, armed=True)
    camera = CameraModel(width_px=160, height_px=90)
    src = ProcessWorldSource(SyntheticWorld(WorldSection(distractors=0), camera), truth, lambda: 0.0, 1.0)
    src.start()
    try:
        print(src.ring.name, src.process.pid, flush=True)
        while True:
            src.mailbox.get(timeout_s=0.5)
    finally:
        src.stop()
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its parent) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_no_orphan_and_no_leaked_shared_memory_after_a_signal(tmp_path, sig: str) -> None:
    import signal
    import subprocess
    import sys
    from pathlib import Path

    script = tmp_path / "source.py"
    script.write_text(_SCRIPT)
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, str(script)], cwd=root, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(root)})
    try:
        name, child = proc.stdout.readline().split()
        child_pid = int(child)
        assert _exists(name) and _alive(child_pid)
        proc.send_signal(getattr(signal, sig))
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and (_alive(child_pid) or _exists(name)):
        time.sleep(0.1)
    assert not _alive(child_pid), "the render process outlived its parent"
    assert not _exists(name), "the shared-memory ring was left behind"
