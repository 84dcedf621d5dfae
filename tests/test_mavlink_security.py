"""The bridge against a hostile link: bad values, spoofed system ids, forged and replayed
signatures, dying background tasks. Real MAVLink bytes over 127.0.0.1; the attacker is a raw
UDP socket with its own pymavlink codec."""

from __future__ import annotations

import asyncio
import logging
import math
import stat
from collections.abc import Callable

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import (
    BackgroundTaskFailed,
    Bridge,
    BridgeError,
    distance_m,
    edge,
    generate_signing_key,
    load_signing_key,
    passphrase_key,
)
from bridge.link import encode, make_codec
from bridge.signing import SigningPolicy, is_signed
from tests.mavlink_fixtures import (  # noqa: F401  (the fixtures register by import)
    ARDUPILOT,
    BOAT,
    HOME,
    Attacker,
    boats_fixture,
    bounded,
    bridge_fixture,
    heartbeat,
    offset,
    position,
    sys_status,
    text,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))
ARMED_GUIDED = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)


async def until(predicate: Callable[[], bool], what: str, timeout: float = 3.0) -> None:
    """Poll ``predicate`` until it holds; fail naming ``what`` after ``timeout``."""
    try:
        async with asyncio.timeout(timeout):
            while not predicate():
                await asyncio.sleep(0.01)
    except TimeoutError:
        pytest.fail(f"not {what} within {timeout} s")


@pytest.fixture(name="attacker")
def attacker_fixture():
    made: list[Attacker] = []

    def make(**kwargs) -> Attacker:
        made.append(Attacker(**kwargs))
        return made[-1]

    yield make
    for a in made:
        a.close()


async def pushed_boat(bridge: Bridge, boats, *, arm: bool = True, **kwargs):
    """A boat pushing to the bridge's udpin port (SITL's --out), armed in GUIDED."""
    link = await bridge.add_link("udpin:127.0.0.1:0")
    port = link.transport.local_port
    boat = await boats(1, gcs_port=port, **kwargs)
    vehicle = await bridge.wait_vehicle(1, timeout=3)
    if arm:
        await vehicle.wait_ready_to_arm(timeout=5)
        await vehicle.arm(timeout=5)
        await vehicle.set_mode("GUIDED")
    return boat, vehicle, port


async def fake_autopilot(bridge: Bridge, sysid: int = 5):
    """A hand-driven autopilot over TCP: the test is the vehicle's own route."""
    link = await bridge.add_link("tcpin:127.0.0.1:0")
    _reader, writer = await asyncio.open_connection("127.0.0.1", link.transport.local_port)
    codec = make_codec(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1)

    def send(*msgs: mavlink.MAVLink_message) -> None:
        for msg in msgs:
            writer.write(encode(codec, msg))

    send(heartbeat())
    vehicle = await bridge.wait_vehicle(sysid, timeout=2, request_streams=False)
    return vehicle, send, writer


async def synced(vehicle, send, words: str) -> None:
    """Send a STATUSTEXT and wait for it: everything sent before it has been handled."""
    send(text(words))
    await until(lambda: any(t.text == words for t in vehicle.status_texts), f"text {words!r}")


# -- the rules at the edge (pure) ------------------------------------------------------------


