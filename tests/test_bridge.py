"""The MAVLink bridge against SITL-like boats, real bytes over 127.0.0.1."""

from __future__ import annotations

import asyncio
import itertools
import math
import re

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import (
    ArmingRefused,
    Bridge,
    CommandRefused,
    ModeError,
    TargetOutsideArea,
    TransportError,
    VehicleLost,
    WrongMode,
    distance_m,
    parse_address,
)
from bridge.link import Link, encode, make_codec
from bridge.mission_protocol import Fence, MissionItem, fence_from_items, fence_items
from bridge.modes import PX4_MODES, mode_name, mode_number
from tests.mavlink_fixtures import (  # noqa: F401  (the fixtures register by import)
    HOME,
    ShapelyArea,
    boats_fixture,
    bounded,
    bridge_fixture,
    offset,
    ready_boat,
    square,
)


def flat(points: list[tuple[float, float]]) -> list[float]:
    """(lat, lon) pairs as one list, for pytest.approx."""
    return [c for point in points for c in point]


# -- pure parts ------------------------------------------------------------------------------


def test_parse_addresses() -> None:
    assert parse_address("udpin:127.0.0.1:14550").kind == "udpin"
    assert parse_address("udp::14550").host == "127.0.0.1"  # listening defaults to loopback
    out = parse_address("udpout://10.0.0.2:14555")
    assert (out.kind, out.host, out.port) == ("udpout", "10.0.0.2", 14555)
    assert parse_address("tcp:127.0.0.1:5760").kind == "tcp"
    assert parse_address("tcpin:127.0.0.1:5760").kind == "tcpin"
    serial = parse_address("serial:/dev/ttyUSB0:921600")
    assert (serial.device, serial.baud) == ("/dev/ttyUSB0", 921600)
    for bad in ("bogus:1:2", "udpout:127.0.0.1:x", "tcp::5760", "nocolon"):
        with pytest.raises(TransportError):
            parse_address(bad)


def test_mode_tables() -> None:
    ardupilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert [mode_number(ardupilot, m) for m in ("MANUAL", "HOLD", "LOITER", "AUTO", "RTL",
                                                "GUIDED")] == [0, 4, 5, 10, 11, 15]
    assert mode_name(ardupilot, 15) == "GUIDED" and mode_name(ardupilot, 99) == "MODE(99)"
    px4 = mavlink.MAV_AUTOPILOT_PX4
    assert mode_number(px4, "RTL") == (4 << 16) | (5 << 24)
    assert mode_name(px4, PX4_MODES["HOLD"]) == "HOLD"
    with pytest.raises(ModeError):
        mode_number(ardupilot, "FLY")


def test_fence_items_round_trip() -> None:
    outer, pier = square(HOME, 100), square(offset(HOME, 50, 50), 10)
    fence = Fence(inclusions=[[*outer, outer[0]]], exclusions=[pier])  # closed ring accepted
    items = fence_items(fence)
    assert len(items) == 8 and items[0].param1 == 4
    message = items[0].to_message(0, (1, 1), mavlink.MAV_MISSION_TYPE_FENCE)
    back = fence_from_items([MissionItem.from_message(message), *items[1:]])
    assert flat(back.inclusions[0]) == pytest.approx(flat(outer), abs=2e-7)
    assert flat(back.exclusions[0]) == pytest.approx(flat(pier), abs=2e-7)
    with pytest.raises(ValueError):
        fence_items(Fence(inclusions=[outer[:2]]))


