"""Against the real autopilot: ArduPilot Rover SITL (../shared/sitl/ardurover, loopback only).

One pair of motorboats is booted for the whole module at the shipped Plymouth site's
deployment cells (a scout and a cleaner) and shared by the tests, in file order: the first
mission meets them freshly booted (the start-up path), later tests find them warm (armed,
loitering) and move them on. The planner talks to SERIAL1 (ArduPilot's SERIAL0 is its "USB"
channel, which takes unsigned frames even with signing on); a second ground station reads
back on SERIAL2. Skips, saying why, where the binary is absent (a user's machine).
"""

from __future__ import annotations

import asyncio
import secrets
import statistics
import time
from pathlib import Path

import pytest
import pytest_asyncio
import yaml
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import LOST_AFTER_S, Bridge, Vehicle, distance_m
from planner import autopilot_setup
from planner.autopilot_setup import waypoint_radius_m
from planner.field_run import run_mission
from planner.mission import MissionOptions
from planner.mission_log import read_log
from planner.site import Site, load_site
from sim.sitl.ardupilot import ArduPilotBoat
from sim.sitl.ports import free_port
from tests.ardupilot_fixtures import need_sitl

pytestmark = pytest.mark.asyncio(loop_scope="module")  # the boats live in the module's loop
ROOT = Path(__file__).resolve().parents[1]
PLYMOUTH = ROOT / "field_configs" / "plymouth_sound.yaml"
SPEEDUP = 20.0
FLEET = ("scout-1", "cleaner-1")
ARRIVAL_M = MissionOptions().arrive_fraction * 10.0  # Plymouth's cells are 10 m
WP_RADIUS_M = waypoint_radius_m(ARRIVAL_M)


