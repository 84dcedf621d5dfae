"""Whole simulated missions on loopback: real MAVLink bytes to SITL-like boats, real Zenoh.

Each test runs the real planner (`planner.simulate.simulate`) on a 21 x 21-cell pond with
time sped up, and checks what a field operator relies on: trash gets collected, a model goes
out every step and decodes by the documented schema, a late joiner gets the latest model,
malformed detections are counted and ignored, a boat that drops its link is planned around
and rejoins, and cancelling the mission holds the boats and keeps the log.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import time
from pathlib import Path

import pytest
import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import BridgeError
from planner.bus_client import DetectionPublisher
from planner.mission_log import read_log
from planner.simulate import SimOptions, simulate
from planner.site import load_site

POND = Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"
SPEEDUP = 100.0


def listening_on_free_ports(site):
    """The site with free MAVLink ports and the planner listening on a free Zenoh port."""
    from planner.simulate import on_free_ports

    site, endpoints = on_free_ports(site)
    return dataclasses.replace(site, config=site.config.model_copy(update={
        "zenoh": site.config.zenoh.model_copy(update={"listen": endpoints, "connect": []})}))


def test_free_ports_are_distinct_free_both_ways_and_below_the_ephemeral_range() -> None:
    """A port handed out for a link is never handed out again, binds for TCP and for UDP, and
    lies where no outgoing connection's own port is drawn from in the meantime."""
    import socket

    from sim.sitl.ports import free_port

    ports = [free_port() for _ in range(64)]
    assert len(set(ports)) == len(ports)
    ranges = Path("/proc/sys/net/ipv4/ip_local_port_range")
    ephemeral_low = int(ranges.read_text().split()[0]) if ranges.is_file() else 49152
    assert all(port < ephemeral_low for port in ports), ports
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", ports[0]))


async def start_site_boats(site, **options):
    """SITL-like boats at the site's deployment cells, pushing to the site's udpin ports
    (what `trashfleet run` finds there in the field); ``options`` go to each SitlBoat."""
    from sim.sitl.boat import SitlBoat

    boats = []
    for v, (r, c) in zip(site.vehicles, site.deploy_cells, strict=False):
        home = tuple(float(x) for x in site.geo.cell_to_latlon(r, c))
        boat = SitlBoat(v.sysid, home, gcs_port=int(v.mavlink.rsplit(":", 1)[1]),
                        speedup=SPEEDUP, gps_fix_delay_s=5.0, **options)
        await boat.start()
        boats.append(boat)
    return boats


async def fly_site_boats(pond, out, *, steps=3, tamper=None, **boat_options):
    """`trashfleet run` for ``steps`` against SITL-like boats (``boat_options`` each) at a copy
    of the site listening on free ports; ``tamper(boats)`` runs first. -> (result, boats),
    the boats stopped."""
    from planner.field_run import run_mission

    site = listening_on_free_ports(pond)
    boats = await start_site_boats(site, **boat_options)
    if tamper is not None:
        tamper(boats)
    try:
        async with asyncio.timeout(60):
            result = await run_mission(site, out, steps=steps, speedup=SPEEDUP)
    finally:
        for boat in boats:
            await boat.stop()
    return result, boats


@pytest.fixture
def pond():
    return load_site(POND)


