"""Payload schemas of the Zenoh bus: what the planner and the boats put on the wire.

Every payload is one UTF-8 JSON object whose ``"schema"`` names the message kind and its
schema revision (``trashfleet.model/1``); ``docs/zenoh.md`` is the reference for clients
written in other languages. Four kinds:

* :class:`ModelMsg` the shared trash model (``<prefix>/model``), one per planner step;
* :class:`PlanMsg` each boat's target node (``<prefix>/plan``);
* :class:`FleetMsg` the fleet's state (``<prefix>/fleet``);
* :class:`DetectionMsg` what one boat's detector saw (``<prefix>/vehicles/<id>/detections``).

Planner messages carry ``run`` (a random id per planner run), ``run_started`` and a ``version``
that grows by one per step, so a reader can order any two of them with :func:`order_key`, even
across a planner restart; a reader also drops one stamped in the future (:func:`future_field`).
Detections carry the detector's own ``run`` and a ``seq`` within it; which frames the planner
fuses is :mod:`planner.detection_inbox`'s business.

``encode()`` gives the bytes to publish; ``Cls.decode(data)`` checks everything and raises a
:class:`MessageError` naming the first bad field and what was expected. Before any JSON is
parsed the payload's size is checked against the kind's ``MAX_BYTES`` and its nesting depth
against :data:`MAX_JSON_DEPTH`, so no payload can make the decoder spend unbounded memory or
raise anything but a :class:`MessageError`. Unknown keys are ignored so that new optional
fields can be added without a schema bump; any other change bumps the revision.
"""

from __future__ import annotations

import json
import math
import re
import time
import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Final, Literal, Self, get_args

from annotated_types import Len
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic.fields import FieldInfo

from planner.site_schema import Name
from sim.team import TeamName

MODEL_SCHEMA: Final = "trashfleet.model/1"
PLAN_SCHEMA: Final = "trashfleet.plan/1"
FLEET_SCHEMA: Final = "trashfleet.fleet/1"
DETECTIONS_SCHEMA: Final = "trashfleet.detections/2"
# /1 had no detector run id, so a restarted detector (seq from 0 again) looked "out of order"
# for good; /1 frames are refused with a message saying what to send instead.
DETECTIONS_SCHEMA_V1: Final = "trashfleet.detections/1"

KiB: Final = 1024
MiB: Final = 1024 * KiB
# Byte caps, checked before the JSON is parsed. A 160 x 160 model is about 150 KB (counts up
# to 999 per cell) and 1.1 MB with the optional cell_centres: 4 MiB leaves 3.5x room. Plans
# and fleet states hold one ~250-byte entry per boat: 256 KiB is a thousand boats. A detection
# is ~80 bytes, so MAX_DETECTIONS_PER_FRAME of them fit in 20 KB: 64 KiB leaves 3x room.
MODEL_MAX_BYTES: Final = 4 * MiB
PLAN_MAX_BYTES: Final = 256 * KiB
FLEET_MAX_BYTES: Final = 256 * KiB
DETECTIONS_MAX_BYTES: Final = 64 * KiB
MAX_DETECTIONS_PER_FRAME: Final = 256  # a camera frame with more is a broken or hostile detector
# The deepest message nests 5 containers (model > grid > cell_centres > row > [lat, lon]);
# 16 leaves room for new optional fields and stops json's recursion long before it matters.
MAX_JSON_DEPTH: Final = 16
RUN_ID_MAX_LEN: Final = 64
# How far ahead of the receiver's clock a stamp may be (clocks synced by GPS or NTP differ by
# far less): a message from further in the future would outrank every honest one for as long.
MAX_CLOCK_SKEW_S: Final = 5.0

_GOT_MAX = 60  # characters of an offending value quoted in an error


class MessageError(ValueError):
    """A payload that is not a valid message of the expected kind.

    ``field`` is a path such as ``detections[2].confidence`` (``<payload>`` for the whole
    payload), ``expected`` says what would have been valid, and ``reason`` is a short code for
    counting (``too_large``, ``too_deep``, ``encoding``, ``json``, ``not_object``,
    ``schema``, ``missing``, ``type``, ``range``, ``not_finite``, ``invalid``,
    ``vehicle_mismatch``).
    """

    def __init__(self, kind: str, field: str, expected: str, *, reason: str,
                 got: str | None = None):
        self.kind, self.field, self.expected, self.reason, self.got = (
            kind, field, expected, reason, got)
        tail = f", got {got}" if got is not None else ""
        super().__init__(f"{kind}: field '{field}': expected {expected}{tail}")


