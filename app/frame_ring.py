"""`FrameRing`: frames handed between processes through one `multiprocessing.shared_memory` block, never pickled.

A small ring of frame slots. Each slot carries a sequence word (a seqlock: odd while the writer copies, 2n+2
once frame n is complete), so a reader never takes a torn frame: it copies the slot and checks the word did not
change. One writer, any reader; a frame the writer has lapped (more than `slots` newer frames) reads as None.

Used by the world's render process (app/world/process.py: the child writes, the loop reads) and by the ground
station's process (app/gcs/process.py: the loop writes annotated frames, the ground station reads).
"""
from __future__ import annotations

import logging
from multiprocessing import shared_memory

import numpy as np

log = logging.getLogger(__name__)

_HEADER_ALIGN = 64


class FrameRingError(RuntimeError):
    """The ring was used outside its contract (wrong frame shape, closed)."""


class FrameRing:
    """`slots` frames of `shape` (uint8) in one shared-memory block; see the module docstring.

    Header (int64): [0] frames written, [1 + i] slot i's sequence word."""

    def __init__(self, shape: tuple[int, ...], slots: int = 4, name: str | None = None) -> None:
        if slots < 2:
            raise FrameRingError(f"a frame ring needs at least 2 slots, got {slots}")
        self.shape = tuple(int(v) for v in shape)
        self.slots = int(slots)
        self.frame_bytes = int(np.prod(self.shape))
        header = (1 + self.slots) * 8
        self._data_offset = (header + _HEADER_ALIGN - 1) // _HEADER_ALIGN * _HEADER_ALIGN
        size = self._data_offset + self.slots * self.frame_bytes
        self.owner = name is None
        if self.owner:
            self._shm = shared_memory.SharedMemory(create=True, size=size)
        else:
            # attached (the render process, a test's reader): never unlinks; under spawn it shares the creator's
            # resource tracker, which unlinks the block should the creator die without doing so
            self._shm = shared_memory.SharedMemory(name=name)
        buf = self._shm.buf
        self._header: np.ndarray | None = np.ndarray((1 + self.slots,), np.int64, buf, 0)
        self._frames: np.ndarray | None = np.ndarray((self.slots, *self.shape), np.uint8, buf, self._data_offset)
        if self.owner:
            self._header[:] = 0
        self._unlinked = False

    @property
    def name(self) -> str:
        return self._shm.name

    @property
    def written(self) -> int:
        """Frames written so far (frame numbers are 0 .. written - 1)."""
        return int(self._live()[0][0])

    def _live(self) -> tuple[np.ndarray, np.ndarray]:
        if self._header is None or self._frames is None:
            raise FrameRingError("the frame ring is closed")
        return self._header, self._frames

    def write(self, image: np.ndarray) -> int:
        """Copy `image` into the next slot (the one writer only); returns its frame number."""
        header, frames = self._live()
        if image.shape != self.shape or image.dtype != np.uint8:
            raise FrameRingError(f"frame {image.shape} {image.dtype} does not fit the ring's {self.shape} uint8")
        n = int(header[0])
        slot = n % self.slots
        header[1 + slot] = 2 * n + 1  # odd: being written
        frames[slot] = image
        header[1 + slot] = 2 * n + 2  # complete
        header[0] = n + 1
        return n

    def read(self, n: int, out: np.ndarray | None = None) -> np.ndarray | None:
        """A copy of frame `n`, or None when it was overwritten (lapped) or is being written (torn)."""
        header, frames = self._live()
        slot = n % self.slots
        want = 2 * n + 2
        if int(header[1 + slot]) != want:
            return None
        copy = np.empty(self.shape, np.uint8) if out is None else out
        np.copyto(copy, frames[slot])
        if int(header[1 + slot]) != want:  # the writer came round while we copied
            return None
        return copy

    def close(self) -> None:
        """Drop this process's mapping (idempotent); the owner also unlinks the block."""
        self._header = None
        self._frames = None
        try:
            self._shm.close()
        except BufferError:  # a view is still exported somewhere; the mapping goes with the process
            log.debug("frame ring %s: a view is still alive at close", self._shm.name)
        if self.owner and not self._unlinked:
            self._unlinked = True
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass

    def __enter__(self) -> FrameRing:  # noqa: PYI034 - py310 target: no typing.Self
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


__all__ = ["FrameRing", "FrameRingError"]
