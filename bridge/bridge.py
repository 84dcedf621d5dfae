"""The bridge: one process, many links, many vehicles told apart by system id.

It sends our GCS heartbeat on every link at 1 Hz, routes each received message to the
:class:`~bridge.vehicle.Vehicle` of its system id (made on its first autopilot heartbeat), and
runs the link-loss watchdog: a vehicle whose heartbeat is silent for ``lost_after_s`` seconds is
marked lost (``Vehicle.lost``, a ``lost`` event, link callbacks) and found again when
heartbeats return, at which point its stream rates are asked for again (an autopilot that
rebooted forgets them).

What it lets in (see also :mod:`bridge.edge` and :mod:`bridge.signing`):

- With ``require_signing``, frames from a keyed system id must carry a good MAVLink 2
  signature with a fresh timestamp; the others are dropped before routing.
- A vehicle's route (the link and peer commands go to) sticks to the peer it was first heard
  from. Without a good signature, frames for its system id from another peer are dropped
  ("spoofed route") while that peer is alive; the route moves only after it has been silent
  for ``lost_after_s`` (or its TCP connection closed), so a boat that really changed radio
  rejoins. A correctly signed frame may move the route at once.
- Every field folded into telemetry is range-checked first; a bad message is dropped whole.

Drops are counted in :attr:`Bridge.rejected` by reason and logged at most once per reason
every 10 s. A background task that dies is logged with its traceback and kept in
:attr:`Bridge.failure`; :meth:`Bridge.wait_failure` raises when that happens.

Typical use::

    async with Bridge(area=site.fence) as bridge:
        await bridge.add_link("udpin:127.0.0.1:14550")
        boat = await bridge.wait_vehicle(1)
        await boat.wait_ready_to_arm()
        await boat.arm()
        await boat.set_mode("GUIDED")
        await boat.goto(lat, lon)
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import Counter
from collections.abc import AsyncIterator, Iterable
from dataclasses import dataclass
from typing import NoReturn, Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import edge
from .errors import BackgroundTaskFailed, BridgeError, VehicleNotFound
from .forward import Forwarder
from .link import GCS_COMPID, GCS_SYSID, Link
from .signing import Signing, SigningPolicy
from .transport import Address, Peer
from .vehicle import DEFAULT_RATES, Area, StreamRates, Vehicle

log = logging.getLogger(__name__)

LOST_AFTER_S = 5.0
_WATCHDOG_PERIOD_S = 0.1
_NOT_VEHICLES = (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                 mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_TYPE_CAMERA, mavlink.MAV_TYPE_ADSB)


@dataclass(frozen=True)
class VehicleEvent:
    """A change in the fleet: ``kind`` is "found" (first heartbeat), "lost" or "regained"."""

    kind: str
    sysid: int
    time: float


def _is_autopilot(msg: mavlink.MAVLink_message) -> bool:
    return msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in _NOT_VEHICLES


class Bridge:
    """Drives every vehicle heard on its links. Use as ``async with Bridge(...) as bridge``.

    ``signing``: one 32-byte key for the whole fleet, or a mapping sysid -> key; everything
    sent to a vehicle is signed with its key. ``require_signing``: drop frames from keyed
    system ids that are unsigned, wrongly signed or replayed. ``signing_key`` is the old
    name of a fleet key.
    """

    def __init__(
        self,
        *,
        area: Area | None = None,
        sysid: int = GCS_SYSID,
        compid: int = GCS_COMPID,
        lost_after_s: float = LOST_AFTER_S,
        heartbeat_hz: float = 1.0,
        stream_rates: StreamRates = DEFAULT_RATES,
        signing: Signing = None,
        require_signing: bool = False,
        signing_key: bytes | None = None,
    ) -> None:
        if signing_key is not None:
            if signing is not None:
                raise ValueError("give signing= or its old name signing_key=, not both")
            signing = signing_key
        self.area = area
        self.sysid = sysid
        self.compid = compid
        self.lost_after_s = lost_after_s
        self.heartbeat_hz = heartbeat_hz
        self.stream_rates = stream_rates
        self.signing = SigningPolicy(signing, require_signing)
        self._rejects = edge.RejectLog()
        self.rejected: Counter[str] = self._rejects.counts
        """Messages dropped at the edge, by reason ("unsigned", "spoofed route", ...)."""
        self.failure: BaseException | None = None
        """What the first background task that died raised (None while all run)."""
        self._failure_task = ""
        self._failed = asyncio.Event()
        self._links: list[Link] = []
        self._forwards: list[Forwarder] = []
        self._vehicles: dict[int, Vehicle] = {}
        self._arrivals: dict[int, asyncio.Event] = {}
        self._event_queues: list[asyncio.Queue] = []
        self._tasks: set[asyncio.Task] = set()
        self._clock_origin = 0.0
        self._started = False

    # -- lifecycle -----------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    async def start(self) -> None:
        """Start the heartbeat and watchdog tasks (``async with`` does this)."""
        if self._started:
            return
        self._started = True
        self._clock_origin = asyncio.get_running_loop().time()
        self._spawn(self._heartbeat_loop(), "gcs heartbeat")
        self._spawn(self._watchdog_loop(), "link watchdog")

    async def close(self) -> None:
        """Stop tasks and close every link."""
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        for link in self._links:
            await link.close()
        self._links.clear()
        for forward in self._forwards:
            await forward.close()
        self._forwards.clear()
        self._rejects.flush()
        self._started = False

    async def wait_failure(self) -> NoReturn:
        """Wait until a background task dies, then raise BackgroundTaskFailed (its cause is
        what the task raised). Run it beside a mission so the mission ends with an error
        instead of flying on without heartbeat or watchdog."""
        await self._failed.wait()
        assert self.failure is not None
        raise BackgroundTaskFailed(self._failure_task, self.failure) from self.failure

    def _spawn(self, coro, name: str) -> asyncio.Task:
        task = asyncio.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task) -> None:
        self._tasks.discard(task)
        if task.cancelled() or (exc := task.exception()) is None:
            return  # cancelled on close, or finished its job
        self._fail(task.get_name(), exc)

    def _fail(self, name: str, exc: BaseException) -> None:
        log.error("bridge task %r died", name, exc_info=exc)
        if self.failure is None:
            self.failure, self._failure_task = exc, name
            self._failed.set()

    # -- links and vehicles --------------------------------------------------------------------

    async def add_link(self, address: Address | str) -> Link:
        """Open a link (``udpin:``, ``udpout:``, ``tcp:``, ``tcpin:``, ``serial:``) and use it."""
        await self.start()
        link = Link(address, self._on_message, sysid=self.sysid, compid=self.compid,
                    link_id=len(self._links), signing=self.signing, on_reject=self._reject)
        link.transport.on_failure = self._fail
        await link.open()
        self._links.append(link)
        self._send_heartbeat(link)  # lets a udpout peer learn our address at once
        return link

    async def add_forward(self, address: str) -> Forwarder:
        """Forward every boat's accepted frames to a ground station at ``address``
        (``udpout:`` or ``udpin:``) and route its frames back to the boats; see
        :mod:`bridge.forward` for what is let through and why it is signed."""
        await self.start()
        forward = Forwarder(address, route_of=self._route_of, boats=lambda: list(self._vehicles),
                            signing=self.signing, on_reject=self._reject,
                            index=len(self._forwards))
        await forward.open()
        self._forwards.append(forward)
        return forward

    @property
    def forwards(self) -> list[Forwarder]:
        """Open ground-station forwards."""
        return list(self._forwards)

    def _route_of(self, sysid: int) -> tuple[Link, Peer] | None:
        vehicle = self._vehicles.get(sysid)
        return None if vehicle is None else vehicle.route

    def _to_ground(self, msg: mavlink.MAVLink_message) -> None:
        """A boat's accepted frame, as received, to every forwarded ground station."""
        for forward in self._forwards:
            forward.from_boat(msg.get_msgbuf())

    @property
    def links(self) -> list[Link]:
        """Open links."""
        return list(self._links)

    @property
    def vehicles(self) -> dict[int, Vehicle]:
        """Every vehicle heard so far, by system id (lost ones included)."""
        return dict(self._vehicles)

    async def wait_vehicle(self, sysid: int, timeout: float = 10.0, *,
                           request_streams: bool = True) -> Vehicle:
        """The vehicle with ``sysid`` once its heartbeat arrives; asks for its streams.

        Raises VehicleNotFound when no heartbeat comes within ``timeout``.
        """
        if sysid not in self._vehicles:
            arrived = self._arrivals.setdefault(sysid, asyncio.Event())
            try:
                await asyncio.wait_for(arrived.wait(), timeout)
            except TimeoutError:
                raise VehicleNotFound(
                    f"no heartbeat from system {sysid} within {timeout:.1f} s") from None
        vehicle = self._vehicles[sysid]
        if request_streams:
            await vehicle.request_streams(self.stream_rates)
        return vehicle

    async def wait_vehicles(self, sysids: Iterable[int], timeout: float = 10.0) -> list[Vehicle]:
        """Several vehicles at once (same timeout for all)."""
        return list(await asyncio.gather(*(self.wait_vehicle(s, timeout) for s in sysids)))

    async def events(self) -> AsyncIterator[VehicleEvent]:
        """Yield fleet events (found / lost / regained) from now on."""
        queue: asyncio.Queue = asyncio.Queue()
        self._event_queues.append(queue)
        try:
            while True:
                yield await queue.get()
        finally:
            self._event_queues.remove(queue)

    def _emit(self, kind: str, sysid: int) -> None:
        event = VehicleEvent(kind, sysid, asyncio.get_running_loop().time())
        log.info("system %d %s", sysid, kind)
        for queue in self._event_queues:
            queue.put_nowait(event)

    # -- routing -------------------------------------------------------------------------------

    def _on_message(self, msg: mavlink.MAVLink_message, link: Link, peer: Peer) -> None:
        src = msg.get_srcSystem()
        if src == self.sysid:
            return  # our own heartbeat echoed back (broadcast setups)
        authenticated, refusal = self.signing.check(msg)
        if refusal is not None:
            self._reject(refusal, f"system {src} on {link.address}")
            return
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            # meant for another ground station: perhaps a forwarded one (an ack to its command)
            vehicle = self._vehicles.get(src)
            if (vehicle is not None and (authenticated or (link, peer) == vehicle.route)
                    and edge.check(msg) is None):
                self._to_ground(msg)
            return
        if (refusal := edge.check(msg)) is not None:
            self._reject(refusal, f"system {src} on {link.address}")
            return
        is_heartbeat = msg.get_type() == "HEARTBEAT"
        vehicle = self._vehicles.get(src)
        if vehicle is None:
            if not (is_heartbeat and _is_autopilot(msg)):
                return
            vehicle = self._add_vehicle(msg, link, peer)
        if msg.get_srcComponent() != vehicle.compid:
            return  # companion computers, cameras... share the sysid but are not the autopilot
        now = asyncio.get_running_loop().time()
        if not self._follow_route(vehicle, link, peer, authenticated, is_heartbeat, now):
            self._reject("spoofed route", f"system {src} from {peer} on {link.address}, "
                         f"but it is heard from {vehicle.route[1]} on {vehicle.route[0].address}")
            return
        self._to_ground(msg)
        vehicle.handle(msg, now, authenticated=authenticated)
        if is_heartbeat and vehicle.lost:
            vehicle.set_lost(False)
            self._emit("regained", src)
            self._spawn(self._rerequest_streams(vehicle), f"streams {src}")

    def _follow_route(self, vehicle: Vehicle, link: Link, peer: Peer, authenticated: bool,
                      is_heartbeat: bool, now: float) -> bool:
        """Whether a frame from (link, peer) may speak for ``vehicle``; moves its route when
        it may and should. Anyone can claim a system id: without a signature only the peer
        the vehicle is heard from counts, until that peer has fallen silent."""
        if (link, peer) == vehicle.route:
            vehicle.route_heard = now
            return True
        if authenticated:
            if is_heartbeat:  # signed: answer over whichever link heard it last
                vehicle.route, vehicle.route_heard = (link, peer), now
            return True
        if not self._route_stale(vehicle, now):
            return False
        log.info("system %d now heard from %s on %s", vehicle.sysid, peer, link.address)
        vehicle.route, vehicle.route_heard = (link, peer), now
        return True

    def _route_stale(self, vehicle: Vehicle, now: float) -> bool:
        route_link, route_peer = vehicle.route
        return (now - vehicle.route_heard > self.lost_after_s
                or route_link not in self._links
                or not route_link.transport.has_peer(route_peer))

    def _reject(self, reason: str, detail: str = "") -> None:
        self._rejects.reject(reason, detail)

    def _add_vehicle(self, heartbeat, link: Link, peer: Peer) -> Vehicle:
        sysid = heartbeat.get_srcSystem()
        vehicle = Vehicle(sysid, heartbeat.get_srcComponent(), heartbeat, (link, peer),
                          area=self.area, clock_origin=self._clock_origin,
                          signing=self.signing)
        vehicle.route_heard = asyncio.get_running_loop().time()
        self._vehicles[sysid] = vehicle
        self._arrivals.setdefault(sysid, asyncio.Event()).set()
        self._emit("found", sysid)
        return vehicle

    async def _rerequest_streams(self, vehicle: Vehicle) -> None:
        try:
            await vehicle.request_streams(self.stream_rates)
        except BridgeError as exc:
            log.warning("system %d: could not restore stream rates: %s", vehicle.sysid, exc)

    # -- periodic work -------------------------------------------------------------------------

    def _send_heartbeat(self, link: Link) -> None:
        """Our heartbeat to every peer of ``link``: to a vehicle's peer signed with that
        vehicle's key, to a peer no vehicle has spoken from yet once per configured key."""
        heartbeat = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink.MAV_STATE_ACTIVE, 3)
        sent: set[tuple[Peer, bytes | None]] = set()
        claimed: set[Peer] = set()
        for vehicle in self._vehicles.values():
            route_link, peer = vehicle.route
            if route_link is not link:
                continue
            claimed.add(peer)
            key = self.signing.key_for(vehicle.sysid)
            if (peer, key) not in sent:
                sent.add((peer, key))
                link.send(heartbeat, peer, key=key)
        for peer in link.peers:
            if peer not in claimed:
                for key in self.signing.outgoing_keys():
                    link.send(heartbeat, peer, key=key)

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.heartbeat_hz
        while True:
            for link in self._links:
                self._send_heartbeat(link)
            await asyncio.sleep(period)

    async def _watchdog_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(_WATCHDOG_PERIOD_S)
            now = loop.time()
            for vehicle in self._vehicles.values():
                if not vehicle.lost and now - vehicle.last_heartbeat > self.lost_after_s:
                    vehicle.set_lost(True)
                    self._emit("lost", vehicle.sysid)
