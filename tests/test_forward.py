"""The ground-station forward (bridge/forward.py): a QGroundControl-like ground station, made of
pymavlink over real UDP on 127.0.0.1, shares the simulated boats with the planner."""

from __future__ import annotations

import asyncio
import dataclasses
import socket
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import Bridge
from planner.mission_log import read_log
from planner.simulate import SimOptions, simulate
from planner.site import SiteConfigError, load_site
from tests.mavlink_fixtures import (  # noqa: F401  (the fixtures register by import)
    Attacker,
    boats_fixture,
    bounded,
    bridge_fixture,
    ready_boat,
)

POND = Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"
MANUAL = 0  # Rover's custom mode number
KEY = bytes(range(32))


class GroundStation:
    """A ground station without the fleet's key (sysid 255 / compid 190, as QGroundControl),
    listening where the planner's ``udpout:`` forward sends."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.codec = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.heartbeats: dict[int, list[int]] = {}  # sysid -> custom modes seen, in order
        self.positions: dict[int, int] = {}  # sysid -> GLOBAL_POSITION_INT count
        self.acks: list[tuple[int, int, int]] = []  # (sysid, command, result)
        self.planner: tuple[str, int] | None = None  # where the forward sends from

    @property
    def address(self) -> str:
        return f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"

    async def listen(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            data, addr = await loop.sock_recvfrom(self.sock, 65536)
            self.planner = addr
            for msg in self.parser.parse_buffer(data) or ():
                src, kind = msg.get_srcSystem(), msg.get_type()
                if kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_SURFACE_BOAT:
                    self.heartbeats.setdefault(src, []).append(msg.custom_mode)
                elif kind == "GLOBAL_POSITION_INT":
                    self.positions[src] = self.positions.get(src, 0) + 1
                elif kind == "COMMAND_ACK":
                    self.acks.append((src, msg.command, msg.result))

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.send_raw(msg.pack(self.codec))

    def send_raw(self, data: bytes) -> None:
        assert self.planner is not None, "nothing heard from the forward yet"
        self.sock.sendto(data, self.planner)

    def take_over(self, sysid: int) -> None:
        """MANUAL, as QGC's mode menu does it (DO_SET_MODE) and as MAVProxy's "mode" does
        (SET_MODE); unsigned: this ground station has no key."""
        flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self.send(mavlink.MAVLink_command_long_message(
            sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, flag, MANUAL, 0, 0, 0, 0, 0))
        self.send(mavlink.MAVLink_set_mode_message(sysid, flag, MANUAL))

    def close(self) -> None:
        self.sock.close()


async def test_a_ground_station_sees_every_boat_and_takes_one_over(tmp_path) -> None:
    """Through the forward a keyless ground station sees the four signed boats (heartbeats,
    positions), switches one to MANUAL, gets the boat's ack, and the planner stops planning
    for that boat while the others fly on."""
    site = load_site(POND)
    gcs = GroundStation()
    listener = asyncio.create_task(gcs.listen())
    taken = 4  # sysid of cleaner-2, boat index 3
    fleet_ref = {}

    def on_step(plan) -> None:
        if plan.step == 3:
            assert set(gcs.heartbeats) == {1, 2, 3, 4}, gcs.heartbeats
            gcs.take_over(taken)

    options = SimOptions(out=tmp_path, speedup=100.0, steps=10, free_ports=True, seed=5,
                         forward=(gcs.address,))
    try:
        async with asyncio.timeout(40):
            report = await simulate(site, options, on_step=on_step,
                                    mission_hook=lambda _m, f: fleet_ref.setdefault("fleet", f))
    finally:
        listener.cancel()
        gcs.close()
    assert report.reason == "completed"
    assert set(gcs.heartbeats) == {1, 2, 3, 4} and set(gcs.positions) == {1, 2, 3, 4}
    # (the planner's own DO_SET_MODE acks reach the ground station too: the proof that the
    # boat took the ground station's command is its MANUAL heartbeat and the log below)
    assert (taken, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED) in gcs.acks
    assert gcs.heartbeats[taken][-1] == MANUAL  # the ground station sees the boat in MANUAL
    steps = read_log(report.log).steps
    assert all(s["sent"][3] for s in steps[:3])
    later = steps[5:]
    assert later and all(not s["present"][3] and not s["sent"][3] for s in later)
    assert all(all(s["sent"][i] for i in (0, 1, 2)) for s in later), "the others fly on"
    assert fleet_ref["fleet"].boats[3].mode == "MANUAL"
    assert not any(r.startswith("forward") for r in report.edge["mavlink_rejected"])


@bounded(20)
async def test_hostile_bytes_at_the_forward_are_dropped_and_counted(boats) -> None:
    """Garbage from the ground station's address, a command from another local port, a
    SETUP_SIGNING, a frame claiming a boat's system id and one for no boat are dropped and
    counted; the boats keep their mode and key; the real ground station still gets through
    afterwards, and a flood of its frames is rate limited."""
    boat = await boats(1, signing_key=KEY)
    other = await boats(2, signing_key=KEY)
    gcs, stranger = GroundStation(), Attacker(sysid=255, compid=190)
    listener = asyncio.create_task(gcs.listen())
    try:
        async with Bridge(signing=KEY, require_signing=True) as bridge:
            forward = await bridge.add_forward(gcs.address)
            vehicle = await ready_boat(bridge, boat)
            await ready_boat(bridge, other)
            async with asyncio.timeout(5):
                while set(gcs.heartbeats) != {1, 2}:
                    await asyncio.sleep(0.05)
            flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            gcs.send_raw(b"\xfd\x09\x00\x00\x00" + bytes(range(40)) + b"\xfe\xff" * 20)
            stranger.send(mavlink.MAVLink_set_mode_message(1, flag, MANUAL), forward.local_port)
            gcs.send(mavlink.MAVLink_setup_signing_message(1, 1, bytes(32), 0))
            impostor = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
            gcs.send_raw(mavlink.MAVLink_set_mode_message(1, flag, MANUAL).pack(impostor))
            gcs.send(mavlink.MAVLink_set_mode_message(77, flag, MANUAL))  # no such boat
            await asyncio.sleep(0.5)
            rejected = bridge.rejected
            assert rejected["bad frame"] + rejected["forward: unknown message"] >= 1
            assert rejected["forward: not the ground station"] == 1
            assert rejected["forward: SETUP_SIGNING refused"] == 1
            assert rejected["forward: source is a boat"] == 1
            assert rejected["forward: no such boat"] == 1
            assert boat.mode == "GUIDED" and vehicle.state.mode == "GUIDED"
            assert boat.signing_key == KEY and other.signing_key == KEY
            gcs.take_over(1)  # the ground station itself still commands the boat
            async with asyncio.timeout(3):
                while vehicle.state.mode != "MANUAL":
                    await asyncio.sleep(0.05)
            assert other.mode == "GUIDED"
            async with asyncio.timeout(5):  # a flood: routing to the boats is rate limited
                while not rejected["forward: rate limit"]:
                    for _ in range(50):  # (in bursts the socket's receive buffer holds)
                        gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
                    await asyncio.sleep(0.005)
            assert bridge.failure is None and forward.routed >= 2
    finally:
        listener.cancel()
        gcs.close()
        stranger.close()


@bounded(10)
async def test_a_udpin_forward_answers_the_ground_station_that_calls(boats, bridge) -> None:
    """``udpin:``: the ground station sends first (MAVProxy's ``--master udpout:...``), then
    gets the boat's stream and can command it."""
    boat = await boats(1)
    gcs = GroundStation()
    listener = asyncio.create_task(gcs.listen())
    try:
        forward = await bridge.add_forward("udpin:127.0.0.1:0")
        vehicle = await ready_boat(bridge, boat)
        gcs.planner = ("127.0.0.1", forward.local_port)
        gcs.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        async with asyncio.timeout(3):
            while 1 not in gcs.positions:
                await asyncio.sleep(0.05)
        gcs.take_over(1)
        async with asyncio.timeout(3):
            while vehicle.state.mode != "MANUAL":
                await asyncio.sleep(0.05)
    finally:
        listener.cancel()
        gcs.close()


async def test_run_forwards_to_the_ground_stations_of_the_site(tmp_path) -> None:
    """``trashfleet run``: the site's ``forward:`` reaches a ground station."""
    from tests.test_mission import fly_site_boats

    gcs = GroundStation()
    listener = asyncio.create_task(gcs.listen())
    pond = load_site(POND)
    site = dataclasses.replace(pond, config=pond.config.model_copy(
        update={"forward": [gcs.address]}))
    try:
        result, _boats = await fly_site_boats(site, tmp_path, steps=2)
    finally:
        listener.cancel()
        gcs.close()
    assert result.reason == "completed"
    assert set(gcs.heartbeats) == {1, 2, 3, 4} and set(gcs.positions) == {1, 2, 3, 4}


def test_site_forward_addresses_are_checked(tmp_path) -> None:
    text = POND.read_text()

    def site_with(extra: str):
        path = tmp_path / "site.yaml"
        path.write_text(text + extra)
        return load_site(path)

    assert site_with('forward: ["udpout:127.0.0.1:14550"]\n').forward == (
        "udpout:127.0.0.1:14550",)
    assert load_site(POND).forward == ()
    with pytest.raises(SiteConfigError, match="forward_allow_remote"):
        site_with('forward: ["udpout:192.168.1.20:14550"]\n')
    with pytest.raises(SiteConfigError, match="ground station's UDP address"):
        site_with('forward: ["tcp:127.0.0.1:5760"]\n')
    remote = site_with('forward: ["udpout:192.168.1.20:14550"]\nforward_allow_remote: true\n')
    assert remote.forward == ("udpout:192.168.1.20:14550",)