async def test_full_mission_collects_and_publishes_a_decodable_model_every_step(pond, tmp_path):
    received: dict[str, list[dict]] = {"model": [], "plan": []}
    late: list[dict] = []
    clients: list = []
    prefix = pond.key_prefix

    def hook(_mission, fleet):
        client = fleet.open_client("viewer")  # the simulated mission's Zenoh needs a login
        clients.append(client)
        for topic in received:
            client.declare_subscriber(
                f"{prefix}/{topic}",
                lambda s, t=topic: received[t].append(json.loads(s.payload.to_bytes())))
        # a boat's detector gone wrong: not JSON, then a point outside the water area
        boat = fleet.open_client("boat", "scout-1")
        clients.append(boat)
        bad = boat.declare_publisher(f"{prefix}/vehicles/scout-1/detections")
        detector = DetectionPublisher(boat, prefix, "scout-1")
        # a new detector run stamped 3 s ahead: the planner holds its frame (and scout-1's own
        # run off) until a step fuses it, instead of the next honest frame replacing it at once
        fleet.inject = lambda: (bad.put(b"{not json"),
                                detector.publish([(0.0, 0.0, 0.9)], stamp=time.time() + 3.0))

    fleet_ref = {}

    def on_step(plan):
        if plan.step == 5:
            fleet_ref["fleet"].inject()
        if plan.step == 12:  # a client that joins late asks for the latest model at once
            late_client = fleet_ref["fleet"].open_client("viewer")
            clients.append(late_client)
            for reply in late_client.get(f"{prefix}/model", timeout=3.0):
                late.append(json.loads(reply.ok.payload.to_bytes()))

    def remember(mission, fleet):
        fleet_ref["fleet"] = fleet
        hook(mission, fleet)

    options = SimOptions(out=tmp_path, speedup=SPEEDUP, steps=40, free_ports=True, seed=4)
    async with asyncio.timeout(90):
        report = await simulate(pond, options, on_step=on_step, mission_hook=remember)
    for c in clients:
        c.close()

    assert report.reason == "completed" and report.steps == 40
    assert report.collected > 0 and report.ptc > 0
    versions = [m["version"] for m in received["model"]]
    assert versions == sorted(versions) and versions[-1] == 40 and len(set(versions)) >= 38
    model = received["model"][-1]
    assert model["schema"] == "trashfleet.model/1" and model["site"] == "test-pond"
    h, w = model["grid"]["shape"]
    assert (h, w) == pond.grid.shape and len(model["counts"]) == h and len(model["counts"][0]) == w
    assert model["total"] == sum(map(sum, model["counts"]))
    plan = received["plan"][-1]
    assert {t["vehicle"] for t in plan["targets"]} == set(pond.vehicle_ids)
    assert all(pond.fence.contains(t["lat"], t["lon"]) for t in plan["targets"])
    assert late and late[0]["version"] == 13  # published at step 12, before the late query
    assert report.rejected.get("outside water area", 0) >= 1
    log = read_log(report.log)
    assert len(log.steps) == 40 and log.end["reason"] == "completed"
    assert [s["version"] for s in log.steps] == list(range(1, 41))
    assert Path(report.png).is_file()


async def _mission_with_event(pond, tmp_path, *, steps, seed, at_step, event, timeout):
    """Fly a simulated mission, calling ``event(fleet, mission)`` after step ``at_step``;
    -> (the logged steps, the simulated fleet)."""
    fleet_ref = {}

    def on_step(plan):
        if plan.step == at_step:
            event(fleet_ref["fleet"], fleet_ref["mission"])

    def remember(mission, fleet):
        fleet_ref.setdefault("fleet", fleet)
        fleet_ref.setdefault("mission", mission)

    options = SimOptions(out=tmp_path, speedup=SPEEDUP, steps=steps, free_ports=True, seed=seed)
    async with asyncio.timeout(timeout):
        report = await simulate(pond, options, on_step=on_step, mission_hook=remember)
    assert report.reason == "completed"
    return read_log(report.log).steps, fleet_ref["fleet"]


async def test_a_boat_that_drops_its_link_is_planned_around_and_rejoins(pond, tmp_path):
    verdicts = []  # the bridge's loss verdict: (steps logged by then, silence, boat's radio up)

    def drop(fleet, mission):
        boat, vehicle = fleet.boats[2], mission.vehicles[2]  # cleaner-1
        boat.drop_link(7.0)  # out of range for 7 s (wall)
        last_heard, loop = vehicle.last_heartbeat, asyncio.get_running_loop()
        vehicle.on_link_change(lambda _v, lost: lost and verdicts.append(
            (mission.steps_done, loop.time() - last_heard, boat.link_up)))

    steps, _ = await _mission_with_event(pond, tmp_path, steps=70, seed=2, at_step=3, event=drop,
                                         timeout=120)
    present = [s["present"][2] for s in steps]
    first_out = present.index(False)
    back = present.index(True, first_out)
    assert 3 < first_out and back > first_out
    # lost after 5 s of silence (on the bridge's clock), during the drop, and out of the plan
    # made next: the step in flight at the verdict still had it, the one after did not
    done, silence, radio_up = verdicts[0]
    assert silence > 5.0 and not radio_up, (silence, radio_up)
    assert first_out == done + 1
    gone = steps[first_out:back]
    assert all(not s["sent"][2] for s in gone)
    others_moved = {tuple(map(tuple, s["nodes"][:2] + s["nodes"][3:])) for s in gone}
    assert len(others_moved) > 1, "the rest of the fleet went on"
    assert all(s["present"][2] for s in steps[back:])
    assert any(s["sent"][2] for s in steps[back:]), "the boat got waypoints again"


