"""The site config schema: what a ``field_configs/<site>.yaml`` may say, checked field by field.

Only the *shape* of the file lives here (types, ranges, formats, which keys exist). Everything
that needs geometry or cross-field knowledge (valid polygons, holes in the area, water cells,
duplicate vehicle ids) is checked by :mod:`planner.site`, which also turns errors into messages
with dotted field paths and YAML line numbers.

Coordinate order, stated once for the whole file:

* polygon rings (``area.polygon``, ``area.holes``, ``deploy.polygon``) are lists of
  ``[lon, lat]`` pairs in WGS84 degrees, **longitude first**, as in GeoJSON. A ring may be given
  open or closed (first point repeated at the end).
* single points (``deploy.points``) are mappings ``{lat: ..., lon: ...}`` so they cannot be
  read the wrong way round.

The models are strict (no silent ``"5"`` -> ``5`` coercion) and reject unknown keys, so a typo
is an error, not an ignored setting.

The wire format (:mod:`planner.messages`) and the bus client use its small types (``Name``,
``KeyPrefix``, ``ZenohEndpoint``), so importing this module loads pydantic only: the policies
(and with them the sim and scipy) are imported when a policy name is first checked.
"""

from __future__ import annotations

import ipaddress
import re
from typing import Annotated, Literal, Self

from annotated_types import Len
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from sim.team import TeamName

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")
_MAVLINK_NET_RE = re.compile(r"^(udpin|udpout|udp|udpbcast|tcp|tcpin):([^:\s]+):(\d+)$")
_MAVLINK_SERIAL_RE = re.compile(r"^(serial:)?(/dev/[^\s,:]+|COM\d+)([,:]\d+)?$")
_ZENOH_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream|serial)/(\S+)$")
_ZENOH_HOSTPORT_RE = re.compile(r"^(\[[0-9A-Fa-f:]+\]|[^\s:/\[\]]+):(\d+)(#\S*)?$")


class _Strict(BaseModel):
    """Common settings: frozen, strict types, unknown keys are errors."""

    model_config = ConfigDict(frozen=True, strict=True, extra="forbid")


# -- small validated types -------------------------------------------------------------------
def _check_lonlat(point: list[float]) -> list[float]:
    lon, lat = point
    if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
        raise ValueError(
            f"expected [lon, lat] in degrees (longitude first, -180..180, then latitude, "
            f"-90..90), got {point}"
        )
    return point


def _check_ring(ring: list[list[float]]) -> list[list[float]]:
    distinct = {tuple(p) for p in ring}
    if len(distinct) < 3:
        raise ValueError(f"a ring needs at least 3 distinct [lon, lat] points, got {len(distinct)}")
    return ring


LonLat = Annotated[list[float], Len(2, 2), AfterValidator(_check_lonlat)]
"""One ``[lon, lat]`` vertex in WGS84 degrees."""

Ring = Annotated[list[LonLat], Len(min_length=3), AfterValidator(_check_ring)]
"""A polygon ring of ``[lon, lat]`` vertices, open or closed."""


def _check_name(value: str) -> str:
    if not _NAME_RE.match(value):
        raise ValueError(
            f"expected letters, digits, '-' or '_' (starting with a letter or digit; it is used in "
            f"Zenoh keys), got {value!r}"
        )
    return value


Name = Annotated[str, AfterValidator(_check_name)]


def _check_mavlink(value: str) -> str:
    net = _MAVLINK_NET_RE.match(value)
    if net and 1 <= int(net.group(3)) <= 65535:
        return value
    if not net and _MAVLINK_SERIAL_RE.match(value):
        return value
    raise ValueError(
        "expected a MAVLink connection string such as 'udpin:127.0.0.1:14550', "
        "'udpout:HOST:PORT', 'tcp:HOST:PORT' (port 1..65535) or a serial device such as "
        f"'/dev/ttyUSB0:57600', got {value!r}"
    )


MavlinkAddress = Annotated[str, AfterValidator(_check_mavlink)]

_FORWARD_RE = re.compile(r"^(udpin|udpout|udp):([^:\s]+):(\d+)$")


