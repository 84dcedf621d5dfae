"""SITL-like MAVLink boats that answer what an ArduPilot Rover 4.7 motorboat answers.

Each :class:`SitlBoat` is one autopilot with its own system id and its own loopback endpoint
(UDP or TCP server, like ArduPilot SITL's ``udpin``/``tcp:5760``; or pushing UDP to a ground
station's ``udpin`` port like SITL's ``--out``). What a ground station can see is modelled on
ArduPilot Rover 4.7 SITL (``../shared/sitl/ardurover``), measured with the probe that
``tests/test_autopilot_parity.py`` runs on both (which also lists what still differs):

- HEARTBEAT as MAV_TYPE_SURFACE_BOAT / MAV_AUTOPILOT_ARDUPILOTMEGA with Rover's custom modes
  (MANUAL 0, HOLD 4, LOITER 5, AUTO 10, RTL 11, GUIDED 15) and Rover's base_mode (MANUAL_INPUT
  in MANUAL, GUIDED in the autopilot modes, SAFETY_ARMED) and system_status (STANDBY in HOLD,
  ACTIVE otherwise). It boots in MANUAL (INITIAL_MODE), and ~2.6 s after boot reads its RC mode
  switch (SITL's channel 8: MODE6, MANUAL), which undoes a mode set before then;
- boot as ArduPilot 4.7's: no GPS for ``gps_fix_delay_s`` (until then GLOBAL_POSITION_INT reads
  0,0 and arming is refused); at the fix home is set (HOME_POSITION sent) and pre-arm passes in
  MANUAL; the position estimate uses GPS ``ekf_gps_delay_s`` later, and until then an armed boat
  refuses modes that need a position ("Flight mode change failed") and arming in one is refused.
  Refusals are COMMAND_ACK FAILED plus ArduPilot's "Arm: ..." STATUSTEXT; while disarmed it
  runs its checks once a second (SYS_STATUS's pre-arm bit is the last result, kept while armed)
  and, failing, repeats the reason as "PreArm: ..." every 30 s;
- parameters (:mod:`sim.sitl.autopilot_params`: ArduPilot's names, types, defaults): read by name
  (answered with index 65535) or index, set (echoed; unknown names get no answer), listed
  (every index once, one count, after the firmware banner). WP_SPEED (0: CRUISE_SPEED) is the
  speed in GUIDED and AUTO, taken on entering the mode; RTL_SPEED (0: WP_SPEED) in RTL;
  MAV_CMD_DO_CHANGE_SPEED changes it while the boat drives to a target (refused otherwise);
  WP_RADIUS is where a target counts as reached. ``params`` (BoatParams) seeds WP_SPEED and
  WP_RADIUS; without it they are ArduPilot's (5 m/s, 3 m);
- the fence as AC_Fence and Rover do it: FENCE_TYPE (2 circle of FENCE_RADIUS around home, 4
  uploaded polygons and circles; the polygons count a moment after an upload, so
  DO_FENCE_ENABLE of polygons only is refused just then), DO_FENCE_ENABLE / FENCE_ENABLE,
  SYS_STATUS geofence bits (present, enabled, healthy = not breached), FENCE_STATUS at 1 Hz
  while enabled. A GUIDED target outside the fence is taken: the boat drives and its avoidance
  (AVOID_ENABLE) slows it to stop FENCE_MARGIN short of the fence. A breach while armed (e.g.
  a smaller fence) takes FENCE_ACTION (RTL, HOLD, SmartRTL, disarm, LOITER; more than 100 m
  outside: HOLD), with "Manual recovery started";
- HOLD only cuts the throttle: the boat glides on (:class:`~sim.sitl.boat_model.BoatModel`); LOITER,
  GUIDED once arrived and RTL at home hold position. Home follows a disarmed boat (ArduPilot's
  update_home, 0.5 m) until DO_SET_HOME locks it; RTL goes there, "Reached destination";
- COMMAND_ACK for every COMMAND_LONG / COMMAND_INT (UNSUPPORTED for unknown commands);
  MAV_CMD_SET_MESSAGE_INTERVAL / REQUEST_MESSAGE for the messages it makes; it streams
  HEARTBEAT, SYS_STATUS, GPS_RAW_INT, GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD, BATTERY_STATUS
  at 1 Hz (SITL's defaults), POSITION_TARGET_GLOBAL_INT in GUIDED and FENCE_STATUS while fenced;
- the mission protocol for missions (item 0 is home, AUTO starts at item 1), fences and rally
  points, with fence validation; it asks for items with MISSION_REQUEST as ArduPilot does
  (``request_style="request_int"`` for MISSION_REQUEST_INT) and says "got MISSION_ITEM; GCS
  should send MISSION_ITEM_INT" when answered with legacy items, which it still takes;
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

Not modelled (a ground station can tell): the ~1,236 parameters (we hold the few that matter),
the ~30 other message types SITL streams, MAVLink FTP (MAVProxy's parameter download tries it
first, then falls back to the parameter protocol), the INITIALISING heartbeat of the first
instant, the IMU and AHRS warm-up messages, failsafes (RC, GCS, battery, EKF), the avoidance
"backup" push away from a fence, and the slow wander of a real boat holding position (within
LOIT_RADIUS there; still here).

Time: simulated time runs ``speedup`` times faster than wall time. Physics, boot delay,
battery and stream *rates* are in simulated time (a 5 Hz position stream at speedup 10 arrives
at 50 Hz wall), but a stream is sent at most once per tick (``tick_hz`` wall, so 50 Hz by
default), and the HEARTBEAT is also sent at least once per wall second whatever the speed-up:
link-loss detection is a wall-clock matter on the ground side, so a slowed-down sim must not
look lost. ``drop_link(seconds)`` counts wall seconds for the same reason.

Layout: this module holds :class:`SitlBoat` itself (construction, lifecycle, transport and
signing, time and navigation) and the MAVLink codec; the boat's other parts are mixins it
inherits, one file each: :mod:`sim.sitl.boat_fence` (fence and avoidance),
:mod:`sim.sitl.boat_telemetry` (the messages it makes), :mod:`sim.sitl.boat_commands` (the
commands it takes: modes, arming, streams, SETUP_SIGNING), :mod:`sim.sitl.boat_mission` and
:mod:`sim.sitl.boat_params` (the vehicle side of the mission and parameter protocols), with
Rover's mode tables in :mod:`sim.sitl.boat_modes`. Their public names are importable from here.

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

from .autopilot_params import ParamTable
from .boat_commands import _Commands
from .boat_fence import (
    FENCE_ALT_MAX,
    FENCE_ALT_MIN,
    FENCE_CIRCLE,
    FENCE_POLYGON,
    _FenceBehaviour,
    fence_names,
)
from .boat_mission import _MISSION_TYPES, _MissionProtocol, _Upload
from .boat_model import BoatModel, BoatParams, PolygonEdges
from .boat_modes import _THROTTLE_OFF_MODES, MODE_NAMES, MODELLED_MODES, MODES
from .boat_params import _ParamProtocol
from .boat_telemetry import FIRMWARE, _Telemetry

# The public names, with those of the boat's parts: importers name this module only.
__all__ = [
    "EKF_GPS_AFTER_FIX_S",
    "FENCE_ALT_MAX",
    "FENCE_ALT_MIN",
    "FENCE_CIRCLE",
    "FENCE_POLYGON",
    "FIRMWARE",
    "GPS_FIX_S",
    "LOOPBACK",
    "MODELLED_MODES",
    "MODES",
    "MODE_NAMES",
    "RC_MODE_SWITCH_S",
    "REQUEST_STYLES",
    "SIGNING_REJECTS",
    "SitlBoat",
    "fence_names",
    "signature",
    "signing_timestamp_now",
]

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
# a boat says it cannot keep up once the wall time its clock gave up is more than this many
# seconds and this share of the time it has run (less is a stall, not an overloaded machine)
SLOW_WARN_MIN_S = 1.0
SLOW_WARN_SHARE = 0.05
REQUEST_STYLES = ("request", "request_int")

_SIGNING_EPOCH = 1420070400  # 2015-01-01 UTC; signing timestamps count 10 us from there
_SIGNING_RESTART_S = 60  # ArduPilot starts 60 s past its saved timestamp
_NEW_STREAM_SLACK = 60 * 100_000  # a new stream may start at most 60 s behind us (10 us)
_ACCEPT_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
SIGNING_REJECTS = ("unsigned", "bad signature", "old signature timestamp")

# Boot times and figures of ArduPilot Rover 4.7 SITL (motorboat), measured with the parity
# probe (the fence's are in boat_fence).
RC_MODE_SWITCH_S = 2.6  # RC input seen: the mode switch (channel 8 at 1800 -> MODE6) is read
GPS_FIX_S = 24.0  # pre-arm passes in MANUAL (the GPS itself finds a fix at ~10 s)
EKF_GPS_AFTER_FIX_S = 18.0  # "EKF3 IMU0 is using GPS" at ~42 s: GUIDED for an armed boat
_PREARM_REPORT_S = 30.0  # a disarmed boat failing its checks says why this often
_HOME_MIN_CHANGE_M = 0.5  # Rover's DISTANCE_HOME_MINCHANGE


def signing_timestamp_now() -> int:
    """The wall clock as a MAVLink signing timestamp (10 us units since 2015-01-01)."""
    return int((time.time() - _SIGNING_EPOCH) * 100_000)


def signature(key: bytes, frame: bytes | bytearray) -> bytes:
    """The 6-byte MAVLink 2 signature ``key`` gives a signed frame (everything before it)."""
    return hashlib.sha256(key + bytes(frame[:-6])).digest()[:6]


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
        if signature(signing.secret_key, msgbuf) != bytes(msgbuf[-6:]):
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


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, boat: SitlBoat) -> None:
        self._boat = boat

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self._boat._udp_received(data, addr[:2])

    def error_received(self, exc: Exception) -> None:
        pass  # nobody listening at a pushed-to address yet


class SitlBoat(_FenceBehaviour, _Telemetry, _Commands, _MissionProtocol, _ParamProtocol):
    """One simulated ArduPilot Rover boat on its own loopback endpoint.

    ``transport`` "udp": the boat listens on UDP ``port`` (0 = any free one) and answers whoever
    sends to it (ground side: ``udpout:127.0.0.1:PORT``); with ``gcs_port`` it also pushes to a
    ground station's UDP port (ground side: ``udpin:127.0.0.1:GCS_PORT``). "tcp": the boat is a
    TCP server (ground side: ``tcp:127.0.0.1:PORT``).

    Boot timing (``gps_fix_delay_s``, ``ekf_gps_delay_s``, ``rc_mode_switch_s``; None: no RC)
    and parameters default to ArduPilot's; ``params`` seeds WP_SPEED and WP_RADIUS, and
    ``param_overrides`` sets any parameter of :mod:`sim.sitl.autopilot_params` before boot.
    ``request_style`` is how it asks for uploaded items: "request" (MISSION_REQUEST, as
    ArduPilot) or "request_int" (MISSION_REQUEST_INT).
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
        gps_fix_delay_s: float = GPS_FIX_S,
        ekf_gps_delay_s: float = EKF_GPS_AFTER_FIX_S,
        rc_mode_switch_s: float | None = RC_MODE_SWITCH_S,
        params: BoatParams | None = None,
        param_overrides: dict[str, float] | None = None,
        request_style: str = "request",
        heading_deg: float = 0.0,
        tick_hz: float = 50.0,
        battery_wh: float = 200.0,
        signing_key: bytes | None = None,
        signing_timestamp: int | None = None,
    ) -> None:
        if transport not in ("udp", "tcp"):
            raise ValueError("transport must be 'udp' or 'tcp'")
        if request_style not in REQUEST_STYLES:
            raise ValueError(f"request_style must be one of {REQUEST_STYLES}")
        self.sysid = sysid
        self.compid = mavlink.MAV_COMP_ID_AUTOPILOT1
        self.home = home
        self.transport = transport
        self.speedup = speedup
        self.gps_fix_delay_s = gps_fix_delay_s
        self.tick_hz = tick_hz
        self.request_style = request_style
        self.parameters = ParamTable(self._seed_params(sysid, params, param_overrides))
        self.model = BoatModel(home[0], home[1], heading_deg, params)
        self.model.acceptance_radius_m = self.parameters["WP_RADIUS"]
        self.mode = MODE_NAMES.get(int(self.parameters["INITIAL_MODE"]), "MANUAL")
        self.armed = False
        self.gps_fix = gps_fix_delay_s <= 0
        # ArduPilot passes its pre-arm checks (in MANUAL) at the fix, but its position
        # estimate uses GPS (what an armed boat needs for GUIDED, LOITER...) only later
        self.ekf_gps_delay_s = ekf_gps_delay_s
        self.position_ok = self.gps_fix and ekf_gps_delay_s <= 0
        self.items: dict[int, list] = {t: [] for t in _MISSION_TYPES}
        self.mission_index = 1  # item 0 is home
        self.guided_target: tuple[float, float] | None = None
        self.battery_wh = battery_wh
        self._battery_full_wh = battery_wh
        self.stats = {"sent": 0, "received": 0, **{reason: 0 for reason in SIGNING_REJECTS}}
        self._rc_mode_switch_s = rc_mode_switch_s
        self._home_set = self.gps_fix
        self._home_locked = False  # DO_SET_HOME: home no longer follows the disarmed boat
        self._next_home_check = 0.0
        self._next_prearm_report = _PREARM_REPORT_S
        self._prearm_ok = False  # the last periodic pre-arm check (SYS_STATUS says it)
        self._position_reported = False  # a GLOBAL_POSITION_INT with a position went out
        self._rtl_reached = False
        self._fence_enabled = self._fence_mask_from_param()  # AC_Fence::_enabled_fences
        self._fence_enable_param = self.parameters["FENCE_ENABLE"]
        self._fence_breaches = 0
        self._fence_breach_count = 0
        self._fence_breach_ms = 0
        self._fence_loaded_at = math.inf  # when uploaded polygons count as present
        self._fence_recovery_until = -math.inf
        self._circle_backup_m = 0.0
        self._avoid_limiting = False
        self._fence_geometry = None
        self._warned_slow = False
        self._slipped_s = 0.0  # wall seconds the clock gave up (ticks that could not keep up)
        self._started_wall = 0.0
        self._edges_near = PolygonEdges()
        self._param_queue: list[int] = []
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
        for msg_id in (mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                       mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
                       mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                       mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_VFR_HUD,
                       mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
                       mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
                       mavlink.MAVLINK_MSG_ID_FENCE_STATUS):
            self._intervals[msg_id] = 1.0  # SITL's default stream rates: 1 Hz

    @staticmethod
    def _seed_params(sysid: int, params: BoatParams | None,
                     overrides: dict[str, float] | None) -> dict[str, float]:
        seeds: dict[str, float] = {"MAV_SYSID": sysid}
        if params is not None:
            seeds.update(WP_SPEED=params.cruise_speed_m_s, WP_RADIUS=params.acceptance_radius_m)
        seeds.update(overrides or {})
        return seeds

    # -- lifecycle -----------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Bind the endpoint (127.0.0.1 only) and start simulating."""
        loop = asyncio.get_running_loop()
        self._wall0 = self._started_wall = loop.time()
        if self.transport == "udp":
            self._udp, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self), local_addr=(LOOPBACK, self._port))
            self._port = self._udp.get_extra_info("sockname")[1]
            if self._gcs_port is not None:
                gcs = (LOOPBACK, self._gcs_port)
                self._peers[gcs] = self._new_peer(lambda data: self._udp_send(data, gcs))
        else:
            self._server = await asyncio.start_server(self._tcp_client, LOOPBACK, self._port)
            self._port = self._server.sockets[0].getsockname()[1]
        self._send_text(mavlink.MAV_SEVERITY_INFO, FIRMWARE)
        self._send_text(mavlink.MAV_SEVERITY_INFO, "ArduPilot Ready")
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
            peer = self._peers[addr] = self._new_peer(lambda d: self._udp_send(d, addr))
        self._received(peer, data)

    def _udp_send(self, data: bytes, addr: tuple) -> None:
        assert self._udp is not None  # UDP peers exist only while the endpoint is open (stop clears them)
        self._udp.sendto(data, addr)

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

    # -- messages we take: which part handles which --------------------------------------------

    def _handle(self, msg: mavlink.MAVLink_message) -> None:
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.sysid):
            return
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            handler(msg)

    def _message_handlers(self) -> dict[str, Callable[[mavlink.MAVLink_message], object]]:
        # handlers' results are ignored (SET_MODE's lambda passes _set_mode's result through)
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
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "SETUP_SIGNING": self._on_setup_signing,
        }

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
            sim_now = self._sim_clock(wall, 5 * period)
            self._step(sim_now - self._sim_now, sim_now)
            self._sim_now = sim_now
            self._emit_streams(sim_now, wall)
            self._send_params()
            self._check_upload(wall)

    def _sim_clock(self, wall: float, max_wall_s: float) -> float:
        """Simulated seconds since boot at ``wall``. A tick simulates at most ``max_wall_s``
        of wall time: a machine that cannot keep up with the speed-up runs the boat slower
        (as SITL does) instead of simulating ever longer steps that starve everything else."""
        behind = wall - self._wall0 - self._sim_now / self.speedup - max_wall_s
        if behind > 0:
            self._wall0 += behind
            self._slipped_s += behind
            self._warn_if_slow(wall)
        return (wall - self._wall0) * self.speedup

    def _warn_if_slow(self, wall: float) -> None:
        """Say once that the boat runs slower than its speed-up, when the wall time it gave up
        is more than a stall's worth: one pause of the event loop (a policy loading, a
        garbage collection) is not a machine that cannot keep up."""
        if self._warned_slow:
            return
        elapsed = wall - self._started_wall
        if self._slipped_s > max(SLOW_WARN_MIN_S, SLOW_WARN_SHARE * elapsed):
            self._warned_slow = True
            log.warning("simulated boat %d: the machine cannot keep up with a %gx speed-up; the "
                        "boat runs slower than that (%.1f s of %.0f s of wall time lost)",
                        self.sysid, self.speedup, self._slipped_s, elapsed)

    def _step(self, dt: float, sim_now: float) -> None:
        self._boot_events(sim_now)
        self._navigate()
        powered = self.armed and self.mode not in _THROTTLE_OFF_MODES
        cap = self.avoidance_cap_for(dt) if powered and self._avoidance_on() else None
        self._avoid_limiting = False
        reached = self.model.step(dt, powered=powered, speed_cap=cap)
        if self.armed:
            # Hotel load plus propulsion that grows with speed: enough to see a battery drain.
            load = self.model.speed_m_s / max(0.1, self.model.params.cruise_speed_m_s)
            watts = 20.0 + 60.0 * load
            self.battery_wh = max(0.0, self.battery_wh - watts * dt / 3600.0)
        if reached:
            self._arrived()
        self._rtl_arrival()
        self._check_fence(sim_now)
        self._disarmed_chores(sim_now)

    def _boot_events(self, sim_now: float) -> None:
        """What happens once at its time after boot: RC seen, GPS fix, EKF using GPS."""
        if self._rc_mode_switch_s is not None and sim_now >= self._rc_mode_switch_s:
            self._rc_mode_switch_s = None
            self._read_mode_switch()
        if not self.gps_fix and sim_now >= self.gps_fix_delay_s:
            self.gps_fix = True
            self._send_text(mavlink.MAV_SEVERITY_INFO, "GPS 1: detected u-blox")
            self._set_home(self.position)
        if not self.position_ok and sim_now >= self.gps_fix_delay_s + self.ekf_gps_delay_s:
            self.position_ok = True
            self._send_text(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")

    def _read_mode_switch(self) -> None:
        # SITL's RC channel 8 (MODE_CH) sits at 1800 µs: switch position 6, so MODE6.
        name = MODE_NAMES.get(int(self.parameters["MODE6"]))
        if name is not None and self._mode_allowed(name):
            self._enter_mode(name)

    def _disarmed_chores(self, sim_now: float) -> None:
        """ArduPilot's once-a-second work while disarmed: home follows the boat, and failing
        pre-arm checks are reported every 30 s."""
        if self.armed or sim_now < self._next_home_check:
            return
        self._next_home_check = sim_now + 1.0
        if self.gps_fix and not self._home_locked and \
                self.model.distance_to(*self.home) >= _HOME_MIN_CHANGE_M:
            self._set_home(self.position)
        failure = self._arming_failure()
        # ArduPilot reports its position for seconds before its pre-arm checks pass; ours
        # could pass them in the tick of the GPS fix, its SYS_STATUS out before any position
        self._prearm_ok = failure is None and self._position_reported
        if sim_now >= self._next_prearm_report:
            self._next_prearm_report = sim_now + _PREARM_REPORT_S
            if failure is not None:
                self._send_text(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {failure}")

    def _set_home(self, location: tuple[float, float]) -> None:
        self.home = location
        self._home_set = True
        self._send(self._home_position())

    def _navigate(self) -> None:
        """Point the model where the current mode wants to go."""
        if self.mode == "GUIDED" and self.guided_target is not None:
            self.model.set_target(*self.guided_target)
        elif self.mode in ("RTL", "SMART_RTL"):
            if self.model.target is None and self.model.distance_to(*self.home) > \
                    self.model.acceptance_radius_m:
                self.model.set_target(*self.home)
        elif self.mode == "AUTO":
            waypoint = self._current_waypoint()
            if waypoint is None:
                self._send_text(mavlink.MAV_SEVERITY_NOTICE, "Mission Complete")
                self._enter_mode("HOLD")  # MIS_DONE_BEHAVE 0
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
        # Rover says nothing when a GUIDED target is reached; the boat holds there.
        if self.mode == "GUIDED":
            self.guided_target = None
        elif self.mode == "AUTO":
            waypoint = self._current_waypoint()
            assert waypoint is not None  # AUTO arrives only at the waypoint it was steering to
            distance = self.model.distance_to(*waypoint)
            self._send_text(mavlink.MAV_SEVERITY_INFO,
                            f"Reached waypoint #{self.mission_index} dist {distance:.0f}m")
            self.mission_index += 1

    def _rtl_arrival(self) -> None:
        # Rover says it once the boat has come to rest at home, not on entering WP_RADIUS
        if self.mode in ("RTL", "SMART_RTL") and not self._rtl_reached and \
                self.model.target is None and self.model.speed_m_s < 0.1 and \
                self.model.distance_to(*self.home) <= self.model.acceptance_radius_m:
            self._rtl_reached = True
            self._send_text(mavlink.MAV_SEVERITY_INFO, "Reached destination")