class _FieldProblem(ValueError):
    """Raised by cross-field validators so the error still names the field at fault."""

    def __init__(self, field: str, expected: str, got: Any = None):
        self.field, self.expected, self.got = field, expected, got
        super().__init__(f"{field}: expected {expected}")


# -- small validated types ---------------------------------------------------------------------
Lat = Annotated[float, Field(ge=-90.0, le=90.0)]
Lon = Annotated[float, Field(ge=-180.0, le=180.0)]
Node = Annotated[list[Annotated[int, Field(ge=0)]], Len(2, 2)]
Bit = Annotated[int, Field(ge=0, le=1)]
Count = Annotated[int, Field(ge=0)]
UnixTime = Annotated[float, Field(ge=0.0)]

_LAT = "latitude in WGS84 decimal degrees, a number in -90..90"
_LON = "longitude in WGS84 decimal degrees, a number in -180..180"
_NODE = "a grid cell [row, col] of two ints >= 0 (row 0 north, col 0 west)"
_TEAM = "the team, 'scout' or 'cleaner'"
_VEHICLE = "a vehicle id (letters, digits, '-' or '_'), as in the site config"
_STAMP = "a unix time in seconds (number >= 0)"


@dataclass(frozen=True)
class Run:
    """One planner run: a random id and its start time, stamped on every planner message."""

    id: str
    started: float

    @classmethod
    def new(cls) -> Run:
        """A fresh run id (12 hex digits) started now."""
        return cls(id=new_run_id(), started=time.time())


def new_run_id() -> str:
    """A random run id, 12 hex digits: for a planner run or a detector run."""
    return uuid.uuid4().hex[:12]


class _Wire(BaseModel):
    """Common settings and the encode/decode pair shared by every message kind."""

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)
    SCHEMA: ClassVar[str]
    MAX_BYTES: ClassVar[int]  # the largest payload decode() will look at

    def encode(self) -> bytes:
        """Compact UTF-8 JSON, ready to publish (optional fields that are unset are omitted)."""
        return self.model_dump_json(by_alias=True, exclude=_unset_optionals(self)).encode()

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview | str) -> Self:
        """Parse and validate one payload; raises :class:`MessageError` on anything wrong,
        and nothing else, whatever the bytes."""
        obj = _parse_object(data, cls.SCHEMA, cls.MAX_BYTES)
        _check_schema(obj, cls.SCHEMA)
        cls._check_before_validation(obj)
        try:
            return cls.model_validate(obj, strict=True)
        except ValidationError as exc:
            raise _message_error(cls, exc) from None

    @classmethod
    def check_size(cls, size: int) -> None:
        """Raise the ``too_large`` :class:`MessageError` when a payload of ``size`` bytes is
        over ``MAX_BYTES``: lets a receiver refuse it before even copying it."""
        if size > cls.MAX_BYTES:
            raise MessageError(cls.SCHEMA, "<payload>", f"at most {cls.MAX_BYTES} bytes",
                               reason="too_large", got=f"{size} bytes")

    @classmethod
    def _check_before_validation(cls, obj: dict[str, Any]) -> None:
        """Cheap checks on the parsed JSON that spare pydantic a hostile workload."""


# Optional fields that are left out of the JSON when unset, rather than sent as null: large
# arrays a client must ask for. Every other None is sent as an explicit null ("unknown").
_OMIT_WHEN_NONE: Final = {"cell_centres"}


def _unset_optionals(model: BaseModel) -> dict[str, Any]:
    """The ``exclude`` argument that leaves those fields out, at any nesting depth."""
    exclude: dict[str, Any] = {}
    for name in type(model).model_fields:
        value = getattr(model, name)
        if name in _OMIT_WHEN_NONE and value is None:
            exclude[name] = True
        elif isinstance(value, BaseModel) and (inner := _unset_optionals(value)):
            exclude[name] = inner
    return exclude