def check_forward(value: str) -> str:
    """``value`` if it is a UDP forward address (``udpout:``/``udpin:``); ValueError saying
    what is expected otherwise."""
    match = _FORWARD_RE.match(value)
    if match and 1 <= int(match.group(3)) <= 65535:
        return value
    raise ValueError("expected a ground station's UDP address such as "
                     f"'udpout:127.0.0.1:14550' or 'udpin:127.0.0.1:14551', got {value!r}")


ForwardAddress = Annotated[MavlinkAddress, AfterValidator(check_forward)]
"""Where the bridge forwards the fleet's MAVLink to a ground station (``forward:``)."""


def is_loopback_host(host: str) -> bool:
    """True for ``localhost`` and loopback IP addresses (a host name could resolve anywhere)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def forward_is_local(address: str) -> bool:
    """True when a forward address stays on this host (loopback or ``localhost``)."""
    return is_loopback_host(address.split(":")[1])


def _check_zenoh_endpoint(value: str) -> str:
    match = _ZENOH_ENDPOINT_RE.match(value)
    ok = match is not None
    if match is not None and match.group(1) in ("tcp", "udp", "tls", "quic", "ws"):
        hostport = _ZENOH_HOSTPORT_RE.match(match.group(2))
        ok = hostport is not None and 1 <= int(hostport.group(2)) <= 65535
    if not ok:
        raise ValueError(
            "expected a Zenoh endpoint '<protocol>/<address>' such as 'tcp/127.0.0.1:7447' "
            f"(protocol tcp, udp, tls, quic, ws, unixsock-stream or serial), got {value!r}"
        )
    return value


ZenohEndpoint = Annotated[str, AfterValidator(_check_zenoh_endpoint)]


def endpoint_is_local(endpoint: str) -> bool:
    """True for loopback IP endpoints and for transports that never leave the host."""
    proto, _, address = endpoint.partition("/")
    if proto in ("unixsock-stream", "serial"):
        return True
    return is_loopback_host(address.split("?", 1)[0].split("#", 1)[0].rsplit(":", 1)[0].strip("[]"))


def refuse_beyond_loopback(what: str, remote: list[str], example: str, switch: str) -> None:
    """The one error for addresses beyond this machine's loopback that a switch must allow."""
    if remote:
        raise ValueError(f"{what} {remote} are not loopback (expected e.g. {example}): "
                         f"set {switch}")


def _check_key_prefix(value: str) -> str:
    chunks = value.split("/")
    if any(not c or any(ch in c for ch in "*$#?") or c != c.strip() or " " in c for c in chunks):
        raise ValueError(
            "expected a Zenoh key prefix of '/'-separated non-empty chunks without wildcards "
            f"or spaces ('*', '$', '#', '?'), e.g. 'trashfleet/harbour', got {value!r}"
        )
    return value


KeyPrefix = Annotated[str, AfterValidator(_check_key_prefix)]


def _check_policy_ref(value: str) -> str:
    # The policies and the sim load only for a site that names a policy.
    from policies.registry import parse_policy_ref

    return str(parse_policy_ref(value))


PolicyRefText = Annotated[str, AfterValidator(_check_policy_ref)]
"""A policy reference as written in a site (parsed by :func:`policies.registry.parse_policy_ref`)."""


# -- sections --------------------------------------------------------------------------------
class AreaConfig(_Strict):
    """The water area: exactly one source, plus optional extra holes.

    ``polygon`` is the outer ring inline; ``geojson`` a Polygon/MultiPolygon Feature or
    FeatureCollection file; ``qgc_plan`` a QGroundControl ``.plan`` whose geofence inclusion
    polygons/circles are the area and exclusion ones the holes. File paths are relative to the
    YAML file. ``holes`` (piers, pontoons, moored boats) are subtracted from whichever source;
    a hole may reach over the area's edge (a pier attached to the quay), but must overlap it.
    """

    polygon: Ring | None = None
    geojson: str | None = None
    qgc_plan: str | None = None
    holes: list[Ring] = Field(default_factory=list)

    @model_validator(mode="after")
    def _one_source(self) -> AreaConfig:
        given = [k for k in ("polygon", "geojson", "qgc_plan") if getattr(self, k) is not None]
        if len(given) != 1:
            got = "none" if not given else " and ".join(given)
            raise ValueError(f"give exactly one of polygon, geojson or qgc_plan (got {got})")
        return self


