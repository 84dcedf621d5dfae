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

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot_params import ParamTable
from .boat_model import (
    BoatModel,
    BoatParams,
    offset_m,
    point_in_polygon,
    ray_to_circle_m,
    ray_to_polygon_m,
)

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"

# Rover's mode numbers: pymavlink's table, the one the bridge reads too (bridge/modes.py);
# the boat models only these of them (others are refused, as a mode it cannot enter)
MODELLED_MODES = ("MANUAL", "ACRO", "STEERING", "HOLD", "LOITER", "AUTO", "RTL", "SMART_RTL",
                  "GUIDED", "INITIALISING")
MODES = {name: number for number, name in mavutil.mode_mapping_rover.items()
         if name in MODELLED_MODES}
MODE_NAMES = {v: k for k, v in MODES.items()}
_NEEDS_POSITION = {"LOITER", "AUTO", "RTL", "SMART_RTL", "GUIDED"}
_AUTOPILOT_MODES = {"GUIDED", "AUTO", "RTL", "SMART_RTL", "LOITER"}  # base_mode GUIDED_ENABLED
_MANUAL_INPUT_MODES = {"MANUAL", "ACRO", "STEERING"}  # base_mode MANUAL_INPUT_ENABLED
_THROTTLE_OFF_MODES = {"HOLD", "MANUAL", "ACRO", "STEERING"}  # no pilot: the boat glides
_DRIVING_MODES = {"GUIDED", "AUTO", "RTL", "SMART_RTL"}  # where DO_CHANGE_SPEED applies
REQUEST_STYLES = ("request", "request_int")

_FENCE_VERTEX = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                 mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
_FENCE_CIRCLES = (mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                  mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
_FENCE_COMMANDS = set(_FENCE_VERTEX) | set(_FENCE_CIRCLES) | {
    mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT}
_MISSION_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                  mavlink.MAV_MISSION_TYPE_RALLY)
_MAX_ITEMS = {mavlink.MAV_MISSION_TYPE_MISSION: 700, mavlink.MAV_MISSION_TYPE_FENCE: 84,
              mavlink.MAV_MISSION_TYPE_RALLY: 20}
_TOTAL_PARAMS = {mavlink.MAV_MISSION_TYPE_MISSION: "MIS_TOTAL",
                 mavlink.MAV_MISSION_TYPE_FENCE: "FENCE_TOTAL",
                 mavlink.MAV_MISSION_TYPE_RALLY: "RALLY_TOTAL"}
_GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
                  mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_POS_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE)
# SYS_STATUS bits as SITL reports them; the geofence, GPS, AHRS and pre-arm ones change
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
            | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
_GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
_ARDUPILOT_FORCE = 21196  # ArduPilot's "force" magic for arm/disarm param2
FIRMWARE = "ArduRover V4.7.0-dev (trashfleet sim)"
_FW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_DEV
_RETRY_WALL_S = 1.0  # mission protocol re-request period (wall)
_HEARTBEAT_WALL_S = 1.0
_PARAMS_PER_TICK = 40  # a parameter list goes out paced, not in one burst
_SIGNING_EPOCH = 1420070400  # 2015-01-01 UTC; signing timestamps count 10 us from there
_SIGNING_RESTART_S = 60  # ArduPilot starts 60 s past its saved timestamp
_NEW_STREAM_SLACK = 60 * 100_000  # a new stream may start at most 60 s behind us (10 us)
_ACCEPT_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
SIGNING_REJECTS = ("unsigned", "bad signature", "old signature timestamp")

