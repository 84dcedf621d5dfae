"""The asyncio mission service: boats through the bridge, the shared model on Zenoh, policies in between.

Start: connect every boat, set the autopilot parameters the mission depends on
(``planner.autopilot_setup``: fence type and action, speed, waypoint radius; the originals are
logged), upload the geofence, GUIDED, wait until each is ready, arm, GUIDED again. Then
each step: read positions, fuse the detections received since the last step (each boat's
latest camera frame) into the shared belief, publish the model, let the team policies choose
one move per boat (``PlannerCore``), send the waypoints, publish the plan and fleet state, and
wait until the boats arrive or the step timeout passes, log the step and save the mission state
(``planner.mission_state``) so that a killed planner can resume. At the end hold (or return
home, per the site), and write the log's end record. A boat whose link drops is left out of
planning (its node freed) until it returns.

End states are honest: ``completed``; ``cancelled (SIGINT)`` / ``cancelled (SIGTERM)`` (the
command line turns both signals into a cancellation); ``error: <what>`` for any exception,
including a bridge background task that died. Every one holds the boats still under planner
control (an error returns them home only where the site says ``return_home_on_error``) and
writes the end record with the rejected and dropped counts.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bridge import Bridge, BridgeError, CommandRefused, ModeError, Vehicle, distance_m
from sim.detection import Detection

from . import autopilot_setup
from .bus import ZenohBus
from .core import PlannerCore, StepPlan
from .messages import FleetMsg, GridInfo, ModelMsg, PlanMsg, PlanTarget, Run, VehicleStatus
from .mission_log import MissionLog
from .mission_state import MissionState, MissionStateError, model_digest
from .site import Site
from .site_grid import ARRIVAL_CELLS

log = logging.getLogger(__name__)

BLOCKED_MOVES_KEY = "planner.blocked_moves"  # in the state's extras: kept across a resume

StepObserver = Callable[[StepPlan], dict[str, Any]]
StateExtras = Callable[[], dict[str, Any]]
# Modes the planner takes a boat back from (GUIDED again after a link loss); never RTL,
# MANUAL or AUTO, which mean a failsafe or a person has the boat.
REJOIN_MODES = ("GUIDED", "HOLD", "LOITER")
MIN_READY_WALL_S = 30.0  # wall seconds a boat gets to become ready and arm, whatever the speed-up


@dataclass
class MissionOptions:
    """Timing of a mission. Durations are the site's (autopilot) seconds; ``speedup`` is how
    many of them pass per wall second (1 with real boats, e.g. 50 with simulated ones)."""

    speedup: float = 1.0
    steps: int | None = None  # default: the site's mission length
    arrive_fraction: float = ARRIVAL_CELLS  # a boat has arrived within this share of a cell
    connect_timeout_s: float = 30.0  # wall seconds to hear every boat
    ready_timeout_s: float = 120.0  # autopilot seconds until each boat can arm
    poll_s: float = 0.02  # wall seconds between arrival checks
    state_dir: Path | None = None  # where state.npz goes each step (None: not saved)


@dataclass
class MissionResult:
    steps: int
    reason: str
    wall_s: float
    rejected: Counter = field(default_factory=Counter)
    last_plan: StepPlan | None = None
    edge: dict[str, Any] = field(default_factory=dict)  # rejected/dropped at the links
    # what the fleet did not do as planned, this run: "waypoints not sent", "moves blocked"
    shortfalls: Counter = field(default_factory=Counter)


class Mission:
    """One mission on one site."""

    def __init__(self, site: Site, core: PlannerCore, bridge: Bridge, bus: ZenohBus,
                 mission_log: MissionLog, options: MissionOptions | None = None,
                 observer: StepObserver | None = None, *, resume: MissionState | None = None,
                 state_extras: StateExtras | None = None):
        """``resume``: the state a killed or stopped run saved (its belief is restored into
        ``core`` here and the mission goes on from its next step); ``state_extras``: more
        arrays to save with each step's state (a simulated world)."""
        self.site, self.core, self.bridge, self.bus = site, core, bridge, bus
        self.log, self.options = mission_log, options or MissionOptions()
        self.observer = observer  # simulated missions add ground truth to the log; never read here
        self.state_extras = state_extras
        self.run_id = Run.new()
        self.grid_info = GridInfo.from_site_grid(site.geo)
        self.vehicles: dict[int, Vehicle] = {}
        self.rejected: Counter = Counter()
        self.shortfalls: Counter = Counter()  # MissionResult.shortfalls
        self._armed_by_us: set[int] = set()  # sysids this mission armed
        self._flying: set[int] = set()  # sysids that reached GUIDED under this mission
        self.resumed_from = resume
        self.runs = [*(resume.runs if resume else []), {"id": self.run_id.id,
                                                        "started": self.run_id.started}]
        self.steps_done = resume.steps_done if resume else 0
        # each boat's autopilot parameters as the first run found them (vehicle id -> name ->
        # value): a resumed run reads back its own settings, so it keeps the first run's
        self.autopilot_originals: dict[str, dict[str, float]] = {}
        if resume is not None:
            resume.check_site(site.name, list(site.vehicle_ids))
            self.autopilot_originals = resume.autopilot_originals()
            resume.restore_belief(core.belief)
            if BLOCKED_MOVES_KEY in resume.extras:
                try:
                    core.restore_blocked_moves(resume.extras[BLOCKED_MOVES_KEY])
                except ValueError as exc:
                    raise MissionStateError(f"the saved state's {exc}") from None
            core.step = resume.steps_done
            self.rejected.update(resume.rejected)
        self.on_step: Callable[[StepPlan], None] | None = None

    # -- start -----------------------------------------------------------------------------------
    async def connect(self) -> None:
        """Open each distinct MAVLink address and wait for every boat's heartbeat."""
        for address in dict.fromkeys(v.mavlink for v in self.site.vehicles):
            await self.bridge.add_link(address)
        found = await self.bridge.wait_vehicles([v.sysid for v in self.site.vehicles],
                                                timeout=self.options.connect_timeout_s)
        self.vehicles = {v.index: boat for v, boat in zip(self.site.vehicles, found, strict=True)}

    async def prepare(self) -> None:
        """Geofence, GUIDED, ready to arm, arm, GUIDED confirmed, on every boat at once.

        The mode comes first: ArduPilot takes any mode while disarmed, but an armed boat enters
        GUIDED only once its position estimate uses GPS, ~20 s after its pre-arm checks pass;
        arming first left boats armed in MANUAL. Every step is retried while the autopilot
        refuses, up to the ready timeout. A boat that is armed already (a resumed mission) is
        not armed again."""
        fence = self.site.fence
        # a sped-up autopilot boots faster, but its acks still cross a real (busy) link
        ready_s = max(self.options.ready_timeout_s / self.options.speedup, MIN_READY_WALL_S)

        async def one(boat: Vehicle) -> None:
            deadline = asyncio.get_running_loop().time() + ready_s
            speed_changed = await self._configure_autopilot(boat)
            if speed_changed and boat.state.armed and boat.state.mode == "GUIDED":
                await boat.hold()  # Rover takes a new WP_SPEED on entering GUIDED (again below)
            await boat.upload_fence(fence.inclusion_rings[0], exclusions=fence.exclusion_rings)
            if not boat.state.armed:
                await _until_accepted(lambda: boat.set_mode("GUIDED"), deadline)
                await boat.wait_ready_to_arm(timeout=_left(deadline))
                self._armed_by_us.add(boat.sysid)
                await boat.arm(timeout=_left(deadline))
            await _until_accepted(lambda: boat.set_mode("GUIDED"), deadline)
            self._flying.add(boat.sysid)
            if boat.is_px4:  # no common speed parameter: PX4 takes DO_CHANGE_SPEED
                await _try_speed(boat, self._vehicle_of(boat).speed_mps)

        await asyncio.gather(*(one(b) for b in self.vehicles.values()))

    def _vehicle_of(self, boat: Vehicle):
        return next(v for v in self.site.vehicles if v.sysid == boat.sysid)

    async def _configure_autopilot(self, boat: Vehicle) -> bool:
        """Set (and read back) what the mission needs in ``boat``'s parameters; log them.
        Returns whether its speed changed."""
        vehicle = self._vehicle_of(boat)
        arrival_m = self.options.arrive_fraction * self.site.cell_size_m
        settings = autopilot_setup.settings_for(boat, vehicle.speed_mps, arrival_m,
                                                self.site.config.autopilot.fence_action)
        changes = await autopilot_setup.configure(boat, settings)
        originals = self.autopilot_originals.setdefault(vehicle.id, {})
        for change in changes:
            originals.setdefault(change.name, change.was)
        self.log.autopilot(vehicle=vehicle.id, sysid=boat.sysid, event="configured",
                           params={c.name: c.record() for c in changes})
        return any(c.name in autopilot_setup.SPEED_PARAMS and c.was != c.now for c in changes)

    async def _restore_autopilot(self, boat: Vehicle) -> None:
        """Put back the parameters the mission changed (the site's ``restore_params``)."""
        vehicle = self._vehicle_of(boat)
        originals = self.autopilot_originals.get(vehicle.id, {})
        await autopilot_setup.restore(boat, originals)
        self.log.autopilot(vehicle=vehicle.id, sysid=boat.sysid, event="restored",
                           params=dict(originals))

    # -- the loop --------------------------------------------------------------------------------
    async def run(self) -> MissionResult:
        """Connect, prepare and fly every step; always ends with boats told to hold (or to
        return) and an end record, whatever stopped it (see the module doc)."""
        start = time.monotonic()
        steps = self.options.steps or self.site.mission_steps
        self._write_start(steps)
        reason, plan = "completed", None
        try:
            plan = await self._until_bridge_fails(self._fly(steps))
        except asyncio.CancelledError as exc:
            reason = f"cancelled ({exc.args[0]})" if exc.args and exc.args[0] else "cancelled"
            raise
        except BaseException as exc:
            reason = f"error: {_describe(exc)}"
            # A bridge error (a port in use, a boat that never answered) is the caller's to
            # report in one line; anything else is a bug and gets its traceback here.
            expected = isinstance(exc, BridgeError)
            log.log(logging.INFO if expected else logging.ERROR, "mission ended by an error: %s",
                    _describe(exc), exc_info=not expected)
            raise
        finally:
            await self._finish(reason)
            self.log.end(reason=reason, steps=self.steps_done,
                         wall_s=round(time.monotonic() - start, 3),
                         rejected=dict(self.rejected), edge=self.edge_counts())
        return MissionResult(self.steps_done, reason, time.monotonic() - start, self.rejected,
                             plan, self.edge_counts(), self.shortfalls)

    async def _fly(self, steps: int) -> StepPlan | None:
        await self.connect()
        await self.prepare()
        plan = None
        while self.steps_done < steps:
            plan = await self.step()
        return plan

    async def _until_bridge_fails(self, flight: Any) -> Any:
        """Run ``flight``; if a bridge background task dies first, stop it and raise the
        bridge's BackgroundTaskFailed: flying on with a dead watchdog or heartbeat would be
        flying blind."""
        flying = asyncio.ensure_future(flight)
        failed = asyncio.ensure_future(self.bridge.wait_failure())
        try:
            await asyncio.wait({flying, failed}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (flying, failed):
                if not task.done():
                    task.cancel()
            # a cancelled flight still runs its cleanup before we hold the boats
            await asyncio.gather(flying, failed, return_exceptions=True)
        if flying.done() and not flying.cancelled():
            return flying.result()
        exc = failed.exception()
        assert exc is not None  # wait_failure ends only by raising BackgroundTaskFailed
        raise exc

    async def step(self) -> StepPlan:
        """One planning step, start to arrival, logged and saved."""
        planned = time.time()
        present = np.array([self._plannable(self.vehicles[i]) for i in range(len(self.site.vehicles))])
        latlon = self._positions()
        frames = self._drain_detections()
        plan = self.core.plan(latlon, present, frames)
        self.rejected.update(plan.rejected)
        version = self.steps_done + 1  # one model version per step, across resumes too
        self.bus.publish_model(self._model_msg(plan, version))
        self._log_blocked(plan)
        sent = await self._send_waypoints(plan)
        self.core.note_sent(plan, sent)
        self.bus.publish_plan(self._plan_msg(plan, version))
        self.bus.publish_fleet(self._fleet_msg(plan, version))
        arrived = await self._wait_arrival(plan, sent)
        self._write_step(plan, version, frames, sent, arrived, planned)
        self.steps_done += 1
        self._save_state()
        if self.on_step is not None:
            self.on_step(plan)
        return plan

    def _log_blocked(self, plan: StepPlan) -> None:
        w = self.core.grid.shape[1]
        self.shortfalls["moves blocked"] += len(plan.blocked)
        for agent, cell, target in plan.blocked:
            log.warning("boat %s could not sail from node %s to %s (still there a step later): "
                        "that move is not offered to it again", self.site.vehicles[agent].id,
                        divmod(cell, w), divmod(target, w))

    def edge_counts(self) -> dict[str, Any]:
        """What the links refused or dropped so far: MAVLink (bridge) and Zenoh (bus)."""
        return {"mavlink_rejected": dict(self.bridge.rejected),
                "zenoh_rejected": dict(self.bus.rejected),
                # frames replaced by a newer one of the same boat before a step fused them:
                # normal (cameras send several frames a step), a flood shows as a jump
                "detections_superseded": int(self.bus.dropped)}

    def _save_state(self) -> None:
        if self.options.state_dir is None:
            return
        extras = self.state_extras() if self.state_extras is not None else {}
        extras[BLOCKED_MOVES_KEY] = np.array(self.core.blocked_moves, np.int64).reshape(-1, 3)
        MissionState.capture(
            self.core.belief, steps_done=self.steps_done, runs=self.runs,
            log_bytes=self.log.bytes_written, rejected=Counter(self.rejected), extras=extras,
            meta={"site": self.site.name, "shape": list(self.core.grid.shape),
                  "vehicles": list(self.site.vehicle_ids),
                  "autopilot_originals": self.autopilot_originals},
        ).save(self.options.state_dir)

    def _positions(self) -> np.ndarray:
        """(N, 2) last known lat/lon of every boat (its home cell if none was ever heard)."""
        out = np.empty((len(self.site.vehicles), 2))
        for i in range(len(self.site.vehicles)):
            s = self.vehicles[i].state
            if s.has_position:
                out[i] = (s.lat, s.lon)
            else:
                r, c = self.site.deploy_cells[i % len(self.site.deploy_cells)]
                out[i] = self.site.geo.cell_to_latlon(r, c)
        return out

    def _drain_detections(self) -> dict[int, list[Detection]]:
        """Each boat's frame to fuse this step: its newest accepted one since the last step.
        The bus's detection inbox applies the acceptance rules (docs/zenoh.md); what it
        refuses is counted there (``edge_counts``), not again here."""
        index = {v.id: v.index for v in self.site.vehicles}
        self.bus.expect_vehicles(index)  # idempotent: frames of other ids are refused
        frames = self.bus.take_step_frames()
        out: dict[int, list[Detection]] = {}
        for vehicle, msg in frames.items():
            if vehicle not in index:  # cannot happen after expect_vehicles; kept as a guard
                self.rejected["unknown vehicle"] += 1
                continue
            out[index[vehicle]] = [Detection(d.lat, d.lon, d.confidence) for d in msg.detections]
        return out

    async def _send_waypoints(self, plan: StepPlan) -> np.ndarray:
        """Send each present boat its target; a boat that fails is logged, the rest go on."""
        async def one(i: int) -> bool:
            boat = self.vehicles[i]
            try:
                if boat.state.mode != "GUIDED":
                    await self._rejoin(boat)
                lat, lon = plan.target_latlon[i]
                await boat.goto(float(lat), float(lon))
                return True
            except BridgeError as exc:
                log.warning("boat %s: waypoint not sent: %s", self.site.vehicles[i].id, exc)
                self.shortfalls["waypoints not sent"] += 1
                return False

        idx = [i for i in range(len(plan.present)) if plan.present[i]]
        ok = await asyncio.gather(*(one(i) for i in idx))
        sent = np.zeros(len(plan.present), bool)
        sent[idx] = ok
        return sent

    @staticmethod
    def _plannable(boat: Vehicle) -> bool:
        """Link up, armed, and in a mode the planner may take over from. A boat an operator
        switched to MANUAL, or a failsafe sent home (RTL), or that was disarmed, stays out of
        planning: overriding it could lose the boat."""
        s = boat.state
        return not boat.lost and s.armed and s.mode in REJOIN_MODES

    async def _rejoin(self, boat: Vehicle) -> None:
        """A boat back from a link loss holding (or loitering) is put in GUIDED again."""
        await boat.set_mode("GUIDED")

    async def _wait_arrival(self, plan: StepPlan, sent: np.ndarray) -> bool:
        """Until every boat that got a waypoint is near it, or the step timeout passes."""
        radius = self.options.arrive_fraction * self.site.cell_size_m
        deadline = time.monotonic() + self.site.step_timeout_s / self.options.speedup
        while time.monotonic() < deadline:
            if all(self._near(int(i), plan, radius) for i in np.flatnonzero(sent)):
                return True
            await asyncio.sleep(self.options.poll_s)
        return False

    def _near(self, i: int, plan: StepPlan, radius: float) -> bool:
        boat = self.vehicles[i]
        s = boat.state
        if boat.lost or s.lat is None:
            return True  # nothing to wait for: it is out of the plan from the next step
        assert s.lon is not None  # a position report sets lat and lon together
        return distance_m(s.lat, s.lon, *plan.target_latlon[i]) <= radius

    async def _finish(self, reason: str) -> None:
        """Hold (or return home) every boat still under planner control; never raises. A boat
        a person or a failsafe took (MANUAL, RTL, AUTO) keeps the mode it is in. Boats go
        home only after a completed mission (``return_home``) or, where the site asks for it
        (``return_home_on_error``), after an error; a cancelled mission always holds."""
        mission = self.site.config.mission
        home = ((reason == "completed" and mission.return_home)
                or (reason.startswith("error") and mission.return_home_on_error))

        restore = self.site.config.autopilot.restore_params

        async def one(boat: Vehicle) -> None:
            with contextlib.suppress(BridgeError, asyncio.TimeoutError):
                await asyncio.wait_for(boat.return_to_launch() if home else boat.hold(), 5.0)
            if restore:
                await self._restore_quietly(boat)

        boats = [b for b in self.vehicles.values() if self._plannable(b)]
        # armed by us but never flown (the start failed half-way): not a person's boat
        stranded = [b for b in self.vehicles.values() if b.sysid in self._armed_by_us
                    and b.sysid not in self._flying and b.state.armed and b not in boats]
        jobs = [*(one(b) for b in boats), *(_hold_or_disarm(b) for b in stranded)]
        if jobs:
            await asyncio.shield(asyncio.gather(*jobs))

    async def _restore_quietly(self, boat: Vehicle) -> None:
        try:
            await asyncio.wait_for(self._restore_autopilot(boat), 10.0)
        except (TimeoutError, BridgeError) as exc:
            log.warning("system %d: parameters not restored: %s", boat.sysid, _describe(exc))

    # -- messages and log --------------------------------------------------------------------------
    def _model_msg(self, plan: StepPlan, version: int) -> ModelMsg:
        h, w = self.core.grid.shape
        return ModelMsg.build(run=self.run_id, version=version, step=plan.step,
                              site=self.site.name, grid=self.grid_info,
                              counts=self.core.belief.model[0, :-1].reshape(h, w),
                              coverage=self.core.belief.coverage[0, :-1].reshape(h, w))

    def _plan_msg(self, plan: StepPlan, version: int) -> PlanMsg:
        w = self.core.grid.shape[1]
        targets = [
            PlanTarget(vehicle=v.id, team=v.team, node=list(divmod(int(plan.targets[v.index]), w)),
                       lat=float(plan.target_latlon[v.index, 0]),
                       lon=float(plan.target_latlon[v.index, 1]))
            for v in self.site.vehicles if plan.present[v.index]
        ]
        return PlanMsg.build(run=self.run_id, version=version, step=plan.step, targets=targets)

    def _fleet_msg(self, plan: StepPlan, version: int) -> FleetMsg:
        w = self.core.grid.shape[1]
        statuses = []
        for v in self.site.vehicles:
            boat = self.vehicles[v.index]
            s = boat.state
            statuses.append(VehicleStatus(
                vehicle=v.id, team=v.team, connected=not boat.lost, lost=bool(boat.lost),
                lat=s.lat, lon=s.lon, node=list(divmod(int(plan.cells[v.index]), w)),
                mode=s.mode, armed=s.armed, battery=_battery(s)))
        return FleetMsg.build(run=self.run_id, version=version, step=plan.step, vehicles=statuses)

    def _write_start(self, steps: int) -> None:
        """The header of a new log, or a resume record in a continued one."""
        if self.resumed_from is not None:
            self.log.resumed(run=self.run_id.id, started=self.run_id.started,
                             from_step=self.steps_done, version=self.steps_done, steps=steps,
                             model_digest=model_digest(self.core.belief),
                             runs=[r["id"] for r in self.runs])
            return
        grid = self.core.grid
        self.log.header(
            site=self.site.name, site_file=str(self.site.path.resolve()), run=self.run_id.id,
            started=self.run_id.started, steps=steps, cell_size_m=self.site.cell_size_m,
            shape=list(grid.shape), mask=["".join("1" if x else "0" for x in row) for row in grid.mask],
            vehicles=[{"id": v.id, "team": v.team, "sysid": v.sysid} for v in self.site.vehicles],
            policy=self.core.policy.name,
        )

    def _write_step(self, plan: StepPlan, version: int, frames: dict, sent: np.ndarray,
                    arrived: bool, planned: float) -> None:
        w = self.core.grid.shape[1]
        truth = self.observer(plan) if self.observer is not None else {}
        self.log.step(
            step=plan.step, planned=round(planned, 3), stamp=time.time(), version=version,
            positions=self._positions().round(7).tolist(),
            nodes=[list(divmod(int(c), w)) for c in plan.cells],
            targets=[list(divmod(int(c), w)) for c in plan.targets],
            present=plan.present.tolist(), sent=sent.tolist(), arrived=arrived,
            detections={self.site.vehicles[i].id: len(d) for i, d in frames.items()},
            accepted=plan.accepted, rejected=dict(plan.rejected),
            model_total=int(self.core.belief.model[0, :-1].sum()),
            model_digest=model_digest(self.core.belief), run=self.run_id.id,
            edge=self.edge_counts(), **truth,
        )


def _battery(state: Any) -> float | None:
    pct = state.battery_remaining_pct
    return None if pct is None or pct < 0 else float(pct)


async def _until_accepted(change: Callable[[], Any], deadline: float,
                          retry_s: float = 0.5) -> None:
    """Await ``change()`` until the autopilot accepts it; a refusal (pre-arm, EKF not using
    GPS yet) is retried until ``deadline`` (loop time), then raised."""
    loop = asyncio.get_running_loop()
    while True:
        try:
            return await change()
        except (CommandRefused, ModeError):
            if loop.time() + retry_s >= deadline:
                raise
        await asyncio.sleep(retry_s)


async def _try_speed(boat: Vehicle, speed_mps: float) -> None:
    """DO_CHANGE_SPEED where the autopilot takes it; a refusal is logged, not fatal."""
    try:
        await boat.set_speed(speed_mps)
    except BridgeError as exc:
        log.warning("system %d kept its own cruise speed: %s", boat.sysid, _describe(exc))


def _left(deadline: float, floor_s: float = 1.0) -> float:
    """Seconds to ``deadline`` (loop time), at least ``floor_s``."""
    return max(floor_s, deadline - asyncio.get_running_loop().time())


async def _hold_or_disarm(boat: Vehicle) -> None:
    """A boat armed by us that never got to fly: hold it, or disarm it where it cannot hold
    (no position estimate yet); never leave it armed in MANUAL. Never raises."""
    with contextlib.suppress(BridgeError, asyncio.TimeoutError):
        await asyncio.wait_for(boat.hold(), 5.0)
        return
    with contextlib.suppress(BridgeError, asyncio.TimeoutError):
        await asyncio.wait_for(boat.disarm(), 5.0)


def _describe(exc: BaseException | None) -> str:
    """One line for an end record: the exception's type and message."""
    if exc is None:
        return "unknown failure"
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