async def test_a_boat_that_stops_making_way_shows_in_the_reports_shortfalls(pond, tmp_path):
    """A boat whose motor gives out (here: cruise speed 0 after step 3) stays on its node:
    its moves are blocked one by one, and the report says how often the fleet fell short."""
    fleet_ref = {}

    def on_step(plan):
        if plan.step == 3:
            fleet_ref["fleet"].boats[2].model.cruise_speed_m_s = 0.0

    options = SimOptions(out=tmp_path, speedup=SPEEDUP, steps=10, free_ports=True, seed=2)
    async with asyncio.timeout(60):
        report = await simulate(pond, options, on_step=on_step,
                                mission_hook=lambda _m, f: fleet_ref.setdefault("fleet", f))
    assert report.reason == "completed"
    assert report.shortfalls.get("moves blocked", 0) >= 2, report.shortfalls
    assert json.loads(Path(tmp_path / "report.json").read_text())["shortfalls"] == report.shortfalls
    assert "moves blocked" in report.summary()


async def test_cancelling_a_mission_holds_the_boats_and_keeps_the_log(pond, tmp_path):
    fleet_ref = {}
    options = SimOptions(out=tmp_path, speedup=SPEEDUP, steps=200, free_ports=True)
    started = asyncio.Event()

    def on_step(plan):
        if plan.step == 4:
            started.set()

    task = asyncio.create_task(simulate(pond, options, on_step=on_step,
                                        mission_hook=lambda _m, f: fleet_ref.setdefault("fleet", f)))
    async with asyncio.timeout(60):
        await started.wait()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    log = read_log(tmp_path / "mission.jsonl")
    assert log.end is not None and log.end["reason"] == "cancelled"
    assert 5 <= len(log.steps) < 200
    assert all(boat.mode == "LOITER" for boat in fleet_ref["fleet"].boats)


async def test_run_flies_the_site_boats_with_no_simulation(pond, tmp_path):
    """`trashfleet run` drives whatever answers at the site's addresses (here SITL boats)."""
    result, boats = await fly_site_boats(pond, tmp_path)
    assert result.reason == "completed" and result.steps == 3
    log = read_log(tmp_path / "mission.jsonl")
    assert len(log.steps) == 3 and all(all(s["sent"]) for s in log.steps)
    assert all(b.armed and b.mode == "LOITER" for b in boats)  # held at the end


async def test_a_boat_taken_over_by_a_person_is_left_alone(pond, tmp_path):
    """A boat switched to MANUAL mid-mission (an operator took it) gets no more waypoints."""

    def take_over(fleet, _mission):
        fleet.boats[3].mode = "MANUAL"  # as if set from the operator's radio

    steps, fleet = await _mission_with_event(pond, tmp_path, steps=12, seed=5, at_step=3,
                                             event=take_over, timeout=60)
    assert all(s["sent"][3] for s in steps[:3])
    later = steps[6:]
    assert all(not s["present"][3] and not s["sent"][3] for s in later)
    assert all(all(s["sent"][i] for i in (0, 1, 2)) for s in later), "the others go on"
    assert fleet.boats[3].mode == "MANUAL"


