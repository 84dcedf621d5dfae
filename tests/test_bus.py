"""The Zenoh bus: real zenoh sessions on loopback (explicit tcp/127.0.0.1 ports, no scouting).

Independent readers use the plain zenoh API and decode with ``json`` only, as a client
written from docs/zenoh.md would; they never touch planner.messages' decoder.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import Counter
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh
from pydantic import ValidationError
from pyproj import Transformer

from planner.bus import ZenohBus
from planner.bus_client import (
    BusConfig,
    DetectionPublisher,
    LatestModel,
    LatestPlan,
    open_session,
    zenoh_config,
)
from planner.messages import (
    DetectionMsg,
    GridInfo,
    MessageError,
    ModelMsg,
    PlanMsg,
    PlanTarget,
    Run,
)
from planner.site import load_site
from sim.sitl.ports import free_port

PREFIX = "trashfleet/test-basin"
LIMIT_S = 10.0  # per test; a healthy run takes well under a second each
SITE_YAML = Path(__file__).parent / "fixtures_site" / "minimal.yaml"


# -- helpers ------------------------------------------------------------------------------------
def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def plain_session(mode: str, listen: list[str], connect: list[str]) -> zenoh.Session:
    """A session configured with the zenoh API alone, as a third-party client would."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(conf)