# -- the model -------------------------------------------------------------------------------------
class GridInfo(BaseModel):
    """How the grid lies on the earth: enough for a client to place any cell.

    The grid is north-up in a UTM zone. ``origin_easting``/``origin_northing`` are the grid's
    north-west *corner*; the centre of cell ``(row, col)`` is at easting
    ``origin_easting + (col + 0.5) * cell_size_m`` and northing
    ``origin_northing - (row + 0.5) * cell_size_m`` in ``EPSG:<epsg>``.
    """

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)

    shape: Annotated[list[Annotated[int, Field(ge=1)]], Len(2, 2)] = Field(
        description="the grid shape [H, W]: two ints >= 1 (rows, columns)")
    cell_size_m: float = Field(gt=0.0, description="the cell edge in metres, a number > 0")
    epsg: int = Field(ge=32601, le=32760,
                      description="the UTM zone's EPSG code, an int 32601..32660 or 32701..32760")
    origin_easting: float = Field(description="UTM easting of the grid's north-west corner, m")
    origin_northing: float = Field(description="UTM northing of the grid's north-west corner, m")
    cell00_lat: Lat = Field(description="latitude of the centre of cell (0, 0); " + _LAT)
    cell00_lon: Lon = Field(description="longitude of the centre of cell (0, 0); " + _LON)
    cell_centres: list[list[Annotated[list[float], Len(2, 2)]]] | None = Field(
        default=None,
        description="optional: H lists of W [lat, lon] cell centres (omitted unless asked for)")

    @model_validator(mode="after")
    def _check_centres(self) -> GridInfo:
        if self.cell_centres is not None:
            _check_matrix("grid.cell_centres", self.cell_centres, self.shape, "[lat, lon] pairs")
            for r, row in enumerate(self.cell_centres):
                for c, (lat, lon) in enumerate(row):
                    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                        raise _FieldProblem(f"grid.cell_centres[{r}][{c}]",
                                            "[lat, lon] within -90..90, -180..180", [lat, lon])
        return self

    @classmethod
    def from_site_grid(cls, geo: Any, *, include_cell_centres: bool = False) -> GridInfo:
        """From a :class:`planner.site.SiteGrid` (``site.geo``), duck-typed."""
        h, w = (int(n) for n in geo.shape)
        lat00, lon00 = geo.cell_to_latlon(0, 0)
        centres = None
        if include_cell_centres:
            rows, cols = zip(*((r, c) for r in range(h) for c in range(w)), strict=True)
            lats, lons = geo.cell_to_latlon(list(rows), list(cols))
            flat = [[float(a), float(b)] for a, b in zip(lats, lons, strict=True)]
            centres = [flat[r * w:(r + 1) * w] for r in range(h)]
        return cls(shape=[h, w], cell_size_m=float(geo.cell_size_m), epsg=int(geo.epsg),
                   origin_easting=float(geo.origin_utm[0]), origin_northing=float(geo.origin_utm[1]),
                   cell00_lat=float(lat00), cell00_lon=float(lon00), cell_centres=centres)

    def cell_centre_utm(self, row: int, col: int) -> tuple[float, float]:
        """UTM (easting, northing) of a cell centre in ``EPSG:<epsg>``."""
        return (self.origin_easting + (col + 0.5) * self.cell_size_m,
                self.origin_northing - (row + 0.5) * self.cell_size_m)