def test_edge_rules_name_the_field_and_keep_the_no_fix_zeros() -> None:
    assert edge.check(position(0, 0)) is None  # (0, 0) is "no fix", not out of range
    assert edge.check(position(43.4, -3.8)) is None
    assert edge.check(position(0, 0, lat_int=2_000_000_000)) == "GLOBAL_POSITION_INT.lat out of range"
    assert edge.check(position(1, 181)) == "GLOBAL_POSITION_INT.lon out of range"
    assert edge.check(position(1, 1, hdg=65535)) is None  # unknown heading
    assert edge.check(position(1, 1, hdg=36000)) == "GLOBAL_POSITION_INT.hdg out of range"
    assert edge.check(position(1, 1, vx=-30000)) == "GLOBAL_POSITION_INT.vx out of range"
    assert edge.check(sys_status(-1)) is None and edge.check(sys_status(100)) is None
    assert edge.check(sys_status(120)) == "SYS_STATUS.battery_remaining out of range"
    gps = mavlink.MAVLink_gps_raw_int_message(0, 42, 0, 0, 0, 0, 0, 0, 0, 255)
    assert edge.check(gps) == "GPS_RAW_INT.fix_type not a known value"
    nan = mavlink.MAVLink_attitude_message(0, 0, 0, math.nan, 0, 0, 0)
    assert edge.check(nan) == "ATTITUDE.yaw not finite"
    inf = mavlink.MAVLink_vfr_hud_message(0, math.inf, 0, 0, 0, 0)
    assert edge.check(inf) == "VFR_HUD.groundspeed not finite"
    odd_mode = mavlink.MAVLink_heartbeat_message(BOAT, ARDUPILOT, 255, 0xFFFFFFFF, 4, 3)
    assert edge.check(odd_mode) is None  # any custom/base mode is a mode, just an unknown one
    assert "-90..90" in edge.expected("GLOBAL_POSITION_INT.lat out of range")


def test_reject_log_warns_once_then_one_line_per_interval(caplog) -> None:
    now = [0.0]
    rejects = edge.RejectLog(interval_s=10.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="bridge.edge"):
        for _ in range(50):
            rejects.reject("unsigned")
            now[0] += 0.125  # 50 packets over 6 s: one line
        assert len(caplog.records) == 1 and "unsigned" in caplog.records[0].getMessage()
        for _ in range(60):
            rejects.reject("unsigned")
            now[0] += 0.125  # packet 80 comes 10 s after the first line: one more line
        assert len(caplog.records) == 2
        assert "dropped 80 more" in caplog.records[1].getMessage()
        rejects.reject("bad signature")  # another reason gets its own first line
        assert len(caplog.records) == 3
    assert rejects.counts == {"unsigned": 110, "bad signature": 1}


# -- bad values ------------------------------------------------------------------------------


@bounded(5)
async def test_out_of_range_values_are_not_folded_and_are_counted(bridge) -> None:
    vehicle, send, writer = await fake_autopilot(bridge)
    send(position(43.46, -3.80, hdg=4500), sys_status(80))
    await until(lambda: vehicle.state.battery_remaining_pct == 80, "battery folded")
    with vehicle.listen("ATTITUDE") as attitudes:
        send(position(0, -3.80, lat_int=2_000_000_000),  # 200 degrees north
             position(43.46, -3.80, hdg=40000),
             sys_status(120),
             mavlink.MAVLink_attitude_message(0, 0, 0, math.nan, 0, 0, 0),
             mavlink.MAVLink_heartbeat_message(BOAT, ARDUPILOT, 0, 4, 200, 3))
        await synced(vehicle, send, "after the bad ones")
        assert attitudes.empty()  # the NaN attitude never reached a listener
    state = vehicle.state
    assert state.lat == pytest.approx(43.46) and state.heading_deg == pytest.approx(45.0)
    assert state.battery_remaining_pct == 80 and state.system_status == mavlink.MAV_STATE_STANDBY
    assert bridge.rejected["GLOBAL_POSITION_INT.lat out of range"] == 1
    assert bridge.rejected["GLOBAL_POSITION_INT.hdg out of range"] == 1
    assert bridge.rejected["SYS_STATUS.battery_remaining out of range"] == 1
    assert bridge.rejected["ATTITUDE.yaw not finite"] == 1
    assert bridge.rejected["HEARTBEAT.system_status not a known value"] == 1
    send(mavlink.MAVLink_heartbeat_message(BOAT, ARDUPILOT, 0, 0xFFFFFFFF, 3, 3))
    await until(lambda: vehicle.state.custom_mode == 0xFFFFFFFF, "odd mode folded")
    assert vehicle.state.mode == "MODE(4294967295)"
    writer.close()


