"""One autopilot, seen from the ground: commands with acks, modes, goto, fence, telemetry.

Every call is short and raises on failure (MAVSDK style): a command waits for its COMMAND_ACK,
re-sends on silence until its timeout, and raises :class:`~bridge.errors.CommandRefused` when
the vehicle says no. Vehicles are made by :class:`~bridge.bridge.Bridge` when their heartbeat
first arrives; user code gets them from ``Bridge.wait_vehicle``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Protocol, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import mission_protocol as mp
from . import params
from .errors import (
    ArmingRefused,
    BridgeError,
    BridgeTimeout,
    CommandRefused,
    CommandTimeout,
    ModeError,
    TargetNotAccepted,
    TargetOutsideArea,
    VehicleLost,
    WrongMode,
)
from .geo import distance_m
from .link import Link
from .modes import mode_number, same_mode
from .signing import SigningPolicy, check_key, is_signed, timestamp_now
from .telemetry import Telemetry, fold
from .transport import Peer

T = TypeVar("T")
log = logging.getLogger(__name__)

# SET_POSITION_TARGET type_mask: use x/y/z only (ignore velocity, acceleration, yaw, yaw rate).
POSITION_ONLY_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
# Results worth re-trying an arm for: ArduPilot answers FAILED while pre-arm checks fail.
_ARM_RETRY_RESULTS = (
    mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED,
)
_TELEMETRY_TYPES = ("GLOBAL_POSITION_INT", "HEARTBEAT", "SYS_STATUS", "GPS_RAW_INT",
                    "HOME_POSITION")
_LINK_EVENT = "_LINK"  # pseudo message type: wakes listeners when the link state flips


class Area(Protocol):
    """Where targets may go: the site module's water area (or a shapely wrapper in tests)."""

    def contains(self, lat: float, lon: float) -> bool:
        """Whether the WGS84 point lies on allowed water."""
        ...


@dataclass(frozen=True)
class StreamRates:
    """Rates (Hz) asked of each vehicle with MAV_CMD_SET_MESSAGE_INTERVAL; 0 leaves one alone."""

    position_hz: float = 5.0
    sys_status_hz: float = 1.0
    heartbeat_hz: float = 1.0
    gps_raw_hz: float = 1.0


