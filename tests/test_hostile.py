"""Hostile input against a running mission: real bytes from strangers and a compromised boat.

Each test flies a whole simulated mission on the test pond (SITL-like boats over real MAVLink
bytes, real Zenoh with the planner as the router that checks logins and enforces the roles,
unless a test turns that off) while an attacker on loopback does its worst, and asserts what a
field team relies on: the mission finishes, every boat is still planned for, the attack is
counted in the log and the report, and the honest boats are still heard.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import BackgroundTaskFailed, distance_m
from bridge.link import make_codec
from planner.bus_client import BusConfig, open_session
from planner.mission_log import read_log
from planner.simulate import SimOptions, simulate
from planner.site import load_site
from tests.mavlink_fixtures import Attacker, heartbeat, position, sys_status
from tests.test_bus_security import wait_until

POND = Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"
SPEEDUP = 100.0


@pytest.fixture
def pond():
    return load_site(POND)


def frame(vehicle: str, *, seq: int, run: str = "intruder", stamp: float | None = None,
          detections: list | None = None) -> bytes:
    """A detections/2 payload, valid unless the arguments make it not."""
    return json.dumps({"schema": "trashfleet.detections/2", "vehicle": vehicle, "run": run,
                       "seq": seq, "stamp": time.time() if stamp is None else stamp,
                       "detections": detections or []}).encode()


async def fly(pond, tmp_path, attack: Callable[[Any, Any], None], *, steps: int = 20,
              at_step: int = 3, secure: bool = True):
    """A simulated mission calling ``attack(mission, fleet)`` after step ``at_step``;
    -> (report, log, mission, fleet)."""
    ref: dict[str, Any] = {}

    def on_step(plan):
        if plan.step == at_step:
            attack(ref["mission"], ref["fleet"])

    def hook(mission, fleet):
        ref["mission"], ref["fleet"] = mission, fleet

    options = SimOptions(out=tmp_path, speedup=SPEEDUP, steps=steps, free_ports=True, seed=1,
                         secure=secure)
    async with asyncio.timeout(120):
        report = await simulate(pond, options, on_step=on_step, mission_hook=hook)
    for close in getattr(ref["fleet"], "attacker_sessions", []):
        close.close()
    return report, read_log(report.log), ref["mission"], ref["fleet"]


def keep(fleet, session):
    """Close ``session`` after the mission (tests must not leak zenoh sessions)."""
    fleet.__dict__.setdefault("attacker_sessions", []).append(session)
    return session


def in_thread(work: Callable[[], None]) -> threading.Thread:
    """Run a blocking attack beside the mission loop (a flood must not pause the loop)."""
    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    return thread


def assert_fleet_planned_throughout(log, steps: int) -> None:
    assert [s["step"] for s in log.steps] == list(range(steps))
    assert all(all(s["present"]) and all(s["sent"]) for s in log.steps), "a boat fell out"


async def test_a_compromised_boat_cannot_crash_blind_or_speak_for_others(pond, tmp_path):
    """scout-1's login in the wrong hands: oversize, deep, huge-seq, negative-seq, future and
    flooded frames on its own key; another boat's key, a fake model and a fake queryable."""
    threads: list[threading.Thread] = []

    def attack(_mission, fleet):
        session = keep(fleet, fleet.open_client("boat", "scout-1"))
        prefix = fleet.site.key_prefix
        # blocking under congestion: zenoh's default drops a put that finds its queue full
        # (the 10 MB frame fills it), and what is tested is what the planner does with each
        # frame, not whether the attacker's own session sent it
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}
        own = session.declare_publisher(f"{prefix}/vehicles/scout-1/detections", **block)
        other = session.declare_publisher(f"{prefix}/vehicles/scout-2/detections", **block)
        fake_model = session.declare_publisher(f"{prefix}/model", **block)
        session.declare_queryable(f"{prefix}/model", lambda q: q.reply(
            f"{prefix}/model", b'{"schema": "trashfleet.model/1", "fake": true}'))
        point = {"lat": 50.3459, "lon": -4.1486, "confidence": 0.99}

        def barrage():
            # a put before zenoh knows the planner's subscriber is lost on the way (seen under
            # load: every frame before the flood went missing): wait for the route first
            wait_until(lambda: own.matching_status.matching and other.matching_status.matching)
            own.put(b"x" * 10_000_000)  # far beyond a camera frame
            own.put(b"[" * 60_000)  # nested deeper than any message
            own.put(frame("scout-1", seq=-5))
            own.put(frame("scout-1", seq=1, detections=[point] * 1000))
            own.put(frame("scout-1", seq=0, stamp=time.time() + 3600, run="future"))
            # runs stamped a little ahead take over (a newer run wins), so that their seq jump
            # and their flood meet the rules, not the honest detector's newer frames; the
            # honest frames count as an older run only for those 1.5 s
            ahead = time.time() + 1.0
            own.put(frame("scout-1", seq=0, run="jump", stamp=ahead))
            own.put(frame("scout-1", seq=2**62, run="jump", stamp=ahead))
            for i in range(2000):  # a flood of empty frames
                own.put(frame("scout-1", seq=i, run="flood", stamp=ahead + 0.5))
            for _ in range(20):
                other.put(frame("scout-2", seq=0, detections=[point] * 50))
                fake_model.put(b'{"schema": "trashfleet.model/1", "version": 999999}')

        threads.append(in_thread(barrage))

    report, log, mission, fleet = await fly(pond, tmp_path, attack)
    for thread in threads:
        thread.join(10)
    assert report.reason == "completed" and report.steps == 20
    assert_fleet_planned_throughout(log, 20)
    rejected = log.end["edge"]["zenoh_rejected"]
    for reason in ("too_large", "too_deep", "range", "seq jump", "future stamp", "rate limited"):
        assert rejected.get(reason, 0) >= 1, (reason, rejected)
    assert report.edge["zenoh_rejected"] == rejected  # the same counts reach report.json
    # the honest detectors are heard again: each boat's current run is its own
    inbox = mission.bus.inbox
    assert [inbox.current_run(v.id) for v in fleet.site.vehicles] == fleet.detector_runs
    # nothing scout-1 said for scout-2 reached the planner: no 50-item frame was ever fused
    assert max(s["detections"].get("scout-2", 0) for s in log.steps) < 50