async def test_run_with_site_credentials_serves_only_logged_in_viewers(pond, tmp_path):
    """A site's zenoh.credentials: the planner is the router and checks every login."""
    from planner.bus_client import BusConfig, LatestModel, open_session
    from planner.bus_security import BusSecurity, generate_credentials
    from planner.field_run import run_mission
    from planner.simulate import on_free_ports
    from planner.site import load_site

    creds = generate_credentials(tmp_path / "keys", pond.key_prefix, pond.vehicle_ids)
    port = on_free_ports(pond)[1][0].rsplit(":", 1)[1]
    text = POND.read_text().replace(
        'mode: peer\n  connect: ["tcp/127.0.0.1:7457"]',
        f'mode: router\n  listen: ["tcp/127.0.0.1:{port}"]\n  credentials: keys/credentials.json')
    (tmp_path / "site.yaml").write_text(text)
    site, _ = on_free_ports(load_site(tmp_path / "site.yaml"))
    boats = await start_site_boats(site)
    endpoint = [f"tcp/127.0.0.1:{port}"]

    def client(security):
        return open_session(BusConfig(mode="client", connect=endpoint, site=site.name,
                                      key_prefix=site.key_prefix, security=security))

    seen: dict[str, LatestModel] = {}

    async def watch():
        await asyncio.sleep(0.5)  # the planner's router is up
        viewer = await asyncio.to_thread(client, BusSecurity.for_role(creds, "viewer"))
        seen["viewer"] = await LatestModel.open(viewer, site.key_prefix)
        try:  # while the planner serves viewers, a client without a login is turned away
            (await asyncio.to_thread(client, None)).close()
            seen["stranger"] = "admitted"
        except zenoh.ZError:
            seen["stranger"] = "refused"
        return viewer

    try:
        async with asyncio.timeout(60):
            watcher = asyncio.create_task(watch())
            result = await run_mission(site, tmp_path / "run", steps=4, speedup=SPEEDUP)
            viewer = await watcher
    finally:
        for boat in boats:
            await boat.stop()
    assert result.reason == "completed" and result.steps == 4
    assert seen["viewer"].latest is not None and seen["viewer"].latest.version >= 1
    assert seen["stranger"] == "refused"
    viewer.close()


async def test_a_policy_that_fails_ends_the_mission_as_an_error_with_the_boats_held(pond, tmp_path):
    """Any exception, not only a bridge error: end record 'error: ...', boats told to HOLD
    (never sent home on an error unless the site says return_home_on_error)."""
    from policies.registry import make_policy

    greedy = make_policy("greedy", seed=0)

    class Failing(type(greedy)):
        def act(self, state):
            if int(state.step[0]) == 3:
                raise RuntimeError("the network file is corrupt")
            return super().act(state)

    pond = dataclasses.replace(pond, config=pond.config.model_copy(update={
        "mission": pond.config.mission.model_copy(update={"return_home": True})}))
    fleet_ref = {}
    options = SimOptions(out=tmp_path, speedup=SPEEDUP, steps=10, free_ports=True)
    async with asyncio.timeout(60):
        with pytest.raises(RuntimeError, match="corrupt"):
            await simulate(pond, options, policy=Failing(seed=0),
                           mission_hook=lambda _m, f: fleet_ref.setdefault("fleet", f))
    log = read_log(tmp_path / "mission.jsonl")
    assert log.end["reason"] == "error: RuntimeError: the network file is corrupt"
    assert log.end["steps"] == len(log.steps) == 3
    assert all(boat.mode == "LOITER" for boat in fleet_ref["fleet"].boats)  # not RTL


async def test_run_resume_rejoins_the_boats_where_they_are_and_continues_the_log(pond, tmp_path):
    """A planner stopped mid-mission (here cancelled) is started again with resume: the same
    boats, still armed where they stopped, are taken back without re-arming, and the log and
    the model go on from the last saved step."""
    from planner.field_run import run_mission
    from planner.mission_state import MissionState

    site = listening_on_free_ports(pond)
    boats = await start_site_boats(site)
    out = tmp_path / "run"
    try:
        async with asyncio.timeout(90):
            first = asyncio.create_task(run_mission(site, out, steps=12, speedup=SPEEDUP))
            while not (out / "state.npz").exists() or MissionState.load(out).steps_done < 4:
                await asyncio.sleep(0.02)
            first.cancel()
            with pytest.raises(asyncio.CancelledError):
                await first
            saved = MissionState.load(out)
            assert all(b.armed for b in boats)
            arm_commands = []
            for boat in boats:  # count ARM_DISARM commands from here on
                real = boat._arm_disarm
                boat._arm_disarm = lambda a, f, real=real: (arm_commands.append(a), real(a, f))[1]
            result = await run_mission(site, out, steps=12, speedup=SPEEDUP, resume=True)
    finally:
        for boat in boats:
            await boat.stop()
    assert result.reason == "completed" and result.steps == 12
    log = read_log(out / "mission.jsonl")
    assert [s["step"] for s in log.steps] == list(range(12))
    assert log.resumes[0]["from_step"] == saved.steps_done
    assert log.resumes[0]["model_digest"] == log.steps[saved.steps_done - 1]["model_digest"]
    assert [e["reason"] for e in log.stops] == ["cancelled"]
    assert arm_commands == []  # taken back as they were: armed, never armed again


