"""The Zenoh bus as boats and viewers use it: join the network, read the planner's messages,
publish a boat's detections.

* :class:`BusConfig`, :func:`open_session`: how to join (endpoints, scouting, credentials);
* :class:`BusKeys`: the key expressions under a prefix (``trashfleet/<site>`` unless
  configured);
* :class:`LatestModel`, :class:`LatestPlan`, :class:`LatestFleet`: the newest planner message
  of a topic, for a reader that joins at any time (a viewer);
* :class:`DetectionPublisher`: a boat's detector output.

Payloads are the JSON messages of :mod:`planner.messages`, and ``docs/zenoh.md`` is the
reference for clients. The planner's end (publishing, answering late joiners, the detection
inbox) is :class:`planner.bus.ZenohBus`, built on this module.

A boat's detector or a viewer needs only this module and :mod:`planner.messages`: importing
them loads pydantic and zenoh, not the rest of the planner, the policies, the sim, numpy or
MAVLink (``tests/test_layering.py`` checks).

eclipse-zenoh 1.x has no asyncio API: its callbacks run on zenoh's own threads. The readers
decode on that thread (pure CPU, no shared state) and hand the result to the asyncio loop with
``loop.call_soon_threadsafe``, so their state is only ever touched on the loop. Blocking zenoh
calls (open, get) run in a worker thread.

Usage on a boat::

    session = open_session(BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"]))
    detector = DetectionPublisher(session, "trashfleet/harbour", "scout-1")
    detector.publish([(50.35125, -4.12486, 0.82)])  # (lat, lon, confidence)

Network safety: zenoh's defaults listen on every interface and scout by UDP multicast. A bus
always sets its listen and connect endpoints explicitly and switches multicast and gossip
scouting off; listening beyond loopback, or scouting at all, needs ``allow_remote=True``.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import time
from collections import Counter
from collections.abc import AsyncIterator, Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Literal, Protocol, Self, TypeVar

import zenoh
from pydantic import ConfigDict, TypeAdapter, model_validator

from bridge.reject_log import RejectLog
from planner.bus_security import BusSecurity, apply_security
from planner.detection_inbox import Clock
from planner.messages import (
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
from planner.site_schema import KeyPrefix, Name, ZenohConfig

log = logging.getLogger(__name__)

JSON = zenoh.Encoding.APPLICATION_JSON
Topic = Literal["model", "plan", "fleet"]
PlannerMsg = ModelMsg | PlanMsg | FleetMsg
_M = TypeVar("_M", ModelMsg, PlanMsg, FleetMsg)


# -- configuration -------------------------------------------------------------------------------
class BusConfig(ZenohConfig):
    """A session's settings: the network part of a site (:class:`ZenohConfig`, whose rules
    apply), plus who this node is on the bus (credentials, TLS, the router's ACL; see
    :mod:`planner.bus_security`). ``key_prefix`` is always set: the configured prefix, or
    ``trashfleet/<site>``."""

    model_config = ConfigDict(strict=False)

    site: Name = "site"
    security: BusSecurity | None = None

    @model_validator(mode="after")
    def _resolve_prefix(self) -> Self:
        if self.key_prefix is None:  # frozen: set once, here, by the one prefix rule
            object.__setattr__(self, "key_prefix", self.prefix_for(self.site))
        return self

    @classmethod
    def from_site(cls, site: Any, **overrides: Any) -> BusConfig:
        """From a loaded :class:`planner.site.Site` (its ``zenoh:`` section); ``overrides``
        win, e.g. ``allow_remote=True`` on a field router."""
        fields = site.zenoh.model_dump(exclude={"credentials"})
        return cls(**{**fields, "site": site.name, "key_prefix": site.key_prefix, **overrides})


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
    reaches no router). Boats and clients use this; the planner uses
    :class:`~planner.bus.ZenohBus`."""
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


