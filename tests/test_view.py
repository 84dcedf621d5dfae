"""The operator's web view (`trashfleet view`, `sim --view`): server, replay and a real browser.

Server tests join a real Zenoh bus on loopback (explicit tcp/127.0.0.1 ports, scouting off) as
the logged-in viewer and read the page's websocket with aiohttp. The browser tests drive
Debian's Chromium (/usr/bin/chromium) through Playwright during a short simulated mission;
they skip, saying why, where either is absent.
"""

from __future__ import annotations

import asyncio
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

aiohttp = pytest.importorskip("aiohttp", reason="the view needs aiohttp (pip install aiohttp)")

from planner.bus import ZenohBus  # noqa: E402
from planner.bus_client import BusConfig  # noqa: E402
from planner.bus_security import BusSecurity, generate_credentials  # noqa: E402
from planner.cli import main  # noqa: E402
from planner.messages import (  # noqa: E402
    FleetMsg,
    GridInfo,
    ModelMsg,
    PlanMsg,
    PlanTarget,
    Run,
    VehicleStatus,
)
from planner.mission_log import MissionLog  # noqa: E402
from planner.simulate import SimOptions, simulate  # noqa: E402
from planner.site import load_site  # noqa: E402
from planner.view_replay import replay_messages  # noqa: E402
from planner.view_server import (  # noqa: E402
    ViewError,
    ViewOptions,
    ViewServer,
    check_host,
    live_view,
)
from planner.view_state import Projector  # noqa: E402
from sim.sitl.ports import free_port  # noqa: E402

POND = Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"
CHROMIUM = Path("/usr/bin/chromium")


@pytest.fixture(scope="module")
def pond():
    return load_site(POND)


@pytest.fixture(scope="module")
def logged_mission(pond, tmp_path_factory) -> Path:
    """The mission.jsonl of a real 5-step simulated mission (shared: replays only read it)."""
    out = tmp_path_factory.mktemp("logged") / "run"
    options = SimOptions(out=out, speedup=100.0, steps=5, free_ports=True, seed=1)

    async def run() -> None:
        async with asyncio.timeout(60):
            await simulate(pond, options)

    asyncio.run(run())
    return out / "mission.jsonl"