@bounded(10)
async def test_garbage_from_a_stranger_is_dropped_and_the_boat_still_obeys(
        boats, bridge, attacker) -> None:
    boat, vehicle, port = await pushed_boat(bridge, boats)
    stranger = attacker()
    stranger.send(position(0, 0, lat_int=2_000_000_000), port)
    stranger.send(sys_status(120), port)
    frame = bytearray(encode(stranger.codec, heartbeat()))
    frame[-1] ^= 0xFF  # a broken checksum
    stranger.send_raw(bytes(frame), port)
    await until(lambda: bridge.rejected["SYS_STATUS.battery_remaining out of range"] == 1,
                "battery 120 counted")
    assert bridge.rejected["GLOBAL_POSITION_INT.lat out of range"] == 1
    await until(lambda: bridge.rejected["bad frame"] >= 1, "garbage counted")
    assert vehicle.state.battery_remaining_pct <= 100
    assert vehicle.state.lat < 90
    target = offset(HOME, 40, 20)
    await vehicle.goto(*target)
    assert boat.guided_target == pytest.approx(target, abs=1e-7)


async def test_a_stranger_on_thousands_of_ports_costs_bounded_memory(boats, bridge,
                                                                    attacker) -> None:
    """Every new source port is a new peer (and parser) of a udpin link: only the most
    recently heard are kept, and the real boat is still driven."""
    from bridge.link import MAX_PARSERS
    from bridge.transport import MAX_UDP_PEERS

    boat, vehicle, port = await pushed_boat(bridge, boats)
    link = bridge.links[0]
    strangers = [attacker(sysid=9) for _ in range(300)]
    for stranger in strangers:
        stranger.send(heartbeat(), port)
    await until(lambda: bridge.vehicles.get(9) is not None, "the strangers heard")
    await asyncio.sleep(0.2)  # let every datagram land
    assert len(link.transport.peers) <= MAX_UDP_PEERS
    assert len(link._parsers) <= MAX_PARSERS
    target = offset(HOME, -30, 10)
    await vehicle.goto(*target)
    assert boat.guided_target == pytest.approx(target, abs=1e-7)


# -- spoofed routes (no signing) ------------------------------------------------------------


@bounded(10)
async def test_a_strangers_heartbeat_does_not_steal_the_route(boats, bridge, attacker) -> None:
    boat, vehicle, port = await pushed_boat(bridge, boats)
    route = vehicle.route
    assert route[1] == ("127.0.0.1", boat.port)
    stranger = attacker()
    far = offset(HOME, 500, 500)
    for _ in range(3):  # disarmed, in HOLD, somewhere else
        stranger.send(heartbeat(), port)
        stranger.send(position(*far), port)
    await until(lambda: bridge.rejected["spoofed route"] >= 6, "spoofs counted")
    assert vehicle.route == route
    assert vehicle.state.armed and vehicle.state.mode == "GUIDED"
    assert distance_m(vehicle.state.lat, vehicle.state.lon, *boat.position) < 5
    target = offset(HOME, 30, -30)
    await vehicle.goto(*target)  # commands still go to the real boat
    assert boat.guided_target == pytest.approx(target, abs=1e-7)


@bounded(10)
async def test_the_route_moves_only_after_the_first_peer_falls_silent(attacker) -> None:
    async with Bridge(lost_after_s=0.5) as bridge:
        link = await bridge.add_link("udpin:127.0.0.1:0")
        port = link.transport.local_port
        radio1, radio2 = attacker(sysid=7), attacker(sysid=7)
        radio1.send(heartbeat(), port)
        vehicle = await bridge.wait_vehicle(7, timeout=2, request_streams=False)
        assert vehicle.route[1] == radio1.address
        radio1.send(heartbeat(), port)
        radio2.send(heartbeat(), port)  # the first radio is alive: the second is a spoof
        await until(lambda: bridge.rejected["spoofed route"] == 1, "spoof counted")
        assert vehicle.route[1] == radio1.address
        await vehicle.wait_link(lost=True, timeout=2)  # radio 1 went quiet
        radio2.send(heartbeat(base_mode=ARMED_GUIDED, custom_mode=15), port)
        await vehicle.wait_link(lost=False, timeout=2)  # the boat rejoined over radio 2
        assert vehicle.route[1] == radio2.address and vehicle.state.armed


# -- signing required ------------------------------------------------------------------------