async def test_a_freshly_booted_fleet_starts_the_way_ardupilot_needs(pond, tmp_path):
    """ArduPilot 4.7 boot: pre-arm passes at the fix, but an armed boat takes GUIDED only once
    its position estimate uses GPS (~19 s later). GUIDED first (a disarmed boat takes any
    mode), retried, then arm: the mission starts, no boat is left armed in MANUAL."""
    result, boats = await fly_site_boats(pond, tmp_path, ekf_gps_delay_s=19.0)
    assert result.reason == "completed" and result.steps == 3
    assert all(b.armed and b.mode == "LOITER" for b in boats)


async def test_a_start_that_fails_half_way_leaves_no_boat_armed_in_manual(pond, tmp_path):
    """One boat arms but then can never enter GUIDED (here: it drops to MANUAL as it arms, as
    an RC mode switch would, and its estimate never uses GPS), so the start times out. The
    boats this mission armed are held or disarmed: none is left armed in MANUAL."""
    boats = []

    def arm_into_manual(fleet):
        boats.extend(fleet)
        stuck = fleet[0]
        stuck.position_ok, stuck.ekf_gps_delay_s = False, 1e9

        def arm(value, _force):
            stuck.armed = value >= 0.5
            if stuck.armed:
                stuck.mode = "MANUAL"
            return mavlink.MAV_RESULT_ACCEPTED

        stuck._arm_disarm = arm

    with pytest.raises(BridgeError):
        await fly_site_boats(pond, tmp_path, tamper=arm_into_manual)
    assert not boats[0].armed  # LOITER needs a position it has not got: disarmed instead
    assert not any(b.armed and b.mode == "MANUAL" for b in boats)
    assert read_log(tmp_path / "mission.jsonl").end["reason"].startswith("error: ")


def _first_plan_from_the_launch_nodes(pond):
    """A Greedy planner's first plan with every boat on its launch node's centre: the core,
    the boats' lat/lon, who is present, the plan and which boats it moves (two or more)."""
    import numpy as np

    from planner.core import PlannerCore
    from policies.greedy import GreedyPolicy

    core = PlannerCore(pond, GreedyPolicy(seed=0))
    w = core.grid.shape[1]
    start = np.array([pond.geo.cell_to_latlon(*divmod(int(c), w))
                      for c in core.snap(_deploy_latlon(pond))], float)
    present = np.ones(len(pond.vehicles), bool)
    first = core.plan(start, present, {})
    moving = np.flatnonzero(first.targets != first.cells)
    assert len(moving) >= 2
    return core, start, present, first, moving


def test_a_move_a_boat_could_not_sail_is_not_offered_to_it_again(pond) -> None:
    """A boat sent on a move that is still on the node it left a step later (a pontoon's
    corner in the way) gets another move; the boats that moved keep every move."""
    import numpy as np

    core, start, present, first, moving = _first_plan_from_the_launch_nodes(pond)
    w = core.grid.shape[1]
    stuck, free = int(moving[0]), int(moving[1])
    core.note_sent(first, np.ones(len(pond.vehicles), bool))
    now = start.copy()
    now[free] = pond.geo.cell_to_latlon(*divmod(int(first.targets[free]), w))
    second = core.plan(now, present, {})
    assert second.blocked == [(i, int(first.cells[i]), int(first.targets[i]))
                              for i in moving if i != free]
    assert second.cells[stuck] == first.cells[stuck]
    assert second.targets[stuck] != first.targets[stuck]  # offered another move
    assert core.moves.targets(stuck, first.cells[stuck:stuck + 1])[0, first.actions[stuck]] == -1
    assert (core.moves.targets(free, first.cells[free:free + 1]) >= 0).sum() > 1
    # the grid's own move tables (shared with every other user of the grid) are untouched
    assert core.grid.move_table(int(core.fleet.speed[stuck]))[first.cells[stuck], first.actions[stuck]] >= 0
    third = core.plan(now, present, {})  # not sent: nothing more is blocked
    assert third.blocked == []