# -- no network ----------------------------------------------------------------------------------
@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "::", "example.org"])
def test_a_non_loopback_host_is_refused_unless_allowed(host: str, capsys) -> None:
    with pytest.raises(ViewError, match="--allow-remote"):
        check_host(host, allow_remote=False)
    check_host(host, allow_remote=True)  # allowed when asked for
    assert main(["view", "--host", host, "--connect", "tcp/127.0.0.1:7447",
                 "--prefix", "trashfleet/x"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("trashfleet view: error:") and "\n" not in err
    for ok in ("127.0.0.1", "::1", "localhost"):
        check_host(ok, allow_remote=False)


def test_bad_view_input_is_one_line(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "mission.jsonl"
    bad.write_text("not a log\n")
    cases = [["view", str(bad)], ["view", str(tmp_path / "missing.jsonl")],
             ["view", "--prefix", "trashfleet/x"],  # live without an endpoint
             ["view", "--connect", "tcp/127.0.0.1:7447", "--prefix", "trashfleet/x",
              "--credentials", str(tmp_path)]]  # no credentials there
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("trashfleet view: error:") and "\n" not in err, (argv, err)


# -- live: a real bus, the viewer's login, the websocket ---------------------------------------------
def _messages(pond, run: Run, version: int, *, lost: str | None = None,
              shift_m: float = 0.0) -> tuple[ModelMsg, PlanMsg, FleetMsg]:
    geo = pond.geo
    grid = GridInfo.from_site_grid(geo)
    counts = np.zeros(geo.shape, int)
    counts[5, 7] = 3
    coverage = np.zeros(geo.shape, int)
    coverage[:6] = 1
    model = ModelMsg.build(run=run, version=version, step=version - 1, site=pond.name,
                           grid=grid, counts=counts, coverage=coverage)
    targets, vehicles = [], []
    for v, (r, c) in zip(pond.vehicles, pond.deploy_cells, strict=False):
        lat, lon = (float(x) for x in geo.cell_to_latlon(int(r), int(c)))
        lat += shift_m / 111_000.0
        targets.append(PlanTarget(vehicle=v.id, team=v.team, node=[int(r) - 2, int(c)],
                                  lat=float(geo.cell_to_latlon(int(r) - 2, int(c))[0]), lon=lon))
        down = v.id == lost
        vehicles.append(VehicleStatus(vehicle=v.id, team=v.team, connected=not down, lost=down,
                                      lat=lat, lon=lon, node=[int(r), int(c)], mode="GUIDED",
                                      armed=True, battery=87.0))
    plan = PlanMsg.build(run=run, version=version, step=version - 1, targets=targets)
    fleet = FleetMsg.build(run=run, version=version, step=version - 1, vehicles=vehicles)
    return model, plan, fleet


async def _receive_until(ws: Any, want: set[str], timeout: float = 10.0) -> dict[str, Any]:
    """Messages by type until every type in ``want`` has come."""
    seen: dict[str, Any] = {}
    async with asyncio.timeout(timeout):
        while not want <= seen.keys():
            msg = json.loads((await ws.receive()).data)
            seen[msg["type"]] = msg
    return seen


async def test_a_late_page_gets_the_latest_state_at_once_and_then_each_change(pond, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    creds = generate_credentials(tmp_path / "creds", pond.key_prefix, list(pond.vehicle_ids))
    planner = BusConfig(mode="router", listen=[endpoint], site=pond.name,
                        key_prefix=pond.key_prefix, security=BusSecurity.for_role(creds, "planner"))
    viewer = BusConfig(mode="client", connect=[endpoint], site=pond.name,
                       key_prefix=pond.key_prefix, security=BusSecurity.for_role(creds, "viewer"))
    run = Run.new()
    async with ZenohBus.open(planner) as bus:
        for version in (1, 2):  # published before the view exists: it must ask for them
            model, plan, fleet = _messages(pond, run, version)
            bus.publish_model(model)
            bus.publish_plan(plan)
            bus.publish_fleet(fleet)
        options = ViewOptions(port=0)
        async with live_view(options, viewer, site=pond, steps=40) as server, \
                aiohttp.ClientSession() as http:
            async with http.ws_connect(f"{server.url}ws") as ws:
                got = await _receive_until(ws, {"setup", "model", "plan", "fleet"})
                setup, model, fleet = got["setup"], got["model"], got["fleet"]
                assert setup["mode"] == "live" and setup["grid"]["shape"] == list(pond.geo.shape)
                assert setup["polygons"] and len(setup["polygons"][0]) == 4
                assert (model["version"], model["counts"][5][7], model["total"]) == (2, 3, 3)
                assert [b["vehicle"] for b in fleet["boats"]] == list(pond.vehicle_ids)
                proj = Projector(GridInfo.from_site_grid(pond.geo))
                r, c = pond.deploy_cells[0]
                x, y = proj.cell_centre(int(r), int(c))
                boat = fleet["boats"][0]
                assert abs(boat["x"] - x) < 0.5 and abs(boat["y"] - y) < 0.5
                assert (boat["mode"], boat["armed"], boat["battery"]) == ("GUIDED", True, 87.0)

                # a boat moves north and another is lost: the page hears both, with an alert
                _m, _p, moved = _messages(pond, run, 3, lost="cleaner-1", shift_m=20.0)
                bus.publish_fleet(moved)
                got = await _receive_until(ws, {"fleet", "alerts"})
                boat = got["fleet"]["boats"][0]
                assert boat["y"] < y - 15 and len(boat["trail"]) == 2
                assert boat["heading"] == pytest.approx(0.0, abs=2.0)  # northwards
                lost = [a for a in got["alerts"]["alerts"] if a["kind"] == "lost"]
                assert [a["vehicle"] for a in lost] == ["cleaner-1"]


async def test_only_the_views_own_page_on_this_machine_is_answered():
    """A web page elsewhere cannot read the fleet through the operator's browser (cross-site
    websocket or fetch: Origin) nor by rebinding its name to 127.0.0.1 (Host)."""
    server = ViewServer(ViewOptions(port=0), snapshot=lambda: [{"type": "setup", "mode": "live"}])
    await server.start()
    try:
        own = f"127.0.0.1:{server.port}"
        async with aiohttp.ClientSession() as http:
            async with http.get(server.url) as page:
                assert page.status == 200
            async with http.get(f"{server.url}state", headers={"Origin": f"http://{own}"}) as ok:
                assert ok.status == 200 and (await ok.json())[0]["type"] == "setup"
            async with http.ws_connect(f"{server.url}ws", headers={"Origin": f"http://{own}"}) as ws:
                assert json.loads((await ws.receive(timeout=5)).data)["type"] == "setup"
            for headers in ({"Origin": "http://evil.example"}, {"Origin": "null"},
                            {"Host": f"evil.example:{server.port}"}):
                async with http.get(f"{server.url}state", headers=headers) as refused:
                    assert refused.status == 403, headers
                    assert "is not" in await refused.text()
                with pytest.raises(aiohttp.WSServerHandshakeError) as handshake:
                    await http.ws_connect(f"{server.url}ws", headers=headers)
                assert handshake.value.status == 403
    finally:
        await server.stop()


def test_alerts_follow_the_fleet_state():
    from planner.view_state import AlertTracker

    t = AlertTracker()
    boat = {"vehicle": "s1", "lost": False, "connected": True, "mode": "GUIDED", "armed": True}
    assert t.fleet(0, [boat]) == []
    kinds = [a.kind for a in t.fleet(1, [{**boat, "mode": "MANUAL"}])]
    kinds += [a.kind for a in t.fleet(2, [{**boat, "mode": "GUIDED"}])]
    kinds += [a.kind for a in t.fleet(3, [{**boat, "mode": "RTL", "armed": False}])]
    kinds += [a.kind for a in t.fleet(4, [{**boat, "mode": "RTL", "connected": False,
                                            "lost": True}])]
    back = t.fleet(5, [boat])  # link back, and in GUIDED again
    assert kinds == ["manual", "regained", "home", "disarmed", "lost"]
    assert [a.text for a in back] == ["s1: link back", "s1: back in GUIDED"]
    edge = {"zenoh_rejected": {"future stamp": 2}}
    assert [a.text for a in t.rejected(6, {}, edge)] == ["bus refused 2 messages (future stamp 2)"]
    assert t.rejected(7, {}, edge) == []  # cumulative: no growth, no alert
    assert "3 detections rejected" in t.rejected(8, {"outside area": 3}, edge)[0].text


# -- replay -----------------------------------------------------------------------------------------
def test_replay_reads_a_real_mission_log_and_reports_bad_lines(pond, logged_mission, tmp_path):
    log = logged_mission
    setup, replay = replay_messages(log)
    assert setup["mode"] == "replay" and setup["grid"]["shape"] == list(pond.geo.shape)
    assert [f["step"] for f in replay["frames"]] == [0, 1, 2, 3, 4]
    assert not replay["skipped"] and replay["end"]["reason"] == "completed"
    first = replay["frames"][0]["boats"]
    assert [b["vehicle"] for b in first] == list(pond.vehicle_ids)
    assert all(0 <= b["x"] <= 210 and 0 <= b["y"] <= 210 for b in first)  # on the 200 m pond
    assert replay["frames"][-1]["ptc"] is not None

    # a kill cuts the last line; a stray line in the middle: both reported, the rest plays
    cut = tmp_path / "cut.jsonl"
    lines = log.read_text().splitlines()
    cut.write_text("\n".join([*lines[:3], "garbage", *lines[3:], lines[-2][:40]]) + "\n")
    _setup, replay = replay_messages(cut)
    assert len(replay["frames"]) == 5 and len(replay["skipped"]) == 2
    assert any("skipped 2 unreadable lines" in n for n in replay["notes"])


def test_replay_without_the_site_file_still_draws_the_tracks(tmp_path):
    path = tmp_path / "mission.jsonl"
    with MissionLog(path, durable=False) as log:
        log.header(site="elsewhere", site_file=str(tmp_path / "gone.yaml"), run="r1",
                   started=1.0, steps=2, cell_size_m=10.0, shape=[3, 3], mask=["111"] * 3,
                   vehicles=[{"id": "s1", "team": "scout", "sysid": 1}], policy="greedy")
        for step, (lat, present) in enumerate([(50.3450, True), (50.3452, False)]):
            log.step(step=step, stamp=2.0 + step, positions=[[lat, -4.15]], nodes=[[0, 0]],
                     targets=[[1, 1]], present=[present],
                     rejected={"outside area": 2} if step else {})
    setup, replay = replay_messages(path)
    assert setup["grid"] is None and replay["notes"]
    ys = [f["boats"][0]["y"] for f in replay["frames"]]
    assert ys[1] < ys[0] - 15  # 22 m north
    kinds = [a["kind"] for a in replay["alerts"]]
    assert kinds == ["lost", "rejected"]


# -- a real browser -----------------------------------------------------------------------------------
def _browser_or_skip() -> Any:
    if not CHROMIUM.exists() and shutil.which("chromium") is None:
        pytest.skip("needs Debian's chromium at /usr/bin/chromium (apt-get install -y chromium)")
    playwright = pytest.importorskip("playwright.async_api",
                                     reason="needs playwright (pip install playwright)")
    return playwright


def _chromium_path() -> str:
    return str(CHROMIUM) if CHROMIUM.exists() else str(shutil.which("chromium"))


def _content_of(png: bytes) -> tuple[int, float]:
    """(distinct colours, share of pixels that are not the page's background)."""
    import io

    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    colours = len(np.unique(img.reshape(-1, 3), axis=0))
    background = np.array([0xDF, 0xE6, 0xEC])  # the canvas's empty colour
    return colours, float((np.abs(img.astype(int) - background).sum(axis=2) > 12).mean())


async def _js(page: Any, expr: str) -> Any:
    return await page.evaluate(expr)


async def test_browser_sees_boats_move_and_a_lost_boat_flagged(pond, tmp_path):
    pw = _browser_or_skip()
    port = free_port()
    options = SimOptions(out=tmp_path / "run", speedup=100.0, steps=80, free_ports=True, seed=2,
                         view=ViewOptions(port=port))
    fleet_ref: dict[str, Any] = {}
    sim = asyncio.create_task(simulate(pond, options,
                                       mission_hook=lambda _m, f: fleet_ref.update(fleet=f)))
    seen: dict[str, Any] = {}
    try:
        async with asyncio.timeout(50), pw.async_playwright() as p:
            browser = await p.chromium.launch(executable_path=_chromium_path(),
                                              args=["--no-sandbox", "--disable-gpu"])
            page = await browser.new_page(viewport={"width": 1100, "height": 700})
            while True:  # the view server starts with the mission's bus
                try:
                    await page.goto(f"http://127.0.0.1:{port}/")
                    break
                except pw.Error:
                    assert not sim.done(), "the mission ended before its view came up"
                    await asyncio.sleep(0.2)
            await page.wait_for_function("() => window.trashfleetView.fleet !== null",
                                         timeout=20_000)
            first = await _js(page, "() => window.trashfleetView.fleet.boats.map(b => [b.x, b.y])")
            # the boats move as fleet messages arrive: the page's state and its table change
            await page.wait_for_function(
                "(first) => window.trashfleetView.fleet.boats.some((b, i) =>"
                " Math.hypot(b.x - first[i][0], b.y - first[i][1]) > 5)", arg=first,
                timeout=20_000)
            row = page.locator("#boat-scout-1")
            assert await row.get_attribute("data-x") not in (None, "null")
            # cleaner-1's radio goes out of range: the page flags it lost; an operator takes
            # cleaner-2 over on the radio (MANUAL): flagged too
            fleet_ref["fleet"].boats[2].drop_link(8.0)
            fleet_ref["fleet"].boats[3].mode = "MANUAL"
            await page.wait_for_function(
                "() => document.querySelector('#boat-cleaner-1')?.dataset.lost === 'true'",
                timeout=20_000)
            await page.wait_for_function(
                "() => document.querySelector('#boat-cleaner-2')?.className === 'manual'",
                timeout=10_000)
            seen["alerts"] = await page.locator("#alerts li.lost").all_inner_texts()
            seen["manual"] = await page.locator("#alerts li.manual").all_inner_texts()
            seen["png"] = await page.screenshot()
            (tmp_path / "view.png").write_bytes(seen["png"])
            seen["progress"] = await _js(page, "() => window.trashfleetView.progress")
            await browser.close()
    finally:
        sim.cancel()
        with pytest.raises(asyncio.CancelledError):
            await sim
    assert any("cleaner-1" in text for text in seen["alerts"]), seen["alerts"]
    assert any("cleaner-2: taken over (MANUAL)" in text for text in seen["manual"]), seen
    assert seen["progress"]["ptc"] is not None  # from the mission's log, tailed
    colours, drawn = _content_of(seen["png"])
    assert colours > 50 and drawn > 0.3, (colours, drawn)


async def test_browser_replays_a_logged_mission_with_the_slider_and_play(logged_mission):
    pw = _browser_or_skip()
    from planner.view_server import replay_view

    async with replay_view(ViewOptions(port=0), logged_mission) as server, \
            pw.async_playwright() as p:
        browser = await p.chromium.launch(executable_path=_chromium_path(),
                                          args=["--no-sandbox", "--disable-gpu"])
        page = await browser.new_page(viewport={"width": 1000, "height": 650})
        await page.goto(server.url)
        await page.wait_for_function("() => window.trashfleetView.replay !== null")
        assert await page.locator("#controls").is_visible()
        assert await page.locator("#slider").get_attribute("max") == "4"
        await page.locator("#slider").fill("2")
        assert await _js(page, "() => window.trashfleetView.frame") == 2
        assert "3 / 5" in await page.locator("#frame").inner_text()
        await page.select_option("#speed", "25")
        await page.locator("#play").click()
        await page.wait_for_function("() => window.trashfleetView.frame === 4", timeout=5_000)
        colours, drawn = _content_of(await page.screenshot())
        await browser.close()
    assert colours > 30 and drawn > 0.3, (colours, drawn)


# -- the command line: sim --view, local tiles ------------------------------------------------------
def test_sim_view_prints_the_url_and_a_taken_port_is_one_line(tmp_path, capsys):
    import socket

    port = free_port()
    argv = ["sim", "--site", str(POND), "--steps", "2", "--speedup", "100", "--no-progress",
            "--view", "--view-port", str(port)]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert f"view: http://127.0.0.1:{port}/" in out and "PTC" in out
    with socket.socket() as taken:  # someone else on the view's port: one line, exit 2
        taken.bind(("127.0.0.1", port))
        taken.listen()
        assert main([*argv, "--out", str(tmp_path / "b")]) == 2
    printed = capsys.readouterr()
    err = printed.err.strip().splitlines()
    assert len(err) == 1 and "cannot serve the view" in err[0], err
    assert "view: http" not in printed.out  # a URL is printed only once it answers


async def test_local_tiles_are_served_and_placed(pond, tmp_path):
    tiles = tmp_path / "tiles"
    (tiles / "17" / "64000").mkdir(parents=True)
    png = b"\x89PNG\r\n\x1a\n" + b"\0" * 16  # content is not the server's business
    (tiles / "17" / "64000" / "43000.png").write_bytes(png)
    from planner.view_server import ViewServer
    from planner.view_state import ViewState

    state = ViewState(pond.name, site=pond, tiles=True)
    server = ViewServer(ViewOptions(port=0, tiles=tiles), state.snapshot)
    await server.start()
    try:
        async with aiohttp.ClientSession() as http:
            async with http.get(f"{server.url}tiles/17/64000/43000.png") as r:
                assert r.status == 200 and await r.read() == png
            async with http.get(f"{server.url}tiles/17/64000/1.png") as r:
                assert r.status == 404
            async with http.get(f"{server.url}state") as r:
                setup = (await r.json())[0]
    finally:
        await server.stop()
    t = setup["tiles"]
    assert t["zooms"] == [17]
    # the affine map puts the pond's corner where the exact projection does (within 0.5 m)
    lat, lon = pond.fence.inclusion_rings[0][0]
    x, y = setup["polygons"][0][0]
    assert abs(t["a"] * lon + t["b"] * lat + t["c"] - x) < 0.5
    assert abs(t["d"] * lon + t["e"] * lat + t["f"] - y) < 0.5