class ModelMsg(_Wire):
    """The shared trash model after one planner step (``<prefix>/model``)."""

    SCHEMA: ClassVar[str] = MODEL_SCHEMA
    MAX_BYTES: ClassVar[int] = MODEL_MAX_BYTES
    schema_id: Literal["trashfleet.model/1"] = Field(
        default=MODEL_SCHEMA, alias="schema", description=f"the string {MODEL_SCHEMA!r}")
    version: int = Field(ge=1, description="the model version, an int >= 1, +1 per step")
    run: str = Field(min_length=1, description="the planner run id, a non-empty string")
    run_started: UnixTime = Field(description="when the planner run started; " + _STAMP)
    step: int = Field(ge=0, description="the mission step index, an int >= 0")
    stamp: UnixTime = Field(description="when the model was made; " + _STAMP)
    site: str = Field(min_length=1, description="the site name, a non-empty string")
    grid: GridInfo = Field(description="the grid geometry object")
    counts: list[list[Count]] = Field(
        description="Y_hat: H lists of W ints >= 0, trash items believed in each cell")
    coverage: list[list[Bit]] = Field(
        description="H lists of W ints 0/1, 1 where the fleet has seen the cell")
    total: int = Field(ge=0, description="the sum of counts, an int >= 0")

    @model_validator(mode="after")
    def _check_shapes(self) -> ModelMsg:
        _check_matrix("counts", self.counts, self.grid.shape, "ints")
        _check_matrix("coverage", self.coverage, self.grid.shape, "0/1 ints")
        total = sum(map(sum, self.counts))
        if total != self.total:
            raise _FieldProblem("total", f"the sum of counts ({total})", self.total)
        return self

    @classmethod
    def build(cls, *, run: Run, version: int, step: int, site: str, grid: GridInfo,
              counts: Any, coverage: Any, stamp: float | None = None) -> ModelMsg:
        """From (H, W) array-likes (numpy arrays welcome); ``total`` is computed."""
        counts_l = _int_matrix(counts)
        return cls(version=version, run=run.id, run_started=run.started, step=step,
                   stamp=time.time() if stamp is None else stamp, site=site, grid=grid,
                   counts=counts_l, coverage=_int_matrix(coverage),
                   total=sum(map(sum, counts_l)))


# -- the plan ----------------------------------------------------------------------------------
class PlanTarget(BaseModel):
    """One boat's target for this step: a node and its centre in lat/lon."""

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)

    vehicle: Name = Field(description=_VEHICLE)
    team: TeamName = Field(description=_TEAM)
    node: Node = Field(description="the target " + _NODE)
    lat: Lat = Field(description="the target's " + _LAT)
    lon: Lon = Field(description="the target's " + _LON)


class PlanMsg(_Wire):
    """Each boat's target after one planner step (``<prefix>/plan``)."""

    SCHEMA: ClassVar[str] = PLAN_SCHEMA
    MAX_BYTES: ClassVar[int] = PLAN_MAX_BYTES
    schema_id: Literal["trashfleet.plan/1"] = Field(
        default=PLAN_SCHEMA, alias="schema", description=f"the string {PLAN_SCHEMA!r}")
    version: int = Field(ge=1, description="the version of the model this plan was made from")
    run: str = Field(min_length=1, description="the planner run id, a non-empty string")
    run_started: UnixTime = Field(description="when the planner run started; " + _STAMP)
    step: int = Field(ge=0, description="the mission step index, an int >= 0")
    stamp: UnixTime = Field(description="when the plan was made; " + _STAMP)
    targets: list[PlanTarget] = Field(description="a list of target objects, one per boat")

    @classmethod
    def build(cls, *, run: Run, version: int, step: int, targets: Iterable[PlanTarget],
              stamp: float | None = None) -> PlanMsg:
        """With the run's id and start time filled in and ``stamp`` defaulting to now."""
        return cls(version=version, run=run.id, run_started=run.started, step=step,
                   stamp=time.time() if stamp is None else stamp, targets=list(targets))


# -- the fleet ---------------------------------------------------------------------------------
class VehicleStatus(BaseModel):
    """One boat as the planner sees it; ``None`` (JSON null) means not known yet."""

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)

    vehicle: Name = Field(description=_VEHICLE)
    team: TeamName = Field(description=_TEAM)
    connected: bool = Field(description="true while the boat's link is up, a boolean")
    lost: bool = Field(description="true once the boat is given up (its node freed), a boolean")
    lat: Lat | None = Field(description="the boat's last known " + _LAT + ", or null")
    lon: Lon | None = Field(description="the boat's last known " + _LON + ", or null")
    node: Node | None = Field(description="the boat's current " + _NODE + ", or null")
    mode: str | None = Field(description="the autopilot mode name (e.g. 'GUIDED'), or null")
    armed: bool | None = Field(description="whether the autopilot is armed, a boolean or null")
    battery: float | None = Field(
        ge=0.0, le=100.0, description="remaining battery in percent, a number 0..100, or null")