def test_signed_frames_verify_and_forgeries_drop() -> None:
    key = bytes(range(32))
    sender = make_codec(255, 190, signing_key=key)
    frame = encode(sender, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    good = make_codec(0, 0, signing_key=key).parse_buffer(frame)
    assert good and good[0].get_type() == "HEARTBEAT" and good[0].get_signed()
    forged = make_codec(0, 0, signing_key=bytes(32)).parse_buffer(frame) or []
    assert all(m.get_type() == "BAD_DATA" for m in forged)


async def test_serial_without_pyserial_says_what_to_install() -> None:
    try:
        import serial  # noqa: F401
        pytest.skip("pyserial is installed")
    except ImportError:
        pass
    link = Link("serial:/dev/ttyUSB9:57600", lambda *_: None)
    with pytest.raises(TransportError, match="pyserial"):
        await link.open()


# -- against simulated boats -----------------------------------------------------------------


@bounded(5)
async def test_connect_streams_and_telemetry(boats, bridge) -> None:
    boat = await boats(1, speedup=1.0, gps_fix_delay_s=0)  # its 50 Hz tick: 20 ms of its clock
    await bridge.add_link(boat.address)
    vehicle = await bridge.wait_vehicle(1, timeout=2)
    assert vehicle.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert vehicle.vehicle_type == mavlink.MAV_TYPE_SURFACE_BOAT
    with vehicle.listen("GLOBAL_POSITION_INT") as positions:
        stamps = [(await positions.get()).time_boot_ms for _ in range(6)]
    # Asked for 5 Hz: on the boat's own clock (time_boot_ms) positions come 200 ms apart, give
    # or take its 20 ms tick; the median gap, so one stalled tick of a busy machine cannot decide
    gaps = sorted(b - a for a, b in itertools.pairwise(stamps))
    assert 180 <= gaps[len(gaps) // 2] <= 220, gaps
    state = vehicle.state
    assert state.mode == "MANUAL" and not state.armed and state.prearm_ok  # Rover boots in MANUAL
    assert distance_m(state.lat, state.lon, *HOME) < 0.1
    assert state.battery_remaining_pct == 100 and state.battery_voltage_v > 12
    async for snapshot in vehicle.telemetry():  # the async iterator yields fresh snapshots
        assert snapshot.sysid == 1 and snapshot.gps_fix_type == 3
        break


@bounded(8)
async def test_arm_refused_until_gps_fix_then_armed(boats, bridge) -> None:
    boat = await boats(1)
    await bridge.add_link(boat.address)
    vehicle = await bridge.wait_vehicle(1, timeout=2)
    with pytest.raises(ArmingRefused) as refusal:
        await vehicle.arm(timeout=0.3, retry_s=0.1)
    assert refusal.value.result == mavlink.MAV_RESULT_FAILED
    assert re.match(r"(Pre)?Arm: ", refusal.value.reason)  # ArduPilot's own refusal texts
    assert vehicle.state.prearm_ok is False
    await vehicle.arm(timeout=5, retry_s=0.2)  # retries until the fix, 1 s wall after boot
    assert vehicle.state.armed and boat.armed
    await vehicle.disarm()
    assert not boat.armed


@bounded(10)
async def test_guided_goto_reaches_target_and_holds_there(boats, bridge) -> None:
    boat = await boats(1)
    vehicle = await ready_boat(bridge, boat)
    target = offset(HOME, 60, -40)
    await vehicle.goto(*target)
    assert boat.guided_target == pytest.approx(target, abs=1e-7)
    await vehicle.wait_reached(*target, radius_m=boat.model.params.acceptance_radius_m,
                               timeout=5)
    await asyncio.sleep(0.3)  # 6 simulated seconds later it is still there, stopped
    assert boat.model.distance_to(*target) <= boat.model.params.acceptance_radius_m + 0.5
    assert vehicle.state.ground_speed_m_s < 0.05


@bounded(10)
async def test_hold_stops_and_rtl_returns_home(boats, bridge) -> None:
    boat = await boats(1)
    vehicle = await ready_boat(bridge, boat)
    await vehicle.goto(*offset(HOME, 200, 0))
    await vehicle.wait_for(lambda s: s.ground_speed_m_s > 2.0, 3, "under way")
    await vehicle.hold()
    assert vehicle.state.mode == "LOITER"  # a Rover holds position in LOITER, not HOLD
    stopped = await vehicle.wait_for(lambda s: s.ground_speed_m_s < 0.01, 3, "stopped")
    await asyncio.sleep(0.3)
    assert distance_m(stopped.lat, stopped.lon, *boat.position) < 0.2  # holding, not drifting
    await vehicle.return_to_launch()
    assert vehicle.state.mode == "RTL"
    await vehicle.wait_reached(*HOME, radius_m=2.5, timeout=5)


@bounded(10)
async def test_fence_upload_read_back_and_enforced(boats, bridge) -> None:
    boat = await boats(1)
    vehicle = await ready_boat(bridge, boat)
    fence, pier = square(HOME, 100), square(offset(HOME, 50, 50), 10)
    await vehicle.upload_fence(fence, exclusions=[pier])
    assert boat.fence_enabled
    back = await vehicle.download_fence()
    assert flat(back.inclusions[0]) == pytest.approx(flat(fence), abs=2e-7)
    assert flat(back.exclusions[0]) == pytest.approx(flat(pier), abs=2e-7)
    # Like ArduPilot, the vehicle takes a target outside its fence and drives toward it until
    # its fence avoidance stops it FENCE_MARGIN short (the bridge's own area check is what
    # keeps the planner from sending one: test_target_outside_water_area_is_never_sent)
    await vehicle.goto(*offset(HOME, 150, 0))
    await vehicle.wait_for(lambda s: s.ground_speed_m_s > 1.0, 3, "under way")
    await vehicle.wait_for(lambda s: s.ground_speed_m_s < 0.05, 8, "stopped at the fence")
    north = distance_m(HOME[0], HOME[1], boat.position[0], HOME[1])
    assert 90.0 < north < 100.0  # inside the 100 m fence, about its margin short
    await vehicle.clear_fence()
    assert (await vehicle.download_fence()).inclusions == []


@bounded(8)
async def test_refusals_raise_clear_errors(boats, bridge) -> None:
    boat = await boats(1)
    await bridge.add_link(boat.address)
    vehicle = await bridge.wait_vehicle(1, timeout=2)
    # ArduPilot takes any mode while disarmed, but an armed boat needs a position estimate
    await vehicle.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)  # forced
    with pytest.raises(CommandRefused) as refusal:
        await vehicle.set_mode("GUIDED")
    assert refusal.value.result_name == "MAV_RESULT_FAILED"
    assert "Flight mode change failed" in refusal.value.reason
    await vehicle.disarm()
    assert refusal.value.command_name == "MAV_CMD_DO_SET_MODE"
    with pytest.raises(CommandRefused) as unsupported:
        await vehicle.command_long(mavlink.MAV_CMD_DO_DIGICAM_CONTROL)
    assert unsupported.value.result == mavlink.MAV_RESULT_UNSUPPORTED
    with pytest.raises(ModeError):
        await vehicle.set_mode("TAKEOFF")
    with pytest.raises(WrongMode):  # position targets only mean something in GUIDED
        await vehicle.goto(*offset(HOME, 10, 10))


@bounded(15)
async def test_link_loss_detected_within_5_s_and_recovered(boats, bridge) -> None:
    boat = await boats(1)
    await bridge.add_link(boat.address)
    vehicle = await bridge.wait_vehicle(1, timeout=2)
    loop = asyncio.get_running_loop()
    changes: list[tuple[bool, float, bool]] = []  # (lost, the bridge's loop time, boat's radio up)
    vehicle.on_link_change(lambda _v, lost: changes.append((lost, loop.time(), boat.link_up)))
    events = []

    async def collect() -> None:
        async for event in bridge.events():
            events.append(event.kind)

    collector = asyncio.create_task(collect())
    await asyncio.sleep(0.2)
    boat.drop_link(6.5)
    last_heard = vehicle.last_heartbeat
    await vehicle.wait_link(lost=True, timeout=6)
    lost, verdict, radio_up = changes[-1]
    # On the bridge's own clock: lost only after 5 s of silence (never early), and found while
    # the boat was still out of range (its 6.5 s drop), not once it was heard again
    assert lost and verdict - last_heard > bridge.lost_after_s, verdict - last_heard
    assert not radio_up, "the loss was found during the drop"
    with pytest.raises(VehicleLost):
        await vehicle.arm()
    await vehicle.wait_link(lost=False, timeout=3)
    await vehicle.wait_ready_to_arm(timeout=2)
    await vehicle.arm(timeout=2)  # usable again
    collector.cancel()
    assert [c[0] for c in changes] == [True, False]
    assert events == ["lost", "regained"]


@bounded(15)
async def test_a_command_in_flight_raises_as_soon_as_the_vehicle_is_lost(boats, bridge) -> None:
    """The caller hears of the loss at the watchdog's verdict, not at the command's timeout."""
    boat = await boats(1)
    vehicle = await ready_boat(bridge, boat)
    boat.drop_link(8.0)
    with pytest.raises(VehicleLost, match="in flight"):
        await vehicle.set_mode("HOLD", timeout=12.0)  # unanswered: the radio is out
    # Raised by the watchdog's verdict (at 5 s of silence): not at the 12 s timeout, which
    # raises CommandTimeout, and still inside the 8 s drop, so not at the boat's return either
    assert vehicle.state.lost and not boat.link_up


@bounded(15)
async def test_four_boats_on_three_kinds_of_link(boats, bridge) -> None:
    shared = await bridge.add_link("udpin:127.0.0.1:0")  # two boats push to one port
    fleet = [
        await boats(1, gcs_port=shared.transport.local_port),
        await boats(2, gcs_port=shared.transport.local_port, home=offset(HOME, 0, 20)),
        await boats(3, home=offset(HOME, 0, 40)),
        await boats(4, transport="tcp", home=offset(HOME, 0, 60)),
    ]
    for boat in fleet[2:]:
        await bridge.add_link(boat.address)
    vehicles = await bridge.wait_vehicles([1, 2, 3, 4], timeout=3)
    assert sorted(bridge.vehicles) == [1, 2, 3, 4]

    async def mission(vehicle, boat) -> None:
        await vehicle.wait_ready_to_arm(timeout=5)
        await vehicle.arm(timeout=5)
        await vehicle.set_mode("GUIDED")
        target = offset(boat.home, 40 + 10 * boat.sysid, 0)
        await vehicle.goto(*target)
        await vehicle.wait_reached(*target, radius_m=2.0, timeout=6)
        assert boat.model.distance_to(*target) <= 2.5

    await asyncio.gather(*(mission(v, b) for v, b in zip(vehicles, fleet, strict=True)))
    # Each boat went where *it* was told: no cross-talk between system ids.
    for vehicle, boat in zip(vehicles, fleet, strict=True):
        assert math.isclose(vehicle.state.lat, boat.position[0], abs_tol=1e-5)


@bounded(8)
async def test_target_outside_water_area_is_never_sent(boats) -> None:
    area = ShapelyArea(square(HOME, 100))
    async with Bridge(area=area) as bridge:
        boat = await boats(1)
        vehicle = await ready_boat(bridge, boat)
        link = bridge.links[0]
        heard: list[str] = []  # what reaches the boat from here on, by type
        handle = boat._handle
        boat._handle = lambda msg: (heard.append(msg.get_type()), handle(msg))[-1]
        sent_before = link.stats.sent
        with pytest.raises(TargetOutsideArea):
            await vehicle.goto(*offset(HOME, 0, 150))
        assert link.stats.sent == sent_before
        await asyncio.sleep(0.1)  # anything sent late would land
        assert boat.guided_target is None
        assert set(heard) <= {"HEARTBEAT"}, heard  # our heartbeat only, however long that took
        await vehicle.goto(*offset(HOME, 0, 50))  # inside: fine


@bounded(8)
async def test_tcp_link_reconnects_after_the_autopilot_restarts(boats) -> None:
    async with Bridge(lost_after_s=1.0) as bridge:  # a shorter loss timeout is allowed
        boat = await boats(1, transport="tcp", gps_fix_delay_s=0)
        await bridge.add_link(boat.address)
        vehicle = await bridge.wait_vehicle(1, timeout=2)
        await boat.stop()  # the autopilot reboots: TCP connection gone, stream rates forgotten
        await vehicle.wait_link(lost=True, timeout=2)
        reborn = await boats(1, transport="tcp", port=boat.port, gps_fix_delay_s=0)
        await vehicle.wait_link(lost=False, timeout=4)  # the link re-connected by itself
        await vehicle.wait_for(lambda s: s.has_position, 2, "position")
        await asyncio.sleep(0.5)
        # The bridge asked for its streams again, so the new autopilot sends 5 Hz positions.
        interval = reborn._intervals[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        assert interval == pytest.approx(0.2)


@bounded(5)
async def test_tcpin_link_accepts_a_vehicle_that_connects(bridge) -> None:
    link = await bridge.add_link("tcpin:127.0.0.1:0")
    reader, writer = await asyncio.open_connection("127.0.0.1", link.transport.local_port)
    codec = make_codec(7, 1)
    writer.write(encode(codec, mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, 4, 3, 3)))
    vehicle = await bridge.wait_vehicle(7, timeout=2, request_streams=False)
    assert vehicle.state.mode == "HOLD"
    assert await reader.read(1)  # our GCS heartbeat comes back over the same connection
    writer.close()


@bounded(10)
async def test_waypoint_mission_upload_runs_in_auto(boats, bridge) -> None:
    boat = await boats(1)
    vehicle = await ready_boat(bridge, boat, mode="HOLD")
    waypoints = [offset(HOME, 30, 0), offset(HOME, 30, 30)]
    await vehicle.upload_mission([MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon,
                                              frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)
                                  for lat, lon in waypoints])
    await vehicle.set_mode("AUTO")
    closest = [float("inf")] * len(waypoints)

    def finished(state) -> bool:  # also books how near the boat came to each waypoint
        for i, waypoint in enumerate(waypoints):
            closest[i] = min(closest[i], boat.model.distance_to(*waypoint))
        return state.mode == "HOLD"

    await vehicle.wait_for(finished, 8, "mission finished")
    assert boat.model.distance_to(*waypoints[-1]) <= 2.5
    assert max(closest) <= 3.0, closest  # every waypoint flown: ArduPilot's item 0 is home