@bounded(10)
async def test_unsigned_forged_and_replayed_frames_are_dropped(boats, attacker) -> None:
    async with Bridge(signing=KEY, require_signing=True) as bridge:
        boat, vehicle, port = await pushed_boat(bridge, boats, signing_key=KEY)
        assert vehicle.signed
        unsigned, forger = attacker(), attacker(key=OTHER_KEY)
        far = offset(HOME, 500, 500)
        for spoofer in (unsigned, forger):
            spoofer.send(heartbeat(), port)
            spoofer.send(position(*far), port)
        await until(lambda: bridge.rejected["unsigned"] >= 2
                    and bridge.rejected["bad signature"] >= 2, "forgeries counted")
        # A genuine signed frame, captured and sent again, is a replay.
        eavesdropper = attacker()
        eavesdropper.send(heartbeat(), boat.port)  # the boat drops it but now talks to us
        genuine = await eavesdropper.capture("HEARTBEAT")
        assert is_signed(genuine)
        eavesdropper.send_raw(genuine, port)
        await until(lambda: bridge.rejected["old signature timestamp"] >= 1, "replay counted")
        assert boat.stats["unsigned"] >= 1
        assert vehicle.state.armed and vehicle.state.mode == "GUIDED"
        assert distance_m(vehicle.state.lat, vehicle.state.lon, *boat.position) < 5
        assert vehicle.route[1] == ("127.0.0.1", boat.port)
        target = offset(HOME, 25, 25)
        await vehicle.goto(*target)
        assert boat.guided_target == pytest.approx(target, abs=1e-7)


@bounded(5)
async def test_a_correctly_signed_peer_may_take_the_route(attacker) -> None:
    async with Bridge(signing={9: KEY}, require_signing=True) as bridge:
        link = await bridge.add_link("udpin:127.0.0.1:0")
        port = link.transport.local_port
        radio1, radio2 = attacker(sysid=9, key=KEY), attacker(sysid=9, key=KEY)
        radio2.codec.signing.link_id = 1  # its own signing stream
        radio1.send(heartbeat(), port)
        vehicle = await bridge.wait_vehicle(9, timeout=2, request_streams=False)
        radio2.send(heartbeat(), port)
        await until(lambda: vehicle.route[1] == radio2.address, "route on the signed peer")
        assert bridge.rejected["spoofed route"] == 0


@bounded(10)
async def test_keys_per_boat_on_one_link(boats) -> None:
    keys = {1: KEY, 2: OTHER_KEY}
    async with Bridge(signing=keys, require_signing=True) as bridge:
        link = await bridge.add_link("udpin:127.0.0.1:0")
        port = link.transport.local_port
        fleet = [await boats(1, gcs_port=port, signing_key=KEY),
                 await boats(2, gcs_port=port, signing_key=OTHER_KEY, home=offset(HOME, 0, 20))]
        vehicles = await bridge.wait_vehicles([1, 2], timeout=3)
        for vehicle, boat in zip(vehicles, fleet, strict=True):
            await vehicle.wait_ready_to_arm(timeout=5)
            await vehicle.arm(timeout=5)
            assert boat.armed and vehicle.signed
        assert bridge.rejected["bad signature"] == 0  # each boat's frames checked with its key


# -- the boat's side of signing --------------------------------------------------------------


@bounded(5)
async def test_a_keyed_boat_ignores_unsigned_and_replayed_commands(boats, attacker) -> None:
    boat = await boats(1, gps_fix_delay_s=0, signing_key=KEY)
    arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                               0, 1, 0, 0, 0, 0, 0, 0)
    disarm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                                  0, 0, 0, 0, 0, 0, 0, 0)
    stranger, gcs = attacker(sysid=255, compid=190), attacker(sysid=255, compid=190, key=KEY)
    stranger.send(arm, boat.port)
    stranger.send(mavlink.MAVLink_radio_status_message(200, 180, 90, 50, 40, 0, 0), boat.port)
    await until(lambda: boat.stats["unsigned"] == 1 and boat.stats["received"] == 1,
                "unsigned arm dropped, radio status taken")
    assert not boat.armed
    signed_arm = gcs.send(arm, boat.port)
    await until(lambda: boat.armed, "armed by the signed command")
    gcs.send(disarm, boat.port)
    await until(lambda: not boat.armed, "disarmed")
    gcs.send_raw(signed_arm, boat.port)  # the captured arm, once more
    await until(lambda: boat.stats["old signature timestamp"] == 1, "replay counted")
    assert not boat.armed
    reply = await gcs.capture("HEARTBEAT")
    assert is_signed(reply)  # a keyed boat signs what it sends


