"""A small fake OperatorControl for the ground-station tests (same Protocol as app.pipeline.Pipeline)."""
from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from app.errors import OperatorRefused
from app.operator import OperatorStatus


class FakeControl:
    """Implements app.operator.OperatorControl with the pipeline's state rules, in memory."""

    def __init__(self, width_px: int = 320, height_px: int = 180, state: str = "AWAITING_TARGET") -> None:
        self._lock = threading.Lock()
        self._status = OperatorStatus(state=state, flight_mode="HOLD", armed=True, relative_alt_m=10.0,
                                      battery_remaining_frac=0.8, link_ok=True, setpoint_hz=20.0, fps=30.0,
                                      latency_ms=40.0, frame_width_px=width_px, frame_height_px=height_px)
        self.calls: list[tuple] = []
        self._listeners: list[Callable[[OperatorStatus], None]] = []
        self.frame = np.zeros((height_px, width_px, 3), np.uint8)
        self.frame[:, :, 1] = 90
        self.fail_select: Exception | None = None

    def _set(self, **changes: object) -> None:
        with self._lock:
            self._status = replace(self._status, **changes)
            status = self._status
        for cb in self._listeners:
            cb(status)

    def select_target(self, box_norm: tuple[float, float, float, float]) -> None:
        self.calls.append(("select_target", tuple(box_norm)))
        if self.fail_select is not None:
            raise self.fail_select
        x, y, w, h = box_norm
        if not all(math.isfinite(v) for v in box_norm) or w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > 1.0001 \
                or y + h > 1.0001:
            raise ValueError(f"box {box_norm} is not inside the frame")
        self._set(state="TRACKING", box_norm=tuple(box_norm), score=0.9, reason="operator selected")

    def start_follow(self) -> None:
        self.calls.append(("start_follow",))
        if self._status.state != "TRACKING":
            raise RuntimeError(f"cannot follow in state {self._status.state}")
        self._set(state="FOLLOWING", flight_mode="OFFBOARD", reason="operator follow")

    def decide_reacquire(self, accept: bool, by: str = "operator") -> None:
        self.calls.append(("decide_reacquire", accept, by))
        if not (self._status.extra.get("reacquire") or {}).get("candidate"):
            raise OperatorRefused("reacquire: no re-acquisition candidate is waiting for a decision")
        self._set(extra={**self._status.extra, "reacquire": {"policy": "confirm", "candidate": None}},
                  state="FOLLOWING" if accept else self._status.state)

    def set_follow_mode(self, mode: str) -> None:
        self.calls.append(("set_follow_mode", mode))
        if mode not in ("follow", "orbit"):
            raise ValueError(f"mode={mode!r} is not allowed; allowed one of ['follow', 'orbit']")
        if self._status.state in ("FOLLOWING", "LOST"):
            raise OperatorRefused(f"set_follow_mode: stop follow before switching to {mode!r}")
        self._set(follow_mode=mode)

    def stop_follow(self) -> None:
        self.calls.append(("stop_follow",))
        self._set(state="TRACKING" if self._status.box_norm else "AWAITING_TARGET", flight_mode="HOLD",
                  reason="operator stop")

    def clear_target(self) -> None:
        self.calls.append(("clear_target",))
        self._set(state="AWAITING_TARGET", box_norm=None, score=None, flight_mode="HOLD", reason="target cleared")

    def abort(self) -> None:
        self.calls.append(("abort",))
        self._set(state="HOLDING", flight_mode="HOLD", reason="operator abort: safe stop")

    def status(self) -> OperatorStatus:
        with self._lock:
            return self._status

    def move_box(self, box_norm: tuple[float, float, float, float]) -> None:
        self._set(box_norm=box_norm)

    def latest_annotated_frame(self) -> np.ndarray | None:
        return self.frame

    def new_frame(self) -> None:
        self.frame = self.frame.copy()
        self.frame[0, 0, 0] = (int(self.frame[0, 0, 0]) + 1) % 255

    def add_status_listener(self, callback: Callable[[OperatorStatus], None]) -> None:
        self._listeners.append(callback)
