"""libmavsdk (mavsdk 4.x native binding) against the simulated autopilot: discovery, telemetry, arming, offboard.

A minimal check that the sim answers what MAVSDK asks for on connect (AUTOPILOT_VERSION, acks, params).
"""

from __future__ import annotations

import asyncio
import math

import pytest

from tests.flight.sim.test_sim_support import make_sim

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import VelocityBodyYawspeed


async def _until(predicate, timeout_s: float, period_s: float = 0.05) -> bool:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        if await predicate():
            return True
        await asyncio.sleep(period_s)
    return False


async def _connect(url: str):
    config = mavsdk_asyncio.Configuration.create_with_component_type(
        mavsdk_asyncio.ComponentType.GROUND_STATION
    )
    mavsdk = mavsdk_asyncio.Mavsdk(config)
    await mavsdk.add_any_connection(url)
    system = await mavsdk.first_autopilot(timeout_s=10.0)
    assert system is not None, "MAVSDK did not discover the simulated autopilot"
    return mavsdk, system


@pytest.mark.timeout(120)
def test_sim_mavsdk_px4_discovery_telemetry_arm_takeoff_offboard():
    sim = make_sim("px4", speedup=4.0)

    async def flow():
        mavsdk, system = await _connect(sim.url("mavsdk", "udp"))
        try:
            telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

            async def healthy():
                h = await telemetry.health()
                return h.is_global_position_ok and h.is_home_position_ok and h.is_armable

            assert await _until(healthy, 15.0)
            position = await telemetry.position()
            assert position.latitude_deg == pytest.approx(47.397742, abs=1e-6)
            await action.set_takeoff_altitude(3.0)
            assert await action.get_takeoff_altitude() == pytest.approx(3.0)
            await action.arm()
            assert await _until(telemetry.armed, 5.0)
            await action.takeoff()

            async def up():
                return (await telemetry.position()).relative_altitude_m > 2.7

            assert await _until(up, 20.0)
            await offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0))
            await offboard.start()
            start = sim.truth()
            await asyncio.sleep(0.5)  # about 2 s of simulated time
            end = sim.truth()
            assert sim.mode == "OFFBOARD"
            turned = (end.yaw_deg - start.yaw_deg) % 360.0
            expected = 30.0 * (end.time_s - start.time_s)
            assert 0.6 * expected < turned < 1.1 * expected  # clockwise: the heading grew
            await offboard.stop()
            assert sim.mode == "HOLD"
            await action.land()

            async def down():
                return not await telemetry.armed()

            assert await _until(down, 30.0)
        finally:
            mavsdk.destroy()

    try:
        asyncio.run(flow())
    finally:
        sim.stop()


@pytest.mark.timeout(120)
def test_sim_mavsdk_ardupilot_needs_rates_then_arms_in_guided_after_ekf():
    sim = make_sim("ardupilot", speedup=4.0, ekf_gps_delay_s=2.0)

    async def flow():
        mavsdk, system = await _connect(sim.url("mavsdk", "tcp"))
        try:
            telemetry, action = TelemetryAsync(system), ActionAsync(system)
            await asyncio.sleep(0.6)
            assert math.isnan((await telemetry.position()).latitude_deg)  # nothing requested yet
            await telemetry.set_rate_position(10.0)

            async def located():
                return not math.isnan((await telemetry.position()).latitude_deg)

            assert await _until(located, 10.0)
            await action.arm()
            assert await _until(telemetry.armed, 5.0)
            await action.takeoff()
            assert sim.wait_until(lambda s: s.truth().altitude_m > 0.5, 10.0)
            assert sim.autopilot_mode == "GUIDED"
        finally:
            mavsdk.destroy()

    try:
        asyncio.run(flow())
    finally:
        sim.stop()
