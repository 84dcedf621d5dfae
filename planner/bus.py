"""The Zenoh side of the mission service: publish the shared model, plan and fleet state,
answer late joiners, and receive the boats' detections.

Keys live under a prefix (``trashfleet/<site>`` unless configured; see :class:`BusKeys`),
payloads are the JSON messages of :mod:`planner.messages`, and ``docs/zenoh.md`` is the
reference for clients.

eclipse-zenoh 1.x has no asyncio API: its callbacks run on zenoh's own threads. Everything
here decodes on that thread (pure CPU, no shared state) and hands the result to the asyncio
loop with ``loop.call_soon_threadsafe``, so counters, the detection inbox and "latest" state
are only ever touched on the loop. Blocking zenoh calls (open, get, close) run in a worker thread.

Usage in the mission loop::

    async with ZenohBus.open(BusConfig(mode="peer", listen=["tcp/127.0.0.1:7447"],
                                       site="harbour")) as bus:
        bus.publish_model(model); bus.publish_plan(plan); bus.publish_fleet(fleet)
        frames = bus.take_step_frames()  # vehicle id -> the detection frame to fuse this step

Network safety: zenoh's defaults listen on every interface and scout by UDP multicast. A bus
always sets its listen and connect endpoints explicitly and switches multicast and gossip
scouting off; listening beyond loopback, or scouting at all, needs ``allow_remote=True``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import itertools
import json
import logging
import threading
import time
from collections import Counter
from collections.abc import AsyncIterator, Callable, Generator, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Literal, Self, TypeVar

import zenoh
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, model_validator

from bridge.edge import RejectLog
from planner.bus_security import BusSecurity, apply_security
from planner.detection_inbox import Clock, DetectionInbox, StepFrames
from planner.messages import (
    DETECTIONS_SCHEMA,
    DetectionMsg,
    DetectionPoint,
    FleetMsg,
    MessageError,
    ModelMsg,
    PlanMsg,
    future_field,
    new_run_id,
    order_key,
)
from planner.site_schema import KeyPrefix, Name, ZenohEndpoint, endpoint_is_local

log = logging.getLogger(__name__)

JSON = zenoh.Encoding.APPLICATION_JSON
Topic = Literal["model", "plan", "fleet"]
_PlannerMsg = ModelMsg | PlanMsg | FleetMsg
_M = TypeVar("_M", ModelMsg, PlanMsg, FleetMsg)


# -- configuration -------------------------------------------------------------------------------
class BusConfig(BaseModel):
    """How to join the Zenoh network, validated.

    ``mode`` is zenoh's: ``peer`` (default; tests and single-host runs), ``client`` (connects
    to a router, never listens), or ``router`` (serves as the router; there is no separate
    zenohd here). Endpoints are zenoh locators such as ``tcp/127.0.0.1:7447``.

    ``allow_remote=True`` is for field routers and boats on a real network: it permits listen
    endpoints beyond loopback and the two scouting switches. Keep it off everywhere else.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[ZenohEndpoint] = Field(default_factory=list)
    connect: list[ZenohEndpoint] = Field(default_factory=list)
    site: Name = "site"
    prefix: KeyPrefix | None = None
    allow_remote: bool = False
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    # Who this node is on the bus (credentials, TLS, the router's ACL); see bus_security.
    security: BusSecurity | None = None

    @property
    def key_prefix(self) -> str:
        """The configured prefix, or ``trashfleet/<site>``."""
        return self.prefix or f"trashfleet/{self.site}"

    @model_validator(mode="after")
    def _check_network(self) -> BusConfig:
        if self.mode == "client" and not self.connect:
            raise ValueError("mode 'client' needs at least one connect endpoint (a router)")
        if self.mode == "client" and self.listen:
            raise ValueError("mode 'client' does not listen: leave listen empty")
        if not self.allow_remote:
            remote = [e for e in self.listen if not endpoint_is_local(e)]
            if remote:
                raise ValueError(
                    f"listen endpoints {remote} are not loopback (expected e.g. "
                    "'tcp/127.0.0.1:7447'); set allow_remote=True only on a field router")
            if self.multicast_scouting or self.gossip_scouting:
                raise ValueError("scouting reaches beyond this host: it needs allow_remote=True")
        return self

    @classmethod
    def from_site(cls, site: Any, **overrides: Any) -> BusConfig:
        """From a loaded :class:`planner.site.Site` (its ``zenoh:`` section); ``overrides``
        win, e.g. ``allow_remote=True`` on a field router."""
        z = site.zenoh
        fields: dict[str, Any] = {
            "mode": z.mode, "listen": list(z.listen), "connect": list(z.endpoints),
            "site": site.name, "prefix": site.key_prefix, "multicast_scouting": z.scouting,
            "allow_remote": z.allow_remote}
        return cls(**{**fields, **overrides})