# Times and figures of ArduPilot Rover 4.7 SITL (motorboat), measured with the parity probe.
RC_MODE_SWITCH_S = 2.6  # RC input seen: the mode switch (channel 8 at 1800 -> MODE6) is read
GPS_FIX_S = 24.0  # pre-arm passes in MANUAL (the GPS itself finds a fix at ~10 s)
EKF_GPS_AFTER_FIX_S = 18.0  # "EKF3 IMU0 is using GPS" at ~42 s: GUIDED for an armed boat
_PREARM_REPORT_S = 30.0  # a disarmed boat failing its checks says why this often
_HOME_MIN_CHANGE_M = 0.5  # Rover's DISTANCE_HOME_MINCHANGE
_FENCE_LOAD_S = 0.3  # an uploaded polygon fence counts (AC_Fence::present) this much later
_FENCE_GIVE_UP_M = 100.0  # further outside than this a breach means HOLD (Rover fence.cpp)
_FENCE_RECOVERY_S = 10.0  # breaches ignored after a mode change during a breach
_FENCE_BACKUP_M = 20.0  # a circle breach re-triggers this much further out
_AVOID_GAIN_PER_S = 0.2  # avoidance: speed <= gain * distance to the fence less its margin
_ALL_FENCES = 0x0F
FENCE_ALT_MAX, FENCE_CIRCLE, FENCE_POLYGON, FENCE_ALT_MIN = 1, 2, 4, 8
_FENCE_NAMES = ((FENCE_ALT_MAX, "Max Alt"), (FENCE_CIRCLE, "Circle"), (FENCE_POLYGON, "Polygon"),
                (FENCE_ALT_MIN, "Min Alt"))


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


@dataclass
class _Upload:
    """A mission upload in progress (vehicle side)."""

    mission_type: int
    count: int
    peer: tuple[int, int]
    items: list = field(default_factory=list)
    last_request: float = 0.0
    tries: int = 0
    legacy_warned: bool = False  # said once per upload that MISSION_ITEM_INT is wanted


