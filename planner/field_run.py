"""``trashfleet run``: the same planner and mission loop against real vehicles, no simulation."""

from __future__ import annotations

from pathlib import Path

from bridge import Bridge

from .bus import ZenohBus
from .bus_client import BusConfig
from .bus_security import planner_security
from .core import PlannerCore
from .mission import Mission, MissionOptions, MissionResult
from .mission_state import MissionState, open_run_log
from .site import Site
from .site_policy import site_policy


async def run_mission(site: Site, out: Path, steps: int | None = None,
                      speedup: float = 1.0, resume: bool = False) -> MissionResult:
    """Fly a mission with the boats and Zenoh endpoints of the site's config (``speedup`` is
    for autopilots that run faster than real time, such as SITL; 1 for real boats). With
    ``resume`` it goes on from the state a killed or stopped run saved in ``out``: the boats
    are rejoined where they are and the log is continued."""
    out.mkdir(parents=True, exist_ok=True)
    state = MissionState.load(out) if resume else None
    core = PlannerCore(site, site_policy(site))
    with open_run_log(out, state) as mission_log:
        bus_config = BusConfig.from_site(site, security=planner_security(site))
        bridge = Bridge(area=site.fence, signing=site.signing_keys or None,
                        require_signing=site.require_signing)
        async with ZenohBus.open(bus_config) as bus, bridge:
            for address in site.forward:  # the operator's QGroundControl / MAVProxy
                await bridge.add_forward(address)
            options = MissionOptions(steps=steps, speedup=speedup, state_dir=out)
            mission = Mission(site, core, bridge, bus, mission_log, options, resume=state)
            return await mission.run()
