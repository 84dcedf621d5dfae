"""Who may say what on the bus: credentials, roles and the router's access control.

Three roles share a mission's Zenoh network:

* **planner** (one): the router. Publishes ``<prefix>/model``, ``plan`` and ``fleet``, answers
  late joiners' queries on them, subscribes to every boat's detections and state.
* **boat** (one user per vehicle id): publishes only ``<prefix>/vehicles/<its id>/detections``
  and ``.../state``.
* **viewer**: subscribes to and queries model, plan and fleet; publishes nothing.

Zenoh enforces it on the router: every client authenticates with a user name and password
(``transport/auth/usrpwd``; the router checks them against a dictionary file) and, with TLS,
a client certificate from the mission's CA whose common name is that user name (mTLS). The
router's ``access_control`` (:func:`acl_config`, default deny) then lets each user's
messages through by role. Anyone else cannot connect; a connected user's other messages are
dropped by the router.

Typical use::

    creds = generate_credentials(Path("runs/creds"), "trashfleet/harbour", ["scout-1"])
    router = BusConfig(mode="router", listen=["tcp/127.0.0.1:7447"], site="harbour",
                       security=BusSecurity.for_role(creds, "planner"))
    boat = BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"], site="harbour",
                     security=BusSecurity.for_role(creds, "boat", vehicle="scout-1"))

:func:`planner.bus_client.zenoh_config` calls :func:`apply_security`, which reads and checks
the files before zenoh is opened.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import logging
import os
import secrets
import stat
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Self, TypeVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    TypeAdapter,
    ValidationError,
    model_validator,
)

from planner.site_schema import KeyPrefix, Name

if TYPE_CHECKING:
    import zenoh

    from planner.bus_client import BusConfig

log = logging.getLogger(__name__)

Role = Literal["planner", "boat", "viewer"]

PLANNER_USER = "planner"
VIEWER_USER = "viewer"
INDEX_FILE = "credentials.json"
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1")

# Every message kind zenoh 1.10's ACL knows; the ACL names the allowed ones, the rest is denied.
ACL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
_TLS_PROTOCOLS = ("tls/", "quic/")
_PREFIX = TypeAdapter(KeyPrefix)
_NAMES = TypeAdapter(list[Name])
_Model = TypeVar("_Model", bound=BaseModel)


class SecurityConfigError(ValueError):
    """A credential file or a security setting is missing or wrong (raised before zenoh opens)."""


def boat_user(vehicle: str) -> str:
    """The user name (and certificate common name) of boat ``vehicle``."""
    # Prefixed so that a vehicle called "planner" or "viewer" cannot take those roles.
    return f"boat-{vehicle}"


# -- files --------------------------------------------------------------------------------------
class UserCredentials(BaseModel):
    """One user's credentials file (JSON, 0600): all a node of that role needs.

    Certificate paths are relative to the file's folder (or absolute); the three are all set
    (TLS) or all absent.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    user: Name
    password: str = Field(min_length=12)
    role: Role
    vehicle: Name | None = None
    ca_certificate: Path | None = None
    certificate: Path | None = None
    private_key: Path | None = None

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if (self.role == "boat") != (self.vehicle is not None):
            raise ValueError("'vehicle' is required for role 'boat' and only for it")
        tls = [self.ca_certificate, self.certificate, self.private_key]
        if any(p is None for p in tls) and any(p is not None for p in tls):
            raise ValueError("ca_certificate, certificate and private_key go together (TLS): "
                             "set all three or none")
        return self

    @property
    def tls(self) -> bool:
        return self.certificate is not None

    @classmethod
    def load(cls, path: Path) -> UserCredentials:
        """Read and validate ``path``; certificate paths come back absolute and checked."""
        path = Path(path)
        creds = _read_model(cls, path, "a user credentials file {user, password, role[, "
                                       "vehicle, ca_certificate, certificate, private_key]}")
        _warn_if_readable_by_others(path)
        base = path.parent
        resolved = {k: _existing(base, getattr(creds, k), path, k)
                    for k in ("ca_certificate", "certificate", "private_key")
                    if getattr(creds, k) is not None}
        return creds.model_copy(update=resolved)


