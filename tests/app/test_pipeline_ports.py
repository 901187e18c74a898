"""The pipeline's ports (app/pipeline/ports.py): the mission clock, and that the real FlightLink offers every
member of the PipelineLink Protocol the pipeline is typed against."""
from __future__ import annotations

import pytest

from app.pipeline.ports import LinkEventFlags, MissionClock, PipelineLink
from flight.link.sender import FlightLink, LinkEvents


@pytest.mark.parametrize("scale", [1.0, 2.5, 0.2])
def test_mission_and_wall_time_convert_both_ways(scale: float) -> None:
    clock = MissionClock(scale, start_wall_s=100.0)
    assert clock.to_mission(104.0) == pytest.approx(4.0 * scale)
    assert clock.to_wall(clock.to_mission(123.4)) == pytest.approx(123.4)
    assert clock.now() > 0.0


def _members(protocol: type) -> set[str]:
    return {name for name in vars(protocol) if not name.startswith("_")}


def test_the_flight_link_offers_what_the_pipeline_uses() -> None:
    missing = sorted(name for name in _members(PipelineLink) if not hasattr(FlightLink, name)
                     and name not in ("events", "history"))  # instance attributes, set in __init__
    assert not missing, missing
    assert {"events", "history"} <= set(FlightLink.__init__.__code__.co_names)
    assert set(LinkEventFlags.__annotations__) <= set(LinkEvents.__dataclass_fields__)