async def eventually(predicate: Callable[[], bool], what: str, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


def collector(loop: asyncio.AbstractEventLoop) -> tuple[asyncio.Queue[bytes], Callable[..., None]]:
    """An asyncio queue of payloads and the zenoh callback that fills it."""
    queue: asyncio.Queue[bytes] = asyncio.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        loop.call_soon_threadsafe(queue.put_nowait, sample.payload.to_bytes())

    return queue, on_sample


def small_grid() -> GridInfo:
    return GridInfo(shape=[2, 3], cell_size_m=10.0, epsg=32630, origin_easting=420000.0,
                    origin_northing=5578000.0, cell00_lat=50.349, cell00_lon=-4.146)


def model(run: Run, version: int, grid: GridInfo | None = None) -> ModelMsg:
    grid = grid or small_grid()
    h, w = grid.shape
    counts = [[(r * w + c + version) % 4 for c in range(w)] for r in range(h)]
    coverage = [[int(c <= version) for c in range(w)] for _ in range(h)]
    return ModelMsg.build(run=run, version=version, step=version - 1, site="test-basin",
                          grid=grid, counts=counts, coverage=coverage)


def plan(run: Run, version: int) -> PlanMsg:
    targets = [PlanTarget(vehicle="scout-a", team="scout", node=(0, 2), lat=50.349, lon=-4.1457),
               PlanTarget(vehicle="cleaner-a", team="cleaner", node=[1, 0], lat=50.3489,
                          lon=-4.146)]
    return PlanMsg.build(run=run, version=version, step=version - 1, targets=targets)


@pytest.fixture
async def planner() -> AsyncIterator[tuple[ZenohBus, str]]:
    """A planner bus in peer mode listening on a fresh loopback port."""
    endpoint = free_endpoint()
    async with ZenohBus.open(BusConfig(mode="peer", listen=[endpoint], key_prefix=PREFIX)) as bus:
        yield bus, endpoint


# -- messages and config, no network ---------------------------------------------------------------
def test_model_round_trips_and_omits_cell_centres_by_default() -> None:
    msg = model(Run.new(), 3)
    data = json.loads(msg.encode())
    assert "cell_centres" not in data["grid"]
    assert data["total"] == sum(map(sum, data["counts"]))
    assert ModelMsg.decode(msg.encode()) == msg


GOOD_DETECTION = {"schema": "trashfleet.detections/2", "vehicle": "scout-a", "run": "cam-1",
                  "seq": 4, "stamp": 1.7e9,
                  "detections": [{"lat": 50.3, "lon": -4.1, "confidence": 0.9}]}


def _with(**changes: Any) -> bytes:
    data = json.loads(json.dumps(GOOD_DETECTION))
    for path, value in changes.items():
        target, *keys, last = [data, *path.split("__")]
        for k in keys:
            target = target[int(k)] if isinstance(target, list) else target[k]
        if value is KeyError:
            del target[last]
        else:
            target[last] = value
    return json.dumps(data).encode()


@pytest.mark.parametrize(("payload", "field", "reason"), [
    (b'{"schema": ', "<payload>", "json"),
    (b"\xff\xfe", "<payload>", "encoding"),
    (b"[1, 2]", "<payload>", "not_object"),
    (_with(schema="trashfleet.model/1"), "schema", "schema"),
    (_with(seq=KeyError), "seq", "missing"),
    (_with(seq="4"), "seq", "type"),
    (_with(seq=True), "seq", "type"),
    (_with(detections__0__lat=91.0), "detections[0].lat", "range"),
    (_with(detections__0__lon=-181), "detections[0].lon", "range"),
    (_with(detections__0__confidence=2.0), "detections[0].confidence", "range"),
    (_with(detections__0__confidence=float("nan")), "detections[0].confidence", "not_finite"),
    (_with(run=KeyError), "run", "missing"),
    (_with(run=""), "run", "range"),
    (_with(schema="trashfleet.detections/1"), "schema", "schema"),
    (_with(detections=[{"lat": 0.0, "lon": 0.0, "confidence": 0.5}] * 1000), "detections",
     "too_large"),
    (_with(run="x" * (10 * 1024 * 1024)), "<payload>", "too_large"),
    (b"[" * 60_000, "<payload>", "too_deep"),  # under the byte cap
    (b'{"a": ' * 17 + b"1" + b"}" * 17, "<payload>", "too_deep"),
    (_with().replace(b'"seq": 4', b'"seq": ' + b"9" * 5000), "<payload>", "json"),  # int limit
], ids=["json", "utf8", "array", "schema", "missing", "str-int", "bool-int", "lat", "lon",
        "confidence", "nan", "no-run", "empty-run", "schema-1", "1000-points", "10MB", "deep",
        "deep-objects", "huge-int"])
def test_decode_errors_name_the_field(payload: bytes, field: str, reason: str) -> None:
    with pytest.raises(MessageError) as info:
        DetectionMsg.decode(payload)
    assert (info.value.field, info.value.reason) == (field, reason)
    assert f"'{field}'" in str(info.value) and "expected" in str(info.value)


def test_v1_detections_are_refused_saying_what_to_send() -> None:
    with pytest.raises(MessageError, match="/1 is no longer accepted: add the detector's 'run'"):
        DetectionMsg.decode(_with(schema="trashfleet.detections/1", run=KeyError))


@pytest.mark.parametrize("cls", [ModelMsg, PlanMsg, DetectionMsg])
def test_every_kind_refuses_deep_nesting_before_parsing(cls: type) -> None:
    with pytest.raises(MessageError) as info:
        cls.decode(b"[" * 30_000 + b"]" * 30_000)  # under every byte cap
    assert info.value.reason == "too_deep"
    nested_string = json.dumps({"schema": "x", "note": "[" * 100})  # brackets in a string
    with pytest.raises(MessageError) as info:
        cls.decode(nested_string)
    assert info.value.reason == "schema"


def test_a_160_by_160_model_fits_its_cap_and_a_bigger_payload_does_not() -> None:
    grid = GridInfo(shape=[160, 160], cell_size_m=5.0, epsg=32630, origin_easting=420000.0,
                    origin_northing=5578000.0, cell00_lat=50.349, cell00_lon=-4.146)
    counts = [[999] * 160 for _ in range(160)]
    msg = ModelMsg.build(run=Run.new(), version=1, step=0, site="test-basin", grid=grid,
                         counts=counts, coverage=[[1] * 160 for _ in range(160)])
    assert ModelMsg.decode(msg.encode()) == msg
    with pytest.raises(MessageError) as info:
        ModelMsg.decode(b" " * (ModelMsg.MAX_BYTES + 1))
    assert info.value.reason == "too_large"


def test_bus_config_keeps_listeners_on_loopback() -> None:
    with pytest.raises(ValidationError, match="not loopback"):
        BusConfig(listen=["tcp/0.0.0.0:7447"])
    with pytest.raises(ValidationError, match="not loopback"):
        BusConfig(listen=["tcp/[::]:7447"])
    with pytest.raises(ValidationError, match="allow_remote"):
        BusConfig(multicast_scouting=True)
    with pytest.raises(ValidationError, match="connect endpoint"):
        BusConfig(mode="client")
    with pytest.raises(ValidationError, match="Zenoh endpoint"):
        BusConfig(connect=["127.0.0.1:7447"])
    assert BusConfig(listen=["tcp/0.0.0.0:7447"], allow_remote=True).listen
    conf = zenoh_config(BusConfig(mode="router", listen=["tcp/[::1]:7447"]))
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/[::1]:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    assert BusConfig(site="harbour").key_prefix == "trashfleet/harbour"
    with pytest.raises(ValidationError, match="'endpoints' is now called 'connect'"):
        BusConfig(endpoints=["tcp/127.0.0.1:7447"])


# -- over zenoh -----------------------------------------------------------------------------------
async def test_model_reaches_an_independent_subscriber(planner: tuple[ZenohBus, str]) -> None:
    bus, endpoint = planner
    geo = load_site(SITE_YAML).geo
    run = Run.new()
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [], [endpoint]) as reader:
            received, on_sample = collector(asyncio.get_running_loop())
            reader.declare_subscriber(f"{PREFIX}/model", on_sample)
            await eventually(lambda: bus.has_readers("model"), "the subscriber to be known")
            bus.publish_model(model(run, 1, GridInfo.from_site_grid(geo)))
            data = json.loads((await received.get()).decode("utf-8"))

    assert data["schema"] == "trashfleet.model/1"
    assert (data["version"], data["run"], data["step"]) == (1, run.id, 0)
    h, w = data["grid"]["shape"]
    assert [h, w] == list(geo.shape)
    assert len(data["counts"]) == h and all(len(row) == w for row in data["counts"])
    assert data["total"] == sum(map(sum, data["counts"]))
    # The documented cell -> lat/lon recipe, computed by the client from the payload alone:
    g = data["grid"]
    to_lonlat = Transformer.from_crs(f"EPSG:{g['epsg']}", "EPSG:4326", always_xy=True)
    for row, col in [(0, 0), (h - 1, w - 1), (h // 2, 1)]:
        lon, lat = to_lonlat.transform(g["origin_easting"] + (col + 0.5) * g["cell_size_m"],
                                       g["origin_northing"] - (row + 0.5) * g["cell_size_m"])
        assert (lat, lon) == pytest.approx(geo.cell_to_latlon(row, col), abs=1e-9)
    assert (g["cell00_lat"], g["cell00_lon"]) == pytest.approx(geo.cell_to_latlon(0, 0))
    with pytest.raises(ValueError, match="must grow"):
        bus.publish_model(model(run, 1))


async def test_plan_reaches_an_independent_subscriber(planner: tuple[ZenohBus, str]) -> None:
    bus, endpoint = planner
    run = Run.new()
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [], [endpoint]) as reader:
            received, on_sample = collector(asyncio.get_running_loop())
            reader.declare_subscriber(f"{PREFIX}/plan", on_sample)
            await eventually(lambda: bus.has_readers("plan"), "the subscriber to be known")
            bus.publish_plan(plan(run, 7))
            data = json.loads((await received.get()).decode("utf-8"))

    assert data["schema"] == "trashfleet.plan/1"
    assert (data["version"], data["step"], data["run"]) == (7, 6, run.id)
    assert data["targets"] == [
        {"vehicle": "scout-a", "team": "scout", "node": [0, 2], "lat": 50.349, "lon": -4.1457},
        {"vehicle": "cleaner-a", "team": "cleaner", "node": [1, 0], "lat": 50.3489,
         "lon": -4.146}]


async def test_late_joiner_gets_the_latest_model_at_once(planner: tuple[ZenohBus, str]) -> None:
    bus, endpoint = planner
    run = Run.new()
    for version in (1, 2, 3):
        bus.publish_model(model(run, version))
    bus.publish_plan(plan(run, 3))
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [], [endpoint]) as late:
            replies = await asyncio.to_thread(lambda: list(late.get(f"{PREFIX}/model")))
            data = json.loads(replies[0].ok.payload.to_bytes())
            assert (len(replies), data["version"], data["run"]) == (1, 3, run.id)

            # "At once": open returns on the planner's reply to its query, not by waiting the
            # query out (a query timeout far past LIMIT_S: waiting it out fails the guard), and
            # holds version 3 with nothing published since, so it came from that reply
            wait_out = 10 * LIMIT_S
            latest = await LatestModel.open(late, PREFIX, query_timeout=wait_out)
            latest_plan = await LatestPlan.open(late, PREFIX, query_timeout=wait_out)
            assert (latest.accepted, latest_plan.accepted) == (1, 1)
            assert latest.latest is not None and latest.latest.version == 3
            assert latest_plan.latest is not None and latest_plan.latest.version == 3

            bus.publish_model(model(run, 4))  # and it keeps up afterwards
            assert (await latest.wait(newer_than=latest.latest, timeout=5)).version == 4
            latest.close()
            latest_plan.close()


