"""A whole simulated mission on one machine: SITL-like boats, a trash world, the real planner.

Everything real runs as in the field, only on loopback and sped up: MAVLink bytes between the
bridge and the simulated boats, Zenoh between the boats' cameras and the planner. The trash
world (ground truth) feeds only the cameras, the collection under cleaners and the report;
the planner sees detections and nothing else.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, cast

import numpy as np

from bridge import Bridge, distance_m, generate_signing_key, load_signing_key
from policies.base import Policy
from sim.field_world import FieldWorld
from sim.metrics import mse_paper, mse_plain
from sim.sitl.ardupilot import ArduPilotBoat, resolve_ardurover
from sim.sitl.boat import SitlBoat
from sim.sitl.boat_model import BoatParams
from sim.sitl.ports import free_port
from sim.team import Team

from .bus import ZenohBus
from .bus_client import BusConfig, DetectionPublisher, open_session
from .bus_security import BusCredentials, BusSecurity, Role, generate_credentials
from .core import PlannerCore
from .mission import Mission, MissionOptions, MissionResult
from .mission_state import MissionState, MissionStateError, open_run_log
from .site import Site
from .site_policy import site_policy

log = logging.getLogger(__name__)


@dataclass
class SimOptions:
    """A simulated mission's knobs (site seconds are simulated seconds)."""

    out: Path
    speedup: float = 50.0
    seed: int = 0
    steps: int | None = None
    camera_period_s: float = 2.0
    gps_fix_delay_s: float = 20.0
    free_ports: bool = False  # pick free loopback ports instead of the site's (tests)
    resume: bool = False  # continue the mission whose state.npz and log are in ``out``
    secure: bool = True  # Zenoh user/password + ACL (and MAVLink signing): throwaway keys in out
    zenoh_tls: bool = False  # also TLS with a local CA (mTLS) on the planner's endpoint
    autopilot: str = "mock"  # "mock": our SITL-like boats; "ardupilot": real Rover SITL
    ardurover: Path | None = None  # the ardurover binary (default: $TRASHFLEET_ARDUROVER)
    view: Any = None  # a planner.view_server.ViewOptions: serve the live web view (--view)
    forward: tuple[str, ...] = ()  # more ground-station forwards than the site's (--forward)


@dataclass
class SimReport:
    """The outcome of a simulated mission, as written to report.json."""

    site: str
    policy: str
    steps: int
    reason: str
    ptc: float
    mse_paper: float
    mse_plain: float
    total: int
    collected: int
    wall_s: float
    rejected: dict[str, int]
    log: str
    png: str | None = None
    edge: dict[str, Any] = dataclasses.field(default_factory=dict)  # link rejects and drops
    # waypoints not sent, moves blocked (this run): many on a loaded machine at a high
    # speed-up mean the boats fell behind the planner's clock, and the PTC is not the policy's
    shortfalls: dict[str, int] = dataclasses.field(default_factory=dict)

    def summary(self) -> str:
        fell_short = "".join(f"; {n} {what}" for what, n in sorted(self.shortfalls.items()) if n)
        return (f"{self.site}: {self.steps} steps ({self.reason}) in {self.wall_s:.1f} s wall; "
                f"PTC {self.ptc:.1f}% ({self.collected}/{self.total} items), MSE (paper) "
                f"{self.mse_paper:.4f}, MSE plain {self.mse_plain:.5f}{fell_short}; log {self.log}")


def on_free_ports(site: Site) -> tuple[Site, list[str]]:
    """The site with every boat on its own free udpin port, and a free Zenoh endpoint."""
    vehicles = tuple(
        dataclasses.replace(v, mavlink=f"udpin:127.0.0.1:{free_port()}")
        for v in site.vehicles)
    return dataclasses.replace(site, vehicles=vehicles), [f"tcp/127.0.0.1:{free_port()}"]


def _gcs_port(address: str) -> int:
    kind, _, rest = address.partition(":")
    if kind != "udpin":
        raise ValueError(f"simulated boats push to a udpin: address, got '{address}'")
    return int(rest.rsplit(":", 1)[1])


CREDENTIALS_DIR = "credentials"
AUTOPILOTS = ("mock", "ardupilot")
ARDUPILOT_DIR = "ardupilot"  # the real autopilots' working folders, one per boat, in ``out``


class Boat(Protocol):
    """What the simulated fleet needs from a boat, mock or real autopilot."""

    @property
    def position(self) -> tuple[float, float]: ...

    @property
    def link_up(self) -> bool: ...

    async def start(self) -> None: ...

    async def stop(self) -> None: ...


