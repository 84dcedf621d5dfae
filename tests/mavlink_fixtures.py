"""Shared fixtures for the MAVLink tests: simulated boats on loopback and a bridge.

A test module imports the fixture functions (``boats_fixture``, ``bridge_fixture``) and asks
for them by their fixture names (``boats``, ``bridge``); conftest.py belongs to others.
Every endpoint binds 127.0.0.1 port 0, so each test gets free ports of its own.
"""

from __future__ import annotations

import asyncio
import functools
import socket
from collections.abc import AsyncIterator, Awaitable, Callable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from shapely.geometry import Point, Polygon

from bridge import Bridge
from bridge.link import encode, make_codec
from sim.sitl.boat import SitlBoat
from sim.sitl.boat_model import BoatParams, moved

HOME = (43.46280, -3.80490)
SPEEDUP = 20.0  # simulated seconds per wall second
FIX_DELAY_S = 20.0  # simulated seconds to a GPS fix: 1 s of wall time at SPEEDUP
EKF_DELAY_S = 0.0  # position estimate at the fix (ArduPilot: ~18 s later; tests/test_mission.py
# and the parity test cover that start-up; these bridge tests start from a ready boat)
PARAMS = BoatParams(cruise_speed_m_s=3.0, turn_rate_deg_s=60.0, accel_m_s2=1.0,
                    acceptance_radius_m=2.0)


def offset(point: tuple[float, float], north_m: float, east_m: float) -> tuple[float, float]:
    """The point ``north_m``/``east_m`` metres from ``point`` (lat, lon)."""
    return moved(*point, north_m, east_m)


def square(center: tuple[float, float], half_m: float) -> list[tuple[float, float]]:
    """A square of (lat, lon) vertices, ``2 * half_m`` metres across, counter-clockwise."""
    return [offset(center, n, e) for n, e in
            ((-half_m, -half_m), (-half_m, half_m), (half_m, half_m), (half_m, -half_m))]


class ShapelyArea:
    """The ``area`` the bridge expects, backed by shapely (the site module will provide one)."""

    def __init__(self, vertices: list[tuple[float, float]]) -> None:
        self.polygon = Polygon([(lon, lat) for lat, lon in vertices])  # shapely is x=lon, y=lat

    def contains(self, lat: float, lon: float) -> bool:
        return self.polygon.contains(Point(lon, lat))


def bounded(seconds: float) -> Callable:
    """Fail an async test that runs longer than ``seconds`` instead of hanging the suite."""
    def wrap(test: Callable[..., Awaitable[None]]) -> Callable[..., Awaitable[None]]:
        @functools.wraps(test)
        async def run(*args, **kwargs) -> None:
            async with asyncio.timeout(seconds):
                await test(*args, **kwargs)
        return run
    return wrap


BoatFactory = Callable[..., Awaitable[SitlBoat]]


@pytest.fixture(name="boats")
async def boats_fixture() -> AsyncIterator[BoatFactory]:
    """``await boats(sysid, **SitlBoat kwargs)`` starts a boat; all are stopped afterwards."""
    started: list[SitlBoat] = []

    async def make(sysid: int = 1, **kwargs) -> SitlBoat:
        options = {"home": HOME, "speedup": SPEEDUP, "gps_fix_delay_s": FIX_DELAY_S,
                   "ekf_gps_delay_s": EKF_DELAY_S, "params": PARAMS}
        options.update(kwargs)
        boat = SitlBoat(sysid, **options)
        await boat.start()
        started.append(boat)
        return boat

    yield make
    for boat in started:
        await boat.stop()


@pytest.fixture(name="bridge")
async def bridge_fixture() -> AsyncIterator[Bridge]:
    """A bridge with default settings (5 s link loss, 5 Hz position)."""
    async with Bridge() as b:
        yield b


async def ready_boat(bridge: Bridge, boat: SitlBoat, mode: str = "GUIDED"):
    """Connect to ``boat``, arm it once it has a fix, and put it in ``mode``."""
    await bridge.add_link(boat.address)
    vehicle = await bridge.wait_vehicle(boat.sysid, timeout=3)
    await vehicle.wait_ready_to_arm(timeout=5)
    await vehicle.arm(timeout=5)
    await vehicle.set_mode(mode)
    return vehicle


# -- a stranger on the link -------------------------------------------------------------------
BOAT = mavlink.MAV_TYPE_SURFACE_BOAT
ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def heartbeat(base_mode: int = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode: int = 4,
              status: int = mavlink.MAV_STATE_STANDBY) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(BOAT, ARDUPILOT, base_mode, custom_mode, status, 3)


def position(lat: float, lon: float, *, lat_int: int | None = None, hdg: int = 9000,
             vx: int = 0) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_global_position_int_message(
        0, round(lat * 1e7) if lat_int is None else lat_int, round(lon * 1e7), 0, 0, vx, 0, 0,
        hdg)


def sys_status(battery_pct: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 12600, 50, battery_pct,
                                              0, 0, 0, 0, 0, 0)


def text(words: str) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, words.encode())


class Attacker:
    """A stranger on loopback: its own UDP port, any system id, optionally a key."""

    def __init__(self, sysid: int = 1, compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
                 key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.codec = make_codec(sysid, compid, signing_key=key)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def send(self, msg: mavlink.MAVLink_message, port: int) -> bytes:
        data = encode(self.codec, msg)
        self.send_raw(data, port)
        return data

    def send_raw(self, data: bytes, port: int) -> None:
        self.sock.sendto(data, ("127.0.0.1", port))

    async def capture(self, wanted: str, timeout: float = 3.0) -> bytes:
        """The raw bytes of the next ``wanted`` message that arrives at our socket."""
        loop, parser = asyncio.get_running_loop(), make_codec(0, 0)
        async with asyncio.timeout(timeout):
            while True:
                data = await loop.sock_recv(self.sock, 4096)
                for msg in parser.parse_buffer(data) or ():
                    if msg.get_type() == wanted:
                        return bytes(msg.get_msgbuf())

    def close(self) -> None:
        self.sock.close()
