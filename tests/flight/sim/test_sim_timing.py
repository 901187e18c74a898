"""The simulated autopilot's take-off and landing times against the ones measured on SITL (AUTOPILOT_FACTS.md).

SITL: PX4 take-off to 9 m in 11.6 s, land from 10 m to disarmed in about 20 s; ArduCopter 9.5 m in about 9 s,
LAND from 10 m to disarmed in about 22 s. The kinematic model is simpler, so the bands are generous.
"""

from __future__ import annotations

import math

import pytest

from tests.flight.sim.test_sim_support import RawClient, make_sim, mav


@pytest.mark.parametrize(
    ("autopilot", "takeoff_band_s", "land_band_s"),
    [("px4", (6, 14), (15, 23)), ("ardupilot", (4, 11), (18, 25))],
)
def test_sim_takeoff_and_land_times_near_sitl(autopilot, takeoff_band_s, land_band_s):
    sim = make_sim(autopilot)
    client = RawClient(sim)
    try:
        assert sim.wait_until(lambda s: s.position_valid, 10.0)
        if autopilot == "px4":
            sim.params.set("MIS_TAKEOFF_ALT", 10.0)
            assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert (
                client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0
            )
        else:
            assert client.set_mode_ap(4) == 0
            assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0) == 0
        started = sim.sim_time_s
        assert sim.wait_until(lambda s: s.truth().altitude_m > 9.0, 30.0)
        took_s = sim.sim_time_s - started
        assert sim.wait_until(lambda s: s.truth().altitude_m > 9.8 and s.sim_time_s > started + 15.0, 30.0)
        assert client.command(mav.MAV_CMD_NAV_LAND) == 0
        landing = sim.sim_time_s
        assert sim.wait_until(lambda s: not s.armed, 30.0)
        landed_s = sim.sim_time_s - landing
    finally:
        client.close()
        sim.stop()
    assert takeoff_band_s[0] <= took_s <= takeoff_band_s[1], took_s
    assert land_band_s[0] <= landed_s <= land_band_s[1], landed_s
