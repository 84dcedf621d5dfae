"""Who may say what on the bus: credentials, the router's ACL and TLS, with real zenoh sessions.

Every session is on 127.0.0.1 (free ports, scouting off); the router is a planner-role session
made with :func:`planner.bus_client.open_session` and generated credentials. "Nothing got through"
is checked after a marker that went the same way did get through, never by a bare sleep.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from planner.bus_client import BusConfig, BusKeys, open_session, zenoh_config
from planner.bus_security import (
    ACL_MESSAGES,
    BusCredentials,
    BusSecurity,
    SecurityConfigError,
    UserCredentials,
    acl_config,
    boat_user,
    generate_credentials,
)
from sim.sitl.ports import free_port

PREFIX = "trashfleet/secure-basin"
KEYS = BusKeys(PREFIX)
BOATS = ["scout-1", "cleaner-1"]
WAIT_S = 5.0


# -- helpers ------------------------------------------------------------------------------------
def free_endpoint(proto: str = "tcp") -> str:
    return f"{proto}/127.0.0.1:{free_port()}"


def wait_until(predicate: Callable[[], bool], timeout: float = WAIT_S) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


class Inbox:
    """Collects (key, payload) of the samples a zenoh callback sees (on zenoh's threads)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[tuple[str, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._items.append((str(sample.key_expr), sample.payload.to_bytes()))

    @property
    def items(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._items)

    def payloads(self) -> list[bytes]:
        return [p for _, p in self.items]

    def has(self, payload: bytes) -> bool:
        return payload in self.payloads()


def plain_client(endpoint: str, **extra: object) -> zenoh.Config:
    """A client config made with the zenoh API alone, as an outsider would."""
    conf = zenoh.Config()
    settings = {"mode": "client", "connect/endpoints": [endpoint], "listen/endpoints": [],
                "scouting/multicast/enabled": False, "scouting/gossip/enabled": False, **extra}
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def replies(session: zenoh.Session, key: str) -> list[bytes]:
    """Every reply, unconsolidated: by default zenoh keeps one reply per key (the newest),
    so a fake answer could silently replace the planner's."""
    # get returns once every queryable has answered; the timeout only bounds a lost one.
    got = session.get(key, timeout=WAIT_S, consolidation=zenoh.ConsolidationMode.NONE)
    return [r.ok.payload.to_bytes() for r in got if r.ok is not None]


class Mission:
    """A planner router with generated credentials, and clients of any role."""

    def __init__(self, creds: BusCredentials, proto: str = "tcp", acl: bool = True):
        self.creds, self.endpoint = creds, free_endpoint(proto)
        self._sessions: list[zenoh.Session] = []
        self.router = self._open(BusConfig(
            mode="router", listen=[self.endpoint], key_prefix=PREFIX,
            security=BusSecurity.for_role(creds, "planner", acl=acl)))
        # The planner's side: everything that got past the ACL under the prefix.
        self.planner_seen = Inbox()
        self.router.declare_subscriber(f"{PREFIX}/**", self.planner_seen)
        self.detections = Inbox()
        self.router.declare_subscriber(KEYS.all_detections, self.detections)
        self.latest_model = b"planner-model-0"
        self.router.declare_queryable(KEYS.model, self._answer_model)

    def _answer_model(self, query: zenoh.Query) -> None:
        query.reply(KEYS.model, self.latest_model)

    def _open(self, config: BusConfig | zenoh.Config) -> zenoh.Session:
        session = (open_session(config) if isinstance(config, BusConfig)
                   else zenoh.open(config))
        self._sessions.append(session)
        return session

    def client(self, role: str, vehicle: str | None = None) -> zenoh.Session:
        return self._open(BusConfig(
            mode="client", connect=[self.endpoint], key_prefix=PREFIX,
            security=BusSecurity.for_role(self.creds, role, vehicle=vehicle)))  # type: ignore[arg-type]

    def raw(self, conf: zenoh.Config) -> zenoh.Session:
        return self._open(conf)

    def boat_marker(self, boat: zenoh.Session, vehicle: str, tag: str) -> None:
        """Put a legitimate detection and wait until the planner has it: whatever the boat
        sent before on its link has been through the router by then."""
        publisher = boat.declare_publisher(KEYS.detections(vehicle))
        assert wait_until(lambda: publisher.matching_status.matching), \
            f"{vehicle} never learnt of the planner's detections subscriber"
        payload = f"marker-{tag}".encode()
        deadline = time.monotonic() + WAIT_S
        while not self.detections.has(payload) and time.monotonic() < deadline:
            publisher.put(payload)  # repeated: the first put may precede the route
            wait_until(lambda: self.detections.has(payload), 0.3)
        publisher.undeclare()
        assert self.detections.has(payload), f"{vehicle}'s own detections never arrived"

    def close(self) -> None:
        for session in reversed(self._sessions):
            with contextlib.suppress(zenoh.ZError):
                session.close()


@pytest.fixture(scope="module")
def creds(tmp_path_factory: pytest.TempPathFactory) -> BusCredentials:
    return generate_credentials(tmp_path_factory.mktemp("creds"), PREFIX, BOATS)


@pytest.fixture(scope="module")
def tls_creds(tmp_path_factory: pytest.TempPathFactory) -> BusCredentials:
    pytest.importorskip("cryptography")
    return generate_credentials(tmp_path_factory.mktemp("tls-creds"), PREFIX, BOATS, tls=True)


@pytest.fixture
def mission(creds: BusCredentials) -> Iterator[Mission]:
    m = Mission(creds)
    yield m
    m.close()


def with_password(src: Path, dst: Path, password: str) -> Path:
    body = json.loads(src.read_text())
    body["password"] = password
    for key in ("ca_certificate", "certificate", "private_key"):
        if key in body:
            body[key] = str((src.parent / body[key]).resolve())
    dst.write_text(json.dumps(body))
    return dst


# -- files --------------------------------------------------------------------------------------
def test_generated_files_are_private_and_round_trip(creds: BusCredentials) -> None:
    assert creds.path is not None
    folder = creds.path.parent
    files = [p for p in folder.rglob("*") if p.is_file()]
    assert {p.name for p in files} >= {"credentials.json", "router.dict", "planner.json",
                                       "viewer.json", "boat-scout-1.json", "boat-cleaner-1.json"}
    for p in files:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    lines = creds.dictionary_file.read_text().splitlines()
    assert sorted(line.split(":", 1)[0] for line in lines) == sorted(
        ["planner", "viewer", "boat-scout-1", "boat-cleaner-1"])
    assert BusCredentials.load(creds.path) == creds
    boat = UserCredentials.load(creds.user_for("boat", "scout-1").file)
    assert (boat.user, boat.role, boat.vehicle, boat.tls) == ("boat-scout-1", "boat", "scout-1",
                                                            False)
    # The passwords differ per user and are long enough to be worth something.
    passwords = [line.split(":", 1)[1] for line in lines]
    assert len(set(passwords)) == len(passwords) and min(map(len, passwords)) >= 24


def test_index_moves_with_its_folder(creds: BusCredentials, tmp_path: Path) -> None:
    assert creds.path is not None
    moved = tmp_path / "moved"
    (moved / "users").mkdir(parents=True)
    for p in creds.path.parent.rglob("*"):
        if p.is_file():
            target = moved / p.relative_to(creds.path.parent)
            target.write_bytes(p.read_bytes())
    loaded = BusCredentials.load(moved / "credentials.json")
    assert loaded.dictionary_file == (moved / "router.dict").resolve()
    assert all(e.file.is_relative_to(moved.resolve()) for e in loaded.users)


def test_acl_is_default_deny_and_consistent() -> None:
    acl = acl_config(PREFIX, BOATS)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rule_ids = {r["id"] for r in acl["rules"]}
    subject_ids = {s["id"] for s in acl["subjects"]}
    assert len(rule_ids) == len(acl["rules"])
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= rule_ids and set(policy["subjects"]) <= subject_ids
    for rule in acl["rules"]:
        assert rule["permission"] == "allow" and set(rule["messages"]) <= set(ACL_MESSAGES)
        assert rule["flows"] in (["ingress"], ["egress"])
    # Only the planner may put on model/plan/fleet or declare a queryable at all.
    for rule in acl["rules"]:
        if {"put", "declare_queryable", "reply"} & set(rule["messages"]) and \
                rule["flows"] == ["ingress"]:
            owner = rule["id"].split("-", 1)[0]
            topics = {f"{PREFIX}/{t}" for t in ("model", "plan", "fleet")}
            assert owner == "planner" or not topics & set(rule["key_exprs"]), rule
    assert {"usernames": ["boat-scout-1"], "cert_common_names": ["boat-scout-1"],
            "id": "boat-scout-1"} in acl_config(PREFIX, BOATS,
                                                require_certificates=True)["subjects"]


# -- authentication -----------------------------------------------------------------------------
def test_no_credentials_or_a_wrong_password_cannot_connect(
        mission: Mission, creds: BusCredentials, tmp_path: Path) -> None:
    with pytest.raises(zenoh.ZError):
        mission.raw(plain_client(mission.endpoint))
    viewer = creds.user_for("viewer").file
    password = UserCredentials.load(viewer).password
    with pytest.raises(zenoh.ZError):
        mission.raw(plain_client(mission.endpoint, **{
            "transport/auth/usrpwd": {"user": "viewer", "password": password + "x"}}))
    with pytest.raises(zenoh.ZError):  # a known password under another user name
        mission.raw(plain_client(mission.endpoint, **{
            "transport/auth/usrpwd": {"user": "mallory", "password": password}}))
    wrong = with_password(viewer, tmp_path / "viewer.json", "not-the-password-at-all")
    with pytest.raises(zenoh.ZError):
        open_session(BusConfig(mode="client", connect=[mission.endpoint], key_prefix=PREFIX,
                               security=BusSecurity(role="viewer", user_file=wrong)))
    # The right one does connect (so the refusals above are about the credentials).
    mission.raw(plain_client(mission.endpoint, **{
        "transport/auth/usrpwd": {"user": "viewer", "password": password}}))


# -- what each role may say ---------------------------------------------------------------------
def test_a_boat_reaches_the_planner_only_on_its_own_keys(mission: Mission) -> None:
    viewer_seen = Inbox()
    viewer = mission.client("viewer")
    for topic in (KEYS.model, KEYS.plan, KEYS.fleet):
        viewer.declare_subscriber(topic, viewer_seen)
    boat = mission.client("boat", "scout-1")

    # Another boat's key: the boat knows the planner subscribes (vehicles/*/detections), so
    # zenoh does send this put; the router's ACL drops it.
    spoof = boat.declare_publisher(KEYS.detections("cleaner-1"))
    assert wait_until(lambda: spoof.matching_status.matching)
    spoof.put(b"fake-cleaner-1")
    for key in (KEYS.model, KEYS.plan, KEYS.fleet, KEYS.state("cleaner-1"),
                f"{PREFIX}/vehicles/scout-1/other"):
        boat.put(key, b"fake-" + key.encode())
    boat.delete(KEYS.detections("scout-1"))
    boat.put(KEYS.state("scout-1"), b"own-state")  # allowed, though nobody reads it yet
    mission.boat_marker(boat, "scout-1", "1")
    mission.router.put(KEYS.model, b"planner-model-1")
    assert wait_until(lambda: viewer_seen.has(b"planner-model-1"))

    assert [p for p in mission.planner_seen.payloads() if p.startswith(b"fake")] == []
    assert {k for k, _ in mission.detections.items} == {KEYS.detections("scout-1")}
    assert viewer_seen.payloads() == [b"planner-model-1"]
    assert mission.planner_seen.has(b"own-state")


def test_a_boats_fake_queryable_does_not_answer(mission: Mission) -> None:
    boat = mission.client("boat", "scout-1")
    boat.declare_queryable(KEYS.model, lambda q: q.reply(KEYS.model, b"fake-model"))
    boat.declare_queryable(f"{PREFIX}/**", lambda q: q.reply(KEYS.plan, b"fake-any"))
    mission.boat_marker(boat, "scout-1", "q")
    viewer = mission.client("viewer")
    assert replies(viewer, KEYS.model) == [b"planner-model-0"]
    # Nor does the planner itself ever ask the boat (its declarations never got in).
    assert replies(mission.router, KEYS.model) == [b"planner-model-0"]


def test_a_viewer_reads_but_says_nothing(mission: Mission) -> None:
    viewer = mission.client("viewer")
    seen = Inbox()
    viewer.declare_subscriber(KEYS.model, seen)
    other_seen = Inbox()
    other = mission.client("viewer")
    other.declare_subscriber(KEYS.model, other_seen)
    assert replies(viewer, KEYS.model) == [b"planner-model-0"]

    for key in (KEYS.model, KEYS.plan, KEYS.fleet, KEYS.detections("scout-1")):
        viewer.put(key, b"viewer-" + key.encode())
    mission.router.put(KEYS.model, b"planner-model-1")
    assert wait_until(lambda: seen.has(b"planner-model-1") and other_seen.has(b"planner-model-1"))
    # Its marker: a boat's detection, through the router after the viewer's puts.
    mission.boat_marker(mission.client("boat", "cleaner-1"), "cleaner-1", "v")
    assert other_seen.payloads() == [b"planner-model-1"]
    assert [p for p in mission.planner_seen.payloads() if p.startswith(b"viewer")] == []
    # A viewer may not read the boats' detections either (subscription refused).
    spy = Inbox()
    viewer.declare_subscriber(KEYS.all_detections, spy)
    viewer.declare_subscriber(KEYS.detections("scout-1"), spy)
    mission.boat_marker(mission.client("boat", "scout-1"), "scout-1", "spy")
    assert spy.items == []


def test_without_the_acl_the_same_fakes_get_through(creds: BusCredentials) -> None:
    """The control for the tests above: they would see the fakes if the ACL let them."""
    m = Mission(creds, acl=False)
    try:
        seen = Inbox()
        m.client("viewer").declare_subscriber(KEYS.model, seen)
        boat = m.client("boat", "scout-1")
        boat.declare_queryable(KEYS.model, lambda q: q.reply(KEYS.model, b"fake-model"))
        publisher = boat.declare_publisher(KEYS.model)
        assert wait_until(lambda: publisher.matching_status.matching)
        publisher.put(b"fake-put")
        assert wait_until(lambda: seen.has(b"fake-put"))
        assert sorted(replies(m.client("viewer"), KEYS.model)) == [b"fake-model",
                                                                   b"planner-model-0"]
    finally:
        m.close()


# -- TLS ----------------------------------------------------------------------------------------
@pytest.fixture
def tls_mission(tls_creds: BusCredentials) -> Iterator[Mission]:
    m = Mission(tls_creds, proto="tls")
    yield m
    m.close()


def test_tls_client_with_a_mission_certificate_connects(tls_mission: Mission) -> None:
    assert tls_mission.endpoint.startswith("tls/")
    viewer = tls_mission.client("viewer")
    seen = Inbox()
    viewer.declare_subscriber(KEYS.model, seen)
    assert replies(viewer, KEYS.model) == [b"planner-model-0"]
    boat = tls_mission.client("boat", "scout-1")
    tls_mission.boat_marker(boat, "scout-1", "tls")
    tls_mission.router.put(KEYS.model, b"planner-model-1")
    assert wait_until(lambda: seen.has(b"planner-model-1"))


def test_tls_refuses_a_client_without_a_mission_certificate(
        tls_mission: Mission, tls_creds: BusCredentials, tmp_path: Path) -> None:
    viewer = UserCredentials.load(tls_creds.user_for("viewer").file)
    assert viewer.ca_certificate is not None
    auth = {"user": viewer.user, "password": viewer.password}
    with pytest.raises(zenoh.ZError):  # right password, no client certificate
        tls_mission.raw(plain_client(tls_mission.endpoint, **{
            "transport/auth/usrpwd": auth,
            "transport/link/tls/root_ca_certificate": str(viewer.ca_certificate)}))
    stranger = generate_credentials(tmp_path / "other", PREFIX, BOATS, tls=True)
    foreign = UserCredentials.load(stranger.user_for("viewer").file)
    with pytest.raises(zenoh.ZError):  # a certificate from another CA
        tls_mission.raw(plain_client(tls_mission.endpoint, **{
            "transport/auth/usrpwd": auth,
            "transport/link/tls": {"root_ca_certificate": str(viewer.ca_certificate),
                                   "connect_certificate": str(foreign.certificate),
                                   "connect_private_key": str(foreign.private_key),
                                   "enable_mtls": True}}))


def test_tls_identity_is_the_certificate_and_the_password(
        tls_mission: Mission, tls_creds: BusCredentials) -> None:
    """A boat's password with another boat's certificate connects (same CA) but says
    nothing: the ACL subject needs the user name and the certificate's common name."""
    scout = UserCredentials.load(tls_creds.user_for("boat", "scout-1").file)
    cleaner = UserCredentials.load(tls_creds.user_for("boat", "cleaner-1").file)
    mixed = tls_mission.raw(plain_client(tls_mission.endpoint, **{
        "transport/auth/usrpwd": {"user": scout.user, "password": scout.password},
        "transport/link/tls": {"root_ca_certificate": str(scout.ca_certificate),
                               "connect_certificate": str(cleaner.certificate),
                               "connect_private_key": str(cleaner.private_key),
                               "enable_mtls": True}}))
    publisher = mixed.declare_publisher(KEYS.detections("scout-1"))
    publisher.put(b"mixed-identity")
    tls_mission.boat_marker(tls_mission.client("boat", "scout-1"), "scout-1", "mixed")
    assert not tls_mission.detections.has(b"mixed-identity")
    assert not publisher.matching_status.matching


# -- configuration errors -----------------------------------------------------------------------
def test_tls_endpoint_without_certificates_is_a_config_error(creds: BusCredentials) -> None:
    with pytest.raises(SecurityConfigError, match="TLS but no certificates"):
        zenoh_config(BusConfig(mode="router", listen=["tls/127.0.0.1:7447"], key_prefix=PREFIX))
    with pytest.raises(SecurityConfigError, match="has no certificates"):
        zenoh_config(BusConfig(mode="client", connect=["tls/127.0.0.1:7447"], key_prefix=PREFIX,
                               security=BusSecurity.for_role(creds, "viewer")))


@pytest.mark.parametrize("body, expected", [
    ("{not json", "not valid JSON"),
    ('{"user": "viewer", "role": "viewer"}', "password: Field required"),
    ('{"user": "viewer", "password": "short", "role": "viewer"}', "at least 12"),
    ('{"user": "viewer", "password": "long-enough-pw", "role": "boss"}', "role"),
    ('{"user": "boat-x", "password": "long-enough-pw", "role": "boat"}', "vehicle"),
    ('{"user": "v", "password": "long-enough-pw", "role": "viewer", "certificate": "a.crt"}',
     "go together"),
    (('{"user": "v", "password": "long-enough-pw", "role": "viewer", "ca_certificate": "x", '
      '"certificate": "y", "private_key": "z"}'), "not a file"),
])
def test_a_bad_user_file_is_named_before_zenoh_opens(tmp_path: Path, body: str,
                                                     expected: str) -> None:
    path = tmp_path / "viewer.json"
    path.write_text(body)
    os.chmod(path, 0o600)
    config = BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"], key_prefix=PREFIX,
                       security=BusSecurity(role="viewer", user_file=path))
    with pytest.raises(SecurityConfigError, match=expected) as info:
        zenoh_config(config)
    assert str(info.value).startswith(f"{path}: ")