class FleetMsg(_Wire):
    """The fleet's state after one planner step (``<prefix>/fleet``)."""

    SCHEMA: ClassVar[str] = FLEET_SCHEMA
    MAX_BYTES: ClassVar[int] = FLEET_MAX_BYTES
    schema_id: Literal["trashfleet.fleet/1"] = Field(
        default=FLEET_SCHEMA, alias="schema", description=f"the string {FLEET_SCHEMA!r}")
    version: int = Field(ge=1, description="the version of the model of the same step")
    run: str = Field(min_length=1, description="the planner run id, a non-empty string")
    run_started: UnixTime = Field(description="when the planner run started; " + _STAMP)
    step: int = Field(ge=0, description="the mission step index, an int >= 0")
    stamp: UnixTime = Field(description="when the state was taken; " + _STAMP)
    vehicles: list[VehicleStatus] = Field(description="a list of vehicle objects, one per boat")

    @classmethod
    def build(cls, *, run: Run, version: int, step: int, vehicles: Iterable[VehicleStatus],
              stamp: float | None = None) -> FleetMsg:
        """With the run's id and start time filled in and ``stamp`` defaulting to now."""
        return cls(version=version, run=run.id, run_started=run.started, step=step,
                   stamp=time.time() if stamp is None else stamp, vehicles=list(vehicles))


# -- detections --------------------------------------------------------------------------------
class DetectionPoint(BaseModel):
    """One piece of floating trash seen by a boat's detector."""

    model_config = ConfigDict(frozen=True, extra="ignore", allow_inf_nan=False)

    lat: Lat = Field(description="the detection's " + _LAT)
    lon: Lon = Field(description="the detection's " + _LON)
    confidence: float = Field(ge=0.0, le=1.0,
                              description="the detector's confidence, a number in 0..1")


class DetectionMsg(_Wire):
    """What one boat's detector saw in one frame (``<prefix>/vehicles/<id>/detections``).

    ``run`` is a random id the detector picks when it starts and ``seq`` counts its frames
    from 0 within that run, so a restarted detector is told apart from a replayed or forged
    high ``seq`` (see :mod:`planner.detection_inbox`).
    """

    SCHEMA: ClassVar[str] = DETECTIONS_SCHEMA
    MAX_BYTES: ClassVar[int] = DETECTIONS_MAX_BYTES
    schema_id: Literal["trashfleet.detections/2"] = Field(
        default=DETECTIONS_SCHEMA, alias="schema",
        description=f"the string {DETECTIONS_SCHEMA!r}")
    vehicle: Name = Field(description=_VEHICLE + " (the same as in the key)")
    run: str = Field(min_length=1, max_length=RUN_ID_MAX_LEN,
                     description="the detector run id, a non-empty string of at most "
                                 f"{RUN_ID_MAX_LEN} characters, new at each detector start")
    seq: int = Field(ge=0, description="the frame counter within the detector run, an int >= 0, "
                                       "from 0, +1 per frame")
    stamp: UnixTime = Field(description="when the frame was taken; " + _STAMP)
    detections: list[DetectionPoint] = Field(
        max_length=MAX_DETECTIONS_PER_FRAME,
        description=f"a list of at most {MAX_DETECTIONS_PER_FRAME} detection objects "
                    "(empty when nothing was seen)")

    @classmethod
    def _check_before_validation(cls, obj: dict[str, Any]) -> None:
        # Counted before pydantic builds an object per point.
        points = obj.get("detections")
        if isinstance(points, list) and len(points) > MAX_DETECTIONS_PER_FRAME:
            raise MessageError(cls.SCHEMA, "detections",
                               f"at most {MAX_DETECTIONS_PER_FRAME} detections per frame",
                               reason="too_large", got=f"{len(points)} detections")


Message = ModelMsg | PlanMsg | FleetMsg | DetectionMsg
_BY_SCHEMA: Final[dict[str, type[_Wire]]] = {
    c.SCHEMA: c for c in (ModelMsg, PlanMsg, FleetMsg, DetectionMsg)}