class UserEntry(BaseModel):
    """One user as the mission index lists it (no secret here)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    user: Name
    role: Role
    vehicle: Name | None = None
    file: Path


class BusCredentials(BaseModel):
    """The index of a mission's credentials (``credentials.json``): which file is whose.

    Made by :func:`generate_credentials`; a site config can point at a real one with
    :meth:`load`. Paths are stored relative to the index's folder so it can be moved whole.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    prefix: KeyPrefix
    vehicles: list[Name]
    dictionary_file: Path
    ca_certificate: Path | None = None
    users: list[UserEntry]
    _path: Path | None = PrivateAttr(default=None)  # where it was saved or loaded

    @property
    def tls(self) -> bool:
        return self.ca_certificate is not None

    @property
    def path(self) -> Path | None:
        """The index file this was saved to or loaded from, if any."""
        return self._path

    def user_for(self, role: Role, vehicle: str | None = None) -> UserEntry:
        """The entry of ``role`` (boat: of ``vehicle``); the first viewer for ``viewer``."""
        for entry in self.users:
            if entry.role == role and (role != "boat" or entry.vehicle == vehicle):
                return entry
        what = f"boat {vehicle!r}" if role == "boat" else role
        raise SecurityConfigError(f"no {what} user in these credentials (users: "
                                  f"{[e.user for e in self.users]})")

    def save(self, path: Path) -> Path:
        """Write the index as JSON (paths relative to ``path``'s folder where possible)."""
        base = path.parent.resolve()
        data = self.model_dump(mode="json")
        data["dictionary_file"] = _relative(self.dictionary_file, base)
        data["ca_certificate"] = (None if self.ca_certificate is None
                                  else _relative(self.ca_certificate, base))
        for entry in data["users"]:
            entry["file"] = _relative(Path(entry["file"]), base)
        _write_private(path, json.dumps(data, indent=2) + "\n")
        self._path = path.resolve()
        return path

    @classmethod
    def load(cls, path: Path) -> BusCredentials:
        """Read ``path`` (JSON or YAML), resolving its paths against its folder."""
        path = Path(path)
        creds = _read_model(cls, path, "a credentials index {prefix, vehicles, "
                                       "dictionary_file, users[, ca_certificate]}")
        base = path.parent
        loaded = creds.model_copy(update={
            "dictionary_file": _existing(base, creds.dictionary_file, path, "dictionary_file"),
            "ca_certificate": (None if creds.ca_certificate is None else
                               _existing(base, creds.ca_certificate, path, "ca_certificate")),
            "users": [e.model_copy(update={"file": _existing(base, e.file, path,
                                                             f"users[{e.user}].file")})
                      for e in creds.users]})
        loaded._path = path.resolve()
        return loaded


def _read_model(model: type[_Model], path: Path, expected: str) -> _Model:
    """Parse and validate a JSON (or YAML) file; any failure names the file and what was
    expected."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SecurityConfigError(f"{path}: cannot read it ({exc.strerror}); expected "
                                  f"{expected}") from exc
    yaml_file = path.suffix in (".yaml", ".yml")
    try:
        if yaml_file:
            import yaml  # only for hand-written indexes

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # json's ValueError or yaml's YAMLError
        raise SecurityConfigError(f"{path}: not valid {'YAML' if yaml_file else 'JSON'} "
                                  f"({exc}); expected {expected}") from exc
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'file'}: {e['msg']}"
                             for e in exc.errors())
        raise SecurityConfigError(f"{path}: {problems}; expected {expected}") from exc


def _existing(base: Path, p: Path, owner: Path, field: str) -> Path:
    full = p if p.is_absolute() else base / p
    if not full.is_file():
        raise SecurityConfigError(f"{owner}: {field} names {full}, which is not a file")
    return full.resolve()


def _relative(p: Path, base: Path) -> str:
    try:
        return str(Path(p).resolve().relative_to(base))
    except ValueError:
        return str(Path(p).resolve())


def _write_private(path: Path, text: str | bytes) -> None:
    """Create ``path`` readable by its owner only (0600), from the first byte on."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = text.encode() if isinstance(text, str) else text
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)  # O_CREAT's mode does not apply to an existing file
        os.write(fd, data)
    finally:
        os.close(fd)


