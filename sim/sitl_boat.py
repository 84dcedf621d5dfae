"""SITL-like MAVLink boats that answer what an ArduPilot Rover motorboat answers.

Each :class:`SitlBoat` is one autopilot with its own system id and its own loopback endpoint
(UDP or TCP server, like ArduPilot SITL's ``udpin``/``tcp:5760``; or pushing UDP to a ground
station's ``udpin`` port like SITL's ``--out``). What a ground station can see is modelled:

- HEARTBEAT as MAV_TYPE_SURFACE_BOAT / MAV_AUTOPILOT_ARDUPILOTMEGA, Rover custom modes
  (MANUAL 0, HOLD 4, LOITER 5, AUTO 10, RTL 11, GUIDED 15), SAFETY_ARMED in base_mode;
- a boot phase as ArduPilot 4.7's: no GPS fix for ``gps_fix_delay_s``, until then arming is
  refused (COMMAND_ACK FAILED + STATUSTEXT "PreArm: ..."); the position estimate uses GPS
  ``ekf_gps_delay_s`` later, and until then an armed boat refuses modes that need a position
  ("Flight mode change failed") and arming in one is refused ("PreArm: Mode requires
  position"); a disarmed boat takes any mode; SYS_STATUS carries the pre-arm health bit;
- COMMAND_ACK for every COMMAND_LONG / COMMAND_INT (UNSUPPORTED for unknown commands);
- MAV_CMD_SET_MESSAGE_INTERVAL / REQUEST_MESSAGE honoured for the messages it can make;
- GUIDED SET_POSITION_TARGET_GLOBAL_INT followed by :class:`~sim.boat_model.BoatModel`
  (ignored outside an enabled fence, as ArduPilot rejects such destinations), then holding;
  HOLD, LOITER, RTL (home), AUTO (NAV_WAYPOINT items, then HOLD);
- the mission protocol for missions, fences and rally points, with fence validation;
- MAV_CMD_DO_REPOSITION (COMMAND_INT, as Rover), DO_FENCE_ENABLE, DO_CHANGE_SPEED,
  DO_SET_HOME, NAV_RETURN_TO_LAUNCH;
- MAVLink 2 signing as ArduPilot does it (``GCS_Signing.cpp`` and the C library's
  ``mavlink_signature_check``): with a key the boat signs everything it sends and silently
  drops (counting in ``stats``) frames that are unsigned, wrongly signed, or whose timestamp
  is not newer than the last of their (sysid, compid, link_id) stream, or, for a new stream,
  more than 60 s behind its own; RADIO_STATUS and RADIO pass unsigned. One signing state
  is shared by every link, as ArduPilot's. SETUP_SIGNING sets the key (an all-zero key with
  timestamp 0 turns signing off) unless armed ("ERROR: Won't setup signing when armed"); it
  arrives from a signed link, or from any link while the boat has no key. The timestamp starts
  60 s past the one it was given (ArduPilot's restart rule, since it saves it every 30 s) and
  follows the GPS clock once it has a fix. Not modelled: ArduPilot's channel 0 (USB), which
  takes unsigned frames, and the per-link MAVn_OPTIONS switch.

Time: simulated time runs ``speedup`` times faster than wall time. Physics, boot delay,
battery and stream *rates* are in simulated time (a 5 Hz position stream at speedup 10 arrives
at 50 Hz wall), but a stream is sent at most once per tick (``tick_hz`` wall, so 50 Hz by
default), and the HEARTBEAT is also sent at least once per wall second whatever the speed-up:
link-loss detection is a wall-clock matter on the ground side, so a slowed-down sim must not
look lost. ``drop_link(seconds)`` counts wall seconds for the same reason.

Not imported by :mod:`sim` (the sim core does no I/O). Listens on 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .boat_model import BoatModel, BoatParams, point_in_polygon

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"

MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "AUTO": 10, "RTL": 11,
         "SMART_RTL": 12, "GUIDED": 15, "INITIALISING": 16}
MODE_NAMES = {v: k for k, v in MODES.items()}
_NEEDS_POSITION = {"LOITER", "AUTO", "RTL", "SMART_RTL", "GUIDED"}
_GUIDED_LIKE = {"GUIDED", "AUTO", "RTL", "SMART_RTL", "LOITER"}

_FENCE_VERTEX = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                 mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
_FENCE_COMMANDS = set(_FENCE_VERTEX) | {
    mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT}
_MISSION_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                  mavlink.MAV_MISSION_TYPE_RALLY)
_MAX_ITEMS = {mavlink.MAV_MISSION_TYPE_MISSION: 700, mavlink.MAV_MISSION_TYPE_FENCE: 84,
              mavlink.MAV_MISSION_TYPE_RALLY: 20}
_GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_POS_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE)
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
            | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
_NEED_FIX = (mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS
             | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
_ARDUPILOT_FORCE = 21196  # ArduPilot's "force" magic for arm/disarm param2
FIRMWARE = "ArduRover V4.5.7 (trashfleet sim)"
_FW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
_RETRY_WALL_S = 1.0  # mission protocol re-request period (wall)
_HEARTBEAT_WALL_S = 1.0
_SIGNING_EPOCH = 1420070400  # 2015-01-01 UTC; signing timestamps count 10 us from there
_SIGNING_RESTART_S = 60  # ArduPilot starts 60 s past its saved timestamp
_NEW_STREAM_SLACK = 60 * 100_000  # a new stream may start at most 60 s behind us (10 us)
_ACCEPT_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
SIGNING_REJECTS = ("unsigned", "bad signature", "old signature timestamp")


def signing_timestamp_now() -> int:
    """The wall clock as a MAVLink signing timestamp (10 us units since 2015-01-01)."""
    return int((time.time() - _SIGNING_EPOCH) * 100_000)


@dataclass
class _Peer:
    """Somebody we talk to: its own parser, and how to send it bytes."""

    send: Callable[[bytes], None]
    parser: mavlink.MAVLink = field(default_factory=lambda: _codec(0, 0))


class _Codec(mavlink.MAVLink):
    """pymavlink's codec with ArduPilot's signature check: the signature first, then the
    timestamp rules (pymavlink records the timestamp before it checks the signature, which
    would let a forged frame push a stream's timestamp ahead of the real sender)."""

    on_reject: Callable[[str], None] | None = None
    _failed: str | None = None

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            self._failed = "bad signature"
            return False
        stream = (msgbuf[-13], srcSystem, srcComponent)
        stamp = int.from_bytes(msgbuf[-12:-6], "little")
        last = signing.stream_timestamps.get(stream)
        if (stamp <= last) if last is not None else (stamp + _NEW_STREAM_SLACK < signing.timestamp):
            self._failed = "old signature timestamp"
            return False
        signing.stream_timestamps[stream] = stamp
        signing.timestamp = max(signing.timestamp, stamp)  # we send no older than we heard
        return True

    def accept_unsigned(self, msg_id: int) -> bool:
        """ArduPilot's accept_unsigned_callback; called for unsigned and failed frames."""
        failed, self._failed = self._failed or "unsigned", None
        if msg_id in _ACCEPT_UNSIGNED:
            return True
        if self.on_reject is not None:
            self.on_reject(failed)
        return False


def _codec(sysid: int, compid: int) -> _Codec:
    codec = _Codec(None, srcSystem=sysid, srcComponent=compid)
    codec.robust_parsing = True
    return codec


@dataclass
class _Upload:
    """A mission upload in progress (vehicle side)."""

    mission_type: int
    count: int
    peer: tuple[int, int]
    items: list = field(default_factory=list)
    last_request: float = 0.0
    tries: int = 0


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, boat: SitlBoat) -> None:
        self._boat = boat

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self._boat._udp_received(data, addr[:2])

    def error_received(self, exc: Exception) -> None:
        pass  # nobody listening at a pushed-to address yet


