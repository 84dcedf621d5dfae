"""What the operator's web view shows, built from bus messages or a mission log (no I/O here).

:class:`Projector` puts lat/lon on the drawing: metres east (``x``) and south (``y``) of the
grid's north-west corner, in the grid's own UTM zone, so a cell ``(row, col)`` is the square
``[col * s, (col + 1) * s] x [row * s, (row + 1) * s]`` and boats, targets and the water
polygon land exactly where the planner puts them. :class:`ViewState` keeps the latest of each
topic as the JSON the browser reads (one message per topic, so a late page gets everything at
once) and :class:`AlertTracker` turns changes in the fleet state into alerts.

The browser's messages (``type`` first):

* ``setup``: mode (``live`` / ``replay``), site, grid (shape, cell size, water mask when known),
  ``polygons`` and ``holes`` (rings of ``[x, y]``), ``tiles`` (how to place local XYZ tiles, or
  null), ``steps`` (the mission length when known);
* ``model``: step, version, counts, coverage, total (the belief heatmap);
* ``plan``: step, targets ``[{vehicle, team, node, x, y}]``;
* ``fleet``: step, boats ``[{vehicle, team, x, y, lat, lon, heading, trail, connected, lost, mode,
  armed, battery, node}]``;
* ``progress``: step, steps, ptc (null when unknown), collected, rejected;
* ``alerts``: the most recent alerts, newest last;
* ``replay``: every frame of a logged mission (the page plays them itself).
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from pyproj import Transformer

from planner.messages import FleetMsg, GridInfo, ModelMsg, PlanMsg

TRAIL_POINTS = 600  # per boat; a 150-step mission fits whole, a long one keeps its recent part
MAX_ALERTS = 100
# Modes that mean the planner no longer has the boat (planner/mission.py leaves it alone):
# a person on the sticks or a ground station's mission (MANUAL, ACRO, STEERING, AUTO) or a
# failsafe sending it home (RTL, SMART_RTL).
PERSON_MODES = frozenset({"MANUAL", "ACRO", "STEERING", "AUTO"})
HOME_MODES = frozenset({"RTL", "SMART_RTL"})


class Projector:
    """lat/lon -> drawing metres (x east, y south of the grid's north-west corner)."""

    def __init__(self, grid: GridInfo):
        """From the grid geometry every model carries (or a site's, :meth:`GridInfo.from_site_grid`)."""
        self.grid = grid
        self._to_utm = Transformer.from_crs("EPSG:4326", f"EPSG:{grid.epsg}", always_xy=True)
        self._to_lonlat = Transformer.from_crs(f"EPSG:{grid.epsg}", "EPSG:4326", always_xy=True)

    def xy(self, lat: float, lon: float) -> tuple[float, float]:
        """The drawing position of (lat, lon), rounded to centimetres."""
        e, n = self._to_utm.transform(lon, lat)
        return (round(e - self.grid.origin_easting, 2), round(self.grid.origin_northing - n, 2))

    def ring(self, points: Iterable[tuple[float, float]]) -> list[list[float]]:
        """A ring of (lat, lon) as drawing points."""
        return [list(self.xy(lat, lon)) for lat, lon in points]

    def cell_centre(self, row: int, col: int) -> tuple[float, float]:
        s = self.grid.cell_size_m
        return ((col + 0.5) * s, (row + 0.5) * s)

    def tile_transform(self) -> dict[str, float]:
        """The affine map lon/lat -> drawing metres at the grid's centre (for placing local
        map tiles, which are in web mercator): ``x = a*lon + b*lat + c``, ``y = d*lon + e*lat
        + f``. Over a harbour (a few km) it is within centimetres of the exact projection; the
        page does the tiles' own mercator maths."""
        h, w = self.grid.shape
        s = self.grid.cell_size_m
        cx, cy = w * s / 2, h * s / 2
        lon0, lat0 = self._to_lonlat.transform(self.grid.origin_easting + cx,
                                                self.grid.origin_northing - cy)
        d = 1e-3  # degrees: ~100 m, small enough that the map is linear to well under 1 cm
        x0, y0 = self.xy(lat0, lon0)
        x1, y1 = self.xy(lat0, lon0 + d)
        x2, y2 = self.xy(lat0 + d, lon0)
        a, dd = (x1 - x0) / d, (y1 - y0) / d
        b, e = (x2 - x0) / d, (y2 - y0) / d
        return {"a": a, "b": b, "c": x0 - a * lon0 - b * lat0,
                "d": dd, "e": e, "f": y0 - dd * lon0 - e * lat0}


def heading_deg(trail: Sequence[Sequence[float]]) -> float | None:
    """Course over ground from the last two distinct trail points, degrees from north
    clockwise (FleetMsg carries no heading: the track is what the planner knows)."""
    last = trail[-1] if trail else None
    for prev in reversed(trail[:-1]):
        assert last is not None
        dx, dy = last[0] - prev[0], last[1] - prev[1]
        if math.hypot(dx, dy) > 0.05:  # under 5 cm is GPS noise, not a course
            return round(math.degrees(math.atan2(dx, -dy)) % 360.0, 1)
    return None


@dataclass
class Alert:
    """One thing an operator should notice."""

    kind: str  # lost, regained, manual, home, disarmed, rejected
    text: str
    step: int | None
    vehicle: str | None = None
    stamp: float = field(default_factory=time.time)

    def as_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "text": self.text, "step": self.step,
                "vehicle": self.vehicle, "stamp": round(self.stamp, 3)}