def _warn_if_readable_by_others(path: Path) -> None:
    if os.name == "posix" and path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("%s holds a password but others may read it: chmod 600 it", path)


# -- generation ---------------------------------------------------------------------------------
def generate_credentials(folder: Path, prefix: str, vehicle_ids: Sequence[str], *,
                         tls: bool = False, viewers: Sequence[str] = (VIEWER_USER,),
                         router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
                         valid_days: int = 30) -> BusCredentials:
    """Write fresh credentials for a mission under ``folder`` and return their index.

    Writes ``router.dict`` (zenoh's usrpwd dictionary, ``user:password`` lines), one
    ``users/<user>.json`` per user (planner, ``boat-<id>`` per vehicle, each viewer) and
    ``credentials.json`` (the index), all 0600. With ``tls`` also ``tls/ca.crt`` and a
    certificate and key per user (common name = user name), signed by a CA whose private key
    is never written (add a boat: generate again). The planner's certificate names
    ``router_hosts`` (host names or IPs the boats connect to) as the server's.
    """
    folder = Path(folder)
    keys = _check_ids(prefix, vehicle_ids, viewers)
    users: list[tuple[str, Role, str | None]] = [
        (PLANNER_USER, "planner", None),
        *[(boat_user(v), "boat", v) for v in keys],
        *[(v, "viewer", None) for v in viewers]]
    passwords = {u: secrets.token_urlsafe(24) for u, _, _ in users}
    dictionary = folder / "router.dict"
    _write_private(dictionary, "".join(f"{u}:{passwords[u]}\n" for u in passwords))
    ca_file: Path | None = None
    certs: dict[str, tuple[Path, Path]] = {}
    if tls:
        ca_file, certs = _write_tls(folder / "tls", [u for u, _, _ in users], router_hosts,
                                    valid_days)
    entries = []
    for user, role, vehicle in users:
        file = folder / "users" / f"{user}.json"
        body: dict[str, Any] = {"user": user, "password": passwords[user], "role": role}
        if vehicle is not None:
            body["vehicle"] = vehicle
        if tls:
            assert ca_file is not None
            crt, key = certs[user]
            body |= {"ca_certificate": os.path.relpath(ca_file, file.parent),
                     "certificate": os.path.relpath(crt, file.parent),
                     "private_key": os.path.relpath(key, file.parent)}
        _write_private(file, json.dumps(body, indent=2) + "\n")
        entries.append(UserEntry(user=user, role=role, vehicle=vehicle, file=file.resolve()))
    creds = BusCredentials(prefix=prefix, vehicles=keys, dictionary_file=dictionary.resolve(),
                           ca_certificate=None if ca_file is None else ca_file.resolve(),
                           users=entries)
    creds.save(folder / INDEX_FILE)
    return creds


def _check_ids(prefix: str, vehicle_ids: Sequence[str], viewers: Sequence[str]) -> list[str]:
    try:
        _PREFIX.validate_python(prefix)
        vehicles = _NAMES.validate_python(list(vehicle_ids))
        _NAMES.validate_python(list(viewers))
    except ValidationError as exc:
        raise SecurityConfigError(f"cannot make credentials: {exc}") from exc
    names = [PLANNER_USER, *(boat_user(v) for v in vehicles), *viewers]
    if len(set(names)) != len(names):
        raise SecurityConfigError(f"user names must be unique, got {names}")
    return vehicles