class SitlBoat:
    """One simulated ArduPilot Rover boat on its own loopback endpoint.

    ``transport`` "udp": the boat listens on UDP ``port`` (0 = any free one) and answers whoever
    sends to it (ground side: ``udpout:127.0.0.1:PORT``); with ``gcs_port`` it also pushes to a
    ground station's UDP port (ground side: ``udpin:127.0.0.1:GCS_PORT``). "tcp": the boat is a
    TCP server (ground side: ``tcp:127.0.0.1:PORT``).
    """

    def __init__(
        self,
        sysid: int,
        home: tuple[float, float],
        *,
        transport: str = "udp",
        port: int = 0,
        gcs_port: int | None = None,
        speedup: float = 1.0,
        gps_fix_delay_s: float = 30.0,
        ekf_gps_delay_s: float = 0.0,
        params: BoatParams | None = None,
        heading_deg: float = 0.0,
        tick_hz: float = 50.0,
        battery_wh: float = 200.0,
        signing_key: bytes | None = None,
        signing_timestamp: int | None = None,
    ) -> None:
        if transport not in ("udp", "tcp"):
            raise ValueError("transport must be 'udp' or 'tcp'")
        self.sysid = sysid
        self.compid = mavlink.MAV_COMP_ID_AUTOPILOT1
        self.home = home
        self.transport = transport
        self.speedup = speedup
        self.gps_fix_delay_s = gps_fix_delay_s
        self.tick_hz = tick_hz
        self.model = BoatModel(home[0], home[1], heading_deg, params)
        self.mode = "HOLD"
        self.armed = False
        self.gps_fix = gps_fix_delay_s <= 0
        # ArduPilot passes its pre-arm checks at the fix, but its position estimate uses GPS
        # (what an armed boat needs for GUIDED, LOITER...) only later: ~19 s in SITL 4.7
        self.ekf_gps_delay_s = ekf_gps_delay_s
        self.position_ok = self.gps_fix and ekf_gps_delay_s <= 0
        self.fence_enabled = False
        self.items: dict[int, list] = {t: [] for t in _MISSION_TYPES}
        self.mission_index = 0
        self.guided_target: tuple[float, float] | None = None
        self.battery_wh = battery_wh
        self._battery_full_wh = battery_wh
        self.stats = {"sent": 0, "received": 0, **{reason: 0 for reason in SIGNING_REJECTS}}
        self._port = port
        self._gcs_port = gcs_port
        self._codec = _codec(sysid, self.compid)
        # One signing state for the encoder and every peer's parser: ArduPilot shares its
        # key, timestamp and stream table across links.
        self._signing = self._codec.signing
        self._signing.allow_unsigned_callback = _Codec.accept_unsigned
        self._set_signing(signing_key, signing_timestamp)
        self._peers: dict[object, _Peer] = {}
        self._udp: asyncio.DatagramTransport | None = None
        self._server: asyncio.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._task: asyncio.Task | None = None
        self._intervals: dict[int, float] = {}  # msg id -> interval in sim seconds
        self._next_due: dict[int, float] = {}
        self._last_heartbeat_wall = -math.inf
        self._link_down_until = 0.0
        self._upload: _Upload | None = None
        self._wall0 = 0.0
        self._sim_now = 0.0
        self._generators = self._message_generators()
        self._handlers = self._message_handlers()
        for msg_id, hz in ((mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0),
                           (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1.0),
                           (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 1.0),
                           (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1.0)):
            self._intervals[msg_id] = 1.0 / hz

    # -- lifecycle -----------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Bind the endpoint (127.0.0.1 only) and start simulating."""
        loop = asyncio.get_running_loop()
        self._wall0 = loop.time()
        if self.transport == "udp":
            self._udp, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self), local_addr=(LOOPBACK, self._port))
            self._port = self._udp.get_extra_info("sockname")[1]
            if self._gcs_port is not None:
                gcs = (LOOPBACK, self._gcs_port)
                self._peers[gcs] = self._new_peer(lambda data, a=gcs: self._udp.sendto(data, a))
        else:
            self._server = await asyncio.start_server(self._tcp_client, LOOPBACK, self._port)
            self._port = self._server.sockets[0].getsockname()[1]
        self._send_text(mavlink.MAV_SEVERITY_INFO, FIRMWARE)
        self._task = asyncio.create_task(self._run(), name=f"sitl boat {self.sysid}")

    async def stop(self) -> None:
        """Stop simulating and close the endpoint."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        if self._server is not None:
            self._server.close()
            for writer in list(self._writers):
                writer.close()
            await self._server.wait_closed()
            self._server = None
        self._peers.clear()

    @property
    def port(self) -> int:
        """The bound port (after ``start``)."""
        return self._port

    @property
    def address(self) -> str:
        """The address a ground station opens to reach this boat directly."""
        return f"{'udpout' if self.transport == 'udp' else 'tcp'}:{LOOPBACK}:{self._port}"

    @property
    def sim_time(self) -> float:
        """Simulated seconds since start."""
        return self._sim_now

    @property
    def position(self) -> tuple[float, float]:
        """Current (lat, lon)."""
        return self.model.lat, self.model.lon

    @property
    def fence_polygons(self) -> tuple[list[list[tuple[float, float]]], list[list[tuple]]]:
        """(inclusion, exclusion) polygons from the uploaded fence items."""
        inclusions: list[list[tuple[float, float]]] = []
        exclusions: list[list[tuple[float, float]]] = []
        run: list[tuple[float, float]] = []
        for item in self.items[mavlink.MAV_MISSION_TYPE_FENCE]:
            if item.command in _FENCE_VERTEX:
                run.append((item.x * 1e-7, item.y * 1e-7))
                if len(run) >= int(item.param1):
                    (inclusions if item.command == _FENCE_VERTEX[0] else exclusions).append(run)
                    run = []
        return inclusions, exclusions

    def drop_link(self, seconds: float) -> None:
        """Go silent, deaf too, for ``seconds`` of wall time (a radio out of range)."""
        self._link_down_until = asyncio.get_running_loop().time() + seconds

    @property
    def signing_key(self) -> bytes | None:
        """The boat's signing key (None: it neither signs nor checks signatures)."""
        return self._signing.secret_key

    @property
    def signing_timestamp(self) -> int:
        """The signing timestamp it would send next (what ArduPilot saves every 30 s)."""
        return self._signing.timestamp

    def _set_signing(self, key: bytes | None, timestamp: int | None) -> None:
        if key is not None and len(key) != 32:
            raise ValueError(f"a MAVLink 2 signing key is 32 bytes, got {len(key)}")
        self._signing.secret_key = None if key is None else bytes(key)
        self._signing.sign_outgoing = key is not None
        self._signing.timestamp = (signing_timestamp_now() if timestamp is None
                                   else timestamp + _SIGNING_RESTART_S * 100_000)

    @property
    def link_up(self) -> bool:
        """False while a ``drop_link`` lasts."""
        return asyncio.get_running_loop().time() >= self._link_down_until

    # -- transport -----------------------------------------------------------------------------

    def _udp_received(self, data: bytes, addr: tuple) -> None:
        peer = self._peers.get(addr)
        if peer is None:
            peer = self._peers[addr] = self._new_peer(lambda d, a=addr: self._udp.sendto(d, a))
        self._received(peer, data)

    def _new_peer(self, send: Callable[[bytes], None]) -> _Peer:
        peer = _Peer(send)
        peer.parser.signing = self._signing
        peer.parser.on_reject = self._signing_reject
        return peer

    def _signing_reject(self, reason: str) -> None:
        self.stats[reason] += 1

    async def _tcp_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        key = object()
        peer = self._peers[key] = self._new_peer(writer.write)
        self._writers.add(writer)
        try:
            while data := await reader.read(4096):
                self._received(peer, data)
        except OSError:
            pass
        finally:
            self._peers.pop(key, None)
            self._writers.discard(writer)
            writer.close()

    def _received(self, peer: _Peer, data: bytes) -> None:
        if not self.link_up:
            return
        for msg in peer.parser.parse_buffer(data) or ():
            if msg.get_type() == "BAD_DATA":
                continue
            self.stats["received"] += 1
            try:
                self._handle(msg)
            except Exception:
                log.exception("boat %d failed on %s", self.sysid, msg.get_type())

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        if not self.link_up or not self._peers:
            return
        if self._signing.sign_outgoing and self.gps_fix:  # GPS time moves the clock on
            self._signing.timestamp = max(self._signing.timestamp, signing_timestamp_now())
        data = msg.pack(self._codec)
        self._codec.seq = (self._codec.seq + 1) % 256
        for peer in list(self._peers.values()):
            peer.send(data)
        self.stats["sent"] += 1

    def _send_text(self, severity: int, text: str) -> None:
        self._send(mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))

    # -- time ----------------------------------------------------------------------------------

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.tick_hz
        next_tick = loop.time()
        while True:
            next_tick += period
            await asyncio.sleep(max(0.0, next_tick - loop.time()))
            wall = loop.time()
            if wall - next_tick > 5 * period:
                next_tick = wall  # we were starved: do not burst to catch up
            sim_now = (wall - self._wall0) * self.speedup
            self._step(sim_now - self._sim_now, sim_now)
            self._sim_now = sim_now
            self._emit_streams(sim_now, wall)
            self._check_upload(wall)

    def _step(self, dt: float, sim_now: float) -> None:
        if not self.gps_fix and sim_now >= self.gps_fix_delay_s:
            self.gps_fix = True
            self._send_text(mavlink.MAV_SEVERITY_INFO, "GPS 1: detected u-blox")
        if not self.position_ok and sim_now >= self.gps_fix_delay_s + self.ekf_gps_delay_s:
            self.position_ok = True
            self._send_text(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        self._navigate()
        reached = self.model.step(dt, powered=self.armed)
        if self.armed:
            # Hotel load plus propulsion that grows with speed: enough to see a battery drain.
            load = self.model.speed_m_s / max(0.1, self.model.params.cruise_speed_m_s)
            watts = 20.0 + 60.0 * load
            self.battery_wh = max(0.0, self.battery_wh - watts * dt / 3600.0)
        if reached:
            self._arrived()

    def _navigate(self) -> None:
        """Point the model where the current mode wants to go."""
        if self.mode == "GUIDED" and self.guided_target is not None:
            self.model.set_target(*self.guided_target)
        elif self.mode in ("RTL", "SMART_RTL"):
            if self.model.target is None and self.model.distance_to(*self.home) > \
                    self.model.params.acceptance_radius_m:
                self.model.set_target(*self.home)
        elif self.mode == "AUTO":
            waypoint = self._current_waypoint()
            if waypoint is None:
                self._enter_mode("HOLD")
            else:
                self.model.set_target(*waypoint)
        else:
            self.model.stop()

    def _current_waypoint(self) -> tuple[float, float] | None:
        items = self.items[mavlink.MAV_MISSION_TYPE_MISSION]
        while self.mission_index < len(items):
            item = items[self.mission_index]
            if item.command == mavlink.MAV_CMD_NAV_WAYPOINT:
                return item.x * 1e-7, item.y * 1e-7
            self.mission_index += 1
        return None

    def _arrived(self) -> None:
        if self.mode == "GUIDED":
            self.guided_target = None
            self._send_text(mavlink.MAV_SEVERITY_INFO, "Reached destination")
        elif self.mode == "AUTO":
            self._send_text(mavlink.MAV_SEVERITY_INFO,
                            f"Reached waypoint #{self.mission_index}")
            self.mission_index += 1

    def _emit_streams(self, sim_now: float, wall: float) -> None:
        for msg_id, interval in self._intervals.items():
            due = self._next_due.get(msg_id, 0.0)
            if sim_now < due:
                continue
            # At most one per tick; never queue a burst after a stall.
            self._next_due[msg_id] = max(due + interval, sim_now)
            self._send(self._generators[msg_id]())
            if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                self._last_heartbeat_wall = wall
        if wall - self._last_heartbeat_wall >= _HEARTBEAT_WALL_S:
            self._send(self._heartbeat())
            self._last_heartbeat_wall = wall

    # -- messages we make ----------------------------------------------------------------------

    def _message_generators(self) -> dict[int, Callable[[], mavlink.MAVLink_message]]:
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: self._position_target,
        }

    def _time_boot_ms(self) -> int:
        return int(self._sim_now * 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> mavlink.MAVLink_message:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode in _GUIDED_LIKE:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode == "MANUAL":
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
            MODES[self.mode], state, 3)

    def _battery_fraction(self) -> float:
        return self.battery_wh / self._battery_full_wh if self._battery_full_wh else 0.0

    def _sys_status(self) -> mavlink.MAVLink_message:
        present = _SENSORS | (mavlink.MAV_SYS_STATUS_GEOFENCE
                              if self.items[mavlink.MAV_MISSION_TYPE_FENCE] else 0)
        enabled = present & ~(0 if self.fence_enabled else mavlink.MAV_SYS_STATUS_GEOFENCE)
        health = present if self.gps_fix else present & ~_NEED_FIX
        fraction = self._battery_fraction()
        volts = 10.5 + 2.1 * fraction
        amps = 1.5 + 5.0 * self.model.speed_m_s if self.armed else 0.3
        return mavlink.MAVLink_sys_status_message(
            present, enabled, health, 250, round(volts * 1000), round(amps * 100),
            round(100 * fraction), 0, 0, 0, 0, 0, 0)

    def _gps_raw(self) -> mavlink.MAVLink_message:
        fix = mavlink.GPS_FIX_TYPE_3D_FIX if self.gps_fix else mavlink.GPS_FIX_TYPE_NO_FIX
        lat, lon = self._reported_position()
        return mavlink.MAVLink_gps_raw_int_message(
            int(self._sim_now * 1e6), fix, lat, lon, 0, 80 if self.gps_fix else 9999, 65535,
            round(self.model.speed_m_s * 100), round(self.model.heading_deg * 100) % 36000,
            12 if self.gps_fix else 0)

    def _reported_position(self) -> tuple[int, int]:
        # ArduPilot has no position to report before its EKF uses GPS: it sends zeros.
        if not self.gps_fix:
            return 0, 0
        return round(self.model.lat * 1e7), round(self.model.lon * 1e7)

    def _global_position(self) -> mavlink.MAVLink_message:
        lat, lon = self._reported_position()
        vn, ve = self.model.velocity_ne
        return mavlink.MAVLink_global_position_int_message(
            self._time_boot_ms(), lat, lon, 0, 0, round(vn * 100), round(ve * 100), 0,
            round(self.model.heading_deg * 100) % 36000)

    def _attitude(self) -> mavlink.MAVLink_message:
        yaw = math.radians(((self.model.heading_deg + 180.0) % 360.0) - 180.0)
        return mavlink.MAVLink_attitude_message(self._time_boot_ms(), 0, 0, yaw, 0, 0, 0)

    def _vfr_hud(self) -> mavlink.MAVLink_message:
        throttle = round(100 * self.model.speed_m_s / max(0.1, self.model.cruise_speed_m_s))
        return mavlink.MAVLink_vfr_hud_message(
            self.model.speed_m_s, self.model.speed_m_s, round(self.model.heading_deg) % 360,
            min(100, throttle), 0, 0)

    def _home_position(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_home_position_message(
            round(self.home[0] * 1e7), round(self.home[1] * 1e7), 0, 0, 0, 0,
            [1, 0, 0, 0], 0, 0, 0, int(self._sim_now * 1e6))

    def _autopilot_version(self) -> mavlink.MAVLink_message:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
        return mavlink.MAVLink_autopilot_version_message(
            caps, _FW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5740,
            1000 + self.sysid)

    def _battery_status(self) -> mavlink.MAVLink_message:
        fraction = self._battery_fraction()
        cells = [round((10.5 + 2.1 * fraction) * 1000 / 3)] * 3 + [65535] * 7
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            -1, -1, -1, round(100 * fraction))

    def _position_target(self) -> mavlink.MAVLink_message:
        lat, lon = self.guided_target or self.position
        return mavlink.MAVLink_position_target_global_int_message(
            self._time_boot_ms(), mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0xDF8,
            round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, 0, 0, 0, 0)

    # -- messages we take ----------------------------------------------------------------------

    def _handle(self, msg: mavlink.MAVLink_message) -> None:
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.sysid):
            return
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            handler(msg)

    def _message_handlers(self) -> dict[str, Callable[[mavlink.MAVLink_message], None]]:
        return {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": lambda m: self._set_mode(m.custom_mode),
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_SET_CURRENT": self._on_set_current,
            "SETUP_SIGNING": self._on_setup_signing,
        }

    def _on_setup_signing(self, msg) -> None:
        # Reaches here only signed with our key, or while we have none: the parser drops
        # the rest.
        if self.armed:
            self._send_text(mavlink.MAV_SEVERITY_WARNING, "ERROR: Won't setup signing when armed")
            return
        key = bytes(msg.secret_key)
        if msg.initial_timestamp == 0 and not any(key):
            self._set_signing(None, None)
        else:
            self._set_signing(key, msg.initial_timestamp)

    def _on_command_long(self, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        self._ack(msg, self._command(msg.command, params, (msg.param5, msg.param6), False))

    def _on_command_int(self, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._ack(msg, self._command(msg.command, params, (msg.x * 1e-7, msg.y * 1e-7), True))

    def _ack(self, msg, result: int) -> None:
        self._send(mavlink.MAVLink_command_ack_message(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, command: int, p: tuple, location: tuple[float, float],
                 as_int: bool) -> int:
        if command == mavlink.MAV_CMD_DO_REPOSITION:  # ArduPilot takes it as COMMAND_INT only
            return self._reposition(p, location) if as_int else mavlink.MAV_RESULT_UNSUPPORTED
        handlers = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: lambda: self._arm_disarm(p[0], p[1]),
            mavlink.MAV_CMD_DO_SET_MODE: lambda: self._set_mode(int(p[1]))
            if int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            else mavlink.MAV_RESULT_DENIED,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda: self._set_mode(MODES["RTL"]),
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: lambda: self._set_interval(int(p[0]), p[1]),
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: lambda: self._report_interval(int(p[0])),
            mavlink.MAV_CMD_REQUEST_MESSAGE: lambda: self._request_message(int(p[0])),
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                lambda: self._request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            mavlink.MAV_CMD_GET_HOME_POSITION:
                lambda: self._request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION),
            mavlink.MAV_CMD_DO_FENCE_ENABLE: lambda: self._fence_enable(int(p[0])),
            mavlink.MAV_CMD_DO_CHANGE_SPEED: lambda: self._change_speed(p[1]),
            mavlink.MAV_CMD_DO_SET_HOME: lambda: self._set_home(p[0], location),
        }
        handler = handlers.get(command)
        return handler() if handler is not None else mavlink.MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, arm: float, force: float) -> int:
        forced = int(force) == _ARDUPILOT_FORCE
        if arm < 0.5:
            self.armed = False
            return mavlink.MAV_RESULT_ACCEPTED
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        if not self.gps_fix and not forced:
            self._send_text(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: GPS 1: Bad fix")
            return mavlink.MAV_RESULT_FAILED
        if self.battery_wh <= 0 and not forced:
            self._send_text(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Battery 1 below minimum")
            return mavlink.MAV_RESULT_FAILED
        if self.mode in _NEEDS_POSITION and not self.position_ok and not forced:
            self._send_text(mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Mode requires position")
            return mavlink.MAV_RESULT_FAILED
        self.armed = True
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode(self, number: int) -> int:
        name = MODE_NAMES.get(number)
        if name is None:
            return mavlink.MAV_RESULT_FAILED
        # as ArduPilot: a disarmed boat takes any mode; an armed one needs a position estimate
        if name in _NEEDS_POSITION and self.armed and not self.position_ok:
            self._send_text(mavlink.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return mavlink.MAV_RESULT_FAILED
        self._enter_mode(name)
        return mavlink.MAV_RESULT_ACCEPTED

    def _enter_mode(self, name: str) -> None:
        if name != self.mode:
            self.model.stop()
            self.guided_target = None
            if name == "AUTO":
                self.mission_index = 0
        self.mode = name

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in self._generators:
            return mavlink.MAV_RESULT_FAILED
        if interval_us < 0:
            self._intervals.pop(msg_id, None)
        else:
            seconds = 1.0 if interval_us == 0 else interval_us * 1e-6
            self._intervals[msg_id] = seconds
            self._next_due[msg_id] = self._sim_now  # first one now, as ArduPilot does
        return mavlink.MAV_RESULT_ACCEPTED

    def _report_interval(self, msg_id: int) -> int:
        interval = self._intervals.get(msg_id)
        us = -1 if interval is None else round(interval * 1e6)
        self._send(mavlink.MAVLink_message_interval_message(msg_id, us))
        return mavlink.MAV_RESULT_ACCEPTED

    def _request_message(self, msg_id: int) -> int:
        generator = self._generators.get(msg_id)
        if generator is None:
            return mavlink.MAV_RESULT_FAILED
        if msg_id == mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT and self.mode != "GUIDED":
            return mavlink.MAV_RESULT_FAILED
        # ArduPilot acks first and sends the message from its queue shortly after.
        asyncio.get_running_loop().call_soon(lambda: self._send(generator()))
        return mavlink.MAV_RESULT_ACCEPTED

    def _fence_enable(self, action: int) -> int:
        if action not in (0, 1):
            return mavlink.MAV_RESULT_UNSUPPORTED
        self.fence_enabled = bool(action)
        return mavlink.MAV_RESULT_ACCEPTED

    def _change_speed(self, speed: float) -> int:
        if speed <= 0:
            return mavlink.MAV_RESULT_DENIED
        self.model.cruise_speed_m_s = speed
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_home(self, use_current: float, location: tuple[float, float]) -> int:
        if use_current >= 0.5:
            if not self.gps_fix:
                return mavlink.MAV_RESULT_FAILED
            self.home = self.position
        else:
            self.home = location
        return mavlink.MAV_RESULT_ACCEPTED

    def _reposition(self, p: tuple, location: tuple[float, float]) -> int:
        """DO_REPOSITION as Rover handles it: optionally switch to GUIDED, then set the target."""
        change_mode = int(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode != "GUIDED" and not change_mode:
            return mavlink.MAV_RESULT_DENIED
        if location == (0.0, 0.0):
            return mavlink.MAV_RESULT_DENIED
        if self.mode != "GUIDED" and self._set_mode(MODES["GUIDED"]) != mavlink.MAV_RESULT_ACCEPTED:
            return mavlink.MAV_RESULT_FAILED
        if p[0] > 0:  # NaN (unchanged) compares false
            self.model.cruise_speed_m_s = p[0]
        if not self._inside_fence(*location):
            return mavlink.MAV_RESULT_FAILED
        self.guided_target = location
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_position_target(self, msg) -> None:
        if self.mode != "GUIDED" or msg.coordinate_frame not in _GLOBAL_FRAMES:
            return
        if msg.type_mask & _POS_IGNORED:
            return  # velocity-only targets: not modelled
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if not self._inside_fence(lat, lon):
            return  # ArduPilot rejects destinations outside an enabled fence
        self.guided_target = (lat, lon)

    def _inside_fence(self, lat: float, lon: float) -> bool:
        if not self.fence_enabled:
            return True
        inclusions, exclusions = self.fence_polygons
        if inclusions and not any(point_in_polygon(lat, lon, p) for p in inclusions):
            return False
        return not any(point_in_polygon(lat, lon, p) for p in exclusions)

    # -- mission protocol (vehicle side) -------------------------------------------------------

    def _mission_ack(self, to: tuple[int, int], mission_type: int, result: int) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(*to, result, mission_type))

    def _on_mission_count(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in _MISSION_TYPES:
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        if msg.count > _MAX_ITEMS[msg.mission_type]:
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_NO_SPACE)
            return
        if msg.count == 0:
            self._store(msg.mission_type, [])
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_ACCEPTED)
            return
        self._upload = _Upload(msg.mission_type, msg.count, peer)
        self._request_next(asyncio.get_running_loop().time())

    def _request_next(self, wall: float) -> None:
        up = self._upload
        up.last_request = wall
        self._send(mavlink.MAVLink_mission_request_int_message(
            *up.peer, len(up.items), up.mission_type))

    def _check_upload(self, wall: float) -> None:
        up = self._upload
        if up is None or wall - up.last_request < _RETRY_WALL_S:
            return
        up.tries += 1
        if up.tries > 5:
            self._upload = None
            self._mission_ack(up.peer, up.mission_type, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            return
        self._request_next(wall)

    def _on_mission_item(self, msg) -> None:
        up = self._upload
        if up is None or msg.mission_type != up.mission_type:
            return
        if msg.seq != len(up.items):
            self._request_next(asyncio.get_running_loop().time())  # duplicate or gap: re-ask
            return
        if msg.get_type() == "MISSION_ITEM":  # legacy float item: store as int like INT ones
            msg = mavlink.MAVLink_mission_item_int_message(
                msg.target_system, msg.target_component, msg.seq, msg.frame, msg.command,
                msg.current, msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4,
                round(msg.x * 1e7), round(msg.y * 1e7), msg.z, msg.mission_type)
        up.items.append(msg)
        up.tries = 0
        if len(up.items) < up.count:
            self._request_next(asyncio.get_running_loop().time())
            return
        self._upload = None
        result = self._validate(up.mission_type, up.items)
        if result == mavlink.MAV_MISSION_ACCEPTED:
            self._store(up.mission_type, up.items)
        self._mission_ack(up.peer, up.mission_type, result)

    def _validate(self, mission_type: int, items: list) -> int:
        if mission_type != mavlink.MAV_MISSION_TYPE_FENCE:
            return mavlink.MAV_MISSION_ACCEPTED
        run_command, run_count, run_left = None, 0, 0
        for item in items:
            if item.command not in _FENCE_COMMANDS:
                return mavlink.MAV_MISSION_UNSUPPORTED
            if item.command in _FENCE_VERTEX:
                if run_left == 0:  # first vertex of a polygon: param1 says how many follow
                    run_command, run_count = item.command, int(item.param1)
                    if run_count < 3:
                        return mavlink.MAV_MISSION_INVALID_PARAM1
                    run_left = run_count
                elif item.command != run_command or int(item.param1) != run_count:
                    return mavlink.MAV_MISSION_INVALID_PARAM1
                run_left -= 1
            elif run_left:
                return mavlink.MAV_MISSION_INVALID_PARAM1
        return mavlink.MAV_MISSION_INVALID_PARAM1 if run_left else mavlink.MAV_MISSION_ACCEPTED

    def _store(self, mission_type: int, items: list) -> None:
        self.items[mission_type] = list(items)
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.mission_index = 0

    def _on_request_list(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in _MISSION_TYPES:
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        self._send(mavlink.MAVLink_mission_count_message(
            *peer, len(self.items[msg.mission_type]), msg.mission_type))

    def _on_mission_request(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        items = self.items.get(msg.mission_type)
        if items is None or not 0 <= msg.seq < len(items):
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        item = items[msg.seq]
        if msg.get_type() == "MISSION_REQUEST":  # legacy request gets a legacy float item
            self._send(mavlink.MAVLink_mission_item_message(
                *peer, item.seq, item.frame, item.command, 0, item.autocontinue, item.param1,
                item.param2, item.param3, item.param4, item.x * 1e-7, item.y * 1e-7, item.z,
                item.mission_type))
            return
        self._send(mavlink.MAVLink_mission_item_int_message(
            *peer, item.seq, item.frame, item.command, 0, item.autocontinue, item.param1,
            item.param2, item.param3, item.param4, item.x, item.y, item.z, item.mission_type))

    def _on_clear_all(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        types = _MISSION_TYPES if msg.mission_type == mavlink.MAV_MISSION_TYPE_ALL \
            else (msg.mission_type,)
        for mission_type in types:
            if mission_type in self.items:
                self._store(mission_type, [])
        self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_ACCEPTED)

    def _on_set_current(self, msg) -> None:
        self.mission_index = msg.seq