async def test_latest_model_never_goes_back_to_an_older_model() -> None:
    endpoint = free_endpoint()
    old_run = Run("old-run", started=1000.0)
    new_run = Run("new-run", started=2000.0)  # the planner restarted
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [endpoint], []) as source, \
                plain_session("peer", [], [endpoint]) as reader:
            pub = source.declare_publisher(f"{PREFIX}/model")  # raw: nothing stops reordering
            latest = await LatestModel.open(reader, PREFIX, query_timeout=0.5)
            assert latest.latest is None  # no planner, no queryable: nothing yet, no error
            await eventually(lambda: pub.matching_status.matching, "the subscriber to be known")

            order = [(old_run, 2), (old_run, 1), (old_run, 2), (old_run, 3), (new_run, 1),
                     (old_run, 4), (new_run, 2)]
            for sent, (run, version) in enumerate(order, start=1):
                pub.put(model(run, version).encode())
                await eventually(lambda n=sent: latest.accepted + latest.ignored == n,
                                 f"sample {sent} to be handled")
                held = latest.latest
                assert held is not None
                seen = (held.run, held.version)
                if (run, version) == (old_run, 1):
                    assert seen == ("old-run", 2)  # the older version delivered late is ignored
                if (run, version) == (old_run, 4):
                    assert seen == ("new-run", 1)  # a sample of the previous run is too
            assert (latest.latest.run, latest.latest.version) == ("new-run", 2)
            assert (latest.accepted, latest.ignored) == (4, 3)
            latest.close()