def _write_tls(folder: Path, users: Sequence[str], router_hosts: Sequence[str],
               valid_days: int) -> tuple[Path, dict[str, tuple[Path, Path]]]:
    """A throwaway CA and one certificate + key per user (mTLS), as PEM files."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = dt.datetime.now(dt.UTC)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=valid_days)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name("trashfleet mission CA")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, key_cert_sign=True, crl_sign=True,
                                       encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                         critical=False)
          .sign(ca_key, hashes.SHA256()))
    ca_file = folder / "ca.crt"
    _write_private(ca_file, ca.public_bytes(serialization.Encoding.PEM))
    out: dict[str, tuple[Path, Path]] = {}
    for user in users:
        key = ec.generate_private_key(ec.SECP256R1())
        builder = (x509.CertificateBuilder().subject_name(name(user)).issuer_name(ca_name)
                   .public_key(key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(start).not_valid_after(end)
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                                  critical=True)
                   .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH,
                                                         ExtendedKeyUsageOID.SERVER_AUTH]),
                                  critical=False)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                       ca_key.public_key()), critical=False))
        if user == PLANNER_USER:
            # rustls checks the server's name against the SAN only; the CN is for the ACL.
            builder = builder.add_extension(x509.SubjectAlternativeName(_san(router_hosts)),
                                            critical=False)
        cert = builder.sign(ca_key, hashes.SHA256())
        crt_file, key_file = folder / f"{user}.crt", folder / f"{user}.key"
        _write_private(crt_file, cert.public_bytes(serialization.Encoding.PEM))
        _write_private(key_file, key.private_bytes(serialization.Encoding.PEM,
                                                   serialization.PrivateFormat.PKCS8,
                                                   serialization.NoEncryption()))
        out[user] = (crt_file, key_file)
    return ca_file, out


def _san(hosts: Iterable[str]) -> list[Any]:
    from cryptography import x509

    names: list[Any] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


# -- access control -----------------------------------------------------------------------------
def acl_config(prefix: str, vehicle_ids: Sequence[str], *,
               planner_user: str = PLANNER_USER, viewers: Sequence[str] = (VIEWER_USER,),
               require_certificates: bool = False) -> dict[str, Any]:
    """zenoh 1.10 ``access_control`` for a mission (default deny), to set on the router.

    A rule applies to the messages one client's link carries: ``ingress`` what the router
    receives from it, ``egress`` what the router sends it. A message relayed from client A to
    client B must pass A's ingress and B's egress. Declarations pass only where their key
    expression is *included* in a rule's (measured: a boat's egress rule on its own
    detections key does not admit the planner's ``vehicles/*/detections`` subscriber, so the
    boat's publisher would never match and it would send nothing).

    With ``require_certificates`` a subject must show both the user name and a TLS
    certificate with that common name (zenoh ANDs the fields of one subject).
    """
    topics = [f"{prefix}/{t}" for t in ("model", "plan", "fleet")]
    vehicles_any = [f"{prefix}/vehicles/*/detections", f"{prefix}/vehicles/*/state"]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def grant(subject: str, user: str, allowed: Mapping[str, tuple[Sequence[str],
                                                              Sequence[str]]]) -> None:
        names = []
        for rid, (messages, keys) in allowed.items():
            flow = rid.rsplit("-", 1)[1]
            rules.append({"id": f"{subject}-{rid}", "permission": "allow", "flows": [flow],
                          "messages": list(messages), "key_exprs": list(keys)})
            names.append(f"{subject}-{rid}")
        who: dict[str, Any] = {"id": subject, "usernames": [user]}
        if require_certificates:
            who["cert_common_names"] = [user]
        subjects.append(who)
        policies.append({"id": subject, "rules": names, "subjects": [subject]})

    grant("planner", planner_user, {
        # Publishing and answering late joiners; declaring its subscriber on detections.
        "out-ingress": (["put", "declare_queryable", "reply"], topics),
        "in-ingress": (["declare_subscriber"], vehicles_any),
        # What it receives: detections and state, queries on its topics; and viewers'
        # subscriptions, so that its publishers know they have readers.
        "recv-egress": (["put"], vehicles_any),
        "queries-egress": (["query", "declare_subscriber"], topics),
    })
    for vehicle in vehicle_ids:
        own = [f"{prefix}/vehicles/{vehicle}/detections", f"{prefix}/vehicles/{vehicle}/state"]
        grant(f"boat-{vehicle}", boat_user(vehicle), {
            "pub-ingress": (["put"], own),
            # The planner's subscriber on vehicles/*/..., so the boat's publisher matches.
            "sub-egress": (["declare_subscriber"], [*own, *vehicles_any]),
        })
    for viewer in viewers:
        grant(f"viewer-{viewer}", viewer, {
            "read-ingress": (["declare_subscriber", "query"], topics),
            "read-egress": (["put", "reply"], topics),
        })
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# -- sessions -----------------------------------------------------------------------------------
class BusSecurity(BaseModel):
    """The security part of a :class:`planner.bus_client.BusConfig`: who this node is.

    ``user_file`` is this node's :class:`UserCredentials` file. A planner that listens (mode
    ``router`` or ``peer``) also needs ``mission_file``, the :class:`BusCredentials` index,
    for the password dictionary and the users the ACL knows. ``acl=False`` keeps the
    authentication but lets any authenticated user say anything (debugging only).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    role: Role
    user_file: Path
    mission_file: Path | None = None
    acl: bool = True

    @classmethod
    def for_role(cls, creds: BusCredentials, role: Role, *, vehicle: str | None = None,
                 acl: bool = True) -> BusSecurity:
        """The security of ``role`` (boats: of ``vehicle``) from an index made by
        :func:`generate_credentials` or read by :meth:`BusCredentials.load`."""
        if role == "boat" and vehicle is None:
            raise SecurityConfigError("role 'boat' needs vehicle=<its id>")
        entry = creds.user_for(role, vehicle)
        mission = None
        if role == "planner":
            if creds.path is None:
                raise SecurityConfigError("these credentials were never saved: the planner "
                                          "needs the index file (BusCredentials.save)")
            mission = creds.path
        return cls(role=role, user_file=entry.file, mission_file=mission, acl=acl)