_ANY_MAX_BYTES: Final = max(c.MAX_BYTES for c in _BY_SCHEMA.values())


def decode_any(data: bytes | bytearray | memoryview | str) -> Message:
    """Decode a payload of any kind, chosen by its ``"schema"`` (each kind's own byte cap
    applies once the kind is known)."""
    obj = _parse_object(data, "message", _ANY_MAX_BYTES)
    schema = obj.get("schema")
    cls = _BY_SCHEMA.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise MessageError("message", "schema", f"one of {sorted(_BY_SCHEMA)}",
                           reason="schema", got=_short(schema))
    return cls.decode(data)  # type: ignore[return-value]


def order_key(msg: ModelMsg | PlanMsg | FleetMsg) -> tuple[float, str, int]:
    """Sort key of planner messages: a later run wins, then a higher version within a run.

    Apply :func:`future_field` first: without it one message with a far-future
    ``run_started`` would outrank every honest one for good. A fake with a *plausible* later
    ``run_started`` still wins; only authentication (the router's ACL) stops that.
    """
    return (msg.run_started, msg.run, msg.version)


def future_field(msg: ModelMsg | PlanMsg | FleetMsg, now: float,
                 skew_s: float = MAX_CLOCK_SKEW_S) -> str | None:
    """The first of ``run_started``/``stamp`` that lies more than ``skew_s`` seconds after
    ``now`` (the reader's clock), or None when neither does."""
    for name in ("run_started", "stamp"):
        if getattr(msg, name) > now + skew_s:
            return name
    return None