def zenoh_config(config: BusConfig) -> zenoh.Config:
    """The zenoh Config for a bus: explicit endpoints, scouting as configured (off)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(config.mode))
    # Always written, even empty: zenoh's default listens on tcp/[::] (every interface).
    conf.insert_json5("listen/endpoints", json.dumps(config.listen))
    conf.insert_json5("connect/endpoints", json.dumps(config.connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(config.gossip_scouting))
    return apply_security(conf, config)


def open_session(config: BusConfig) -> zenoh.Session:
    """Open a zenoh session for ``config`` (blocking; raises ``zenoh.ZError`` when a client
    reaches no router). Boats and clients use this; the planner uses :class:`ZenohBus`."""
    return zenoh.open(zenoh_config(config))


# -- keys -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BusKeys:
    """The key expressions under one prefix."""

    prefix: str

    @property
    def model(self) -> str:
        return f"{self.prefix}/model"

    @property
    def plan(self) -> str:
        return f"{self.prefix}/plan"

    @property
    def fleet(self) -> str:
        return f"{self.prefix}/fleet"

    @property
    def all_detections(self) -> str:
        """Wildcard over every boat's detections."""
        return f"{self.prefix}/vehicles/*/detections"

    def topic(self, topic: Topic) -> str:
        return f"{self.prefix}/{topic}"

    def detections(self, vehicle: str) -> str:
        return f"{self.prefix}/vehicles/{vehicle}/detections"

    def state(self, vehicle: str) -> str:
        """Reserved for a boat's own state reports (no schema yet)."""
        return f"{self.prefix}/vehicles/{vehicle}/state"

    def vehicle_of(self, key: str) -> str | None:
        """The vehicle id in a ``.../vehicles/<id>/...`` key under this prefix."""
        head = f"{self.prefix}/vehicles/"
        if not key.startswith(head):
            return None
        return key[len(head):].split("/", 1)[0] or None


_PREFIX = TypeAdapter(KeyPrefix)
_VEHICLE_ID = TypeAdapter(Name)


def _session_and_keys(source: ZenohBus | zenoh.Session, prefix: str | None) -> tuple[
        zenoh.Session, BusKeys]:
    if isinstance(source, ZenohBus):
        return source.session, BusKeys(prefix or source.keys.prefix)
    if prefix is None:
        raise ValueError("a key prefix is needed when given a bare zenoh session")
    return source, BusKeys(_PREFIX.validate_python(prefix))


def _poster(loop: asyncio.AbstractEventLoop) -> Callable[..., None]:
    """A function zenoh threads may call to run ``fn(*args)`` on the loop."""

    def post(fn: Callable[..., object], *args: object) -> None:
        # A closed loop means the owner is shutting down: there is no one left to tell.
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(fn, *args)

    return post


MAX_PENDING_DETECTIONS = 4096
"""Detection deliveries waiting for the loop at most: beyond, samples are dropped unread."""


def _worth_logging(count: int) -> bool:
    """The first ten of a kind, then every hundredth: a flood must not flood the log."""
    return count <= 10 or count % 100 == 0


_T = TypeVar("_T")
_decoder_failures = itertools.count(1)  # next() is atomic under the GIL: any thread may count


def _decode_safely(decode: Callable[[], _T], kind: str) -> _T | MessageError:
    """Run a decoder in a zenoh callback: a MessageError comes back as a value, and so does
    anything else (a decoder bug), as reason ``internal``: an exception escaping a callback
    would only be printed by zenoh, uncounted, for every such message."""
    try:
        return decode()
    except MessageError as exc:
        return exc
    except Exception as exc:  # see the docstring
        if _worth_logging(next(_decoder_failures)):
            log.exception("decoder failure on a %s payload", kind)
        return MessageError(kind, "<payload>", "a payload the decoder can handle",
                            reason="internal", got=type(exc).__name__)