@bounded(10)
async def test_setup_signing_provisions_a_keyless_boat(boats, bridge, attacker) -> None:
    boat = await boats(1, gps_fix_delay_s=0)
    await bridge.add_link(boat.address)
    vehicle = await bridge.wait_vehicle(1, timeout=2)
    assert boat.signing_key is None and not vehicle.signed
    await vehicle.setup_signing(KEY)
    assert boat.signing_key == KEY and vehicle.signed and vehicle.signing_key == KEY
    stranger = attacker(sysid=255, compid=190)
    stranger.send(mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0), boat.port)
    await until(lambda: boat.stats["unsigned"] >= 1, "unsigned arm dropped")
    await vehicle.arm(timeout=3)  # our commands are signed now
    assert boat.armed
    with pytest.raises(BridgeError, match="armed"):
        await vehicle.setup_signing(OTHER_KEY)
    await vehicle.disarm()
    await vehicle.setup_signing(None)  # and off again
    assert boat.signing_key is None and not vehicle.signed


# -- key files -------------------------------------------------------------------------------


def test_key_files(tmp_path) -> None:
    hex_file, raw_file, phrase_file = (tmp_path / n for n in ("k.hex", "k.bin", "k.txt"))
    hex_file.write_text(KEY.hex().upper() + "\n")
    raw_file.write_bytes(KEY)
    phrase_file.write_text("correct horse battery staple\n")
    assert load_signing_key(hex_file) == KEY and load_signing_key(hex_file, "hex") == KEY
    assert load_signing_key(raw_file) == KEY and load_signing_key(raw_file, "raw") == KEY
    assert load_signing_key(phrase_file, "passphrase") == passphrase_key(
        "correct horse battery staple")
    with pytest.raises(ValueError, match=r"k\.txt.*64 hex characters.*passphrase"):
        load_signing_key(phrase_file)
    with pytest.raises(ValueError, match=r"k\.bin.*64 hex characters"):
        load_signing_key(raw_file, "hex")
    new = tmp_path / "fleet.key"
    key = generate_signing_key(new)
    assert load_signing_key(new) == key and len(key) == 32
    assert stat.S_IMODE(new.stat().st_mode) == 0o600
    with pytest.raises(FileExistsError):
        generate_signing_key(new)
    assert generate_signing_key(new, overwrite=True) != key


def test_signing_policy_rejects_bad_keys_and_needs_one_to_require() -> None:
    with pytest.raises(ValueError, match=r"system 3.*32 bytes, got 5"):
        SigningPolicy({3: b"short"})
    with pytest.raises(ValueError, match="require_signing needs a signing key"):
        Bridge(require_signing=True)
    with pytest.raises(ValueError, match="not both"):
        Bridge(signing=KEY, signing_key=KEY)


# -- background failures ---------------------------------------------------------------------


@bounded(5)
async def test_a_dying_background_task_is_logged_recorded_and_awaitable(caplog) -> None:
    async with Bridge(heartbeat_hz=50) as bridge:
        await bridge.add_link("udpin:127.0.0.1:0")

        def broken(_link) -> None:
            raise RuntimeError("heartbeat encoder broke")

        bridge._send_heartbeat = broken
        with (caplog.at_level(logging.ERROR, logger="bridge.bridge"),
              pytest.raises(BackgroundTaskFailed, match="gcs heartbeat") as failed):
            await bridge.wait_failure()
        assert isinstance(bridge.failure, RuntimeError)
        assert failed.value.__cause__ is bridge.failure
        assert any(r.exc_info and "heartbeat encoder broke" in str(r.exc_info[1])
                   for r in caplog.records)


@bounded(5)
async def test_closing_is_not_a_failure() -> None:
    bridge = Bridge()
    async with bridge:
        await bridge.add_link("udpin:127.0.0.1:0")
        await asyncio.sleep(0.05)
    assert bridge.failure is None
