"""MAVSDK 4 (the C++ library through its Python binding) judges our simulated boats.

Our bridge and our boats were written together, so agreeing with each other proves little.
MAVSDK is an independent MAVLink implementation: if it discovers a boat, reads its telemetry,
arms it, changes its modes and moves fences in and out of it, the boats speak MAVLink as
autopilots do. The last test has the bridge and MAVSDK read each other's fences.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest
from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult
from mavsdk.asyncio.plugins.geofence import (
    FenceType,
    GeofenceAsync,
    GeofenceData,
    Point,
    Polygon,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from tests.mavlink_fixtures import (  # noqa: F401  (the fixtures register by import)
    HOME,
    boats_fixture,
    bounded,
    bridge_fixture,
    offset,
    square,
)


@pytest.fixture(name="mavsdk")
async def mavsdk_fixture() -> AsyncIterator[Mavsdk]:
    """A MAVSDK instance configured as a ground station."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as instance:
        yield instance


async def first(stream: AsyncIterator, timeout: float = 3.0):
    """The next value of a MAVSDK subscription."""
    async def take():
        async for value in stream:
            return value
    return await asyncio.wait_for(take(), timeout)


async def next_matching(stream_factory, predicate, timeout: float = 3.0):
    """Re-read a subscription until ``predicate(value)`` holds."""
    async with asyncio.timeout(timeout):
        async for value in stream_factory():
            if predicate(value):
                return value


async def discover(mavsdk: Mavsdk, boat):
    """Connect MAVSDK to a boat's UDP port and wait for the autopilot."""
    await mavsdk.add_any_connection(f"udpout://127.0.0.1:{boat.port}")
    system = await mavsdk.first_autopilot(timeout_s=3.0)
    assert system is not None, "MAVSDK did not discover the boat"
    return system


def mavsdk_polygon(vertices: list[tuple[float, float]]) -> Polygon:
    return Polygon([Point(lat, lon) for lat, lon in vertices], FenceType.INCLUSION)


def as_pairs(polygon: Polygon) -> list[float]:
    return [c for p in polygon.points for c in (p.latitude_deg, p.longitude_deg)]


def flat(vertices: list[tuple[float, float]]) -> list[float]:
    return [c for vertex in vertices for c in vertex]


@bounded(15)
async def test_mavsdk_discovers_boat_reads_telemetry_arms_and_moves_it(boats, mavsdk) -> None:
    boat = await boats(3)
    system = await discover(mavsdk, boat)
    assert await system.get_system_id() == 3
    assert await system.autopilot_type() == Autopilot.ARDUPILOT
    action, telemetry = ActionAsync(system), TelemetryAsync(system)

    with pytest.raises(ActionError) as refused:  # before the GPS fix, as ArduPilot
        await action.arm()
    assert refused.value.result == ActionResult.FAILED

    await telemetry.set_rate_position(5.0)  # MAV_CMD_SET_MESSAGE_INTERVAL, judged by MAVSDK
    position = await next_matching(telemetry.subscribe_position,
                                   lambda p: p.latitude_deg != 0.0, timeout=4)
    assert position.latitude_deg == pytest.approx(boat.position[0], abs=1e-6)
    assert position.longitude_deg == pytest.approx(boat.position[1], abs=1e-6)
    assert await first(telemetry.subscribe_flight_mode()) == FlightMode.MANUAL  # as Rover boots
    assert await first(telemetry.subscribe_armed()) is False
    battery = await first(telemetry.subscribe_battery())
    assert battery.remaining_percent == pytest.approx(100.0, abs=1.0)

    await action.arm()
    assert await next_matching(telemetry.subscribe_armed, bool) is True
    target = offset(HOME, 40, 0)
    await action.goto_location(*target, float("nan"), float("nan"))  # GUIDED + DO_REPOSITION
    assert boat.mode == "GUIDED" and boat.guided_target == pytest.approx(target, abs=1e-7)
    await next_matching(telemetry.subscribe_position,
                        lambda p: boat.model.distance_to(*target) < 3.0, timeout=5)
    await action.hold()
    assert await next_matching(telemetry.subscribe_flight_mode,
                               lambda m: m == FlightMode.HOLD) == FlightMode.HOLD
    await action.return_to_launch()
    await next_matching(telemetry.subscribe_flight_mode,
                        lambda m: m == FlightMode.RETURN_TO_LAUNCH)
    assert boat.mode == "RTL"


@bounded(10)
async def test_mavsdk_uploads_and_downloads_a_geofence(boats, mavsdk) -> None:
    boat = await boats(1, gps_fix_delay_s=0)
    geofence = GeofenceAsync(await discover(mavsdk, boat))
    fence = square(HOME, 120)
    await geofence.upload_geofence(GeofenceData([mavsdk_polygon(fence)], []))
    inclusions, exclusions = boat.fence_polygons
    assert flat(inclusions[0]) == pytest.approx(flat(fence), abs=2e-7) and exclusions == []
    back = await geofence.download_geofence()
    assert len(back.polygons) == 1 and back.polygons[0].fence_type == FenceType.INCLUSION
    assert as_pairs(back.polygons[0]) == pytest.approx(flat(fence), abs=2e-7)
    await geofence.clear_geofence()
    assert boat.fence_polygons == ([], [])


@bounded(10)
async def test_bridge_and_mavsdk_read_each_others_fences(boats, bridge, mavsdk) -> None:
    boat = await boats(1, gps_fix_delay_s=0)  # one boat, two ground stations on its port
    await bridge.add_link(boat.address)
    vehicle = await bridge.wait_vehicle(1, timeout=3)
    geofence = GeofenceAsync(await discover(mavsdk, boat))

    ours, pier = square(HOME, 100), square(offset(HOME, 40, 40), 8)
    await vehicle.upload_fence(ours, exclusions=[pier])
    theirs = await geofence.download_geofence()
    kinds = sorted((p.fence_type, len(p.points)) for p in theirs.polygons)
    assert kinds == [(FenceType.INCLUSION, 4), (FenceType.EXCLUSION, 4)]
    by_kind = {p.fence_type: as_pairs(p) for p in theirs.polygons}
    assert by_kind[FenceType.INCLUSION] == pytest.approx(flat(ours), abs=2e-7)
    assert by_kind[FenceType.EXCLUSION] == pytest.approx(flat(pier), abs=2e-7)

    other = square(offset(HOME, 10, 10), 60)
    await geofence.upload_geofence(GeofenceData([mavsdk_polygon(other)], []))
    back = await vehicle.download_fence()
    assert flat(back.inclusions[0]) == pytest.approx(flat(other), abs=2e-7)
    assert back.exclusions == []