class SimulatedFleet:
    """The boats, their cameras and the trash world of one simulated mission."""

    def __init__(self, site: Site, options: SimOptions, endpoints: list[str],
                 saved: dict[str, np.ndarray] | None = None,
                 credentials: BusCredentials | None = None, signing_key: bytes | None = None):
        """``saved``: a :meth:`snapshot` to go on from (a resumed mission); ``credentials``:
        the mission's Zenoh credentials (each boat's detector then logs in as that boat);
        ``signing_key``: the fleet's MAVLink 2 key (the boats sign and check with it)."""
        self.site, self.options, self.endpoints = site, options, endpoints
        self.credentials, self.signing_key = credentials, signing_key
        self.world = FieldWorld.for_site(site)
        self.world.reset(options.seed)
        self.rng = np.random.default_rng(options.seed + 1)
        self._start_positions: list[tuple[float, float]] | None = None
        if saved:
            self._restore(saved)
        self.boats: list[Boat] = []
        self._task: asyncio.Task | None = None
        self._sessions: list[Any] = []
        self._publishers: list[DetectionPublisher] = []

    async def start(self) -> None:
        """Start the boats (each pushing MAVLink to its site address), their detectors' Zenoh
        sessions and the camera loop."""
        for i, v in enumerate(self.site.vehicles):
            boat = self._make_boat(v, self._start_position(i))
            self.boats.append(boat)  # before start: stop() ends a half-started one too
            await boat.start()
        # the boats' onboard detectors: one Zenoh session each, logged in as that boat
        for v in self.site.vehicles:
            session = await asyncio.to_thread(self.open_client, "boat", v.id)
            self._sessions.append(session)
            self._publishers.append(DetectionPublisher(session, self.site.key_prefix, v.id))
        self._task = asyncio.create_task(self._cameras())

    def _make_boat(self, v: Any, home: tuple[float, float]) -> Boat:
        """Boat ``v`` of the site at ``home``: a mock, or a real ArduPilot Rover SITL."""
        if self.options.autopilot == "ardupilot":
            binary = resolve_ardurover(self.options.ardurover)
            return ArduPilotBoat(binary, v.sysid, home, gcs_port=_gcs_port(v.mavlink),
                                 workdir=Path(self.options.out) / ARDUPILOT_DIR / f"boat-{v.id}",
                                 speedup=self.options.speedup, signing_key=self.signing_key)
        params = BoatParams(cruise_speed_m_s=v.speed_mps,
                            acceptance_radius_m=0.2 * self.site.cell_size_m)
        return SitlBoat(v.sysid, home, gcs_port=_gcs_port(v.mavlink),
                        speedup=self.options.speedup,
                        gps_fix_delay_s=self.options.gps_fix_delay_s, params=params,
                        signing_key=self.signing_key)

    @property
    def detector_runs(self) -> list[str]:
        """Each boat's detector run id now, in site order."""
        return [p.run for p in self._publishers]

    def restart_detector(self, index: int) -> tuple[str, str]:
        """Boat ``index``'s detector software restarts: a new run id, seq from 0 again.
        Returns (old run, new run)."""
        old = self._publishers[index]
        self._publishers[index] = DetectionPublisher(self._sessions[index], self.site.key_prefix,
                                                     self.site.vehicles[index].id)
        old.close()
        return old.run, self._publishers[index].run

    def open_client(self, role: Role = "viewer", vehicle: str | None = None) -> Any:
        """A Zenoh session connected to the planner as ``role`` (blocking; the caller closes
        it). With the mission's credentials it logs in as that role; without, as anyone."""
        security = (None if self.credentials is None
                    else BusSecurity.for_role(self.credentials, role, vehicle=vehicle))
        mode: Literal["client", "peer"] = "client" if security is not None else "peer"
        return open_session(BusConfig(mode=mode, connect=self.endpoints, site=self.site.name,
                                      key_prefix=self.site.key_prefix, security=security))

    async def _cameras(self) -> None:
        """Drift the trash, collect under cleaners and publish each boat's camera frame."""
        period = self.options.camera_period_s / self.options.speedup
        last = time.monotonic()
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            self.world.advance((now - last) * self.options.speedup)
            last = now
            for v, boat, pub in zip(self.site.vehicles, self.boats, self._publishers, strict=True):
                lat, lon = boat.position
                if v.team == Team.CLEANER.label:
                    self.world.collect(lat, lon)
                if boat.link_up:  # out of radio range: no camera frames either
                    pub.publish(self.world.detect(lat, lon, v.camera_radius_m, self.rng))

    def _start_position(self, i: int) -> tuple[float, float]:
        """A boat's deployment cell, or where it was when the mission was stopped. A boat that
        stopped beyond the water area (a hold that coasted past the edge) starts at the nearest
        water cell instead: an autopilot refuses to arm while it breaches its fence."""
        if self._start_positions is None:
            return self._cell_position(*self.site.deploy_cells[i])
        lat, lon = self._start_positions[i]
        if self.site.fence.contains(lat, lon):
            return lat, lon
        moved = self._cell_position(*self.site.geo.nearest_water_cell(lat, lon))
        log.warning("boat %s stopped outside the water area (%.6f, %.6f): it starts at the "
                    "nearest water cell, %.1f m away", self.site.vehicles[i].id, lat, lon,
                    distance_m(lat, lon, *moved))
        return moved

    def _cell_position(self, row: int, col: int) -> tuple[float, float]:
        # cell_to_latlon gives the (lat, lon) pair
        return cast(tuple[float, float], tuple(float(x) for x in self.site.geo.cell_to_latlon(row, col)))

    def snapshot(self) -> dict[str, np.ndarray]:
        """The simulated world for the mission state: trash, camera noise stream, boats."""
        world = {f"world.{k}": v for k, v in self.world.snapshot().items()}
        return {**world, "camera_rng": np.array(json.dumps(self.rng.bit_generator.state)),
                "boat_positions": np.array([b.position for b in self.boats], float),
                "autopilot": np.array(self.options.autopilot)}

    def _restore(self, saved: dict[str, np.ndarray]) -> None:
        self.world.restore({k.removeprefix("world."): v for k, v in saved.items()
                            if k.startswith("world.")})
        self.rng.bit_generator.state = json.loads(str(saved["camera_rng"]))
        self._start_positions = [(float(a), float(b)) for a, b in saved["boat_positions"]]

    def truth(self, _plan: Any) -> dict[str, Any]:
        """Ground truth for the log (the planner never reads it)."""
        counts = self.world.counts()
        cells = np.argwhere(counts > 0)
        return {"collected": self.world.collected, "remaining": self.world.remaining,
                "ptc": round(100.0 * self.world.collected / self.world.total, 3),
                "trash_cells": [[int(r), int(c), int(counts[r, c])] for r, c in cells]}

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for pub in self._publishers:
            pub.close()
        for session in self._sessions:
            await asyncio.to_thread(session.close)
        for boat in self.boats:
            await boat.stop()