def test_a_boat_that_made_way_but_did_not_arrive_keeps_its_move(pond) -> None:
    """Still on the node it left, but a third of a cell nearer its target (a slow boat, a step
    timeout too short): that is not an obstacle, the move stays offered; a boat that made no
    way at all has it blocked."""
    from planner.core import MIN_WAY_CELLS

    core, start, present, first, moving = _first_plan_from_the_launch_nodes(pond)
    w = core.grid.shape[1]
    slow, stopped = int(moving[0]), int(moving[1])
    core.note_sent(first, present)
    now = start.copy()
    for i in moving:  # everyone else arrived
        now[i] = pond.geo.cell_to_latlon(*divmod(int(first.targets[i]), w))
    from bridge.geo import distance_m

    way_m = 1.5 * MIN_WAY_CELLS * pond.cell_size_m  # under half a cell: still on its node
    share = way_m / distance_m(*start[slow], *first.target_latlon[slow])
    now[slow] = start[slow] + share * (first.target_latlon[slow] - start[slow])
    now[stopped] = start[stopped]
    second = core.plan(now, present, {})
    assert second.cells[slow] == first.cells[slow]
    assert second.blocked == [(stopped, int(first.cells[stopped]), int(first.targets[stopped]))]
    assert core.moves.targets(slow, first.cells[slow:slow + 1])[0, first.actions[slow]] >= 0
    assert core.moves.targets(stopped, first.cells[stopped:stopped + 1])[0, first.actions[stopped]] == -1


def test_an_item_two_boats_see_is_counted_once_in_the_model(pond) -> None:
    """Scouts side by side, discs overlapping: both frames show the same items; the model
    holds each cell's largest count over the boats, not their sum."""
    import numpy as np

    from planner.core import PlannerCore
    from policies.greedy import GreedyPolicy
    from sim.detection import Detection

    core = PlannerCore(pond, GreedyPolicy(seed=0))
    w = core.grid.shape[1]
    start = np.array([pond.geo.cell_to_latlon(*divmod(int(c), w))
                      for c in core.snap(_deploy_latlon(pond))], float)
    one, two = core.snap(start)[:2]  # two scouts on neighbouring nodes
    target = int(two) - w  # the cell north of the second: in both discs
    assert core.grid.mask_flat[target] and abs(int(one) - int(two)) == 1
    lat, lon = pond.geo.cell_to_latlon(*divmod(target, w))
    item = Detection(float(lat), float(lon), 0.9)
    frames = {0: [item, item], 1: [item], 2: [], 3: []}  # scout 0 sees two items there
    plan = core.plan(start, np.ones(len(pond.vehicles), bool), frames)
    assert plan.accepted == 3  # every trusted detection is accepted ...
    assert int(core.belief.model[0, target]) == 2  # ... and the cell holds the larger count
    assert int(core.belief.model[0, :-1].sum()) == 2


def test_an_item_against_a_pontoon_counts_in_its_water_cell_and_off_water_ones_do_not() -> None:
    """Items pile against piers. A water cell's edge and the polygon's differ by metres there,
    so an item in a water cell can lie outside the polygon; it is in the model's cell all the
    same (refusing it hid every item along Antibes' pontoons from the fleet). Items off the
    grid or over land cells are still refused."""

    from planner.core import PlannerCore
    from planner.site import load_site
    from policies.greedy import GreedyPolicy
    from sim.detection import Detection

    site = load_site(Path(__file__).parents[1] / "field_configs" / "antibes_port_vauban.yaml")
    core = PlannerCore(site, GreedyPolicy(seed=0))
    w = core.grid.shape[1]
    row, col = 48, 14  # a lane's water cell whose west part is pontoon (the cell west is land)
    assert core.grid.mask[row, col] and not core.grid.mask[row, col - 1]
    on_pontoon_side = site.geo.cell_to_latlon(row, col - 0.24)
    assert not site.fence.contains(*on_pontoon_side)  # outside the polygon, inside the cell
    land = site.geo.cell_to_latlon(row, col - 1.5)
    frames = {0: [Detection(*map(float, on_pontoon_side), 0.9), Detection(*map(float, land), 0.9),
                  Detection(0.0, 0.0, 0.9)]}
    cells, accepted, rejected = core.item_cells(frames)
    assert cells.tolist() == [row * w + col] and accepted == 1
    assert rejected == {"outside water area": 2}