async def test_a_viewer_sees_only_the_planners_model_plan_and_fleet(pond, tmp_path):
    """A fake model, plan and fleet from a boat's login and a fake queryable never reach a
    viewer."""
    views: dict[str, Any] = {}

    def attack(_mission, fleet):
        prefix = fleet.site.key_prefix
        boat = keep(fleet, fleet.open_client("boat", "cleaner-1"))
        boat.declare_queryable(f"{prefix}/model", lambda q: q.reply(f"{prefix}/model", b"{}"))
        fake = boat.declare_publisher(f"{prefix}/model")
        fakes = [boat.declare_publisher(f"{prefix}/{topic}") for topic in ("plan", "fleet")]
        viewer = keep(fleet, fleet.open_client("viewer"))
        views["replies"] = [r.ok.payload.to_bytes() for r in viewer.get(
            f"{prefix}/model", timeout=3.0, consolidation=zenoh.ConsolidationMode.NONE)
            if r.ok is not None]
        views["seen"] = []
        for topic in ("model", "plan", "fleet"):
            viewer.declare_subscriber(f"{prefix}/{topic}",
                                      lambda s: views["seen"].append(s.payload.to_bytes()))
        for _ in range(10):
            fake.put(b'{"schema": "trashfleet.model/1", "run_started": 9e9}')
            for publisher in fakes:
                publisher.put(b'{"run": "fake", "run_started": 9e9}')

    report, _log, mission, _fleet = await fly(pond, tmp_path, attack, steps=12)
    assert report.reason == "completed"
    assert len(views["replies"]) == 1  # the planner's alone
    assert json.loads(views["replies"][0])["run"] == mission.run_id.id
    runs = {json.loads(p).get("run") for p in views["seen"]}
    assert runs == {mission.run_id.id}, runs


