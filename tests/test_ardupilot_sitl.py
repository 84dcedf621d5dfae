"""Against the real autopilot: ArduPilot Rover SITL (../shared/sitl/ardurover, loopback only).

Freshly booted boats go through `trashfleet run`'s start-up (GUIDED first, then arm, each
retried while ArduPilot refuses) and fly a short mission; afterwards they hold position in
LOITER. Skips, saying why, where the binary is absent (a user's machine).
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
from pathlib import Path

import pytest

from bridge import Bridge, distance_m
from planner.field_run import run_mission
from planner.mission_log import read_log
from planner.site import load_site

SITL = Path(__file__).resolve().parents[2] / "shared" / "sitl"
POND = Path(__file__).parent / "fixtures_site" / "mission_pond.yaml"
SPEEDUP = 10.0


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def two_boat_pond(tmp_path):
    """The test pond with its two scouts, each on a free udpin port, 3 steps."""
    text = "\n".join(line for line in POND.read_text().splitlines() if "cleaner-" not in line)
    for old in ("14650", "14660"):
        text = text.replace(f"udpin:127.0.0.1:{old}",
                            f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}")
    text = text.replace('endpoints: ["tcp/127.0.0.1:7457"]',
                        f'listen: ["tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]')
    (tmp_path / "site.yaml").write_text(text.replace("steps: 40", "steps: 3"))
    return load_site(tmp_path / "site.yaml")


@pytest.fixture
def fresh_ardupilot_boats(two_boat_pond, tmp_path):
    """One real ArduPilot motorboat per site vehicle, booting now at its deployment cell,
    pushing MAVLink to the site's udpin port (SITL's --serial0 udpclient)."""
    binary = SITL / "ardurover"
    if not binary.is_file():
        pytest.skip("needs ../shared/sitl/ardurover (ArduPilot Rover SITL; absent on a user's "
                    "machine)")
    procs = []
    for i, v in enumerate(two_boat_pond.vehicles):
        folder = tmp_path / f"boat{i}"
        folder.mkdir()
        (folder / "id.parm").write_text(f"MAV_SYSID {v.sysid}\n")
        lat, lon = two_boat_pond.geo.cell_to_latlon(*two_boat_pond.deploy_cells[i])
        port = v.mavlink.rsplit(":", 1)[1]
        procs.append(subprocess.Popen(
            [str(binary), "--model", "motorboat", "--speedup", str(SPEEDUP),
             "--home", f"{lat},{lon},0,0", "-I", str(i), "--serial0",
             f"udpclient:127.0.0.1:{port}", "--defaults",
             f"{SITL}/params/rover.parm,{SITL}/params/motorboat.parm,{folder}/id.parm"],
            cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    yield two_boat_pond
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.wait(10)


async def test_freshly_booted_ardupilot_boats_start_fly_and_hold_position(fresh_ardupilot_boats,
                                                                         tmp_path):
    site = fresh_ardupilot_boats
    async with asyncio.timeout(90):
        result = await run_mission(site, tmp_path / "run", steps=3, speedup=SPEEDUP)
        assert result.reason == "completed" and result.steps == 3
        log = read_log(tmp_path / "run" / "mission.jsonl")
        assert all(all(s["sent"]) for s in log.steps)
        # afterwards: armed, in LOITER, and staying put (HOLD drifts ~0.2 m/s on ArduPilot)
        async with Bridge() as bridge:
            for v in site.vehicles:
                await bridge.add_link(v.mavlink)
            boats = await bridge.wait_vehicles([v.sysid for v in site.vehicles], timeout=10)
            await asyncio.sleep(1.0)
            start = [(b.state.lat, b.state.lon) for b in boats]
            await asyncio.sleep(60 / SPEEDUP)  # a simulated minute
            for boat, (lat, lon) in zip(boats, start, strict=True):
                assert boat.state.armed and boat.state.mode == "LOITER"
                assert distance_m(lat, lon, boat.state.lat, boat.state.lon) < 5.0