class LatLonPoint(_Strict):
    """One WGS84 point, named fields so the order cannot be mixed up."""

    lat: float = Field(ge=-90.0, le=90.0)
    lon: float = Field(ge=-180.0, le=180.0)


class DeployConfig(_Strict):
    """Where vehicles start: water cells whose centre is inside ``polygon``, or the cells of
    ``points`` (each must be a water cell). At least one distinct cell per vehicle."""

    polygon: Ring | None = None
    points: Annotated[list[LatLonPoint], Len(min_length=1)] | None = None

    @model_validator(mode="after")
    def _one_form(self) -> DeployConfig:
        if (self.polygon is None) == (self.points is None):
            got = "both" if self.polygon is not None else "neither"
            raise ValueError(f"give exactly one of polygon or points (got {got})")
        return self


class VehicleConfig(_Strict):
    """One boat. ``cells_per_step`` defaults to the paper's 2 (scout) / 1 (cleaner)."""

    id: Name
    team: TeamName
    mavlink: MavlinkAddress
    sysid: int = Field(ge=1, le=255, description="MAVLink system id")
    speed_mps: float = Field(gt=0.0, le=30.0, description="cruise speed over water, m/s")
    camera_radius_m: float = Field(ge=0.0, le=1000.0, description="detection radius, metres")
    cells_per_step: int | None = Field(default=None, ge=1, le=10, description="grid cells moved per step")
    signing_key_file: str | None = Field(
        default=None, description="this boat's MAVLink 2 signing key file (relative to the site file), "
        "instead of mavlink_signing.key_file")


class MavlinkSigningConfig(_Strict):
    """MAVLink 2 signing for the whole fleet: ``key_file`` is the fleet's key (64 hex
    characters or 32 raw bytes; ``key_kind: passphrase`` for a MAVProxy passphrase file),
    relative to the site file; a boat's ``signing_key_file`` overrides it. With ``require``
    (default) the bridge drops frames from the fleet's system ids that are unsigned, wrongly
    signed or replayed."""

    key_file: str | None = None
    key_kind: Literal["auto", "hex", "raw", "passphrase"] = "auto"
    require: bool = True


class MissionConfig(_Strict):
    """Mission length and the wall-clock pace of a step."""

    steps: int = Field(ge=1, le=100_000, description="mission length in steps")
    step_seconds: float = Field(gt=0.0, le=3600.0, description="planned duration of one step")
    step_timeout_s: float | None = Field(
        default=None, gt=0.0, le=7200.0, description="give up waiting for a move after this (default 2x)"
    )
    return_home: bool = False  # RTL after a completed mission (otherwise the boats hold)
    return_home_on_error: bool = False  # RTL when the mission ends by an error (default: hold)

    @model_validator(mode="after")
    def _timeout_not_shorter(self) -> MissionConfig:
        if self.step_timeout_s is not None and self.step_timeout_s < self.step_seconds:
            raise ValueError(
                f"step_timeout_s ({self.step_timeout_s}) must be >= step_seconds "
                f"({self.step_seconds})"
            )
        return self


class AutopilotConfig(_Strict):
    """What the mission sets in each autopilot before arming (planner/autopilot_setup.py):
    polygon-only fence, this breach action, the boat's speed, a waypoint radius inside the
    arrival rule. ``restore_params``: put the parameters back as they were at the end."""

    fence_action: Literal["hold", "rtl", "report"] = Field(
        default="hold", description="what the autopilot does on a fence breach (hold = hold position)")
    restore_params: bool = False


DEFAULT_PREFIX_ROOT = "trashfleet"
RENAMED_ZENOH_KEYS = {"endpoints": "connect", "scouting": "multicast_scouting"}
"""Older spellings of ``zenoh:`` keys, refused with the new name."""