def apply_security(conf: zenoh.Config, config: BusConfig) -> zenoh.Config:
    """Add ``config.security`` to ``conf`` (authentication, TLS, the router's ACL).

    Reads and checks every file first; raises :class:`SecurityConfigError` (a ValueError)
    naming the file or setting at fault. A ``tls/`` or ``quic/`` endpoint without
    certificates is refused here rather than failing inside zenoh.
    """
    security = config.security
    tls_endpoints = [e for e in (*config.listen, *config.connect) if e.startswith(_TLS_PROTOCOLS)]
    if security is None:
        if tls_endpoints:
            raise SecurityConfigError(
                f"endpoints {tls_endpoints} use TLS but no certificates are configured: set "
                "BusConfig.security to a BusSecurity whose user file has ca_certificate, "
                "certificate and private_key (generate_credentials(..., tls=True))")
        return conf
    user = UserCredentials.load(security.user_file)
    _check_role(security, user, config)
    if tls_endpoints and not user.tls:
        raise SecurityConfigError(
            f"endpoints {tls_endpoints} use TLS but {security.user_file} has no "
            "certificates: expected ca_certificate, certificate and private_key "
            "(generate_credentials(..., tls=True))")
    auth: dict[str, Any] = {"user": user.user, "password": user.password}
    listens = config.mode in ("router", "peer")
    mission = None
    if security.role == "planner" and listens:
        mission = _load_mission(security, config)
        auth["dictionary_file"] = str(mission.dictionary_file)
    _insert(conf, "transport/auth/usrpwd", auth)
    if user.tls:
        _insert(conf, "transport/link/tls", {
            "root_ca_certificate": str(user.ca_certificate),
            "listen_certificate": str(user.certificate),
            "listen_private_key": str(user.private_key),
            "connect_certificate": str(user.certificate),
            "connect_private_key": str(user.private_key),
            "enable_mtls": True,
            "verify_name_on_connect": True})
    if mission is not None and security.acl:
        viewers = [e.user for e in mission.users if e.role == "viewer"]
        assert config.key_prefix is not None  # BusConfig's validator always sets it
        _insert(conf, "access_control", acl_config(
            config.key_prefix, mission.vehicles, planner_user=user.user, viewers=viewers,
            require_certificates=user.tls))
    return conf


