"""The synthetic world rendered in a child process, its frames handed back through shared memory.
More in docs/module_notes.md (app.world.process).
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from app.frame_ring import FrameRing
from app.priority import RENDER_NICE
from app.world.scene import SyntheticWorld, VehiclePose, WorldSource

log = logging.getLogger(__name__)


def _child_main(conn: Any, ring_name: str, shape: tuple[int, ...], slots: int, world_config: Any,
                camera: Any, nice: int) -> None:
    """The render process: ('render', truth) -> ('frame', n, info, render_s); ('release', t); ('stop',)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent shuts us down
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    import cv2

    cv2.setNumThreads(1)  # one core's worth of rendering (a few ms a frame): the other stays the tracker's
    ring = FrameRing(shape, slots, name=ring_name)
    try:
        world = SyntheticWorld(world_config, camera)
        conn.send(("ready",))
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the parent is gone
                return
            kind = msg[0]
            if kind == "stop":
                return
            if kind == "release":
                world.release_target(msg[1])
            elif kind == "render":
                started = time.perf_counter()
                image, info = world.render(msg[1])
                n = ring.write(np.ascontiguousarray(image))
                conn.send(("frame", n, info, time.perf_counter() - started))
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which ends the stream
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except (OSError, EOFError):
            pass
    finally:
        ring.close()
        conn.close()


class ProcessWorldSource(WorldSource):
    """`app.world.scene.WorldSource` (same clocking, same stats) with the rendering in a child process (see the module
    docstring); `world` is this process's copy (its config and camera go to the child), `release_target`
    forwards to the child's world."""

    THREAD_NAME = "world-feed"
    START_TIMEOUT_S = 60.0

    def __init__(self, world: SyntheticWorld, truth_fn: Callable[[], VehiclePose], clock: Callable[[], float],
                 speedup: float, fps: float = 30.0, duration_s: float | None = None,
                 stall: Callable[[float], float] | None = None, slots: int = 4, nice: int = RENDER_NICE) -> None:
        super().__init__(world, truth_fn, clock, speedup, fps=fps, duration_s=duration_s, stall=stall)
        self.slots = slots
        self.nice = nice
        self.ring: FrameRing | None = None
        self.process: Any = None
        self._conn: Any = None
        self._send_lock = threading.Lock()
        self.frames_torn = 0  # slots found overwritten or mid-write (never expected: one frame in flight)

    # --- life cycle -----------------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the render process (waits until its world is built), then the feeding thread."""
        camera = self.world.camera
        shape = (int(camera.height_px), int(camera.width_px), 3)
        ctx = mp.get_context("spawn")
        self.ring = FrameRing(shape, self.slots)
        try:
            parent, child = ctx.Pipe(duplex=True)
            self._conn = parent
            self.process = ctx.Process(
                target=_child_main, name="followme-world",
                args=(child, self.ring.name, shape, self.slots, self.world.config, camera, self.nice),
                daemon=True)
            self.process.start()
            child.close()
            if not parent.poll(self.START_TIMEOUT_S):
                raise RuntimeError(f"the world render process did not start within {self.START_TIMEOUT_S:g} s")
            try:
                first = parent.recv()
            except EOFError:
                raise RuntimeError(
                    f"the world render process ended before it was ready (exit code {self.process.exitcode}; a "
                    "parent started from stdin cannot spawn one: run a file, or set world.render_process: false)"
                ) from None
            if first[0] != "ready":
                raise RuntimeError(f"the world render process failed: {first[1] if len(first) > 1 else first}")
        except BaseException:
            self._shutdown()
            raise
        self._start_thread()

    def stop(self) -> None:
        super().stop()
        self._shutdown()

    def _shutdown(self) -> None:
        proc, conn = self.process, self._conn
        if conn is not None:
            try:
                with self._send_lock:
                    conn.send(("stop",))
            except (OSError, EOFError, ValueError):
                pass
        if proc is not None:
            proc.join(timeout=3.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=2.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2.0)
        if conn is not None:
            conn.close()
            self._conn = None
        if self.ring is not None:
            self.ring.close()
            self.ring = None

    def release_target(self, sim_time_s: float) -> None:
        self._send(("release", sim_time_s))

    def _send(self, msg: tuple) -> None:
        with self._send_lock:
            if self._conn is None:
                raise RuntimeError("the world render process is not running")
            self._conn.send(msg)

    # --- one frame, rendered by the child -------------------------------------------------------------------
    def _render(self, truth: VehiclePose) -> tuple[np.ndarray, dict] | None:
        self._send(("render", truth))
        while not self._conn.poll(0.1):
            if self._stop.is_set():
                return None
            if not self.process.is_alive():
                raise RuntimeError(f"the world render process died (exit code {self.process.exitcode})")
        msg = self._conn.recv()
        if msg[0] == "error":
            raise RuntimeError(f"world render process: {msg[1]}")
        _, n, info, render_s = msg
        assert self.ring is not None
        image = self.ring.read(n)
        if image is None:
            self.frames_torn += 1
            return None
        self.render_s.append(render_s)
        info["render_ms"] = render_s * 1000.0
        return image, info

    def stats(self) -> dict:
        data = super().stats()
        data["render_process"] = True
        data["frames_torn"] = self.frames_torn
        return data


__all__ = ["ProcessWorldSource"]