@pytest.mark.parametrize("site_file", ["antibes_port_vauban.yaml", "plymouth_sound.yaml"])
def test_the_field_pipeline_with_ideal_boats_is_the_grid_world_step_for_step(site_file) -> None:
    """PlannerCore fed by the field world's cameras (no position noise), its boats reaching
    each target exactly and one step of drift per step, plays the grid world's episode of the
    same seed: the same moves, model, coverage and collection every step. What the field adds
    beyond this is the boats' sailing and timing."""
    import dataclasses

    import numpy as np

    from planner.cli.arguments import site_fleet_world
    from planner.core import PlannerCore
    from planner.site import load_site
    from policies.greedy import GreedyPolicy
    from sim import CleanupEnv, WorldConfig
    from sim.env import episode_rng
    from sim.field_world import CameraModel, FieldWorld

    site = load_site(Path(__file__).parents[1] / "field_configs" / site_file)
    n, seed = len(site.vehicles), 0
    env = CleanupEnv(site.grid, WorldConfig(**site_fleet_world(site)), 1, with_rewards=False)
    env.reset([seed])
    env.positions[0] = site.grid.flat_of(np.array(site.deploy_cells[:n]))  # the field's launch
    env.trash.reset(np.array([0]), [episode_rng(seed)])
    env.belief.reset(np.array([0]))
    env.belief.update(env.positions, env.trash.cells(), envs=np.array([0]))
    world = FieldWorld.for_site(site, camera=CameraModel(position_noise_m=0.0))
    world.reset(seed)
    grid_policy, core = GreedyPolicy(seed=1), PlannerCore(site, GreedyPolicy(seed=1))
    latlon, present, cameras = _deploy_latlon(site), np.ones(n, bool), np.random.default_rng(0)
    for _ in range(site.mission_steps):
        frames = {i: world.detect(*latlon[i], v.camera_radius_m, cameras)
                  for i, v in enumerate(site.vehicles)}
        plan = core.plan(latlon, present, frames)
        np.testing.assert_array_equal(core.belief.model, env.belief.model)
        np.testing.assert_array_equal(core.belief.coverage, env.belief.coverage)
        # the same tie-breaking stream on both sides: the field's state has no episode keys
        actions = grid_policy.act(dataclasses.replace(env.state, episode_keys=None))
        np.testing.assert_array_equal(plan.actions, actions[0])
        core.note_sent(plan, present)
        latlon = plan.target_latlon
        for i, v in enumerate(site.vehicles):
            if v.team == "cleaner":
                world.collect(*latlon[i])
        world.advance(site.step_seconds)
        env.step(actions)
        assert world.collected == int(env.collected.sum())
    assert world.collected > world.total // 2


def _deploy_latlon(site):
    import numpy as np

    return np.array([site.geo.cell_to_latlon(int(r), int(c)) for r, c in site.deploy_cells[:len(site.vehicles)]], float)


def test_blocked_moves_survive_a_resume_and_a_hostile_list_is_refused(pond, tmp_path) -> None:
    import numpy as np

    from planner.core import PlannerCore
    from planner.mission import BLOCKED_MOVES_KEY
    from planner.mission_state import MissionState
    from policies.greedy import GreedyPolicy

    core = PlannerCore(pond, GreedyPolicy(seed=0))
    latlon = _deploy_latlon(pond)
    present = np.ones(len(pond.vehicles), bool)
    first = core.plan(latlon, present, {})
    core.note_sent(first, present)
    core.plan(latlon, present, {})  # nobody moved: every move sent is blocked
    assert core.blocked_moves
    MissionState.capture(core.belief, steps_done=2, runs=[], log_bytes=0, extras={
        BLOCKED_MOVES_KEY: np.array(core.blocked_moves, np.int64).reshape(-1, 3)},
        meta={"site": pond.name}).save(tmp_path)
    saved = MissionState.load(tmp_path).extras[BLOCKED_MOVES_KEY]

    resumed = PlannerCore(pond, GreedyPolicy(seed=0))
    resumed.restore_blocked_moves(saved)
    assert resumed.blocked_moves == core.blocked_moves
    for agent, cell, action in core.blocked_moves:
        assert resumed.moves.targets(agent, np.array([cell]))[0, action] == -1
    fresh = PlannerCore(pond, GreedyPolicy(seed=0))
    for hostile in (np.array([[0, -1, 2]]), np.array([[9, 0, 0]]), np.array([[0, 0, 8]]),
                    np.array([[0.5, 1, 2]]), np.zeros((2, 2), np.int64),
                    np.array([[0, fresh.grid.n_cells, 0]])):
        with pytest.raises(ValueError, match=r"blocked moves: expected \(K, 3\) integers"):
            fresh.restore_blocked_moves(hostile)
    assert fresh.blocked_moves == []  # checked before any is applied