def plymouth_pair(folder: Path, boats: list[ArduPilotBoat], **mission: object) -> Site:
    """The shipped site with only FLEET, each on its SITL boat's udpin port, a free Zenoh port."""
    config = yaml.safe_load(PLYMOUTH.read_text())
    by_id = {v["id"]: v for v in config["fleet"]}
    config["fleet"] = [{**by_id[name], "mavlink": radio(boat)}
                       for name, boat in zip(FLEET, boats, strict=True)]
    config["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    config["mission"].update({"steps": 3, "return_home": False, **mission})
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "site.yaml"
    path.write_text(yaml.safe_dump(config))
    return load_site(path)


def radio(boat: ArduPilotBoat) -> str:
    """The planner's link to ``boat``: SERIAL1 pushes to this udpin port."""
    return f"udpin:127.0.0.1:{boat.gcs_port}"


def second_station(boat: ArduPilotBoat) -> str:
    """Another ground station's link: SERIAL2, a TCP server."""
    return f"tcp:127.0.0.1:{boat.ports[2]}"


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def fleet(tmp_path_factory):
    """Two freshly booted SITL motorboats at the shipped site's first deployment cells, with
    ArduPilot's default stream rates (what a field ground station meets)."""
    binary = need_sitl()
    folder = tmp_path_factory.mktemp("ardupilot")
    shipped = load_site(PLYMOUTH)
    index = {v.id: i for i, v in enumerate(shipped.vehicles)}
    homes = [shipped.geo.cell_to_latlon(*shipped.deploy_cells[index[name]]) for name in FLEET]
    boats = [ArduPilotBoat(binary, shipped.vehicle(name).sysid, home,
                           gcs_port=free_port(), workdir=folder / name,
                           speedup=SPEEDUP, default_streams=True)
             for name, home in zip(FLEET, homes, strict=True)]
    booted = time.time()
    try:
        for boat in boats:
            await boat.start()
        yield {"boats": boats, "folder": folder, "homes": homes, "booted": booted,
               "site": plymouth_pair(folder / "site", boats)}
    finally:
        for boat in boats:
            await boat.stop()


async def open_boats(addresses: list[str], sysids: list[int], **bridge_args) -> tuple[Bridge,
                                                                                      list[Vehicle]]:
    bridge = Bridge(**bridge_args)
    await bridge.start()
    for address in addresses:
        await bridge.add_link(address)
    return bridge, await bridge.wait_vehicles(sysids, timeout=15)


def sysids(fleet) -> list[int]:
    return [b.sysid for b in fleet["boats"]]


async def test_freshly_booted_boats_are_configured_start_fly_and_hold_position(fleet):
    site, out = fleet["site"], fleet["folder"] / "run1"
    async with asyncio.timeout(120):
        result = await run_mission(site, out, steps=3, speedup=SPEEDUP)
    assert result.reason == "completed" and result.steps == 3, result.reason
    log = read_log(out / "mission.jsonl")
    assert all(all(s["sent"]) for s in log.steps)
    configured = {r["vehicle"]: r["params"] for r in log.autopilot if r["event"] == "configured"}
    for v in site.vehicles:
        params = configured[v.id]
        assert params["FENCE_TYPE"] == {"was": 6.0, "now": 4.0}  # no 300 m circle around home
        assert params["FENCE_ACTION"] == {"was": 1.0, "now": 6.0}  # loiter (or hold), not RTL
        assert params["WP_SPEED"] == {"was": 5.0, "now": pytest.approx(v.speed_mps)}
        assert params["WP_RADIUS"] == {"was": 3.0, "now": pytest.approx(WP_RADIUS_M)}
    ready_wall_s = log.steps[0]["planned"] - fleet["booted"]
    print(f"fresh boats: mission of 3 steps {result.wall_s:.1f} s wall at {SPEEDUP:g}x, "
          f"boot to first step {ready_wall_s:.1f} s wall ({ready_wall_s * SPEEDUP:.0f} s sim)")
    # afterwards: armed, in LOITER, and staying put (HOLD drifts ~0.2 m/s on ArduPilot)
    bridge, boats = await open_boats([radio(b) for b in fleet["boats"]], sysids(fleet))
    try:
        await asyncio.sleep(1.0)
        start = [(b.state.lat, b.state.lon) for b in boats]
        await asyncio.sleep(60 / SPEEDUP)  # a simulated minute
        for boat, (lat, lon) in zip(boats, start, strict=True):
            assert boat.state.armed and boat.state.mode == "LOITER"
            assert distance_m(lat, lon, boat.state.lat, boat.state.lon) < 5.0
    finally:
        await bridge.close()


async def test_a_second_ground_station_reads_back_the_parameters_and_the_fence(fleet):
    site = fleet["site"]
    bridge, boats = await open_boats([second_station(b) for b in fleet["boats"]], sysids(fleet))
    try:
        for v, boat in zip(site.vehicles, boats, strict=True):
            assert (await boat.get_param("FENCE_TYPE")).value == 4.0
            assert (await boat.get_param("FENCE_ACTION")).value == 6.0
            assert (await boat.get_param("WP_SPEED")).value == pytest.approx(v.speed_mps)
            assert (await boat.get_param("WP_RADIUS")).value == pytest.approx(WP_RADIUS_M)
            fence = await boat.download_fence()
            ring, got = site.fence.inclusion_rings[0], fence.inclusions[0]
            for a, b in ((got, ring), (ring, got)):  # the same vertices, to a few cm
                for lat, lon in a:
                    assert min(distance_m(lat, lon, *p) for p in b) < 0.05
    finally:
        await bridge.close()


async def test_warm_boats_fly_again_and_the_parameters_are_restored(fleet):
    """A person's own settings before a mission that asks to restore them afterwards."""
    site = plymouth_pair(fleet["folder"] / "site2", fleet["boats"], steps=2)
    config = yaml.safe_load(site.path.read_text())
    config["autopilot"] = {"restore_params": True}
    site.path.write_text(yaml.safe_dump(config))
    site = load_site(site.path)
    bridge, boats = await open_boats([radio(b) for b in fleet["boats"]], sysids(fleet))
    try:
        for boat in boats:
            await boat.set_param("WP_SPEED", 4.0)
            await boat.set_param("FENCE_ACTION", 1)
    finally:
        await bridge.close()
    async with asyncio.timeout(90):
        result = await run_mission(site, fleet["folder"] / "run2", steps=2, speedup=SPEEDUP)
    assert result.reason == "completed" and result.steps == 2
    log = read_log(fleet["folder"] / "run2" / "mission.jsonl")
    assert {r["event"] for r in log.autopilot} == {"configured", "restored"}
    bridge, boats = await open_boats([second_station(b) for b in fleet["boats"]], sysids(fleet))
    try:
        for boat in boats:
            assert boat.state.armed  # warm boats were not disarmed and re-armed
            assert (await boat.get_param("WP_SPEED")).value == 4.0
            assert (await boat.get_param("FENCE_ACTION")).value == 1.0
            assert (await boat.get_param("FENCE_TYPE")).value == 4.0  # it found 4: left at 4
            await boat.set_param("FENCE_ACTION", 6)
    finally:
        await bridge.close()


async def speeds_until_reached(boat: Vehicle, lat: float, lon: float, radius: float,
                               timeout: float) -> tuple[float, list[float]]:
    """(wall seconds to arrive, ground speeds sampled on the way)."""
    start, speeds = time.monotonic(), []
    while distance_m(boat.state.lat, boat.state.lon, lat, lon) > radius:
        if time.monotonic() - start > timeout:
            raise AssertionError(f"still {distance_m(boat.state.lat, boat.state.lon, lat, lon):.1f}"
                                 f" m from the target after {timeout} s wall")
        if boat.state.ground_speed_m_s is not None:
            speeds.append(boat.state.ground_speed_m_s)
        await asyncio.sleep(0.05)
    return time.monotonic() - start, speeds


async def test_goto_arrives_within_the_radius_at_the_sites_speed(fleet):
    site = fleet["site"]
    bridge, boats = await open_boats([radio(fleet["boats"][0])], sysids(fleet)[:1],
                                     area=site.fence)
    try:
        boat = boats[0]
        # as a mission configures it (the previous test left a person's 4 m/s behind)
        await autopilot_setup.configure(boat, autopilot_setup.ardupilot_settings(
            site.vehicles[0].speed_mps, ARRIVAL_M, "hold"))
        await boat.set_mode("GUIDED")
        await asyncio.sleep(0.5)
        here = (boat.state.lat, boat.state.lon)
        target = site.geo.cell_to_latlon(*_cell_away(site, here, 60.0))
        await boat.goto(*target)
        wall, speeds = await speeds_until_reached(boat, *target, ARRIVAL_M, 120 / SPEEDUP * 10)
        await asyncio.sleep(20 / SPEEDUP)  # it stops inside the waypoint radius
        left = distance_m(boat.state.lat, boat.state.lon, *target)
        cruise = statistics.median(sorted(speeds)[len(speeds) // 3:])  # the cruising part
        far = distance_m(*here, *target)
        print(f"goto {far:.0f} m: {wall * SPEEDUP:.0f} s sim, cruise {cruise:.2f} m/s, "
              f"stopped {left:.2f} m from the target")
        assert cruise == pytest.approx(site.vehicles[0].speed_mps, abs=0.3)
        assert left <= ARRIVAL_M
        await boat.hold()
    finally:
        await bridge.close()


def _cell_away(site: Site, here: tuple[float, float], metres: float) -> tuple[int, int]:
    """The water cell whose centre is nearest ``metres`` from ``here``."""
    best, best_err = None, float("inf")
    for r, c in site.grid.water_cells:
        err = abs(distance_m(*here, *site.geo.cell_to_latlon(r, c)) - metres)
        if err < best_err:
            best, best_err = (int(r), int(c)), err
    return best


def _farthest_cell(site: Site, here: tuple[float, float]) -> tuple[int, int]:
    cells = site.grid.water_cells
    return max(((int(r), int(c)) for r, c in cells),
               key=lambda rc: distance_m(*here, *site.geo.cell_to_latlon(*rc)))


async def test_the_far_side_of_the_shipped_site_is_reached_inside_the_fence(fleet):
    """ArduPilot's default fence (FENCE_TYPE 6) stopped a boat 300 m from home; ours is the
    site's polygon only, and the fence is on."""
    site, boat_process = fleet["site"], fleet["boats"][0]
    bridge, boats = await open_boats([radio(boat_process)], sysids(fleet)[:1],
                                     area=site.fence)
    try:
        boat = boats[0]
        home = fleet["homes"][0]
        target = site.geo.cell_to_latlon(*_farthest_cell(site, home))
        assert distance_m(*home, *target) > 400.0
        # the distance, not the speed, is the point here; Rover takes a new WP_SPEED when it
        # enters GUIDED, so the boat is loitering (the previous test's hold) when it is set
        assert boat.state.mode == "LOITER"
        await boat.set_param("WP_SPEED", 5.0)
        await boat.enable_fence(True)
        await boat.set_mode("GUIDED")
        await boat.goto(*target)
        wall, _ = await speeds_until_reached(boat, *target, ARRIVAL_M, 300 / SPEEDUP)
        print(f"far cell {distance_m(*home, *target):.0f} m from home reached in "
              f"{wall * SPEEDUP:.0f} s sim")
        await boat.hold()
    finally:
        await bridge.close()


async def test_rtl_goes_to_the_autopilots_home_not_the_first_position_heard(fleet):
    site = fleet["site"]
    bridge, boats = await open_boats([radio(fleet["boats"][0])], sysids(fleet)[:1])
    try:
        boat = boats[0]
        await boat.wait_for(lambda s: s.has_position, 5, "a position")
        first = (boat.state.lat, boat.state.lon)
        home = await boat.home()
        assert distance_m(*home, *fleet["homes"][0]) < 5.0  # where it armed: its deploy cell
        assert distance_m(*home, *first) > 300.0
        await boat.return_to_launch()
        wall, _ = await speeds_until_reached(boat, *home, WP_RADIUS_M + 2.0, 400 / SPEEDUP)
        print(f"RTL {distance_m(*home, *first):.0f} m in {wall * SPEEDUP:.0f} s sim")
        await boat.set_param("WP_SPEED", site.vehicles[0].speed_mps)
        await boat.hold()
    finally:
        await bridge.close()


async def test_link_loss_by_sigstop_is_seen_and_recovered(fleet):
    process = fleet["boats"][1]
    bridge, boats = await open_boats([radio(process)], [process.sysid])
    try:
        boat = boats[0]
        loop = asyncio.get_running_loop()
        events: list[tuple[bool, float, bool, float]] = []  # lost?, silence, paused?, wall

        def on_link(vehicle: Vehicle, lost: bool) -> None:
            events.append((lost, loop.time() - vehicle.last_heartbeat, not process.link_up,
                           time.monotonic()))

        boat.on_link_change(on_link)
        stopped = time.monotonic()
        process.pause()
        try:
            await boat.wait_link(lost=True, timeout=LOST_AFTER_S + 5)
        finally:
            process.unpause()
        resumed = time.monotonic()
        await boat.wait_link(lost=False, timeout=10)
        (lost, silence, paused, lost_at), (found, _, paused_again, found_at) = events[:2]
        print(f"SIGSTOP: lost after {lost_at - stopped:.1f} s, found {found_at - resumed:.1f} s "
              "after SIGCONT")
        # judged on the bridge's own clock: lost only after LOST_AFTER_S of silence, while
        # the autopilot was stopped; found again once it runs
        assert lost and silence >= LOST_AFTER_S and paused
        assert not found and not paused_again
        assert boat.state.armed and boat.state.mode == "LOITER"
    finally:
        await bridge.close()


async def test_signing_on_the_real_autopilot_ignores_a_strangers_unsigned_commands(fleet):
    """SETUP_SIGNING from the planner's link; then a stranger on another serial port (not
    channel 0, which ArduPilot trusts as USB) sends unsigned commands that do nothing."""
    process = fleet["boats"][1]
    key = secrets.token_bytes(32)
    bridge, boats = await open_boats([radio(process)], [process.sysid],
                                     signing={process.sysid: key}, require_signing=False)
    try:
        boat = boats[0]
        await boat.disarm()  # ArduPilot sets up signing only while disarmed
        stranger = mavutil.mavlink_connection(second_station(process), source_system=200)
        try:
            stranger.wait_heartbeat(timeout=5)
            # before signing, the stranger's harmless unsigned request is answered
            assert await _stranger_acked(stranger, process.sysid, _request_home)
            await boat.setup_signing(key)
            assert boat.signed  # its heartbeat now carries a good signature
            assert not await _stranger_acked(stranger, process.sysid, _request_home)
            assert not await _stranger_acked(stranger, process.sysid, _arm)
            stranger.mav.set_mode_send(process.sysid,
                                       mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)
        finally:
            stranger.close()
        await asyncio.sleep(1.0)
        assert not boat.state.armed and boat.state.mode == "LOITER"
        await boat.set_mode("HOLD")  # our signed command still works
        await boat.setup_signing(None)  # leave the shared boat as we found it
    finally:
        await bridge.close()


def _request_home(link, sysid: int) -> None:
    link.mav.command_long_send(sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                               mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)


def _arm(link, sysid: int) -> None:
    link.mav.command_long_send(sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                               1, 21196, 0, 0, 0, 0, 0)


async def _stranger_acked(link, sysid: int, send, wait_s: float = 1.5) -> bool:
    """Whether a COMMAND_ACK comes back to the stranger for what ``send`` sends (3 tries)."""
    while link.recv_match(blocking=False) is not None:
        pass  # what arrived before does not count
    deadline = time.monotonic() + wait_s
    tries = 0
    while time.monotonic() < deadline:
        if tries < 3:
            send(link, sysid)
            tries += 1
        await asyncio.sleep(0.1)
        while (msg := link.recv_match(blocking=False)) is not None:
            if msg.get_type() == "COMMAND_ACK":
                return True
    return False