@bounded(5)
async def test_px4_modes_and_goto_use_px4_conventions(bridge) -> None:
    """A minimal fake PX4 over TCP: records commands, acks them, reports the mode it was set to."""
    link = await bridge.add_link("tcpin:127.0.0.1:0")
    reader, writer = await asyncio.open_connection("127.0.0.1", link.transport.local_port)
    codec, parser = make_codec(9, 1), make_codec(0, 0)
    commands: list = []
    custom_mode = PX4_MODES["MANUAL"]

    def heartbeat() -> None:
        writer.write(encode(codec, mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_PX4, 1, custom_mode, 3, 3)))

    async def autopilot() -> None:
        nonlocal custom_mode
        while data := await reader.read(4096):
            for msg in parser.parse_buffer(data) or ():
                if msg.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
                    continue
                commands.append(msg)
                if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                    custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
                writer.write(encode(codec, mavlink.MAVLink_command_ack_message(
                    msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)))
                heartbeat()

    heartbeat()
    task = asyncio.create_task(autopilot())
    vehicle = await bridge.wait_vehicle(9, timeout=2, request_streams=False)
    assert vehicle.is_px4 and vehicle.state.mode == "MANUAL"
    await vehicle.set_mode("HOLD")
    assert vehicle.state.mode == "HOLD" and custom_mode == (4 << 16) | (3 << 24)
    await vehicle.goto(*offset(HOME, 20, 20))
    reposition = commands[-1]
    assert reposition.get_type() == "COMMAND_INT"
    assert reposition.command == mavlink.MAV_CMD_DO_REPOSITION
    assert reposition.x == round(offset(HOME, 20, 20)[0] * 1e7)
    task.cancel()
    writer.close()
