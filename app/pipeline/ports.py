"""What the pipeline needs of its collaborators, as Protocols: the flight link's public surface it uses, and the
mission clock every unit shares (wall monotonic since start x the simulator's speed-up).
"""
from __future__ import annotations

import threading
import time
from typing import Any, Protocol, runtime_checkable

from flight.control.types import VehicleState, VelocityBodyCmd
from tracker.types import Tracker

__all__ = ["LinkEventFlags", "MissionClock", "PipelineLink", "Tracker", "TruthObserver", "YawHistory"]


class LinkEventFlags(Protocol):
    """flight.link.sender.LinkEvents as the pipeline reads it."""

    pilot_takeover: threading.Event
    link_lost: threading.Event


class YawHistory(Protocol):
    """flight.control.history.StateHistory as the pipeline reads it: the heading at a (wall) time."""

    def yaw_at(self, time_s: float) -> float: ...


class PipelineLink(Protocol):
    """The part of flight.link.sender.FlightLink the pipeline uses (fakes in the tests implement just this)."""

    events: LinkEventFlags  # set by the link's telemetry thread
    history: YawHistory  # the vehicle states received, for the heading at a frame's capture time

    @property
    def backend_name(self) -> str: ...

    @property
    def autopilot(self) -> str: ...

    @property
    def following(self) -> bool: ...

    def state(self) -> VehicleState: ...

    def send(self, cmd: VelocityBodyCmd) -> None: ...

    def send_times(self) -> list[float]: ...

    def start_follow(self) -> None: ...

    def stop_follow(self) -> None: ...

    def request_action(self, action: str) -> None: ...

    def stats(self) -> dict[str, Any]: ...


@runtime_checkable
class TruthObserver(Protocol):
    """A tracker that is shown each frame's ground truth first (app.eval_oracle.OracleTracker, synthetic world)."""

    def observe_truth(self, truth: dict | None) -> None: ...


class MissionClock:
    """The mission clock (s): (wall monotonic - start) x time_scale; 1 on a real vehicle."""

    def __init__(self, time_scale: float = 1.0, start_wall_s: float | None = None) -> None:
        self.time_scale = float(time_scale)
        self.start_wall_s = time.monotonic() if start_wall_s is None else float(start_wall_s)

    def now(self) -> float:
        return self.to_mission(time.monotonic())

    def to_wall(self, mission_s: float) -> float:
        return self.start_wall_s + mission_s / self.time_scale

    def to_mission(self, wall_s: float) -> float:
        return (wall_s - self.start_wall_s) * self.time_scale