# -- helpers -----------------------------------------------------------------------------------
def _parse_object(data: bytes | bytearray | memoryview | str, kind: str,
                  max_bytes: int) -> dict[str, Any]:
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    if len(raw) > max_bytes:
        raise MessageError(kind, "<payload>", f"at most {max_bytes} bytes", reason="too_large",
                           got=f"{len(raw)} bytes")
    _check_depth(raw, kind)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MessageError(kind, "<payload>", "UTF-8 text", reason="encoding",
                           got=f"invalid byte at {exc.start}") from None
    try:
        obj = json.loads(text)  # NaN/Infinity parse here and are rejected per field below
    except json.JSONDecodeError as exc:
        raise MessageError(kind, "<payload>", "one JSON object", reason="json",
                           got=f"{exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except (ValueError, RecursionError) as exc:  # e.g. an int of over 4300 digits
        raise MessageError(kind, "<payload>", "one JSON object", reason="json",
                           got=_short(str(exc))) from None
    if not isinstance(obj, dict):
        raise MessageError(kind, "<payload>", "a JSON object", reason="not_object",
                           got=type(obj).__name__)
    return obj


# A JSON string, or an unterminated one up to the end. Possessive and never failing once a
# quote is found, so each byte is looked at once: linear on any input.
_JSON_STRING = re.compile(rb'"(?:[^"\\]++|\\.)*+(?:"|\\?\Z)', re.DOTALL)
_NOT_BRACKETS = bytes(sorted(set(range(256)) - set(b"[]{}")))
_ONE_BRACKET_KIND = bytes.maketrans(b"{}", b"[]")  # depth does not care which kind


def _check_depth(raw: bytes, kind: str) -> None:
    """Reject nesting deeper than MAX_JSON_DEPTH before json.loads recurses into it.

    Strings are dropped first (brackets in them do not nest), then everything but brackets.
    Each ``replace(b"[]", b"")`` then peels one level off (every innermost pair, and nothing
    else): brackets that pair up and nest at most MAX_JSON_DEPTH deep are gone after that many
    peels. Only a payload that fails this (deep or unpaired brackets) gets the running sum of
    +1 per opening and -1 per closing bracket, whose maximum is the depth reported. All of it
    runs in C (re, bytes.translate, bytes.replace; numpy for the sum, imported only then, so
    that a detector or viewer importing this module does not load it): a few ms for a 4 MiB
    payload, however it is built.
    """
    rest = _JSON_STRING.sub(b"", raw).translate(_ONE_BRACKET_KIND, _NOT_BRACKETS)
    peeled = rest
    for _ in range(MAX_JSON_DEPTH):
        if not peeled:
            return
        peeled = peeled.replace(b"[]", b"")
    if not peeled:
        return
    import numpy as np  # a bad payload only (see above)

    depth = np.cumsum(np.frombuffer(rest, np.uint8) == ord("["), dtype=np.int64) * 2
    depth -= np.arange(1, len(rest) + 1)  # opened - closed after each bracket
    if int(depth.max()) > MAX_JSON_DEPTH:
        raise MessageError(kind, "<payload>", f"JSON nested at most {MAX_JSON_DEPTH} deep",
                           reason="too_deep", got=f"{int(depth.max())} levels")
    if int(depth.min()) < 0 or int(depth[-1]) != 0:
        raise MessageError(kind, "<payload>", "one JSON object", reason="json",
                           got="brackets or braces that do not pair up")


def _check_schema(obj: dict[str, Any], schema: str) -> None:
    if "schema" not in obj:
        raise MessageError(schema, "schema", f"the string {schema!r}", reason="missing")
    if schema == DETECTIONS_SCHEMA and obj["schema"] == DETECTIONS_SCHEMA_V1:
        raise MessageError(schema, "schema", f"the string {schema!r} (/1 is no longer accepted: "
                           "add the detector's 'run' id)", reason="schema",
                           got=_short(obj["schema"]))
    if obj["schema"] != schema:
        raise MessageError(schema, "schema", f"the string {schema!r}", reason="schema",
                           got=_short(obj["schema"]))


def _message_error(cls: type[BaseModel], exc: ValidationError) -> MessageError:
    kind = str(getattr(cls, "SCHEMA", cls.__name__))
    err = exc.errors()[0]
    problem = (err.get("ctx") or {}).get("error")
    if isinstance(problem, _FieldProblem):
        got = problem.got if isinstance(problem.got, str) else _short(problem.got)
        return MessageError(kind, problem.field, problem.expected, reason="invalid", got=got)
    field = _path(err["loc"])
    info = _field_info(cls, err["loc"])
    expected = info.description if info is not None and info.description else err["msg"]
    if err["type"] == "missing":
        return MessageError(kind, field, expected, reason="missing", got="nothing (missing)")
    got = "NaN or Infinity" if err["type"] == "finite_number" else _short(err.get("input"))
    return MessageError(kind, field, expected, reason=_reason(err["type"]), got=got)


def _reason(error_type: str) -> str:
    if error_type == "finite_number":
        return "not_finite"
    if error_type.startswith(("greater_than", "less_than", "too_short", "too_long",
                              "string_too_")):
        return "range"
    if error_type.endswith(("_type", "_parsing")) or error_type in ("literal_error", "enum"):
        return "type"
    return "invalid"


def _path(loc: Sequence[int | str]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "<payload>"


def _field_info(cls: type[BaseModel], loc: Sequence[int | str]) -> FieldInfo | None:
    """The deepest named field along an error location, for its description."""
    info: FieldInfo | None = None
    model: type[BaseModel] | None = cls
    for part in loc:
        if isinstance(part, int):
            continue
        if model is None:
            break
        found = next((f for n, f in model.model_fields.items() if (f.alias or n) == part), None)
        if found is None:
            break
        info, model = found, _model_in(found.annotation)
    return info


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        if (found := _model_in(arg)) is not None:
            return found
    return None


def _check_matrix(field: str, rows: list[list[Any]], shape: list[int], what: str) -> None:
    h, w = shape
    if len(rows) != h:
        raise _FieldProblem(field, f"{h} rows (grid.shape[0]) of {w} {what}", f"{len(rows)} rows")
    for r, row in enumerate(rows):
        if len(row) != w:
            raise _FieldProblem(f"{field}[{r}]", f"{w} {what} (grid.shape[1])",
                                f"{len(row)} values")


def _int_matrix(values: Any) -> list[list[int]]:
    if hasattr(values, "astype"):  # numpy: one C-level conversion instead of H*W int() calls
        return values.astype("int64").tolist()
    return [[int(v) for v in row] for row in values]


def _short(value: Any) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN or Infinity"
    text = repr(value)
    return text if len(text) <= _GOT_MAX else text[:_GOT_MAX - 3] + "..."