def _check_role(security: BusSecurity, user: UserCredentials, config: BusConfig) -> None:
    if user.role != security.role:
        raise SecurityConfigError(f"{security.user_file}: holds the credentials of a "
                                  f"{user.role!r}, expected a {security.role!r}")
    if security.role != "planner" and config.mode != "client":
        raise SecurityConfigError(f"a {security.role} joins as mode 'client' (it must not "
                                  f"accept connections), got mode {config.mode!r}")
    if security.role == "planner" and config.mode != "client" and security.mission_file is None:
        raise SecurityConfigError("a planner in mode router/peer accepts connections: it needs "
                                  "mission_file (the credentials index) for the passwords "
                                  "and the ACL")


def _load_mission(security: BusSecurity, config: BusConfig) -> BusCredentials:
    assert security.mission_file is not None
    mission = BusCredentials.load(security.mission_file)
    if mission.prefix != config.key_prefix:
        raise SecurityConfigError(f"{security.mission_file}: made for prefix "
                                  f"{mission.prefix!r}, but the bus uses "
                                  f"{config.key_prefix!r}")
    return mission


def _insert(conf: zenoh.Config, key: str, value: Any) -> None:
    conf.insert_json5(key, json.dumps(value))


# -- command line -------------------------------------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    """``python -m planner.bus_security FOLDER --prefix P --vehicle ID ... [--tls]``."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m planner.bus_security",
        description="Write a mission's bus credentials (passwords, ACL users, TLS certificates).")
    parser.add_argument("folder", type=Path, help="where to write them (created)")
    parser.add_argument("--prefix", required=True, help="the bus key prefix, e.g. trashfleet/site")
    parser.add_argument("--vehicle", action="append", default=[], help="a boat id (repeat)")
    parser.add_argument("--viewer", action="append", default=None, help="a viewer user (repeat)")
    parser.add_argument("--tls", action="store_true", help="also a CA and mTLS certificates")
    parser.add_argument("--router-host", action="append", default=None,
                        help="a name or IP boats use to reach the router (repeat; TLS)")
    parser.add_argument("--valid-days", type=int, default=30)
    args = parser.parse_args(argv)
    creds = generate_credentials(
        args.folder, args.prefix, args.vehicle, tls=args.tls,
        viewers=args.viewer or (VIEWER_USER,),
        router_hosts=args.router_host or DEFAULT_ROUTER_HOSTS, valid_days=args.valid_days)
    print(f"wrote {creds.path}")
    for entry in creds.users:
        print(f"  {entry.role:8} {entry.user:24} {entry.file}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def planner_security(site: Any) -> BusSecurity | None:
    """The planner's security from a loaded site's ``zenoh.credentials`` (None when unset);
    the index path is relative to the site file."""
    if site.zenoh.credentials is None:
        return None
    index = (Path(site.path).parent / site.zenoh.credentials).resolve()
    return BusSecurity.for_role(BusCredentials.load(index), "planner")