DEFAULT_RATES = StreamRates()


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT the vehicle sent."""

    time: float
    severity: int
    text: str


LinkCallback = Callable[["Vehicle", bool], None]


class _Listener:
    """A queue that receives messages of some types; a bounded one keeps only the newest."""

    def __init__(self, types: tuple[str, ...], maxsize: int) -> None:
        self.types = types
        self.queue: asyncio.Queue = asyncio.Queue(maxsize)

    def put(self, msg: object) -> None:
        if self.queue.full():
            self.queue.get_nowait()
        self.queue.put_nowait(msg)


class Vehicle:
    """One MAVLink system (an ArduPilot Rover boat, or PX4) reachable over some link."""

    def __init__(
        self,
        sysid: int,
        compid: int,
        heartbeat: mavlink.MAVLink_heartbeat_message,
        route: tuple[Link, Peer],
        *,
        area: Area | None = None,
        clock_origin: float = 0.0,
        signing: SigningPolicy | None = None,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.autopilot: int = heartbeat.autopilot
        self.vehicle_type: int = heartbeat.type
        self.area = area
        self.route = route
        self.route_heard = 0.0  # loop time of the last frame accepted from ``route``
        self.last_heartbeat = 0.0
        self.signed = False  # whether the last heartbeat carried a good signature
        self.status_texts: deque[StatusText] = deque(maxlen=50)
        self._state = Telemetry(sysid=sysid)
        self._listeners: list[_Listener] = []
        self._link_callbacks: list[LinkCallback] = []
        self._command_locks: dict[int, asyncio.Lock] = {}
        self._mission_lock = asyncio.Lock()
        self._param_lock = asyncio.Lock()
        self._clock_origin = clock_origin
        self._confirm_targets = True
        self._signing = signing if signing is not None else SigningPolicy()

    # -- state ---------------------------------------------------------------------------------

    @property
    def state(self) -> Telemetry:
        """The latest telemetry snapshot (no waiting)."""
        return self._state

    @property
    def lost(self) -> bool:
        """True while the vehicle's heartbeat has been silent for longer than the bridge allows."""
        return self._state.lost

    @property
    def is_px4(self) -> bool:
        """Whether the heartbeat says PX4 (otherwise ArduPilot conventions are used)."""
        return self.autopilot == mavlink.MAV_AUTOPILOT_PX4

    def __repr__(self) -> str:
        s = self._state
        return (f"<Vehicle sysid={self.sysid} mode={s.mode} armed={s.armed} "
                f"lost={s.lost} at {s.lat}, {s.lon}>")

    def on_link_change(self, callback: LinkCallback) -> None:
        """Call ``callback(vehicle, lost)`` whenever the vehicle is lost or found again."""
        self._link_callbacks.append(callback)

    # -- plumbing used by the bridge and the mission protocol ----------------------------------

    @property
    def signing_key(self) -> bytes | None:
        """The key what we send this vehicle is signed with (None: unsigned)."""
        return self._signing.key_for(self.sysid)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Send a raw message to this vehicle over its route, signed with its key."""
        link, peer = self.route
        link.send(msg, peer, key=self.signing_key)

    @contextlib.contextmanager
    def listen(self, *types: str, maxsize: int = 0) -> Iterator[asyncio.Queue]:
        """A queue of this vehicle's messages of ``types`` while the ``with`` block runs."""
        listener = _Listener(types, maxsize)
        self._listeners.append(listener)
        try:
            yield listener.queue
        finally:
            self._listeners.remove(listener)

    def handle(self, msg: mavlink.MAVLink_message, now: float, *,
               authenticated: bool = False) -> None:
        """Take one message from this vehicle (called by the bridge's router, which has
        checked it; ``authenticated``: it carried a good signature)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.last_heartbeat = now
            self.signed = authenticated
        elif kind == "STATUSTEXT":
            self.status_texts.append(StatusText(now, msg.severity, _text(msg)))
        self._state = fold(self._state, msg, self.autopilot, now)
        for listener in self._listeners:
            if kind in listener.types:
                listener.put(msg)

    def set_lost(self, lost: bool) -> None:
        """Flip the lost flag (the bridge's watchdog decides) and tell whoever listens."""
        if lost == self._state.lost:
            return
        self._state = replace(self._state, lost=lost)
        for listener in self._listeners:
            if _LINK_EVENT in listener.types:
                listener.put(lost)
        for callback in self._link_callbacks:
            try:
                callback(self, lost)
            except Exception:
                log.exception("link callback failed for system %d", self.sysid)

    def _check_link(self) -> None:
        if self._state.lost:
            raise VehicleLost(f"system {self.sysid} is lost (no heartbeat); not sending")

    async def _unless_lost(self, awaitable: Awaitable[T]) -> T:
        """Await ``awaitable``, but raise VehicleLost the moment the watchdog marks this
        vehicle lost: a command in flight must not hold its caller for its whole timeout."""
        if self._state.lost:
            if asyncio.iscoroutine(awaitable):
                awaitable.close()  # never started: close it so it is not reported as un-awaited
            self._check_link()
        lost = asyncio.get_running_loop().create_future()

        def on_link(_vehicle: Vehicle, is_lost: bool) -> None:
            if is_lost and not lost.done():
                lost.set_result(None)

        task = asyncio.ensure_future(awaitable)
        self._link_callbacks.append(on_link)
        try:
            await asyncio.wait({task, lost}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            self._link_callbacks.remove(on_link)
            if not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, BridgeError):
                    await task
        if task.cancelled():
            raise VehicleLost(f"system {self.sysid} was lost (no heartbeat) while a command was in flight")
        return task.result()

    def _time_boot_ms(self) -> int:
        return int((asyncio.get_running_loop().time() - self._clock_origin) * 1000) & 0xFFFFFFFF

    # -- commands --------------------------------------------------------------------------------

    async def command_long(
        self, command: int, *params: float, timeout: float = 3.0, retry_s: float = 0.5,
    ) -> mavlink.MAVLink_command_ack_message:
        """Send COMMAND_LONG until its COMMAND_ACK; return the ack, raise unless ACCEPTED."""
        p = (list(params) + [0.0] * 7)[:7]

        def build(confirmation: int) -> mavlink.MAVLink_message:
            return mavlink.MAVLink_command_long_message(
                self.sysid, self.compid, command, confirmation, *p)

        return await self._run_command(command, build, timeout, retry_s)

    async def command_int(
        self, command: int, *, frame: int = mavlink.MAV_FRAME_GLOBAL, params: Sequence[float] = (),
        lat: float = 0.0, lon: float = 0.0, alt: float = 0.0,
        timeout: float = 3.0, retry_s: float = 0.5,
    ) -> mavlink.MAVLink_command_ack_message:
        """Send COMMAND_INT (params 1-4, lat/lon in degrees) until acked; raise unless ACCEPTED."""
        p = (list(params) + [0.0] * 4)[:4]

        def build(_confirmation: int) -> mavlink.MAVLink_message:
            return mavlink.MAVLink_command_int_message(
                self.sysid, self.compid, frame, command, 0, 0, *p,
                round(lat * 1e7), round(lon * 1e7), alt)

        return await self._run_command(command, build, timeout, retry_s)

    async def _run_command(
        self, command: int, build: Callable[[int], mavlink.MAVLink_message], timeout: float,
        retry_s: float,
    ) -> mavlink.MAVLink_command_ack_message:
        return await self._unless_lost(self._command_exchange(command, build, timeout, retry_s))

    async def _command_exchange(
        self, command: int, build: Callable[[int], mavlink.MAVLink_message], timeout: float,
        retry_s: float,
    ) -> mavlink.MAVLink_command_ack_message:
        loop = asyncio.get_running_loop()
        lock = self._command_locks.setdefault(command, asyncio.Lock())
        async with lock:  # acks name only the command, so one of each kind in flight at a time
            started = loop.time()
            deadline = started + timeout
            with self.listen("COMMAND_ACK") as acks:
                attempt, in_progress = 0, False
                while loop.time() < deadline:
                    if not in_progress:  # re-sending a command in progress would restart it
                        self.send(build(attempt))
                        attempt += 1
                    until = deadline if in_progress else min(deadline, loop.time() + retry_s)
                    ack = await _wait_ack(acks, command, loop, until)
                    if ack is None:
                        continue
                    if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        in_progress = True
                        continue
                    return self._judge_ack(command, ack, started)
        raise CommandTimeout(command, self.sysid, timeout)

    def _judge_ack(self, command: int, ack: mavlink.MAVLink_command_ack_message,
                   started: float) -> mavlink.MAVLink_command_ack_message:
        if ack.result == mavlink.MAV_RESULT_ACCEPTED:
            return ack
        raise CommandRefused(command, ack.result, self.sysid, self._texts_since(started))

    def _texts_since(self, started: float) -> str:
        # Only warnings and worse explain a refusal ("PreArm: ...", "... failed: ..."), and only
        # those that came after we asked.
        texts = [t.text for t in self.status_texts
                 if t.time >= started and t.severity <= mavlink.MAV_SEVERITY_WARNING]
        return "; ".join(texts[-3:])

    async def set_message_interval(self, message_id: int, rate_hz: float) -> None:
        """Ask for a message at ``rate_hz`` (0 stops it) with MAV_CMD_SET_MESSAGE_INTERVAL."""
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1
        await self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval_us)

    async def request_streams(self, rates: StreamRates = DEFAULT_RATES) -> None:
        """Ask for position, status, heartbeat and GPS messages at the given rates.

        Only a refused position stream raises: the others are nice to have, and some
        firmwares pace their HEARTBEAT themselves, so those refusals are logged.
        """
        for message_id, hz in (
            (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, rates.position_hz),
            (mavlink.MAVLINK_MSG_ID_SYS_STATUS, rates.sys_status_hz),
            (mavlink.MAVLINK_MSG_ID_HEARTBEAT, rates.heartbeat_hz),
            (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, rates.gps_raw_hz),
        ):
            if hz <= 0:
                continue
            try:
                await self.set_message_interval(message_id, hz)
            except CommandRefused as refusal:
                if message_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
                    raise
                log.warning("system %d: %s", self.sysid, refusal)

    async def request_message(self, message_id: int, timeout: float = 3.0):
        """Ask once for a message with MAV_CMD_REQUEST_MESSAGE and return it when it arrives."""
        name = mavlink.mavlink_map[message_id].msgname
        async with asyncio.timeout(timeout):
            with self.listen(name) as queue:
                await self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, message_id,
                                        timeout=timeout)
                return await queue.get()

    # -- arming and modes ----------------------------------------------------------------------

    async def wait_ready_to_arm(self, timeout: float = 60.0) -> Telemetry:
        """Wait until the vehicle says its pre-arm checks pass (SYS_STATUS pre-arm health bit).

        Vehicles that do not report that bit count as ready once they have a 3D GPS fix or,
        failing GPS_RAW_INT too, a position.
        """
        def ready(s: Telemetry) -> bool:
            if s.prearm_ok is not None:
                return s.prearm_ok
            if s.gps_fix_type is not None:
                return s.gps_fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX
            return s.has_position

        return await self.wait_for(ready, timeout, "ready to arm")

    async def arm(self, timeout: float = 60.0, retry_s: float = 1.0) -> None:
        """Arm, re-trying while the vehicle refuses (ArduPilot does until its EKF uses GPS).

        Raises ArmingRefused (with the vehicle's PreArm text) when still refused at ``timeout``.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            try:
                await self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1,
                                        timeout=min(3.0, max(0.5, deadline - loop.time())))
                break
            except CommandRefused as refusal:
                if refusal.result not in _ARM_RETRY_RESULTS or loop.time() + retry_s > deadline:
                    raise ArmingRefused(refusal.command, refusal.result, self.sysid,
                                        refusal.reason) from refusal
            await asyncio.sleep(retry_s)
        await self.wait_for(lambda s: s.armed, 3.0, "armed in heartbeat")

    async def disarm(self, force: bool = False) -> None:
        """Disarm (``force`` uses ArduPilot's magic number to disarm even while moving)."""
        await self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196 if force else 0)
        await self.wait_for(lambda s: not s.armed, 3.0, "disarmed in heartbeat")

    async def set_mode(self, name: str, timeout: float = 3.0) -> None:
        """Change flight mode by name (GUIDED, HOLD, RTL, ...) and wait for the heartbeat to agree.

        Raises ModeError for an unknown name or a mode that never shows, CommandRefused when
        the vehicle refuses (e.g. ArduPilot refusing GUIDED without a position).
        """
        number = mode_number(self.autopilot, name)
        flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        params: tuple[int, ...]
        if self.is_px4:  # PX4 reads main mode and sub mode as separate params
            params = (flag, (number >> 16) & 0xFF, (number >> 24) & 0xFF)
        else:
            params = (flag, number)
        await self.command_long(mavlink.MAV_CMD_DO_SET_MODE, *params, timeout=timeout)
        try:
            await self.wait_for(lambda s: same_mode(self.autopilot, s.custom_mode, number),
                                timeout, f"mode {name}")
        except BridgeTimeout:
            raise ModeError(f"system {self.sysid} acked mode {name} but reports "
                            f"{self._state.mode}") from None

    async def hold(self) -> None:
        """Hold position: LOITER on ArduPilot (a Rover's HOLD only stops the motors, and a boat
        then drifts: 26 m in 2 minutes in SITL), HOLD (AUTO.LOITER) on PX4."""
        await self.set_mode("HOLD" if self.is_px4 else "LOITER")

    async def return_to_launch(self) -> None:
        """Go home (RTL mode): to the autopilot's home (see :meth:`home`)."""
        await self.set_mode("RTL")

    async def home(self, timeout: float = 3.0) -> tuple[float, float]:
        """The autopilot's home, (lat, lon), asked for with REQUEST_MESSAGE(HOME_POSITION).

        ArduPilot sets home where the boat arms, so the first position heard is not home."""
        msg = await self.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION, timeout=timeout)
        return msg.latitude * 1e-7, msg.longitude * 1e-7

    # -- parameters ----------------------------------------------------------------------------

    async def get_param(self, name: str) -> params.ParamValue:
        """Read one parameter; ParamMissing when the autopilot has no parameter of that name."""
        self._check_link()
        async with self._param_lock:
            return await self._unless_lost(params.read(self, name, bytewise=self.is_px4))

    async def set_param(self, name: str, value: float,
                        current: params.ParamValue | None = None) -> params.ParamValue:
        """Set one parameter and return what the autopilot reads back (ParamNotSet when that
        is not ``value``). It is read first for its type unless ``current`` is given."""
        current = current if current is not None else await self.get_param(name)
        async with self._param_lock:
            return await self._unless_lost(params.write(self, current, value,
                                                        bytewise=self.is_px4))

    # -- signing -------------------------------------------------------------------------------

    async def setup_signing(self, key: bytes | None, *, initial_timestamp: int | None = None,
                            timeout: float = 5.0, retry_s: float = 0.5) -> None:
        """Give the vehicle a MAVLink 2 signing key with SETUP_SIGNING (None: turn its
        signing off), sign what we send it with that key from now on, and wait for a
        heartbeat signed with it.

        SETUP_SIGNING is sent signed with the current key (ArduPilot takes it only signed
        once it has a key; while it has none it takes it from any link) and is not acked, so
        it is re-sent every ``retry_s`` until the signed heartbeat shows. ArduPilot refuses
        it while armed; so does this call (BridgeError). BridgeTimeout when the vehicle never
        signs with the new key; the bridge keeps using the new key either way, since the
        vehicle may have taken it.
        """
        if self._state.armed:
            raise BridgeError(f"system {self.sysid} is armed: ArduPilot refuses SETUP_SIGNING "
                              "while armed; disarm first")
        self._check_link()
        secret = bytes(32) if key is None else check_key(key)
        stamp = 0 if key is None else (initial_timestamp or timestamp_now())
        setup = mavlink.MAVLink_setup_signing_message(self.sysid, self.compid, secret, stamp)
        old_key = self.signing_key
        loop = asyncio.get_running_loop()
        started = loop.time()
        deadline = started + timeout
        with self.listen("HEARTBEAT") as heartbeats:
            # From here on its frames are checked against the new key: a heartbeat that
            # passes shows the vehicle took it.
            self._signing.set_key(self.sysid, key)
            while loop.time() < deadline:
                link, peer = self.route
                link.send(setup, peer, key=old_key)  # the vehicle checks it with the key it has
                if await self._heartbeat_keyed(heartbeats, key is not None, loop,
                                               min(deadline, loop.time() + retry_s)):
                    return
        raise BridgeTimeout(
            f"system {self.sysid} did not {'sign with the new key' if key else 'stop signing'} "
            f"within {timeout:.1f} s ({self._texts_since(started) or 'no reason given'})")

    async def _heartbeat_keyed(self, heartbeats: asyncio.Queue, keyed: bool, loop,
                               until: float) -> bool:
        """Whether a heartbeat signed with our key (``keyed``) or unsigned (not ``keyed``)
        arrives before ``until``."""
        while (left := until - loop.time()) > 0:
            try:
                heartbeat = await asyncio.wait_for(heartbeats.get(), left)
            except TimeoutError:
                return False
            if self.signed if keyed else not is_signed(heartbeat.get_msgbuf()):
                return True
        return False

    # -- movement ------------------------------------------------------------------------------

    async def goto(self, lat: float, lon: float, alt: float = 0.0, *, confirm: bool = True,
                   timeout: float = 3.0) -> None:
        """Send a position target: SET_POSITION_TARGET_GLOBAL_INT in GUIDED (ArduPilot),
        MAV_CMD_DO_REPOSITION (PX4).

        Refuses (TargetOutsideArea, nothing sent) a point outside ``area``. ArduPilot does not
        ack position targets, so with ``confirm`` the target is read back
        (POSITION_TARGET_GLOBAL_INT via MAV_CMD_REQUEST_MESSAGE) and re-sent until it matches;
        TargetNotAccepted when it never does (e.g. outside the vehicle's own fence).
        """
        if self.area is not None and not self.area.contains(lat, lon):
            raise TargetOutsideArea(lat, lon)
        self._check_link()
        if self.is_px4:
            await self.command_int(
                mavlink.MAV_CMD_DO_REPOSITION, frame=mavlink.MAV_FRAME_GLOBAL,
                params=(-1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, float("nan")),
                lat=lat, lon=lon, alt=alt, timeout=timeout)
            return
        if self._state.mode != "GUIDED":
            raise WrongMode(f"goto needs GUIDED; system {self.sysid} is in {self._state.mode}")
        target = self._position_target(lat, lon, alt)
        if not (confirm and self._confirm_targets):
            self.send(target)
            return
        await self._send_confirmed(target, timeout)  # its read-back commands raise on a loss

    def _position_target(self, lat: float, lon: float, alt: float):
        return mavlink.MAVLink_set_position_target_global_int_message(
            self._time_boot_ms(), self.sysid, self.compid,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY_MASK,
            round(lat * 1e7), round(lon * 1e7), alt, 0, 0, 0, 0, 0, 0, 0, 0)

    async def _send_confirmed(self, target, timeout: float) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline:
            self.send(target)
            try:
                echo = await self.request_message(
                    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
                    timeout=max(0.2, min(1.0, deadline - loop.time())))
            except CommandRefused as refusal:
                if refusal.result != mavlink.MAV_RESULT_UNSUPPORTED:
                    raise
                self._confirm_targets = False  # this autopilot cannot echo targets: trust it
                return
            except (TimeoutError, CommandTimeout):
                continue
            if abs(echo.lat_int - target.lat_int) <= 1 and abs(echo.lon_int - target.lon_int) <= 1:
                return
        raise TargetNotAccepted(
            f"system {self.sysid} did not take target {target.lat_int * 1e-7:.7f}, "
            f"{target.lon_int * 1e-7:.7f} ({self._texts_since(deadline - timeout) or 'no reason'})")

    async def set_speed(self, speed_m_s: float) -> None:
        """Set the cruise (ground) speed with MAV_CMD_DO_CHANGE_SPEED."""
        await self.command_long(mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, speed_m_s, -1)

    async def wait_reached(self, lat: float, lon: float, radius_m: float,
                           timeout: float = 60.0) -> Telemetry:
        """Wait until the reported position is within ``radius_m`` of (lat, lon)."""
        def near(s: Telemetry) -> bool:
            if not s.has_position:
                return False
            assert s.lat is not None and s.lon is not None  # has_position says both are set
            return distance_m(s.lat, s.lon, lat, lon) <= radius_m

        return await self.wait_for(near, timeout, f"within {radius_m} m of {lat}, {lon}")

    # -- geofence ------------------------------------------------------------------------------

    async def upload_fence(
        self, polygon: Sequence[tuple[float, float]], *,
        exclusions: Sequence[Sequence[tuple[float, float]]] = (),
        enable: bool = True, timeout: float = 15.0,
    ) -> None:
        """Upload an inclusion polygon of (lat, lon) pairs (plus exclusion polygons, e.g. piers)
        with the fence mission protocol, then enable the fence (MAV_CMD_DO_FENCE_ENABLE).

        On ArduPilot the FENCE_TYPE parameter must include polygons for it to be enforced.
        """
        fence = mp.Fence(inclusions=[list(polygon)], exclusions=[list(p) for p in exclusions])
        await self.upload_fence_data(fence, timeout=timeout)
        if enable:
            await self.enable_fence(True)

    async def upload_fence_data(self, fence: mp.Fence, timeout: float = 15.0) -> None:
        """Upload a whole :class:`~bridge.mission_protocol.Fence` (polygons and circles)."""
        items = mp.fence_items(fence)
        self._check_link()
        async with self._mission_lock:
            await mp.upload_items(self, items, mp.FENCE, timeout=timeout)

    async def download_fence(self, timeout: float = 15.0) -> mp.Fence:
        """Read the vehicle's fence back."""
        self._check_link()
        async with self._mission_lock:
            items = await mp.download_items(self, mp.FENCE, timeout=timeout)
        return mp.fence_from_items(items)

    async def clear_fence(self, timeout: float = 5.0) -> None:
        """Remove every fence item from the vehicle."""
        self._check_link()
        async with self._mission_lock:
            await mp.clear_items(self, mp.FENCE, timeout=timeout)

    async def enable_fence(self, enable: bool = True, timeout: float = 5.0,
                           retry_s: float = 0.5) -> None:
        """Turn fence enforcement on or off, re-trying while refused: ArduPilot refuses the
        enable right after an upload (the fence is still loading) and takes it ~1 s later."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while True:
            try:
                await self.command_long(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1 if enable else 0)
                return
            except CommandRefused:
                if loop.time() + retry_s > deadline:
                    raise
            await asyncio.sleep(retry_s)

    async def upload_mission(self, items: Sequence[mp.MissionItem], timeout: float = 15.0) -> None:
        """Upload waypoint mission items (for the mission service); every one is flown.

        ArduPilot keeps home as mission item 0 (it overwrites what is sent there and AUTO
        starts at item 1), so for it a home placeholder goes first; PX4 flies item 0."""
        self._check_link()
        if not self.is_px4:
            items = [mp.MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, *self._home_or_position()),
                     *items]
        async with self._mission_lock:
            await mp.upload_items(self, items, mp.MISSION, timeout=timeout)

    def _home_or_position(self) -> tuple[float, float]:
        """Where the vehicle's home is (its position where none is known yet): what ArduPilot
        would keep as item 0 anyway."""
        state = self._state
        if state.home_lat is not None and state.home_lon is not None:
            return (state.home_lat, state.home_lon)
        return (state.lat or 0.0, state.lon or 0.0)

    # -- waiting and streaming -----------------------------------------------------------------

    async def wait_for(self, predicate: Callable[[Telemetry], bool], timeout: float,
                       what: str = "condition") -> Telemetry:
        """Wait until ``predicate(state)`` holds; BridgeTimeout naming ``what`` otherwise."""
        with self.listen(*_TELEMETRY_TYPES, _LINK_EVENT, maxsize=1) as changed:
            try:
                async with asyncio.timeout(timeout):
                    while not predicate(self._state):
                        await changed.get()
            except TimeoutError:
                raise BridgeTimeout(f"system {self.sysid}: not {what} within {timeout:.1f} s; "
                                    f"last: {self._last_text()}") from None
        return self._state

    async def wait_link(self, lost: bool, timeout: float) -> None:
        """Wait until the vehicle is lost (``lost=True``) or back (``lost=False``)."""
        await self.wait_for(lambda s: s.lost == lost, timeout, "lost" if lost else "regained")

    def _last_text(self) -> str:
        return self.status_texts[-1].text if self.status_texts else "no status text"

    async def telemetry(self) -> AsyncIterator[Telemetry]:
        """Yield a fresh snapshot after each telemetry message or link change (latest wins:
        a slow consumer skips snapshots rather than falling behind). Wrap it in
        ``contextlib.aclosing`` when leaving the loop early, so it unsubscribes at once."""
        with self.listen(*_TELEMETRY_TYPES, _LINK_EVENT, maxsize=1) as changed:
            while True:
                await changed.get()
                yield self._state


async def _wait_ack(acks: asyncio.Queue, command: int, loop, until: float):
    """The next ack for ``command`` before ``until``, or None."""
    while (left := until - loop.time()) > 0:
        try:
            ack = await asyncio.wait_for(acks.get(), left)
        except TimeoutError:
            return None
        if ack.command == command:
            return ack
    return None


def _text(msg: mavlink.MAVLink_message) -> str:
    text = msg.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return text.rstrip("\x00")