def handled(bus: ZenohBus) -> int:
    """Detections the bus has dealt with: accepted by the inbox or counted as refused."""
    return bus.inbox.accepted + bus.rejected_total


def frame(vehicle: str, run: str, seq: int, *, points: int = 1, stamp: float | None = None,
          schema: str = "trashfleet.detections/2") -> bytes:
    """A detection frame as a third-party detector would write it, from the doc alone."""
    return json.dumps({
        "schema": schema, "vehicle": vehicle, "run": run, "seq": seq,
        "stamp": time.time() if stamp is None else stamp,
        "detections": [{"lat": 50.3485, "lon": -4.1445, "confidence": 0.5}] * points}).encode()


def raw_publisher(session: zenoh.Session, vehicle: str) -> zenoh.Publisher:
    """Blocking under congestion, so that every sample of a burst arrives and is counted."""
    return session.declare_publisher(f"{PREFIX}/vehicles/{vehicle}/detections",
                                     congestion_control=zenoh.CongestionControl.BLOCK)


async def test_malformed_detections_are_counted_and_a_good_one_still_arrives(
        planner: tuple[ZenohBus, str]) -> None:
    bus, endpoint = planner
    bad = [b"{not json", _with(seq=KeyError), _with(detections__0__lat=95.0),
           _with(detections__0__confidence=2.0), _with(vehicle="scout-b"),
           _with(schema="trashfleet.detections/0")]
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [], [endpoint]) as boat, \
                DetectionPublisher(boat, PREFIX, "scout-a") as detector:
            raw = raw_publisher(boat, "scout-a")
            await eventually(lambda: raw.matching_status.matching and detector.matched,
                             "the planner's subscriber to be known")
            for payload in bad:
                raw.put(payload)
            sent = detector.publish([(50.3485, -4.1445, 0.75), {"lat": 50.3486,
                                     "lon": -4.1446, "confidence": 1.0}])
            await eventually(lambda: handled(bus) == len(bad) + 1, "every one handled")

    frames = bus.take_step_frames()
    got = frames["scout-a"]
    assert got == sent and got.seq == 0 and got.run == detector.run and len(got.detections) == 2
    assert bus.rejected == Counter(json=1, missing=1, range=2, vehicle_mismatch=1, schema=1)
    assert bus.take_step_frames() == {}  # each frame is fused once


