"""Forward the fleet's MAVLink to a ground station (QGroundControl, MAVProxy) and back.

What MAVProxy's ``--out`` and mavlink-router do, inside the bridge: every frame the bridge
accepts from a boat (its raw bytes, as received, signed or not) is copied to each forward
endpoint, so an operator's ground station sees every boat, its mode and position; what the
ground station sends is routed to the boat its ``target_system`` names (0, or a message with
no target such as a HEARTBEAT: every boat), over the link the bridge hears that boat on. The
operator can so take a boat over (MANUAL, RTL, ...): the planner sees the new mode in the
boat's HEARTBEAT and leaves the boat alone, as for a mode set from the radio.

Addresses: ``udpout:HOST:PORT`` (we send to a ground station listening there, QGC's default
``udpout:127.0.0.1:14550``; only datagrams from that very address are taken back) or
``udpin:HOST:PORT`` (ground stations send to us first; at most :data:`MAX_GCS_PEERS`).

Trust and signing: a fleet that signs (``require_signing``) drops unsigned frames, and a ground
station usually has no key. The ground station on loopback is trusted local software, as the
planner itself is, so what it routes to a boat is signed here with that boat's key (a fresh
timestamp, link id :data:`FORWARD_LINK_ID` + index, so it is a signing stream of its own).
That makes the forward endpoint as powerful as the key: a forward beyond loopback needs the
site's ``forward_allow_remote`` and is a trust decision (anyone who can send from that
address commands the boats). Two things are never routed: SETUP_SIGNING (it would change or
clear a boat's key and lock the planner out) and frames claiming a boat's own system id.

What comes in passes the bridge's edge rules: bytes that do not parse, frames from another
address, for no known boat, over the rate limit or refused above are dropped and counted in
``Bridge.rejected`` ("forward: ..." reasons, "bad frame"). Sending never blocks the planner's
own links: UDP sends are non-blocking, a ground station that does not keep up loses frames
(the socket's write buffer is bounded), and routing to the boats is rate limited.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import TYPE_CHECKING, cast

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .errors import TransportError
from .link import make_codec
from .signing import SigningPolicy
from .transport import Address, Peer, UdpTransport, parse_address

if TYPE_CHECKING:
    from .link import Link

log = logging.getLogger(__name__)

FORWARD_KINDS = ("udpout", "udpin")
MAX_GCS_PEERS = 8  # ground stations a udpin forward answers (the most recently heard)
MAX_BACKLOG_BYTES = 256 * 1024  # unsent bytes to a ground station before frames are dropped
ROUTE_RATE_HZ = 200.0  # frames per second routed to the boats (bursts up to ROUTE_BURST)
ROUTE_BURST = 400.0
FORWARD_LINK_ID = 200  # signing link id of forward 0 (1: 201, ...): apart from the links'
MAX_CODECS = 16  # (source, key) encoders kept for signing
NEVER_ROUTED = frozenset({"SETUP_SIGNING"})

Route = tuple["Link", Peer]
RouteOf = Callable[[int], Route | None]
"""sysid -> (link, peer) the bridge reaches that boat by, None for no such boat."""
Boats = Callable[[], list[int]]
RejectCallback = Callable[[str, str], None]


def check_forward_address(text: str) -> Address:
    """Parse a forward address; TransportError with a one-line reason unless it is udpout or
    udpin."""
    address = parse_address(text)
    if address.kind not in FORWARD_KINDS:
        raise TransportError(f"forward address {text!r}: expected udpout:HOST:PORT (a ground "
                             "station listening there) or udpin:HOST:PORT")
    return address


class _Bucket:
    """A token bucket: ``take()`` is False once more than the rate (plus burst) was taken."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst, self.tokens = rate, burst, burst
        self.last = time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class Forwarder:
    """One forward endpoint. Made and fed by :meth:`bridge.Bridge.add_forward`; counts what
    it refuses through ``on_reject(reason, detail)``."""

    def __init__(self, address: Address | str, *, route_of: RouteOf, boats: Boats,
                 signing: SigningPolicy, on_reject: RejectCallback, index: int = 0) -> None:
        self.address = address if isinstance(address, Address) else check_forward_address(address)
        if self.address.kind not in FORWARD_KINDS:
            raise TransportError(f"forward address {self.address}: expected udpout or udpin")
        self._route_of, self._boats = route_of, boats
        self._signing, self._on_reject = signing, on_reject
        self.link_id = (FORWARD_LINK_ID + index) & 0xFF
        # the ground stations: udpout's one address, or the udpin callers most recently heard
        self._udp = UdpTransport(self.address, self._received, max_peers=MAX_GCS_PEERS)
        self._fixed: tuple[str, int] | None = None
        if self.address.kind == "udpout":
            host = "127.0.0.1" if self.address.host == "localhost" else self.address.host
            self._fixed = (host, self.address.port)
        self._codecs: OrderedDict[tuple[int, int, bytes], mavlink.MAVLink] = OrderedDict()
        self._bucket = _Bucket(ROUTE_RATE_HZ, ROUTE_BURST)
        self.sent = 0  # frames copied to the ground station(s)
        self.routed = 0  # frames routed to a boat (counted once per boat)

    async def open(self) -> None:
        """Bind the socket (raises TransportError)."""
        try:
            await self._udp.open()
        except TransportError as exc:
            raise TransportError(f"cannot open forward {self.address}: {exc.__cause__ or exc}") from exc

    async def close(self) -> None:
        """Close the socket."""
        await self._udp.close()

    @property
    def local_port(self) -> int:
        """The port we send from and listen on (0 while closed)."""
        return self._udp.local_port

    # -- boats -> ground station ---------------------------------------------------------------

    def from_boat(self, frame: bytes | bytearray) -> None:
        """Copy one frame a boat sent (accepted by the bridge) to every ground station."""
        if not self._udp.is_open:
            return
        # asyncio queues what the socket cannot take at once, without bound: bound it here
        if self._udp.write_backlog > MAX_BACKLOG_BYTES:
            self._on_reject("forward: ground station backlog", str(self.address))
            return
        self._udp.send(bytes(frame))
        self.sent += 1

    # -- ground station -> boats ---------------------------------------------------------------

    def _received(self, data: bytes, peer: Peer) -> None:
        addr = cast(tuple[str, int], peer)
        if not self._takes_from(addr):
            self._on_reject("forward: not the ground station", f"{addr} on {self.address}")
            return
        # A datagram holds whole frames: a fresh parser for each, so that a garbage tail
        # (a half frame) cannot swallow the ground station's next datagram.
        try:
            messages = make_codec(0, 0).parse_buffer(data) or ()
        except mavlink.MAVError:  # robust parsing makes this rare; never fatal
            messages = ()
            self._on_reject("bad frame", f"from {addr} on forward {self.address}")
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self._on_reject("bad frame", f"from {addr} on forward {self.address}")
                continue
            try:
                self._route(msg, addr)
            except Exception:  # one odd frame must not stop the socket's callback
                log.exception("forward %s: failed to route %s", self.address, msg.get_type())
                self._on_reject("forward: unroutable", msg.get_type())

    def _takes_from(self, addr: tuple[str, int]) -> bool:
        """Whether we take ``addr``'s datagrams: a udpout forward only from the address it
        sends to; a udpin one from anyone (the transport answers the most recent few)."""
        return self._fixed is None or addr == self._fixed

    def _route(self, msg: mavlink.MAVLink_message, addr: tuple[str, int]) -> None:
        kind, src = msg.get_type(), msg.get_srcSystem()
        boats = self._boats()
        if msg.get_msgId() not in mavlink.mavlink_map:  # a garbage frame or another dialect
            self._on_reject("forward: unknown message", f"{kind} from {addr}")
            return
        if kind in NEVER_ROUTED:
            self._on_reject(f"forward: {kind} refused", f"from {addr}")
            return
        if src in boats:  # a ground station has its own system id; this one claims a boat's
            self._on_reject("forward: source is a boat", f"system {src} from {addr}")
            return
        target = getattr(msg, "target_system", 0)
        targets = boats if target == 0 else [target]
        if not targets or (target != 0 and target not in boats):
            self._on_reject("forward: no such boat", f"system {target} from {addr}")
            return
        if not self._bucket.take():
            self._on_reject("forward: rate limit", f"from {addr}")
            return
        for sysid in targets:
            route = self._route_of(sysid)
            if route is None:
                continue
            link, peer = route
            link.transport.send(self._signed(msg, self._signing.key_for(sysid)), peer)
            self.routed += 1

    def _signed(self, msg: mavlink.MAVLink_message, key: bytes | None) -> bytes:
        """``msg`` as the boat with ``key`` takes it: as received when the boat has no key,
        else packed again with the ground station's own ids and sequence, signed with the key
        (see the module doc for why that is sound only for a trusted ground station)."""
        if key is None:
            return bytes(msg.get_msgbuf())
        ident = (msg.get_srcSystem(), msg.get_srcComponent(), key)
        codec = self._codecs.pop(ident, None)
        if codec is None:
            codec = make_codec(ident[0], ident[1], key, self.link_id)
            if len(self._codecs) >= MAX_CODECS:
                self._codecs.popitem(last=False)
        self._codecs[ident] = codec
        codec.seq = msg.get_seq()
        codec.signing.timestamp = self._signing.next_timestamp()
        return bytes(msg.pack(codec))