async def simulate(site: Site, options: SimOptions, policy: Policy | None = None,
                   on_step: Callable[[Any], None] | None = None,
                   mission_hook: Callable[[Mission, SimulatedFleet], None] | None = None) -> SimReport:
    """Run one simulated mission end to end; writes mission.jsonl, state.npz, report.json and a
    PNG into ``options.out``. With ``options.resume`` it goes on from the state saved there.
    ``options.autopilot`` "ardupilot" flies real ArduPilot Rover SITL boats (working folders
    in ``out/ardupilot``) instead of the mock ones."""
    if options.autopilot not in AUTOPILOTS:
        raise ValueError(f"autopilot must be one of {', '.join(AUTOPILOTS)}, "
                         f"got {options.autopilot!r}")
    if options.autopilot == "ardupilot":
        resolve_ardurover(options.ardurover)  # before anything starts: one clear error
    if options.free_ports:
        site, endpoints = on_free_ports(site)
    else:
        endpoints = list(site.zenoh.listen) or [f"tcp/127.0.0.1:{free_port()}"]
    if options.secure and options.zenoh_tls:
        endpoints = [e.replace("tcp/", "tls/", 1) for e in endpoints]
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    state = MissionState.load(out) if options.resume else None
    if state is not None:
        _check_same_autopilot(state, options.autopilot)
    policy = policy or site_policy(site, seed=options.seed)
    credentials = _mission_credentials(out, site, options) if options.secure else None
    key = _mission_signing_key(out) if options.secure else None
    fleet = SimulatedFleet(site, options, endpoints, saved=state.extras if state else None,
                           credentials=credentials, signing_key=key)
    core = PlannerCore(site, policy)
    bus_config = BusConfig.from_site(site, listen=endpoints, connect=[], **_planner_bus(credentials))
    start = time.monotonic()
    result: MissionResult | None = None
    try:
        with open_run_log(out, state) as mission_log:
            bridge = Bridge(area=site.fence, signing=key, require_signing=key is not None)
            async with ZenohBus.open(bus_config) as bus, bridge, _mission_view(
                    options, site, endpoints, credentials, out):
                for address in dict.fromkeys((*site.forward, *options.forward)):
                    await bridge.add_forward(address)  # the operator's QGroundControl
                try:
                    await fleet.start()  # in the try: a boat that fails to start stops the rest
                    mission = Mission(site, core, bridge, bus, mission_log,
                                      MissionOptions(speedup=options.speedup,
                                                     steps=options.steps, state_dir=out),
                                      observer=fleet.truth, resume=state,
                                      state_extras=fleet.snapshot)
                    mission.on_step = on_step
                    if mission_hook is not None:
                        mission_hook(mission, fleet)
                    result = await mission.run()
                finally:
                    await fleet.stop()
    except BaseException:
        if state is None:
            _drop_empty_log(out)
        raise
    return _report(site, policy, core, fleet, result, out, time.monotonic() - start)