def test_a_missing_user_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.json"
    with pytest.raises(SecurityConfigError, match=f"{missing}: cannot read it"):
        zenoh_config(BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"],
                               security=BusSecurity(role="viewer", user_file=missing)))


def test_roles_and_modes_must_agree(creds: BusCredentials, tmp_path: Path) -> None:
    boat = BusSecurity.for_role(creds, "boat", vehicle="scout-1")
    with pytest.raises(SecurityConfigError, match="mode 'client'"):
        zenoh_config(BusConfig(mode="router", listen=["tcp/127.0.0.1:7447"], key_prefix=PREFIX,
                               security=boat))
    with pytest.raises(SecurityConfigError, match="expected a 'viewer'"):
        zenoh_config(BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"], key_prefix=PREFIX,
                               security=boat.model_copy(update={"role": "viewer"})))
    with pytest.raises(SecurityConfigError, match="made for prefix"):
        zenoh_config(BusConfig(mode="router", listen=["tcp/127.0.0.1:7447"], site="elsewhere",
                               security=BusSecurity.for_role(creds, "planner")))
    with pytest.raises(SecurityConfigError, match="no boat 'ghost'"):
        BusSecurity.for_role(creds, "boat", vehicle="ghost")
    with pytest.raises(SecurityConfigError, match="unique"):
        generate_credentials(tmp_path, PREFIX, ["a", "a"])
    assert boat_user("scout-1") == "boat-scout-1"