def fence_names(fences: int) -> str:
    """AC_Fence's words for a FENCE_TYPE bitmask: "Circle fence", "Circle and Polygon fences"."""
    names = [name for bit, name in _FENCE_NAMES if fences & bit]
    if not names:
        return ""
    text = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return f"{text} fence{'s' if len(names) > 1 else ''}"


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
        self._wall0 = loop.time()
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

    @property
    def fence_enabled(self) -> bool:
        """Whether some fence is enforced now (enabled and present, as AC_Fence reports it)."""
        return bool(self._fence_effective())

    @property
    def fence_breaches(self) -> int:
        """The FENCE_TYPE bits breached now."""
        return self._fence_breaches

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

    @property
    def fence_circles(self) -> tuple[list[tuple[float, float, float]], list[tuple]]:
        """(inclusion, exclusion) circles from the uploaded fence items: (lat, lon, radius)."""
        circles: tuple[list, list] = ([], [])
        for item in self.items[mavlink.MAV_MISSION_TYPE_FENCE]:
            if item.command in _FENCE_CIRCLES:
                circles[item.command == _FENCE_CIRCLES[1]].append(
                    (item.x * 1e-7, item.y * 1e-7, float(item.param1)))
        return circles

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
            self._send_params()
            self._check_upload(wall)

    def _step(self, dt: float, sim_now: float) -> None:
        self._boot_events(sim_now)
        self._navigate()
        powered = self.armed and self.mode not in _THROTTLE_OFF_MODES
        cap = self._avoidance_cap if powered and self._avoidance_on() else None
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
        self._prearm_ok = failure is None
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

    # -- fence ---------------------------------------------------------------------------------

    def _fence_mask_from_param(self) -> int:
        # FENCE_ENABLE 1 enables every configured fence but the floor (AC_Fence::update)
        if self.parameters["FENCE_ENABLE"] >= 1:
            return int(self.parameters["FENCE_TYPE"]) & ~FENCE_ALT_MIN
        return 0

    def _fence_present(self) -> int:
        """AC_Fence::present: configured types that exist (polygons once uploaded, loaded)."""
        mask = FENCE_CIRCLE | FENCE_ALT_MIN | FENCE_ALT_MAX
        if self.items[mavlink.MAV_MISSION_TYPE_FENCE] and self._sim_now >= self._fence_loaded_at:
            mask |= FENCE_POLYGON
        return int(self.parameters["FENCE_TYPE"]) & mask

    def _fence_effective(self) -> int:
        return self._fence_enabled & self._fence_present()

    def _fence_enable(self, action: int, types: float) -> int:
        fences = int(types) or _ALL_FENCES
        configured = int(self.parameters["FENCE_TYPE"]) & fences
        if action == 0:
            self._fence_enabled &= ~configured
            self._fence_breaches &= ~configured
            return mavlink.MAV_RESULT_ACCEPTED
        if action == 1:
            if not self._fence_present() & fences:
                return mavlink.MAV_RESULT_FAILED  # e.g. polygons only, just uploaded
            self._fence_enabled |= configured
            return mavlink.MAV_RESULT_ACCEPTED
        if action == 2:  # disable the floor only: we have no altitude fences to speak of
            self._fence_enabled &= ~FENCE_ALT_MIN
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_FAILED

    def _check_fence(self, sim_now: float) -> None:
        """AC_Fence::check and Rover's fence_check: record breaches, act on new ones."""
        fences = self._fence_effective()
        self._fence_breaches &= fences  # a fence no longer enforced is no longer breached
        if not fences or not self.gps_fix:
            return
        breached, distance = self._fence_breached(fences)
        new = breached & ~self._fence_breaches
        if self._fence_breaches & FENCE_CIRCLE and breached & FENCE_CIRCLE and \
                self.model.distance_to(*self.home) >= self._circle_backup_m:
            new |= FENCE_CIRCLE  # the backup fence further out
        if new & FENCE_CIRCLE:
            self._circle_backup_m = self.model.distance_to(*self.home) + _FENCE_BACKUP_M
        if new and not self._fence_breaches:
            self._fence_breach_ms = int(sim_now * 1000)
        self._fence_breach_count += new.bit_count()
        self._fence_breaches = breached
        if new and sim_now >= self._fence_recovery_until:
            self._send(self._fence_status())
            if self.armed:
                self._fence_action(distance)

    def _fence_breached(self, fences: int) -> tuple[int, float]:
        """(breached types, metres outside the furthest breached one)."""
        breached, outside = 0, -math.inf
        if fences & FENCE_CIRCLE:
            beyond = self.model.distance_to(*self.home) - self.parameters["FENCE_RADIUS"]
            if beyond >= 0:
                breached, outside = breached | FENCE_CIRCLE, max(outside, beyond)
        if fences & FENCE_POLYGON:
            polygon_beyond = self._polygon_breach_m()  # None: inside (own name: beyond is a float)
            if polygon_beyond is not None:
                breached, outside = breached | FENCE_POLYGON, max(outside, polygon_beyond)
        return breached, outside

    def _polygon_breach_m(self) -> float | None:
        """Metres outside the uploaded polygons and circles (None: inside them)."""
        lat, lon = self.position
        inclusions, exclusions = self.fence_polygons
        circles_in, circles_out = self.fence_circles
        inside = ([point_in_polygon(lat, lon, p) for p in inclusions]
                  + [self.model.distance_to(c[0], c[1]) <= c[2] for c in circles_in])
        if inside and not any(inside):
            return min([self._metres_to_edge(p) for p in inclusions]
                       + [self.model.distance_to(c[0], c[1]) - c[2] for c in circles_in])
        if any(point_in_polygon(lat, lon, p) for p in exclusions) or \
                any(self.model.distance_to(c[0], c[1]) < c[2] for c in circles_out):
            return 0.0
        return None

    def _metres_to_edge(self, polygon: list[tuple[float, float]]) -> float:
        points = [offset_m(*self.position, *vertex) for vertex in polygon]
        nearest = math.inf
        for (n1, e1), (n2, e2) in zip(points, points[1:] + points[:1], strict=True):
            dn, de = n2 - n1, e2 - e1
            t = max(0.0, min(1.0, -(n1 * dn + e1 * de) / max(dn * dn + de * de, 1e-12)))
            nearest = min(nearest, math.hypot(n1 + t * dn, e1 + t * de))
        return nearest

    def _fence_action(self, outside_m: float) -> None:
        """Rover's fence_check: FENCE_ACTION, or HOLD when far outside."""
        action = int(self.parameters["FENCE_ACTION"])
        if action == 0:
            return
        if outside_m > _FENCE_GIVE_UP_M:
            self._fence_mode("HOLD")
            return
        if action == 5:
            self._disarm()
            return
        choices = {1: ("RTL", "HOLD"), 2: ("HOLD",), 3: ("SMART_RTL", "RTL", "HOLD"),
                   4: ("SMART_RTL", "HOLD"), 6: ("LOITER", "HOLD")}
        for name in choices.get(action, ("HOLD",)):
            if self._fence_mode(name):
                return

    def _fence_mode(self, name: str) -> bool:
        if not self._mode_allowed(name):
            return False
        self._change_mode(name)
        return True

    def _avoidance_on(self) -> bool | int:
        # truthy when on; the AVOID_ENABLE bit test can give a falsy 0 rather than False
        return (int(self.parameters["AVOID_ENABLE"]) & 1 and self.mode in _AUTOPILOT_MODES
                and self.gps_fix and bool(self._fence_effective() & (FENCE_CIRCLE | FENCE_POLYGON)))

    def _avoidance_cap(self, lat: float, lon: float, heading_deg: float) -> float:
        """AC_Avoid for the fence, as SITL shows it: the speed falls with the distance left to
        the fence less FENCE_MARGIN, so the boat stops that margin short of it."""
        margin = self.parameters["FENCE_MARGIN"]
        fences = self._fence_effective()
        room = math.inf
        if fences & FENCE_CIRCLE:
            north, east = offset_m(*self.home, lat, lon)
            radius = self.parameters["FENCE_RADIUS"] - margin
            if math.hypot(north, east) < radius:
                room = min(room, ray_to_circle_m(north, east, heading_deg, radius))
            elif self._fence_breaches & FENCE_CIRCLE == 0 and \
                    north * math.cos(math.radians(heading_deg)) + \
                    east * math.sin(math.radians(heading_deg)) > 0:
                room = 0.0  # inside the margin, heading out
        if fences & FENCE_POLYGON and not self._fence_breaches & FENCE_POLYGON:
            room = min(room, self._polygon_room(lat, lon, heading_deg) - margin)
        if room == math.inf:
            return math.inf
        cap = _AVOID_GAIN_PER_S * max(0.0, room)
        if cap < self.model.cruise_speed_m_s:
            self._avoid_limiting = True
        return cap

    def _polygon_room(self, lat: float, lon: float, heading_deg: float) -> float:
        inclusions, exclusions = self.fence_polygons
        rooms = [ray_to_polygon_m(lat, lon, heading_deg, p) for p in inclusions + exclusions]
        return min(rooms, default=math.inf)

    # -- messages we make ----------------------------------------------------------------------

    def _emit_streams(self, sim_now: float, wall: float) -> None:
        for msg_id, interval in self._intervals.items():
            due = self._next_due.get(msg_id, 0.0)
            if sim_now < due:
                continue
            # At most one per tick; never queue a burst after a stall.
            self._next_due[msg_id] = max(due + interval, sim_now)
            msg = self._generators[msg_id]()
            if msg is not None:  # some exist only in a mode (GUIDED) or state (fenced)
                self._send(msg)
            if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                self._last_heartbeat_wall = wall
        if wall - self._last_heartbeat_wall >= _HEARTBEAT_WALL_S:
            self._send(self._heartbeat())
            self._last_heartbeat_wall = wall

    def _message_generators(self) -> dict[int, Callable[[], mavlink.MAVLink_message | None]]:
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
            mavlink.MAVLINK_MSG_ID_FENCE_STATUS: self._fence_status,
        }

    def _time_boot_ms(self) -> int:
        return int(self._sim_now * 1000) & 0xFFFFFFFF

    def _heartbeat(self) -> mavlink.MAVLink_message:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode in _AUTOPILOT_MODES:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode in _MANUAL_INPUT_MODES:
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_STANDBY if self.mode == "HOLD" else mavlink.MAV_STATE_ACTIVE
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
            MODES[self.mode], state, 3)

    def _battery_fraction(self) -> float:
        return self.battery_wh / self._battery_full_wh if self._battery_full_wh else 0.0

    def _sys_status(self) -> mavlink.MAVLink_message:
        fence_present = bool(self._fence_present())
        # AC_Fence::sys_status_*: enabled unless FENCE_ACTION only reports; failed = breached
        fence_enabled = fence_present and self._fence_enabled != 0 and \
            int(self.parameters["FENCE_ACTION"]) != 0
        present = _SENSORS | (_GEOFENCE if fence_present else 0)
        enabled = present & ~(0 if fence_enabled else _GEOFENCE)
        health = present
        if not self.gps_fix:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if not self.position_ok:
            health &= ~mavlink.MAV_SYS_STATUS_AHRS
        if not self._prearm_ok:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if self._fence_breaches:
            health &= ~_GEOFENCE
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

    def _home_position(self) -> mavlink.MAVLink_message | None:
        if not self._home_set:
            return None  # ArduPilot has no home to tell before its first fix
        return mavlink.MAVLink_home_position_message(
            round(self.home[0] * 1e7), round(self.home[1] * 1e7), 0, 0, 0, 0,
            [1, 0, 0, 0], 0, 0, 0, int(self._sim_now * 1e6))

    def _autopilot_version(self) -> mavlink.MAVLink_message:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        return mavlink.MAVLink_autopilot_version_message(
            caps, _FW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5740,
            1000 + self.sysid)

    def _battery_status(self) -> mavlink.MAVLink_message:
        fraction = self._battery_fraction()
        cells = [round((10.5 + 2.1 * fraction) * 1000 / 3)] * 3 + [65535] * 7
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            -1, -1, -1, round(100 * fraction))

    def _position_target(self) -> mavlink.MAVLink_message | None:
        if self.mode != "GUIDED":
            return None  # Rover streams it in GUIDED only
        lat, lon = self.guided_target or self.position
        return mavlink.MAVLink_position_target_global_int_message(
            self._time_boot_ms(), mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0xDF8,
            round(lat * 1e7), round(lon * 1e7), 0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _fence_status(self) -> mavlink.MAVLink_message | None:
        if not self._fence_effective():
            return None  # ArduPilot reports the fence only while it is enabled
        kind = mavlink.FENCE_BREACH_BOUNDARY if self._fence_breaches else mavlink.FENCE_BREACH_NONE
        mitigation = (mavlink.FENCE_MITIGATE_VEL_LIMIT if self._avoid_limiting
                      else mavlink.FENCE_MITIGATE_NONE)
        return mavlink.MAVLink_fence_status_message(
            1 if self._fence_breaches else 0, self._fence_breach_count, kind,
            self._fence_breach_ms, mitigation)

    # -- messages we take ----------------------------------------------------------------------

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
            mavlink.MAV_CMD_GET_HOME_POSITION: self._get_home_position,
            mavlink.MAV_CMD_DO_FENCE_ENABLE: lambda: self._fence_enable(int(p[0]), p[1]),
            mavlink.MAV_CMD_DO_CHANGE_SPEED: lambda: self._change_speed(p[1]),
            mavlink.MAV_CMD_DO_SET_HOME: lambda: self._do_set_home(p[0], location),
        }
        handler = handlers.get(command)
        return handler() if handler is not None else mavlink.MAV_RESULT_UNSUPPORTED

    def _arming_failure(self) -> str | None:
        """The first of ArduPilot's arming checks that fails now (None: it may arm)."""
        if not self.gps_fix:
            return "AHRS: waiting for home"
        if self.mode in _NEEDS_POSITION and not self.position_ok:
            return "AHRS: not using configured AHRS type"
        if self.battery_wh <= 0:
            return "Battery 1 below minimum arming capacity"
        breached = self._fence_breaches & self._fence_effective()
        if breached:
            return f"Vehicle breaching {fence_names(breached)}"
        return None

    def _arm_disarm(self, arm: float, force: float) -> int:
        if arm < 0.5:
            self._disarm()
            return mavlink.MAV_RESULT_ACCEPTED
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        failure = None if int(force) == _ARDUPILOT_FORCE else self._arming_failure()
        if failure is not None:
            self._send_text(mavlink.MAV_SEVERITY_CRITICAL, f"Arm: {failure}")
            return mavlink.MAV_RESULT_FAILED
        self.armed = True
        self._send_text(mavlink.MAV_SEVERITY_INFO, "Throttle armed")
        return mavlink.MAV_RESULT_ACCEPTED

    def _disarm(self) -> None:
        if self.armed:
            self.armed = False
            self._send_text(mavlink.MAV_SEVERITY_INFO, "Throttle disarmed")
            self._next_home_check = 0.0  # home follows at once (Rover's update_home)

    def _mode_allowed(self, name: str) -> bool:
        # as ArduPilot: a disarmed boat takes any mode; an armed one needs a position estimate
        if name in _NEEDS_POSITION and self.armed and not self.position_ok:
            return False
        # Rover will not enter AUTO without a mission beyond home
        return name != "AUTO" or len(self.items[mavlink.MAV_MISSION_TYPE_MISSION]) > 1

    def _set_mode(self, number: int) -> int:
        name = MODE_NAMES.get(number)
        if name is None or name == "INITIALISING":
            return mavlink.MAV_RESULT_FAILED
        if not self._mode_allowed(name):
            self._send_text(mavlink.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return mavlink.MAV_RESULT_FAILED
        self._change_mode(name)
        return mavlink.MAV_RESULT_ACCEPTED

    def _change_mode(self, name: str) -> None:
        """A mode change as Rover::set_mode makes it: during a breach it starts the fence's
        manual recovery (breaches ignored for 10 s)."""
        if name == self.mode:
            return  # Rover does not re-enter the mode it is in
        if self._fence_breaches & (FENCE_CIRCLE | FENCE_POLYGON | FENCE_ALT_MAX):
            self._fence_recovery_until = self._sim_now + _FENCE_RECOVERY_S
            self._send_text(mavlink.MAV_SEVERITY_INFO, "Manual recovery started")
        self._enter_mode(name)

    def _enter_mode(self, name: str) -> None:
        if name == self.mode:
            return
        self.model.stop()
        self.guided_target = None
        self._rtl_reached = False
        if name == "AUTO":
            self.mission_index = 1
        self.model.cruise_speed_m_s = self._mode_speed(name)
        self.mode = name

    def _mode_speed(self, name: str) -> float:
        """The speed a mode sails at, read on entering it (AR_WPNav's default speed)."""
        speed = self.parameters["WP_SPEED"] or self.parameters["CRUISE_SPEED"]
        if name in ("RTL", "SMART_RTL") and self.parameters["RTL_SPEED"] > 0:
            speed = self.parameters["RTL_SPEED"]
        return speed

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

        def send() -> None:
            msg = generator()
            if msg is not None:  # e.g. no home yet: accepted, and nothing comes (ArduPilot)
                self._send(msg)

        # ArduPilot acks first and sends the message from its queue shortly after.
        asyncio.get_running_loop().call_soon(send)
        return mavlink.MAV_RESULT_ACCEPTED

    def _get_home_position(self) -> int:
        if not self._home_set:
            return mavlink.MAV_RESULT_FAILED
        return self._request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)

    def _change_speed(self, speed: float) -> int:
        # Rover takes a new speed only while a mode drives the boat somewhere (GUIDED
        # stopped or loitering, MANUAL and HOLD refuse it); it lasts until the mode changes.
        driving = self.model.target is not None or (
            self.mode == "GUIDED" and self.guided_target is not None)  # set, not yet steered
        if self.mode not in _DRIVING_MODES or not driving or speed < 0:
            return mavlink.MAV_RESULT_FAILED
        self.model.cruise_speed_m_s = speed
        return mavlink.MAV_RESULT_ACCEPTED

    def _do_set_home(self, use_current: float, location: tuple[float, float]) -> int:
        if use_current >= 0.5:
            if not self.gps_fix:
                return mavlink.MAV_RESULT_FAILED
            location = self.position
        self._home_locked = True  # Rover's set_home(loc, lock=true)
        self._send_text(mavlink.MAV_SEVERITY_INFO,
                        f"Set HOME to {location[0]:.6f} {location[1]:.6f} at 0.00m")
        self._set_home(location)
        return mavlink.MAV_RESULT_ACCEPTED

    def _reposition(self, p: tuple, location: tuple[float, float]) -> int:
        """DO_REPOSITION as Rover handles it: optionally switch to GUIDED, then set the target
        (outside the fence too: the fence acts once the boat gets there)."""
        change_mode = int(p[1]) & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode != "GUIDED" and not change_mode:
            return mavlink.MAV_RESULT_DENIED
        if location == (0.0, 0.0):
            return mavlink.MAV_RESULT_DENIED
        if self.mode != "GUIDED" and self._set_mode(MODES["GUIDED"]) != mavlink.MAV_RESULT_ACCEPTED:
            return mavlink.MAV_RESULT_FAILED
        if p[0] > 0:  # NaN (unchanged) compares false
            self.model.cruise_speed_m_s = p[0]
        self.guided_target = location
        return mavlink.MAV_RESULT_ACCEPTED

    def _on_position_target(self, msg) -> None:
        if self.mode != "GUIDED" or msg.coordinate_frame not in _GLOBAL_FRAMES:
            return
        if msg.type_mask & _POS_IGNORED:
            return  # velocity-only targets: not modelled
        # Rover takes a destination outside the fence: avoidance and the breach action act
        self.guided_target = (msg.lat_int * 1e-7, msg.lon_int * 1e-7)

    # -- parameter protocol (vehicle side) -----------------------------------------------------

    def _param_value(self, name: str, index: int) -> mavlink.MAVLink_message:
        table = self.parameters
        return mavlink.MAVLink_param_value_message(
            name.encode(), table[name], table.type_of(name), len(table), index)

    def _on_param_read(self, msg) -> None:
        if msg.param_index >= 0:
            name = self.parameters.name_at(msg.param_index)
            if name is not None:
                self._send(self._param_value(name, msg.param_index))
            return
        name = _param_name(msg.param_id)
        if name in self.parameters:  # an unknown name gets no answer, as on ArduPilot
            self._send(self._param_value(name, 65535))

    def _on_param_set(self, msg) -> None:
        name = _param_name(msg.param_id)
        if name not in self.parameters:
            return  # ArduPilot stays silent
        self.parameters.set(name, msg.param_value)
        self._param_changed(name)
        self._send(self._param_value(name, 65535))

    def _param_changed(self, name: str) -> None:
        """What a new value changes at once (WP_SPEED waits for the next mode entry)."""
        if name == "WP_RADIUS":
            self.model.acceptance_radius_m = self.parameters["WP_RADIUS"]
        elif name == "FENCE_ENABLE" and self.parameters[name] != self._fence_enable_param:
            self._fence_enable_param = self.parameters[name]
            self._fence_enabled = self._fence_mask_from_param()

    def _on_param_list(self, msg) -> None:
        self._send_text(mavlink.MAV_SEVERITY_INFO, FIRMWARE)  # ArduPilot's banner comes first
        self._param_queue = list(range(len(self.parameters)))

    def _send_params(self) -> None:
        batch, self._param_queue = (self._param_queue[:_PARAMS_PER_TICK],
                                    self._param_queue[_PARAMS_PER_TICK:])
        for index in batch:
            name = self.parameters.name_at(index)
            assert name is not None  # the queue holds indices of the table (_on_param_list)
            self._send(self._param_value(name, index))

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
        assert up is not None  # called only while an upload is in progress
        up.last_request = wall
        request = (mavlink.MAVLink_mission_request_message if self.request_style == "request"
                   else mavlink.MAVLink_mission_request_int_message)
        self._send(request(*up.peer, len(up.items), up.mission_type))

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
            if not up.legacy_warned:
                up.legacy_warned = True
                self._send_text(mavlink.MAV_SEVERITY_WARNING,
                                "got MISSION_ITEM; GCS should send MISSION_ITEM_INT")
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
        self.parameters.set(_TOTAL_PARAMS[mission_type], self._item_count(mission_type))
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.mission_index = 1
        elif mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            # AC_PolyFence_loader indexes and loads the new fence a moment later
            self._fence_loaded_at = self._sim_now + _FENCE_LOAD_S if items else math.inf
            if items:
                self._send_text(mavlink.MAV_SEVERITY_INFO, "Fence Indexed OK")

    def _item_count(self, mission_type: int) -> int:
        count = len(self.items[mission_type])
        # ArduPilot's mission always holds home as item 0
        return max(1, count) if mission_type == mavlink.MAV_MISSION_TYPE_MISSION else count

    def _home_item(self) -> mavlink.MAVLink_mission_item_int_message:
        return mavlink.MAVLink_mission_item_int_message(
            0, 0, 0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
            round(self.home[0] * 1e7), round(self.home[1] * 1e7), 0,
            mavlink.MAV_MISSION_TYPE_MISSION)

    def _on_request_list(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in _MISSION_TYPES:
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_UNSUPPORTED)
            return
        self._send(mavlink.MAVLink_mission_count_message(
            *peer, self._item_count(msg.mission_type), msg.mission_type))

    def _on_mission_request(self, msg) -> None:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in _MISSION_TYPES or \
                not 0 <= msg.seq < self._item_count(msg.mission_type):
            self._mission_ack(peer, msg.mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION and msg.seq == 0:
            item = self._home_item()
        else:
            item = self.items[msg.mission_type][msg.seq]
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


def _param_name(raw: str | bytes) -> str:
    """A PARAM_* name field as text (pymavlink gives str, NUL padding stripped)."""
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else raw
    return text.split("\0", 1)[0]