async def test_strangers_without_a_login_get_nowhere(pond, tmp_path):
    outcome: dict[str, str] = {}

    def attack(_mission, fleet):
        config = BusConfig(mode="client", connect=fleet.endpoints, site=fleet.site.name,
                           key_prefix=fleet.site.key_prefix)
        try:
            keep(fleet, open_session(config))
            outcome["stranger"] = "admitted"
        except zenoh.ZError:
            outcome["stranger"] = "refused"

    report, log, _mission, _fleet = await fly(pond, tmp_path, attack, steps=10)
    assert outcome["stranger"] == "refused"
    assert report.reason == "completed"
    assert_fleet_planned_throughout(log, 10)


async def test_a_detector_restarted_mid_mission_is_heard_at_the_next_step(pond, tmp_path):
    """The boat's software restarts: a new run id, seq from 0 again (it used to be ignored
    for the rest of the mission as 'out of order')."""
    restarted: dict[str, Any] = {}

    def attack(_mission, fleet):
        old, new = fleet.restart_detector(0)
        restarted.update(old=old, new=new)

    report, log, mission, _fleet = await fly(pond, tmp_path, attack, steps=14, at_step=5)
    assert report.reason == "completed"
    assert mission.bus.inbox.current_run("scout-1") == restarted["new"] != restarted["old"]
    # the step right after the restart fused a frame of scout-1 (the new run's)
    assert all("scout-1" in s["detections"] for s in log.steps[6:])
    assert log.end["edge"]["zenoh_rejected"].get("out of order", 0) == 0


async def test_without_logins_a_flood_on_one_key_does_not_push_out_the_other_boats(pond,
                                                                                     tmp_path):
    """No authentication at all (--insecure): a stranger floods scout-1's key."""
    threads: list[threading.Thread] = []

    def attack(_mission, fleet):
        config = BusConfig(mode="peer", connect=fleet.endpoints, site=fleet.site.name,
                           key_prefix=fleet.site.key_prefix)
        session = keep(fleet, open_session(config))
        flood = session.declare_publisher(f"{fleet.site.key_prefix}/vehicles/scout-1/detections")

        def work():
            for i in range(3000):
                flood.put(frame("scout-1", seq=i, run="flood"))

        threads.append(in_thread(work))

    report, log, _mission, _fleet = await fly(pond, tmp_path, attack, steps=16, secure=False)
    for thread in threads:
        thread.join(10)
    assert report.reason == "completed"
    assert_fleet_planned_throughout(log, 16)
    for s in log.steps[4:]:
        assert {"scout-2", "cleaner-1", "cleaner-2"} <= set(s["detections"]), s["detections"]
    assert log.end["edge"]["zenoh_rejected"].get("rate limited", 0) >= 1


# -- MAVLink ----------------------------------------------------------------------------------
def planner_port(fleet, index: int) -> int:
    """The planner's udpin port for boat ``index`` (where a stranger on the radio would send)."""
    return int(fleet.site.vehicles[index].mavlink.rsplit(":", 1)[1])


def spoof_barrage(fleet, attacker: Attacker, index: int) -> None:
    """A disarmed, holding heartbeat and a position 500 m south, claiming boat ``index``."""
    lat, lon = fleet.boats[index].position
    for _ in range(30):
        attacker.send(heartbeat(custom_mode=4), planner_port(fleet, index))  # disarmed HOLD
        attacker.send(position(lat - 0.0045, lon), planner_port(fleet, index))


def far_from(log, index: int, point: tuple[float, float], metres: float) -> bool:
    return all(distance_m(*s["positions"][index], *point) > metres for s in log.steps)