class AlertTracker:
    """Alerts from successive fleet states and rejected counts (a boat lost or regained, taken
    over by a person or a failsafe, disarmed; detections or bus messages refused)."""

    def __init__(self) -> None:
        self._boats: dict[str, dict[str, Any]] = {}
        self._edge: Counter[str] = Counter()

    def fleet(self, step: int | None, boats: Iterable[Mapping[str, Any]],
              stamp: float | None = None) -> list[Alert]:
        """Alerts for what changed since the last state; the first state only reports boats
        that are already lost or not under the planner."""
        out: list[Alert] = []
        now = time.time() if stamp is None else stamp
        for b in boats:
            vid = str(b["vehicle"])
            before = self._boats.get(vid, {"lost": False, "connected": True, "mode": None,
                                           "armed": None})
            down = bool(b.get("lost")) or not b.get("connected", True)
            was_down = bool(before["lost"]) or not before["connected"]
            if down and not was_down:
                out.append(Alert("lost", f"{vid}: link lost (out of the plan)", step, vid, now))
            elif was_down and not down:
                out.append(Alert("regained", f"{vid}: link back", step, vid, now))
            mode, old_mode = b.get("mode"), before["mode"]
            if mode != old_mode and mode in PERSON_MODES:
                out.append(Alert("manual", f"{vid}: taken over ({mode}); the planner leaves "
                                 "it alone", step, vid, now))
            elif mode != old_mode and mode in HOME_MODES:
                out.append(Alert("home", f"{vid}: returning home ({mode})", step, vid, now))
            elif (mode != old_mode and old_mode in PERSON_MODES | HOME_MODES
                  and mode is not None):
                out.append(Alert("regained", f"{vid}: back in {mode}", step, vid, now))
            if before["armed"] is True and b.get("armed") is False:
                out.append(Alert("disarmed", f"{vid}: disarmed", step, vid, now))
            self._boats[vid] = {"lost": b.get("lost", False), "connected": b.get("connected", True),
                                "mode": mode, "armed": b.get("armed")}
        return out

    def presence(self, step: int, vehicles: Sequence[str], present: Sequence[bool],
                 stamp: float | None = None) -> list[Alert]:
        """From a mission log's ``present`` flags (a log has no mode or link state: a boat out
        of the plan was lost or taken over)."""
        boats = [{"vehicle": v, "lost": not p, "connected": bool(p)}
                 for v, p in zip(vehicles, present, strict=False)]
        return self.fleet(step, boats, stamp)

    def rejected(self, step: int | None, step_rejected: Mapping[str, int] | None,
                 edge: Mapping[str, Any] | None, stamp: float | None = None) -> list[Alert]:
        """From a step record: the detections the planner refused this step, and any growth
        of what the links refused (cumulative counts in ``edge``)."""
        out: list[Alert] = []
        now = time.time() if stamp is None else stamp
        if step_rejected:
            n = sum(int(v) for v in step_rejected.values())
            reasons = ", ".join(f"{k} {v}" for k, v in sorted(step_rejected.items()))
            out.append(Alert("rejected", f"{n} detection{'s' if n != 1 else ''} rejected "
                             f"({reasons})", step, None, now))
        for link in ("zenoh_rejected", "mavlink_rejected"):
            counts = (edge or {}).get(link) or {}
            if not isinstance(counts, Mapping):
                continue
            grown = {k: int(v) - self._edge[f"{link}.{k}"] for k, v in counts.items()
                     if isinstance(v, int) and v > self._edge[f"{link}.{k}"]}
            for k, v in counts.items():
                if isinstance(v, int):
                    self._edge[f"{link}.{k}"] = max(v, self._edge[f"{link}.{k}"])
            if grown:
                what = "bus" if link == "zenoh_rejected" else "MAVLink"
                reasons = ", ".join(f"{k} {v}" for k, v in sorted(grown.items()))
                out.append(Alert("rejected", f"{what} refused {sum(grown.values())} "
                                 f"message{'s' if sum(grown.values()) != 1 else ''} "
                                 f"({reasons})", step, None, now))
        return out


