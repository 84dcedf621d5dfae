"""A logged mission as the web view plays it: every step of ``mission.jsonl`` as one frame.

The page gets the whole mission in one ``replay`` message and plays it itself (time slider,
play/pause, speed), so scrubbing needs no round trip. Positions are placed with the site's
grid when its file can be loaded (the log's header names it, or ``--site``); otherwise on a
grid of the log's shape laid out from the boats' own positions (no water polygon then).
Unreadable lines are skipped and reported in the message (``skipped``), never fatal.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from planner.messages import GridInfo
from planner.mission_log import LoggedMission, MissionLogError, read_log
from planner.view_state import AlertTracker, Projector, heading_deg, setup_message

log = logging.getLogger(__name__)


class ReplayError(ValueError):
    """A log that cannot be replayed at all (unreadable, or no header)."""


def find_site_file(header: Mapping[str, Any], log_path: Path) -> Path | None:
    """The header's ``site_file`` as written (relative to where the mission ran), else
    relative to the log's folder and its parents (a run folder moved with its checkout)."""
    name = header.get("site_file")
    if not isinstance(name, str) or not name:
        return None
    candidates = [Path(name)] + [parent / name for parent in log_path.resolve().parents]
    return next((p for p in candidates if p.is_file()), None)


def _load_site(path: Path | None) -> tuple[Any, str | None]:
    """(site, None) or (None, why not)."""
    if path is None:
        return None, "the log names no site file that exists here"
    from planner.site import SiteConfigError, load_site

    try:
        return load_site(path), None
    except SiteConfigError as exc:
        return None, f"site file {path} does not load: {str(exc).splitlines()[0]}"


def _fallback_grid(mission: LoggedMission) -> GridInfo | None:
    """A grid of the log's shape and cell size, north-west corner just outside the boats'
    positions (a drawing to watch the tracks on, not the planner's true grid)."""
    from planner.site_grid import utm_epsg

    points = [p for s in mission.steps for p in s.get("positions") or []
              if isinstance(p, list) and len(p) == 2]
    if not points:
        return None
    lat0, lon0 = points[0]
    epsg = utm_epsg(lon0, lat0)
    from pyproj import Transformer

    to_utm = Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)
    xy = [to_utm.transform(lon, lat) for lat, lon in points]
    size = float(mission.header.get("cell_size_m") or 10.0)
    shape = mission.header.get("shape") or [1, 1]
    return GridInfo(shape=[int(shape[0]), int(shape[1])], cell_size_m=size, epsg=epsg,
                    origin_easting=min(x for x, _ in xy) - size,
                    origin_northing=max(y for _, y in xy) + size,
                    cell00_lat=lat0, cell00_lon=lon0)


def replay_messages(log_path: str | Path, *, site_path: str | Path | None = None,
                    tiles: bool = False) -> list[dict[str, Any]]:
    """The ``setup`` and ``replay`` messages of a logged mission; :class:`ReplayError` when
    the file or its header cannot be read."""
    path = Path(log_path)
    try:
        mission = read_log(path)
    except MissionLogError as exc:
        raise ReplayError(str(exc)) from None
    header = mission.header
    site, why = _load_site(Path(site_path) if site_path else find_site_file(header, path))
    notes: list[str] = []
    if site is not None and list(site.geo.shape) != list(header.get("shape") or []):
        notes.append(f"site file {site.path} has a {site.geo.shape} grid, the log "
                      f"{header.get('shape')}: drawn without it")
        site = None
    elif site is None and why:
        notes.append(f"{why}: tracks drawn without the water area")
    grid = GridInfo.from_site_grid(site.geo) if site is not None else _fallback_grid(mission)
    projector = Projector(grid) if grid is not None else None
    setup = setup_message("replay", str(header.get("site", "?")), projector,
                          mask=header.get("mask") if site is not None else None, site=site,
                          steps=header.get("steps"), tiles=tiles and site is not None)
    if site is None:
        setup["grid"] = None  # a made-up grid is not worth drawing as cells
    frames, alerts = _frames(mission, projector)
    skipped = [{"line": n, "why": w} for n, w in mission.skipped]
    if mission.skipped:
        notes.append(f"{path}: {mission.skipped_summary()}")
    for note in notes:
        log.warning("replay: %s", note)
    replay = {"type": "replay", "log": str(path), "frames": frames, "alerts": alerts,
              "vehicles": header.get("vehicles") or [], "skipped": skipped, "notes": notes,
              "end": mission.end, "resumes": len(mission.resumes)}
    return [setup, replay]


def _frames(mission: LoggedMission, projector: Projector | None) -> tuple[
        list[dict[str, Any]], list[dict[str, Any]]]:
    vehicles = [v.get("id", f"boat-{i}") for i, v in enumerate(mission.header.get("vehicles")
                                                                or [])]
    teams = [v.get("team") for v in mission.header.get("vehicles") or []]
    trails: dict[str, list[list[float]]] = {v: [] for v in vehicles}
    tracker = AlertTracker()
    frames: list[dict[str, Any]] = []
    alerts: list[dict[str, Any]] = []
    for rec in mission.steps:
        try:
            frame = _frame(rec, vehicles, teams, trails, projector)
        except (TypeError, ValueError, KeyError, IndexError) as exc:
            # a well-formed JSON line with the wrong fields: reported, the rest still plays
            log.warning("replay: step record %s unusable: %s", rec.get("step"), exc)
            continue
        index = len(frames)
        frames.append(frame)
        stamp = rec.get("stamp") if isinstance(rec.get("stamp"), int | float) else None
        new = tracker.presence(frame["step"], vehicles, rec.get("present") or [], stamp)
        new += tracker.rejected(frame["step"], rec.get("rejected"), rec.get("edge"), stamp)
        alerts.extend({**a.as_json(), "frame": index} for a in new)
    return frames, alerts


def _frame(rec: Mapping[str, Any], vehicles: list[str], teams: list[Any],
           trails: dict[str, list[list[float]]], projector: Projector | None) -> dict[str, Any]:
    positions = rec.get("positions") or []
    nodes = rec.get("nodes") or []
    targets = rec.get("targets") or []
    present = rec.get("present") or []
    boats = []
    for i, vid in enumerate(vehicles):
        x = y = None
        if projector is not None and i < len(positions):
            lat, lon = positions[i]
            x, y = projector.xy(float(lat), float(lon))
            trail = trails[vid]
            if not trail or trail[-1] != [x, y]:
                trail.append([x, y])
        target = None
        if projector is not None and i < len(targets):
            target = list(projector.cell_centre(int(targets[i][0]), int(targets[i][1])))
        boats.append({"vehicle": vid, "team": teams[i], "x": x, "y": y,
                      "heading": heading_deg(trails[vid]),
                      "present": bool(present[i]) if i < len(present) else None,
                      "node": nodes[i] if i < len(nodes) else None, "target": target})
    return {"step": int(rec["step"]), "stamp": rec.get("stamp"), "boats": boats,
            "ptc": rec.get("ptc"), "collected": rec.get("collected"),
            "remaining": rec.get("remaining"), "trash": rec.get("trash_cells"),
            "model_total": rec.get("model_total"), "detections": rec.get("detections"),
            "rejected": rec.get("rejected") or {}}