def test_the_planner_may_also_be_a_client_of_a_separate_router(creds: BusCredentials) -> None:
    """The ACL's planner rules, when the planner is not the router itself (e.g. a zenohd)."""
    m = Mission(creds)  # here only the router
    try:
        planner = m._open(BusConfig(mode="client", connect=[m.endpoint], key_prefix=PREFIX,
                                    security=BusSecurity.for_role(creds, "planner")))
        detections = Inbox()
        planner.declare_subscriber(KEYS.all_detections, detections)
        planner.declare_queryable(KEYS.plan, lambda q: q.reply(KEYS.plan, b"plan-0"))
        seen = Inbox()
        viewer = m.client("viewer")
        viewer.declare_subscriber(KEYS.plan, seen)
        publisher = planner.declare_publisher(KEYS.plan)
        assert wait_until(lambda: publisher.matching_status.matching)
        publisher.put(b"plan-1")
        assert wait_until(lambda: seen.has(b"plan-1"))
        assert replies(viewer, KEYS.plan) == [b"plan-0"]
        boat = m.client("boat", "scout-1").declare_publisher(KEYS.detections("scout-1"))
        assert wait_until(lambda: boat.matching_status.matching)
        boat.put(b"seen")
        assert wait_until(lambda: detections.has(b"seen"))
    finally:
        m.close()


def test_the_command_writes_a_mission(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from planner.bus_security import main

    assert main([str(tmp_path / "c"), "--prefix", PREFIX, "--vehicle", "scout-1"]) == 0
    loaded = BusCredentials.load(tmp_path / "c" / "credentials.json")
    assert loaded.vehicles == ["scout-1"] and not loaded.tls
    assert "boat-scout-1" in capsys.readouterr().out