def site_outline(site: Any, projector: Projector) -> tuple[list[list[list[float]]],
                                                           list[list[list[float]]]]:
    """The water area's outer rings and holes (lat/lon rings of ``site.fence``) as drawing
    rings."""
    fence = site.fence
    return ([projector.ring(r) for r in fence.inclusion_rings],
            [projector.ring(r) for r in fence.exclusion_rings])


def setup_message(mode: str, site_name: str, projector: Projector | None, *,
                  mask: Sequence[str] | None = None, site: Any = None,
                  steps: int | None = None, tiles: bool = False) -> dict[str, Any]:
    """The page's first message: what to draw under everything else."""
    polygons: list[list[list[float]]] = []
    holes: list[list[list[float]]] = []
    if site is not None and projector is not None:
        polygons, holes = site_outline(site, projector)
    grid = None
    if projector is not None:
        g = projector.grid
        grid = {"shape": list(g.shape), "cell_size_m": g.cell_size_m, "epsg": g.epsg,
                "mask": list(mask) if mask is not None else None}
    return {"type": "setup", "mode": mode, "site": site_name, "grid": grid,
            "polygons": polygons, "holes": holes, "steps": steps,
            "tiles": projector.tile_transform() if tiles and projector is not None else None}


class ViewState:
    """The latest of each topic, as the page's JSON messages (live missions)."""

    def __init__(self, site_name: str, *, site: Any = None, steps: int | None = None,
                 tiles: bool = False):
        """``site``: a loaded :class:`planner.site.Site` (the polygon, holes and mask);
        without it the grid comes with the first model."""
        self.site_name, self.site, self.steps, self.tiles = site_name, site, steps, tiles
        self.projector: Projector | None = None
        self.messages: dict[str, dict[str, Any]] = {}
        self.trails: dict[str, deque[list[float]]] = {}
        self.alerts: deque[Alert] = deque(maxlen=MAX_ALERTS)
        self.tracker = AlertTracker()
        self.ptc: float | None = None
        self.collected: int | None = None
        self.rejected: Counter[str] = Counter()
        self.step: int | None = None
        if site is not None:
            self._set_grid(GridInfo.from_site_grid(site.geo))

    def _set_grid(self, grid: GridInfo) -> dict[str, Any]:
        self.projector = Projector(grid)
        mask = None
        if self.site is not None and list(self.site.geo.shape) == list(grid.shape):
            mask = ["".join("1" if x else "0" for x in row) for row in self.site.geo.mask]
        msg = setup_message("live", self.site_name, self.projector, mask=mask, site=self.site,
                            steps=self.steps, tiles=self.tiles)
        self.messages["setup"] = msg
        return msg

    def snapshot(self) -> list[dict[str, Any]]:
        """Everything a newly opened page needs, setup first."""
        order = ("setup", "model", "plan", "fleet", "progress", "alerts")
        return [self.messages[k] for k in order if k in self.messages]

    def on_model(self, msg: ModelMsg) -> list[dict[str, Any]]:
        """A new model: the heatmap (and the grid, the first time or if it changed)."""
        out: list[dict[str, Any]] = []
        if self.projector is None or self.projector.grid.model_dump(exclude={"cell_centres"}) \
                != msg.grid.model_dump(exclude={"cell_centres"}):
            out.append(self._set_grid(msg.grid))
        self.messages["model"] = {"type": "model", "step": msg.step, "version": msg.version,
                                  "counts": msg.counts, "coverage": msg.coverage,
                                  "total": msg.total}
        out.append(self.messages["model"])
        out.extend(self._progress(msg.step))
        return out

    def on_plan(self, msg: PlanMsg) -> list[dict[str, Any]]:
        """A new plan: each boat's target."""
        if self.projector is None:
            return []  # nothing to place it on before the first model (or a --site)
        p = self.projector
        targets = []
        for t in msg.targets:
            x, y = p.xy(t.lat, t.lon)
            targets.append({"vehicle": t.vehicle, "team": t.team, "node": t.node, "x": x, "y": y})
        self.messages["plan"] = {"type": "plan", "step": msg.step, "targets": targets}
        return [self.messages["plan"]]

    def on_fleet(self, msg: FleetMsg) -> list[dict[str, Any]]:
        """A new fleet state: boats, trails and the alerts its changes raise."""
        if self.projector is None:
            return []
        boats = []
        for v in msg.vehicles:
            trail = self.trails.setdefault(v.vehicle, deque(maxlen=TRAIL_POINTS))
            x = y = None
            if v.lat is not None and v.lon is not None:
                x, y = self.projector.xy(v.lat, v.lon)
                if not trail or trail[-1] != [x, y]:
                    trail.append([x, y])
            boats.append({"vehicle": v.vehicle, "team": v.team, "x": x, "y": y,
                          "lat": v.lat, "lon": v.lon, "heading": heading_deg(list(trail)),
                          "trail": list(trail), "connected": v.connected, "lost": v.lost,
                          "mode": v.mode, "armed": v.armed, "battery": v.battery,
                          "node": v.node})
        self.messages["fleet"] = {"type": "fleet", "step": msg.step, "stamp": msg.stamp,
                                  "boats": boats}
        out = [self.messages["fleet"]]
        out.extend(self._alerts(self.tracker.fleet(msg.step, boats)))
        out.extend(self._progress(msg.step))
        return out

    def on_log_step(self, record: Mapping[str, Any]) -> list[dict[str, Any]]:
        """A step record of the mission's own log (``trashfleet sim --view``): ground-truth
        PTC and the detections and messages refused, which the bus does not carry."""
        step = record.get("step")
        step = step if isinstance(step, int) else None
        if isinstance(record.get("ptc"), int | float):
            self.ptc = float(record["ptc"])
        if isinstance(record.get("collected"), int):
            self.collected = record["collected"]
        rejected = record.get("rejected")
        if isinstance(rejected, Mapping):
            self.rejected.update({str(k): int(v) for k, v in rejected.items()
                                  if isinstance(v, int)})
        edge = record.get("edge") if isinstance(record.get("edge"), Mapping) else None
        alerts = self.tracker.rejected(step, rejected if isinstance(rejected, Mapping) else None,
                                       edge)
        return self._alerts(alerts) + self._progress(step)

    def _alerts(self, alerts: list[Alert]) -> list[dict[str, Any]]:
        if not alerts:
            return []
        self.alerts.extend(alerts)
        self.messages["alerts"] = {"type": "alerts",
                                   "alerts": [a.as_json() for a in self.alerts]}
        return [self.messages["alerts"]]

    def _progress(self, step: int | None) -> list[dict[str, Any]]:
        if step is not None:
            self.step = step if self.step is None else max(self.step, step)
        self.messages["progress"] = {"type": "progress", "step": self.step, "steps": self.steps,
                                     "ptc": self.ptc, "collected": self.collected,
                                     "rejected": dict(self.rejected)}
        return [self.messages["progress"]]