# -- the planner's bus ---------------------------------------------------------------------------
class ZenohBus:
    """The planner's end of the bus.

    Open with ``await ZenohBus.open(config)`` (or ``async with ZenohBus.open(config) as bus``).
    Publishing is synchronous and non-blocking (zenoh drops rather than blocks under
    congestion); each topic's latest payload is kept and served to ``get`` queries so that a
    late joiner has it at once. Detections are decoded on zenoh's thread and go through a
    :class:`~planner.detection_inbox.DetectionInbox` (per-boat acceptance rules) on the loop;
    each step takes its frames with :meth:`take_step_frames`. Whatever is refused is counted in
    :attr:`rejected` by reason and logged, never raised.
    """

    def __init__(self, session: zenoh.Session, config: BusConfig, *,
                 owns_session: bool = False, inbox: DetectionInbox | None = None):
        """Attach to an open session; call from inside the running event loop. ``inbox``:
        one with other limits or a test clock (default: the documented limits)."""
        self.session, self.config = session, config
        self.keys = BusKeys(config.key_prefix)
        self.inbox = inbox if inbox is not None else DetectionInbox()
        self._undecodable: Counter[str] = Counter()  # by MessageError.reason
        self._reject_log = RejectLog(logger=log, what="detection")
        self._pending_lock = threading.Lock()  # zenoh threads and the loop both count
        self._pending = 0  # deliveries posted to the loop and not run yet
        self._overload = 0  # samples dropped on zenoh's thread since the last delivery
        self._owns_session = owns_session
        self._closed = False
        self._post = _poster(asyncio.get_running_loop())
        self._latest: dict[str, bytes] = {}
        self._last_order: dict[str, tuple[float, str, int]] = {}
        self._publishers = {t: session.declare_publisher(self.keys.topic(t), encoding=JSON)
                            for t in ("model", "plan", "fleet")}
        self._queryables = [
            session.declare_queryable(self.keys.topic(t), functools.partial(self._answer, t),
                                      complete=True)
            for t in ("model", "plan", "fleet")]
        self._subscriber = session.declare_subscriber(self.keys.all_detections,
                                                      self._on_detection)

    @classmethod
    def open(cls, config: BusConfig, *, inbox: DetectionInbox | None = None) -> _Opening:
        """Open a session for ``config`` and a bus on it; await it or use ``async with``."""
        return _Opening(config, inbox)

    # -- publishing ------------------------------------------------------------------------------
    def publish_model(self, msg: ModelMsg) -> None:
        """Publish a step's model; its (run, version) must be newer than the last one's."""
        self._publish("model", msg)

    def publish_plan(self, msg: PlanMsg) -> None:
        """Publish a step's plan (its version is the model version of the step)."""
        self._publish("plan", msg)

    def publish_fleet(self, msg: FleetMsg) -> None:
        """Publish the fleet state of a step."""
        self._publish("fleet", msg)

    def has_readers(self, topic: Topic) -> bool:
        """Whether zenoh knows of any subscriber to ``topic`` right now."""
        # matching_status is a MatchingStatus object (always truthy), not the bool the
        # zenoh 1.x stubs announce: the answer is its .matching.
        return self._publishers[topic].matching_status.matching

    def latest_payload(self, topic: Topic) -> bytes | None:
        """The bytes last published on ``topic`` (what a late joiner's query gets)."""
        return self._latest.get(self.keys.topic(topic))

    def _publish(self, topic: Topic, msg: _PlannerMsg) -> None:
        if self._closed:
            raise RuntimeError("the bus is closed")
        order, last = order_key(msg), self._last_order.get(topic)
        if last is not None and order <= last:
            raise ValueError(f"{topic} (run_started, run, version) must grow: last published "
                             f"{last}, got {order}")
        payload = msg.encode()
        if len(payload) > msg.MAX_BYTES:  # every reader would refuse it: say so here instead
            raise ValueError(f"{topic} payload is {len(payload)} bytes, expected at most "
                             f"{msg.MAX_BYTES} (the readers' cap; a smaller grid?)")
        # Stored before the put, so a query racing it never gets an older payload than a
        # subscriber could already have.
        self._latest[self.keys.topic(topic)] = payload
        self._last_order[topic] = order
        self._publishers[topic].put(payload)

    def _answer(self, topic: Topic, query: zenoh.Query) -> None:
        """Queryable callback (zenoh thread): reply with the latest payload, if any."""
        key = self.keys.topic(topic)
        payload = self._latest.get(key)
        if payload is None:
            return  # nothing published yet: the query simply gets no reply
        try:
            query.reply(key, payload, encoding=JSON)
        except zenoh.ZError as exc:  # e.g. the querier went away, or we are closing
            log.debug("could not answer a query on %s: %s", key, exc)

    # -- detections ------------------------------------------------------------------------------
    def take_step_frames(self) -> StepFrames:
        """Vehicle id -> the detection frame to fuse this step: each boat's newest accepted
        frame since the previous call (see :mod:`planner.detection_inbox`); its ``rejected``
        and ``dropped`` say what the inbox turned away since then."""
        return self.inbox.take_step_frames()

    def expect_vehicles(self, vehicles: Iterable[str]) -> None:
        """Accept detections of these vehicle ids only (the fleet); idempotent."""
        self.inbox.expect(vehicles)

    @property
    def rejected(self) -> Counter[str]:
        """Detections refused so far, by reason: undecodable ones by
        :attr:`MessageError.reason <planner.messages.MessageError>` (``json``,
        ``too_large``...) and the inbox's (``seq jump``, ``rate limited``...)."""
        return self._undecodable + self.inbox.rejected

    @property
    def dropped(self) -> int:
        """Good detections never fused because a newer frame of the same boat came first."""
        return self.inbox.dropped

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def _on_detection(self, sample: zenoh.Sample) -> None:
        """Subscriber callback (zenoh thread): decode here, deliver on the loop. While the
        loop has MAX_PENDING_DETECTIONS deliveries still to run (a flood faster than it can
        keep up with), a sample is dropped here, unparsed, and counted as ``overload``."""
        if sample.kind != zenoh.SampleKind.PUT:
            return
        with self._pending_lock:
            if self._pending >= MAX_PENDING_DETECTIONS:
                self._overload += 1
                return
            self._pending += 1
        key = str(sample.key_expr)
        result = _decode_safely(functools.partial(self._decode_detection, key, sample.payload),
                                DETECTIONS_SCHEMA)
        self._post(self._deliver, key, result)

    def _decode_detection(self, key: str, payload: zenoh.ZBytes) -> DetectionMsg:
        DetectionMsg.check_size(len(payload))  # before copying a 10 MB payload out of zenoh
        msg = DetectionMsg.decode(payload.to_bytes())
        vehicle = self.keys.vehicle_of(key)
        if msg.vehicle != vehicle:
            raise MessageError(DETECTIONS_SCHEMA, "vehicle", f"{vehicle!r}, the id in the key",
                               reason="vehicle_mismatch", got=repr(msg.vehicle))
        return msg

    def _deliver(self, key: str, result: DetectionMsg | MessageError) -> None:
        """On the loop: count what did not decode, offer the rest to the inbox."""
        with self._pending_lock:
            self._pending -= 1
            overload, self._overload = self._overload, 0
        if overload:
            self._undecodable["overload"] += overload
            self._reject_log.reject("overload", f"{overload} samples dropped unread")
        if self._closed:
            return
        if isinstance(result, MessageError):
            reason, detail = result.reason, str(result)
            self._undecodable[reason] += 1
        else:
            refused = self.inbox.offer(result)
            if refused is None:
                return
            reason = refused
            detail = f"run {result.run!r} seq {result.seq} stamp {result.stamp}"
        self._reject_log.reject(reason, f"on {key}: {detail}")

    # -- closing ---------------------------------------------------------------------------------
    async def close(self) -> None:
        """Undeclare everything and close the session if this bus opened it; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._reject_log.flush()
        await asyncio.to_thread(self._close_blocking)

    def _close_blocking(self) -> None:
        for entity in (self._subscriber, *self._queryables, *self._publishers.values()):
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
        if self._owns_session:
            self.session.close()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *_exc: object) -> None:
        await self.close()


class _Opening:
    """What :meth:`ZenohBus.open` returns: awaitable, and an async context manager."""

    def __init__(self, config: BusConfig, inbox: DetectionInbox | None = None):
        self._config, self._inbox = config, inbox
        self._bus: ZenohBus | None = None

    async def _open(self) -> ZenohBus:
        session = await asyncio.to_thread(open_session, self._config)
        try:
            return ZenohBus(session, self._config, owns_session=True, inbox=self._inbox)
        except BaseException:
            session.close()
            raise

    def __await__(self) -> Generator[Any, None, ZenohBus]:
        return self._open().__await__()

    async def __aenter__(self) -> ZenohBus:
        self._bus = await self._open()
        return self._bus

    async def __aexit__(self, *_exc: object) -> None:
        if self._bus is not None:
            await self._bus.close()


# -- readers ------------------------------------------------------------------------------------
class LatestMessage(Generic[_M]):
    """The newest planner message of one topic, for readers that join at any time.

    :meth:`open` subscribes and then queries the planner's queryable, so the latest message
    is there at once and nothing published in between is missed. A message is taken only if
    its :func:`~planner.messages.order_key` (``run_started, run, version``) is newer than the
    one held: a duplicate, a reordered or a late sample never replaces a newer message, while
    a restarted planner (later ``run_started``) wins over the old run. A message whose
    ``run_started`` or ``stamp`` is more than ``MAX_CLOCK_SKEW_S`` ahead of ``clock`` is refused
    (``rejected["future stamp"]``): else one far-future fake would win for good. A fake with a
    plausible later ``run_started`` still wins; only the router's ACL stops that.

    Subclasses name the topic: :class:`LatestModel`, :class:`LatestPlan`, :class:`LatestFleet`.
    """

    TOPIC: ClassVar[Topic]
    TYPE: ClassVar[type[_PlannerMsg]]

    def __init__(self, session: zenoh.Session, keys: BusKeys, *, clock: Clock = time.time):
        """Use :meth:`open`; this only sets up state, on the running loop."""
        self.session, self.key = session, keys.topic(self.TOPIC)
        self.clock = clock
        self.latest: _M | None = None
        self.accepted = 0
        self.ignored = 0  # valid but not newer than the one held
        self.rejected: Counter[str] = Counter()
        self._reject_log = RejectLog(logger=log, what=f"{self.TOPIC} message")
        self._post = _poster(asyncio.get_running_loop())
        self._changed = asyncio.Event()
        self._subscriber: zenoh.Subscriber[None] | None = None

    @classmethod
    async def open(cls, source: ZenohBus | zenoh.Session, prefix: str | None = None, *,
                   query_timeout: float = 2.0, clock: Clock = time.time) -> Self:
        """Subscribe, then fetch the current message (waits up to ``query_timeout`` s for
        replies; none is fine, e.g. before the planner's first step). ``clock``: the unix
        time the future-stamp rule compares with."""
        session, keys = _session_and_keys(source, prefix)
        self = cls(session, keys, clock=clock)
        self._subscriber = session.declare_subscriber(self.key, self._on_sample)
        await self.refresh(query_timeout)
        return self

    async def refresh(self, timeout: float = 2.0) -> _M | None:
        """Query the planner for its latest message now; returns what is held afterwards."""
        for payload in await asyncio.to_thread(self._query, timeout):
            self._offer(self._decode(payload))
        return self.latest

    async def wait(self, newer_than: _M | None = None, timeout: float | None = None) -> _M:
        """The held message once there is one newer than ``newer_than`` (any, if None)."""
        async with asyncio.timeout(timeout):
            while self.latest is None or (
                    newer_than is not None and order_key(self.latest) <= order_key(newer_than)):
                await self._changed.wait()
        return self.latest

    async def __aiter__(self) -> AsyncIterator[_M]:
        """Each newer message as it comes; a slow reader skips straight to the newest."""
        last: _M | None = None
        while True:
            last = await self.wait(newer_than=last)
            yield last

    def close(self) -> None:
        """Stop listening (the session stays open)."""
        if self._subscriber is not None:
            with contextlib.suppress(zenoh.ZError):
                self._subscriber.undeclare()
            self._subscriber = None

    def _query(self, timeout: float) -> list[zenoh.ZBytes]:
        """Blocking ``get`` (worker thread): the payloads of every good reply."""
        replies = self.session.get(self.key, timeout=timeout)
        return [r.ok.payload for r in replies if r.ok is not None]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Subscriber callback (zenoh thread)."""
        if sample.kind == zenoh.SampleKind.PUT:
            self._post(self._offer, self._decode(sample.payload))

    def _decode(self, payload: zenoh.ZBytes) -> _M | MessageError:
        def decode() -> _M:
            self.TYPE.check_size(len(payload))  # before copying it out of zenoh
            return self.TYPE.decode(payload.to_bytes())  # type: ignore[return-value]

        return _decode_safely(decode, self.TYPE.SCHEMA)

    def _offer(self, msg: _M | MessageError) -> None:
        """On the loop: keep ``msg`` if it is newer than the one held."""
        if isinstance(msg, MessageError):
            self.rejected[msg.reason] += 1
            self._reject_log.reject(msg.reason, f"on {self.key}: {msg}")
            return
        if (ahead := future_field(msg, self.clock())) is not None:
            self.rejected["future stamp"] += 1
            self._reject_log.reject("future stamp", f"on {self.key}: its {ahead} "
                                    f"{getattr(msg, ahead)} is ahead of now ({self.clock()})")
            return
        if self.latest is not None and order_key(msg) <= order_key(self.latest):
            self.ignored += 1
            return
        self.latest = msg
        self.accepted += 1
        # Wake every waiter, then arm a fresh event for the next change.
        self._changed.set()
        self._changed = asyncio.Event()


class LatestModel(LatestMessage[ModelMsg]):
    """The newest shared model (``<prefix>/model``); see :class:`LatestMessage`."""

    TOPIC: ClassVar[Topic] = "model"
    TYPE: ClassVar[type[_PlannerMsg]] = ModelMsg


class LatestPlan(LatestMessage[PlanMsg]):
    """The newest plan (``<prefix>/plan``); see :class:`LatestMessage`."""

    TOPIC: ClassVar[Topic] = "plan"
    TYPE: ClassVar[type[_PlannerMsg]] = PlanMsg


class LatestFleet(LatestMessage[FleetMsg]):
    """The newest fleet state (``<prefix>/fleet``); see :class:`LatestMessage`."""

    TOPIC: ClassVar[Topic] = "fleet"
    TYPE: ClassVar[type[_PlannerMsg]] = FleetMsg


# -- the detector's side ---------------------------------------------------------------------------
PointLike = DetectionPoint | tuple[float, float, float] | Mapping[str, float]


class DetectionPublisher:
    """A boat's detector output: publishes :class:`~planner.messages.DetectionMsg` on
    ``<prefix>/vehicles/<vehicle_id>/detections`` with ``seq`` counting from 0.

    ``run`` is a random id drawn per publisher: a restarted detector (a new publisher, ``seq``
    from 0 again) is a new run, which the planner takes at once. Keep one publisher for the
    detector's whole life, and the clock it stamps with within a few seconds of true time.

    ``bus_or_session`` is a :class:`ZenohBus` (``prefix`` may then be None) or a zenoh
    session, e.g. from :func:`open_session`. Synchronous and non-blocking; the session stays
    the caller's.
    """

    def __init__(self, bus_or_session: ZenohBus | zenoh.Session, prefix: str | None,
                 vehicle_id: str):
        session, keys = _session_and_keys(bus_or_session, prefix)
        self.vehicle = _VEHICLE_ID.validate_python(vehicle_id)
        self.key = keys.detections(self.vehicle)
        self.run = new_run_id()
        self.seq = 0  # of the next message
        self._publisher = session.declare_publisher(self.key, encoding=JSON)

    @property
    def matched(self) -> bool:
        """Whether zenoh knows of a subscriber (the planner) right now."""
        return self._publisher.matching_status.matching

    def publish(self, points: Iterable[PointLike], stamp: float | None = None) -> DetectionMsg:
        """Publish one frame's detections (``(lat, lon, confidence)`` tuples, mappings or
        :class:`DetectionPoint`); an empty frame is worth sending too: it says "seen, none"."""
        msg = DetectionMsg(vehicle=self.vehicle, run=self.run, seq=self.seq,
                           stamp=time.time() if stamp is None else stamp,
                           detections=[_point(p) for p in points])
        self._publisher.put(msg.encode())
        self.seq += 1
        return msg

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._publisher.undeclare()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _point(p: PointLike) -> DetectionPoint:
    if isinstance(p, DetectionPoint):
        return p
    if isinstance(p, Mapping):
        return DetectionPoint(**p)
    lat, lon, confidence = p
    return DetectionPoint(lat=lat, lon=lon, confidence=confidence)