class OnBus(Protocol):
    """What readers and publishers take instead of a bare session: an open bus with its keys
    (the planner's :class:`planner.bus.ZenohBus`)."""

    session: zenoh.Session
    keys: BusKeys


def _session_and_keys(source: OnBus | zenoh.Session, prefix: str | None) -> tuple[
        zenoh.Session, BusKeys]:
    if not isinstance(source, zenoh.Session):
        return source.session, BusKeys(prefix or source.keys.prefix)
    if prefix is None:
        raise ValueError("a key prefix is needed when given a bare zenoh session")
    return source, BusKeys(_PREFIX.validate_python(prefix))


def loop_poster(loop: asyncio.AbstractEventLoop) -> Callable[..., None]:
    """A function zenoh threads may call to run ``fn(*args)`` on the loop."""

    def post(fn: Callable[..., object], *args: object) -> None:
        # A closed loop means the owner is shutting down: there is no one left to tell.
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(fn, *args)

    return post


def _worth_logging(count: int) -> bool:
    """The first ten of a kind, then every hundredth: a flood must not flood the log."""
    return count <= 10 or count % 100 == 0


_T = TypeVar("_T")
_decoder_failures = itertools.count(1)  # next() is atomic under the GIL: any thread may count


def decode_safely(decode: Callable[[], _T], kind: str) -> _T | MessageError:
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
    TYPE: ClassVar[type[PlannerMsg]]

    def __init__(self, session: zenoh.Session, keys: BusKeys, *, clock: Clock = time.time):
        """Use :meth:`open`; this only sets up state, on the running loop."""
        self.session, self.key = session, keys.topic(self.TOPIC)
        self.clock = clock
        self.latest: _M | None = None
        self.accepted = 0
        self.ignored = 0  # valid but not newer than the one held
        self.rejected: Counter[str] = Counter()
        self._reject_log = RejectLog(logger=log, what=f"{self.TOPIC} message")
        self._post = loop_poster(asyncio.get_running_loop())
        self._changed = asyncio.Event()
        self._subscriber: zenoh.Subscriber[None] | None = None

    @classmethod
    async def open(cls, source: OnBus | zenoh.Session, prefix: str | None = None, *,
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

        return decode_safely(decode, self.TYPE.SCHEMA)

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
    TYPE: ClassVar[type[PlannerMsg]] = ModelMsg


class LatestPlan(LatestMessage[PlanMsg]):
    """The newest plan (``<prefix>/plan``); see :class:`LatestMessage`."""

    TOPIC: ClassVar[Topic] = "plan"
    TYPE: ClassVar[type[PlannerMsg]] = PlanMsg


class LatestFleet(LatestMessage[FleetMsg]):
    """The newest fleet state (``<prefix>/fleet``); see :class:`LatestMessage`."""

    TOPIC: ClassVar[Topic] = "fleet"
    TYPE: ClassVar[type[PlannerMsg]] = FleetMsg


# -- the detector's side ---------------------------------------------------------------------------
PointLike = DetectionPoint | tuple[float, float, float] | Mapping[str, float]


class DetectionPublisher:
    """A boat's detector output: publishes :class:`~planner.messages.DetectionMsg` on
    ``<prefix>/vehicles/<vehicle_id>/detections`` with ``seq`` counting from 0.

    ``run`` is a random id drawn per publisher: a restarted detector (a new publisher, ``seq``
    from 0 again) is a new run, which the planner takes at once. Keep one publisher for the
    detector's whole life, and the clock it stamps with within a few seconds of true time.

    ``bus_or_session`` is a :class:`~planner.bus.ZenohBus` (``prefix`` may then be None) or a
    zenoh session, e.g. from :func:`open_session`. Synchronous and non-blocking; the session
    stays the caller's.
    """

    def __init__(self, bus_or_session: OnBus | zenoh.Session, prefix: str | None,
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
        # zenoh 1.x stubs type matching_status as bool; it is a MatchingStatus (see bus.py)
        return self._publisher.matching_status.matching  # type: ignore[attr-defined]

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