class ZenohConfig(_Strict):
    """How a node joins the Zenoh bus: the one definition the site's ``zenoh:`` section and
    every session (:class:`planner.bus_client.BusConfig`) use.

    ``mode`` is zenoh's: ``peer`` (default; tests and single-host runs), ``client`` (connects to
    a router, never listens), or ``router`` (serves as the router; there is no separate zenohd
    here). ``listen``: where this node listens (for the planner: where boats and viewers
    connect; ``trashfleet sim`` uses it with ``--site-ports``); ``connect``: what it connects
    to (a field router). Endpoints are zenoh locators such as ``tcp/127.0.0.1:7447``, and
    scouting is off unless asked for: endpoints are explicit. ``allow_remote`` is for field
    routers and boats on a real network: it permits listen endpoints beyond loopback and the
    two scouting switches; keep it off everywhere else.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[ZenohEndpoint] = Field(default_factory=list)
    connect: list[ZenohEndpoint] = Field(default_factory=list)
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    key_prefix: KeyPrefix | None = Field(
        default=None, description=f"the bus's key prefix; unset: '{DEFAULT_PREFIX_ROOT}/<site name>'")
    allow_remote: bool = Field(default=False, description="listen beyond 127.0.0.1 (and scout, if "
                               "asked): only for a field router on the boats' network")
    credentials: str | None = Field(
        default=None, description="the credentials index (credentials.json from "
        "'python -m planner.bus_security'), relative to the site file: the planner logs in as "
        "'planner' and, as the router, checks every login and enforces the roles")

    def prefix_for(self, site_name: str) -> str:
        """The key prefix of a bus for the site called ``site_name``: the configured one or
        ``trashfleet/<site_name>``."""
        return self.key_prefix or f"{DEFAULT_PREFIX_ROOT}/{site_name}"

    @model_validator(mode="before")
    @classmethod
    def _renamed_keys(cls, data: object) -> object:
        if isinstance(data, dict):
            for old, new in RENAMED_ZENOH_KEYS.items():
                if old in data:
                    raise ValueError(f"'{old}' is now called '{new}': rename the key")
        return data

    @model_validator(mode="after")
    def _check_network(self) -> Self:
        if self.mode == "client" and not self.connect:
            raise ValueError("mode 'client' needs at least one connect endpoint (a router)")
        if self.mode == "client" and self.listen:
            raise ValueError("mode 'client' does not listen: leave listen empty")
        if not self.allow_remote:
            refuse_beyond_loopback(
                "listen endpoints", [e for e in self.listen if not endpoint_is_local(e)],
                "'tcp/127.0.0.1:7447'", "allow_remote: true to listen on a real network (a "
                "field router), with credentials and tls/ endpoints")
            if self.multicast_scouting or self.gossip_scouting:
                raise ValueError("scouting reaches beyond this host: it needs allow_remote: true")
        if self.credentials is not None and self.mode != "router":
            raise ValueError("credentials need mode 'router': the planner's session is the "
                             "router that checks logins and enforces the access rules")
        return self


class PolicyConfig(_Strict):
    """Per team: a registered policy name or a checkpoint path (relative to the YAML).
    Unset means the planner's default."""

    scout: PolicyRefText | None = None
    cleaner: PolicyRefText | None = None


class SiteConfig(_Strict):
    """A whole site file."""

    name: Name
    description: str = ""
    area: AreaConfig
    cell_size_m: float = Field(gt=0.5, le=500.0, description="grid cell edge, metres")
    deploy: DeployConfig
    fleet: Annotated[list[VehicleConfig], Len(min_length=1)]
    mission: MissionConfig
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)
    autopilot: AutopilotConfig = Field(default_factory=AutopilotConfig)
    policy: PolicyConfig = Field(default_factory=PolicyConfig)
    mavlink_signing: MavlinkSigningConfig | None = None
    forward: list[ForwardAddress] = Field(
        default_factory=list, description="ground stations (QGroundControl, MAVProxy) the "
        "bridge shares the boats with, e.g. 'udpout:127.0.0.1:14550'; what they send is signed "
        "with the fleet's key, so each is trusted like the planner")
    forward_allow_remote: bool = Field(
        default=False, description="allow forward addresses beyond loopback: whoever can send "
        "from such an address commands the boats")

    @model_validator(mode="after")
    def _forward_local(self) -> Self:
        if not self.forward_allow_remote:
            refuse_beyond_loopback(
                "forward addresses", [a for a in self.forward if not forward_is_local(a)],
                "'udpout:127.0.0.1:14550'", "forward_allow_remote: true to share the boats with "
                "a ground station on another machine, which can then command them")
        return self
