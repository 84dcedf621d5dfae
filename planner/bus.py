"""The planner's end of the Zenoh bus: publish the shared model, plan and fleet state, answer
late joiners, and receive the boats' detections.

Keys live under a prefix (``trashfleet/<site>`` unless configured; see
:class:`~planner.bus_client.BusKeys`), payloads are the JSON messages of
:mod:`planner.messages`, and ``docs/zenoh.md`` is the reference for clients. Joining the
network (:class:`~planner.bus_client.BusConfig`, :func:`~planner.bus_client.open_session`),
the readers (``LatestModel``...) and the detectors' ``DetectionPublisher`` are
:mod:`planner.bus_client`, which boats and viewers import without the planner.

eclipse-zenoh 1.x has no asyncio API: its callbacks run on zenoh's own threads. Everything
here decodes on that thread (pure CPU, no shared state) and hands the result to the asyncio
loop with ``loop.call_soon_threadsafe``, so counters, the detection inbox and "latest" state
are only ever touched on the loop. Blocking zenoh calls (open, get, close) run in a worker thread.

Usage in the mission loop::

    async with ZenohBus.open(BusConfig(mode="peer", listen=["tcp/127.0.0.1:7447"],
                                       site="harbour")) as bus:
        bus.publish_model(model); bus.publish_plan(plan); bus.publish_fleet(fleet)
        frames = bus.take_step_frames()  # vehicle id -> the detection frame to fuse this step
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import threading
from collections import Counter
from collections.abc import Generator, Iterable
from typing import Any, Self

import zenoh

from bridge.reject_log import RejectLog
from planner.bus_client import (
    JSON,
    BusConfig,
    BusKeys,
    PlannerMsg,
    Topic,
    decode_safely,
    loop_poster,
    open_session,
)
from planner.detection_inbox import DetectionInbox, StepFrames
from planner.messages import (
    DETECTIONS_SCHEMA,
    DetectionMsg,
    FleetMsg,
    MessageError,
    ModelMsg,
    PlanMsg,
    order_key,
)

log = logging.getLogger(__name__)

MAX_PENDING_DETECTIONS = 4096
"""Detection deliveries waiting for the loop at most: beyond, samples are dropped unread."""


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
        assert config.key_prefix is not None  # BusConfig's validator always sets it
        self.keys = BusKeys(config.key_prefix)
        self.inbox = inbox if inbox is not None else DetectionInbox()
        self._undecodable: Counter[str] = Counter()  # by MessageError.reason
        self._reject_log = RejectLog(logger=log, what="detection")
        self._pending_lock = threading.Lock()  # zenoh threads and the loop both count
        self._pending = 0  # deliveries posted to the loop and not run yet
        self._overload = 0  # samples dropped on zenoh's thread since the last delivery
        self._owns_session = owns_session
        self._closed = False
        self._post = loop_poster(asyncio.get_running_loop())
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
        return self._publishers[topic].matching_status.matching  # type: ignore[attr-defined]

    def latest_payload(self, topic: Topic) -> bytes | None:
        """The bytes last published on ``topic`` (what a late joiner's query gets)."""
        return self._latest.get(self.keys.topic(topic))

    def _publish(self, topic: Topic, msg: PlannerMsg) -> None:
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
        result = decode_safely(functools.partial(self._decode_detection, key, sample.payload),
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
        # named: the three kinds' join is object, though each has undeclare()
        entities: tuple[zenoh.Subscriber[None] | zenoh.Queryable[None] | zenoh.Publisher, ...] = (
            self._subscriber, *self._queryables, *self._publishers.values())
        for entity in entities:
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