def _mission_view(options: SimOptions, site: Site, endpoints: list[str],
                  credentials: BusCredentials | None, out: Path) -> Any:
    """The operator's web view of this mission (``options.view``), logged in as the viewer;
    a no-op context without it."""
    if options.view is None:
        return contextlib.nullcontext()
    from .view_server import mission_view  # aiohttp only when a view is asked for

    return mission_view(options.view, site, endpoints, credentials, out / "mission.jsonl",
                        options.steps or site.mission_steps)


def _check_same_autopilot(state: MissionState, autopilot: str) -> None:
    """A run goes on with the autopilots it started with (the boats' log, positions and
    timing belong to them): MissionStateError naming the flag otherwise."""
    saved = str(state.extras["autopilot"]) if "autopilot" in state.extras else "mock"
    if saved != autopilot:
        raise MissionStateError(f"this run flew {saved} boats: resume it with --autopilot "
                                f"{saved} (not {autopilot})")


def _drop_empty_log(out: Path) -> None:
    """Remove the new mission's log if nothing was written to it: a mission that never
    started (a Zenoh port in use, an autopilot that would not boot) leaves no log behind, so
    the same ``--out`` can be used again."""
    path = out / "mission.jsonl"
    with contextlib.suppress(OSError):
        if path.stat().st_size == 0:
            path.unlink()


def _mission_credentials(out: Path, site: Site, options: SimOptions) -> BusCredentials:
    """Throwaway Zenoh credentials in ``out/credentials`` (kept for a resume, so a viewer's
    login stays valid)."""
    index = out / CREDENTIALS_DIR / "credentials.json"
    if index.is_file():
        return BusCredentials.load(index)
    return generate_credentials(out / CREDENTIALS_DIR, site.key_prefix, site.vehicle_ids,
                                tls=options.zenoh_tls)


def _mission_signing_key(out: Path) -> bytes:
    """The simulated fleet's throwaway MAVLink 2 key, ``out/credentials/mavlink.key``."""
    path = out / CREDENTIALS_DIR / "mavlink.key"
    if path.is_file():
        return load_signing_key(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return generate_signing_key(path)


def _planner_bus(credentials: BusCredentials | None) -> dict[str, Any]:
    """BusConfig overrides for the planner: the router that enforces the ACL, when secured."""
    if credentials is None:
        return {}
    return {"mode": "router", "security": BusSecurity.for_role(credentials, "planner")}


def _report(site: Site, policy: Policy, core: PlannerCore, fleet: SimulatedFleet,
            result: MissionResult, out: Path, wall_s: float) -> SimReport:
    from .report import render_mission

    truth = fleet.world.counts()
    model = core.belief.model[0, :-1].reshape(truth.shape)
    world = fleet.world
    report = SimReport(
        site=site.name, policy=policy.name, steps=result.steps, reason=result.reason,
        ptc=100.0 * world.collected / world.total, mse_paper=float(mse_paper(truth, model)),
        mse_plain=float(mse_plain(truth, model)), total=world.total, collected=world.collected,
        wall_s=wall_s, rejected=dict(result.rejected), log=str(out / "mission.jsonl"),
        edge=result.edge, shortfalls=dict(result.shortfalls),
    )
    report.png = str(render_mission(out / "mission.jsonl", out / "mission.png", site=site))
    (out / "report.json").write_text(json.dumps(dataclasses.asdict(report), indent=2) + "\n")
    return report