async def test_hostile_payloads_are_counted_and_the_bus_goes_on(
        planner: tuple[ZenohBus, str]) -> None:
    bus, endpoint = planner
    good = frame("scout-a", "cam-1", 0)
    hostile = {
        "too_large": [good.replace(b'"run": "cam-1"', b'"run": "cam-1", "pad": "'
                                   + b"x" * (10 * 1024 * 1024) + b'"'),  # 10 MB, valid JSON
                      frame("scout-a", "cam-1", 1, points=1000)],
        "too_deep": [b"[" * 60_000, b"[" * 30_000 + b"]" * 30_000],  # under the byte cap
        "json": [good.replace(b'"seq": 0', b'"seq": ' + b"7" * 5000)],
        "schema": [frame("scout-a", "cam-1", 1, schema="trashfleet.detections/1")],
    }
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [], [endpoint]) as boat:
            raw = raw_publisher(boat, "scout-a")
            await eventually(lambda: raw.matching_status.matching, "the planner's subscriber")
            for payloads in hostile.values():
                for payload in payloads:
                    raw.put(payload)
            raw.put(good)
            await eventually(lambda: handled(bus) == 7, "every one handled")

    assert bus.rejected == Counter({reason: len(p) for reason, p in hostile.items()})
    assert bus.take_step_frames()["scout-a"].seq == 0


async def test_a_forged_huge_seq_does_not_blind_the_boat(planner: tuple[ZenohBus, str]) -> None:
    bus, endpoint = planner
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [], [endpoint]) as boat, \
                plain_session("peer", [], [endpoint]) as forger, \
                DetectionPublisher(boat, PREFIX, "scout-a") as detector:
            fake = raw_publisher(forger, "scout-a")
            await eventually(lambda: fake.matching_status.matching and detector.matched,
                             "the planner's subscriber to be known")
            detector.publish([])
            await eventually(lambda: handled(bus) == 1, "the first frame")
            fake.put(frame("scout-a", detector.run, 2**62))  # well formed, the boat's own run
            await eventually(lambda: handled(bus) == 2, "the forged frame")
            honest = [detector.publish([(50.3485, -4.1445, 0.75)]) for _ in range(3)]
            await eventually(lambda: handled(bus) == 5, "the honest frames")

    assert bus.rejected == Counter({"seq jump": 1})
    assert bus.take_step_frames()["scout-a"] == honest[-1]


async def test_a_restarted_detector_is_heard_in_the_next_step(
        planner: tuple[ZenohBus, str]) -> None:
    bus, endpoint = planner
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [], [endpoint]) as boat:
            with DetectionPublisher(boat, PREFIX, "scout-a") as before:
                await eventually(lambda: before.matched, "the planner's subscriber")
                for _ in range(50):
                    before.publish([])
                await eventually(lambda: handled(bus) == 50, "the first run's frames")
            assert bus.take_step_frames()["scout-a"].seq == 49
            with DetectionPublisher(boat, PREFIX, "scout-a") as after:  # the restart
                await eventually(lambda: after.matched, "the planner's subscriber")
                sent = after.publish([(50.3485, -4.1445, 0.75)])
                await eventually(lambda: handled(bus) == 51, "the new run's frame")

    got = bus.take_step_frames()["scout-a"]
    assert got == sent and got.seq == 0 and got.run != before.run
    assert bus.rejected_total == 0


async def test_a_flood_on_one_key_does_not_push_out_another_boats_frame(
        planner: tuple[ZenohBus, str]) -> None:
    bus, endpoint = planner
    flood = 2000
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [], [endpoint]) as boats, \
                plain_session("peer", [], [endpoint]) as flooder:
            other, noisy = raw_publisher(boats, "scout-2"), raw_publisher(flooder, "scout-1")
            await eventually(lambda: other.matching_status.matching
                             and noisy.matching_status.matching, "the planner's subscriber")
            other.put(frame("scout-2", "cam-2", 0, points=3))
            await eventually(lambda: handled(bus) == 1, "scout-2's frame")
            for seq in range(flood):  # empty frames, well formed, as fast as zenoh takes them
                noisy.put(frame("scout-1", "flood", seq, points=0))
            await eventually(lambda: handled(bus) == 1 + flood, "the flood")

    frames = bus.take_step_frames()
    assert len(frames["scout-2"].detections) == 3
    assert bus.rejected["rate limited"] > 0