async def test_a_spoofer_without_the_key_changes_nothing(pond, tmp_path):
    """Signed fleet (the sim's default): unsigned and wrongly signed heartbeats and positions
    claiming every boat's system id change no boat's plan, mode or position."""
    attackers: list[Attacker] = []
    spoofed: dict[int, tuple[float, float]] = {}

    def attack(_mission, fleet):
        unsigned = Attacker(sysid=1)
        forged = Attacker(sysid=2, key=bytes(32))  # a key, but not the fleet's
        attackers.extend([unsigned, forged])
        for index, attacker in ((0, unsigned), (1, forged)):
            lat, lon = fleet.boats[index].position
            spoofed[index] = (lat - 0.0045, lon)
            spoof_barrage(fleet, attacker, index)

    report, log, _mission, _fleet = await fly(pond, tmp_path, attack, steps=12)
    for attacker in attackers:
        attacker.close()
    assert report.reason == "completed"
    assert_fleet_planned_throughout(log, 12)
    for index, point in spoofed.items():
        assert far_from(log, index, point, 200.0)
    rejected = log.end["edge"]["mavlink_rejected"]
    assert rejected.get("unsigned", 0) >= 60 and rejected.get("bad signature", 0) >= 60


async def test_without_signing_a_stranger_cannot_take_a_boats_route(pond, tmp_path):
    """--insecure: no keys at all; the route sticks to the peer the boat was heard from."""
    attackers: list[Attacker] = []
    spoofed: dict[int, tuple[float, float]] = {}

    def attack(_mission, fleet):
        attacker = Attacker(sysid=3)
        attackers.append(attacker)
        lat, lon = fleet.boats[2].position
        spoofed[2] = (lat - 0.0045, lon)
        spoof_barrage(fleet, attacker, 2)

    report, log, _mission, fleet = await fly(pond, tmp_path, attack, steps=12, secure=False)
    for attacker in attackers:
        attacker.close()
    assert report.reason == "completed"
    assert_fleet_planned_throughout(log, 12)
    assert far_from(log, 2, spoofed[2], 200.0)
    assert fleet.boats[2].armed  # the disarmed heartbeats went nowhere
    assert log.end["edge"]["mavlink_rejected"].get("spoofed route", 0) >= 60


async def test_impossible_values_even_from_a_keyed_sender_are_refused_and_counted(pond,
                                                                                   tmp_path):
    """An insider with the fleet key (or a broken autopilot) sends lat = 200 deg (int32 2e9),
    which used to crash the planner when it built the fleet message, a 120% battery and NaN
    in the float fields (GLOBAL_POSITION_INT has none: its positions are integers)."""
    attackers: list[Attacker] = []

    def attack(_mission, fleet):
        insider = Attacker(sysid=1)
        insider.codec = make_codec(1, 1, signing_key=fleet.signing_key, link_id=7)
        attackers.append(insider)
        lat, lon = fleet.boats[0].position
        for _ in range(20):
            insider.send(position(lat, lon, lat_int=2_000_000_000), planner_port(fleet, 0))
            insider.send(sys_status(battery_pct=120), planner_port(fleet, 0))
            insider.send(mavlink.MAVLink_vfr_hud_message(0, math.nan, 0, 0, 0, 0),
                         planner_port(fleet, 0))

    report, log, _mission, _fleet = await fly(pond, tmp_path, attack, steps=10)
    for attacker in attackers:
        attacker.close()
    assert report.reason == "completed"
    assert_fleet_planned_throughout(log, 10)
    assert all(-90 <= s["positions"][0][0] <= 90 for s in log.steps)
    rejected = log.end["edge"]["mavlink_rejected"]
    assert rejected.get("GLOBAL_POSITION_INT.lat out of range", 0) >= 20, rejected
    assert any("battery" in reason for reason in rejected), rejected
    assert rejected.get("VFR_HUD.groundspeed not finite", 0) >= 20, rejected


async def test_a_dead_bridge_task_ends_the_mission_as_an_error_with_the_boats_held(pond,
                                                                                   tmp_path):
    ref: dict[str, Any] = {}

    async def dies():
        raise RuntimeError("watchdog bug")

    def attack(mission, fleet):
        ref["fleet"] = fleet
        mission.bridge._spawn(dies(), "link watchdog")  # as if the real one had a bug

    with pytest.raises(BackgroundTaskFailed):
        await fly(pond, tmp_path, attack, steps=30)
    log = read_log(tmp_path / "mission.jsonl")
    assert log.end["reason"].startswith("error: BackgroundTaskFailed: bridge task 'link watchdog'")
    assert 3 < len(log.steps) < 30
    assert all(boat.mode == "LOITER" for boat in ref["fleet"].boats)