async def test_a_flood_faster_than_the_loop_is_dropped_unread_and_counted(
        planner: tuple[ZenohBus, str]) -> None:
    """While the loop is busy (here: blocked), deliveries pile up; beyond the cap, samples are
    dropped on zenoh's thread, so a flood cannot grow the loop's queue without end."""
    from planner.bus import MAX_PENDING_DETECTIONS

    bus, endpoint = planner
    sent = MAX_PENDING_DETECTIONS + 3000
    async with asyncio.timeout(LIMIT_S * 3):
        with plain_session("peer", [], [endpoint]) as flooder:
            noisy = raw_publisher(flooder, "scout-1")
            await eventually(lambda: noisy.matching_status.matching, "the planner's subscriber")
            payload = frame("scout-1", "flood", 0, points=0)

            def flood_while_the_loop_is_blocked() -> None:
                for _ in range(sent):
                    noisy.put(payload)
                # The loop stays blocked until zenoh's thread has handed over every sample
                # (queued for the loop or dropped at the cap); the deadline only guards a hang,
                # should zenoh itself drop some: the test waits on counts, not on a duration.
                deadline = time.monotonic() + LIMIT_S
                while bus._pending + bus._overload < sent and time.monotonic() < deadline:
                    time.sleep(0.01)

            flood_while_the_loop_is_blocked()  # blocks the loop: nothing is delivered meanwhile
            await eventually(lambda: bus._pending == 0, "the backlog drained")
    assert bus.rejected["overload"] > 0
    assert handled(bus) <= sent
    assert handled(bus) - bus.rejected["overload"] <= MAX_PENDING_DETECTIONS


async def test_a_model_from_the_far_future_does_not_replace_the_readers_model() -> None:
    endpoint = free_endpoint()
    honest = Run("planner", started=time.time() - 60.0)
    async with asyncio.timeout(LIMIT_S):
        with plain_session("peer", [endpoint], []) as source, \
                plain_session("peer", [], [endpoint]) as reader:
            pub = source.declare_publisher(f"{PREFIX}/model")
            latest = await LatestModel.open(reader, PREFIX, query_timeout=0.5)
            await eventually(lambda: pub.matching_status.matching, "the subscriber to be known")

            def seen() -> int:
                return latest.accepted + latest.ignored + sum(latest.rejected.values())

            pub.put(model(honest, 1).encode())
            far = ModelMsg.build(run=Run("forged", started=time.time() + 10**6), version=1,
                                 step=0, site="test-basin", grid=small_grid(),
                                 counts=[[0] * 3] * 2, coverage=[[0] * 3] * 2)
            pub.put(far.encode())
            stamped_ahead = model(Run("forged-stamp", started=time.time()), 1).model_copy(
                update={"stamp": time.time() + 3600.0})
            pub.put(stamped_ahead.encode())
            pub.put(model(honest, 2).encode())
            await eventually(lambda: seen() == 4, "every model handled")
            assert (latest.latest.run, latest.latest.version) == ("planner", 2)
            assert latest.rejected == Counter({"future stamp": 2})
            # What this rule cannot stop: a fake with a plausible later run_started still wins.
            # Only authentication (the router's ACL) keeps it off the key.
            pub.put(model(Run("plausible-fake", started=time.time()), 1).encode())
            await eventually(lambda: seen() == 5, "the plausible fake")
            assert latest.latest.run == "plausible-fake"
            latest.close()


async def test_router_with_two_clients_exchange_a_model() -> None:
    endpoint = free_endpoint()
    run = Run.new()
    async with asyncio.timeout(LIMIT_S):
        router = await asyncio.to_thread(
            open_session, BusConfig(mode="router", listen=[endpoint]))
        try:
            client = BusConfig(mode="client", connect=[endpoint], key_prefix=PREFIX)
            async with ZenohBus.open(client) as bus:
                bus.publish_model(model(run, 1))
                reader = await asyncio.to_thread(open_session, client)
                with reader:
                    latest = await LatestModel.open(reader, PREFIX)  # via the router's routing
                    assert latest.latest is not None and latest.latest.version == 1
                    await eventually(lambda: bus.has_readers("model"), "the reader via router")
                    bus.publish_model(model(run, 2))
                    assert (await latest.wait(newer_than=latest.latest)).version == 2
                    latest.close()
        finally:
            await asyncio.to_thread(router.close)
