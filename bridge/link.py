"""One MAVLink 2 link: a transport plus pymavlink's codec (encode, parse, signing outgoing).

pymavlink's ``MAVLink`` class is used only as a codec: bytes in, message objects out, and
messages packed to bytes; its blocking ``mavutil`` connection loop is not used. Each peer of a
transport gets its own parser, since several byte streams (TCP clients, UDP senders) can share
one link and a parser keeps partial-frame state. Parsers hold no key: signatures are checked by
the bridge per source system (:mod:`bridge.signing`), since one link can carry boats with
different keys. Outgoing frames are signed with the key the caller names.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .signing import SIGNING_EPOCH, SigningPolicy, check_key
from .transport import Address, Peer, Transport, make_transport

log = logging.getLogger(__name__)

MAX_PARSERS = 64  # byte streams (peers) a link parses at once
MessageCallback = Callable[[mavlink.MAVLink_message, "Link", Peer], None]
RejectCallback = Callable[[str], None]

GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190, what ground stations use

_SIGNING_EPOCH = SIGNING_EPOCH  # kept for importers of the old name


@dataclass
class LinkStats:
    """Counters since the link opened."""

    sent: int = 0
    received: int = 0
    bad: int = 0


def make_codec(
    sysid: int, compid: int, signing_key: bytes | None = None, link_id: int = 0,
    accept_unsigned: bool = False,
) -> mavlink.MAVLink:
    """A pymavlink codec object that encodes as (sysid, compid) and parses robustly.

    With ``signing_key`` it signs what it encodes and (pymavlink's own check) drops frames
    that are not signed with that key, unless ``accept_unsigned``.
    """
    codec = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    codec.robust_parsing = True  # bad bytes become BAD_DATA messages instead of exceptions
    if signing_key is not None:
        codec.signing.secret_key = check_key(signing_key)
        codec.signing.sign_outgoing = True
        codec.signing.link_id = link_id
        codec.signing.timestamp = int((time.time() - SIGNING_EPOCH) * 100_000)
        if accept_unsigned:
            codec.signing.allow_unsigned_callback = lambda _codec, _msgid: True
    return codec


def encode(codec: mavlink.MAVLink, msg: mavlink.MAVLink_message) -> bytes:
    """Pack one message, advancing the codec's sequence number as ``MAVLink.send`` would."""
    data = msg.pack(codec)
    codec.seq = (codec.seq + 1) % 256
    return data


class Link:
    """A transport that speaks MAVLink 2 as one (sysid, compid).

    Received messages go to ``on_message(msg, link, peer)``, frames that do not parse to
    ``on_reject("bad frame")``; ``send`` packs and sends a message to one peer or all of them,
    signed with ``key`` when one is given. ``signing`` supplies the signing timestamps (one
    clock for every link of a bridge, so they only go up); ``link_id`` goes into signatures.
    """

    def __init__(
        self,
        address: Address | str,
        on_message: MessageCallback,
        *,
        sysid: int = GCS_SYSID,
        compid: int = GCS_COMPID,
        link_id: int = 0,
        signing: SigningPolicy | None = None,
        on_reject: RejectCallback | None = None,
    ) -> None:
        self.transport: Transport = make_transport(address, self._on_data)
        self.address = self.transport.address
        self.stats = LinkStats()
        self.link_id = link_id & 0xFF
        self._on_message = on_message
        self._on_reject = on_reject
        self._signing = signing if signing is not None else SigningPolicy()
        self._sysid, self._compid = sysid, compid
        self._encoders: dict[bytes | None, mavlink.MAVLink] = {None: make_codec(sysid, compid)}
        self._seq = 0  # one sequence for every key: it is one sender
        self._parsers: dict[Peer, mavlink.MAVLink] = {}

    async def open(self) -> None:
        """Open the transport (raises TransportError)."""
        await self.transport.open()

    async def close(self) -> None:
        """Close the transport."""
        await self.transport.close()

    @property
    def peers(self) -> list[Peer]:
        """The peers the transport can send to now."""
        return self.transport.peers

    def send(self, msg: mavlink.MAVLink_message, peer: Peer | None = None, *,
             key: bytes | None = None) -> None:
        """Encode and send ``msg`` to ``peer`` (every known peer when None), signed with
        ``key`` when given."""
        self.transport.send(self._encode(msg, key), peer)
        self.stats.sent += 1

    def _encode(self, msg: mavlink.MAVLink_message, key: bytes | None) -> bytes:
        codec = self._encoders.get(key)
        if codec is None:
            codec = self._encoders[key] = make_codec(self._sysid, self._compid, key, self.link_id)
        codec.seq = self._seq
        if key is not None:
            codec.signing.timestamp = self._signing.next_timestamp()
        data = msg.pack(codec)
        self._seq = (self._seq + 1) % 256
        return data

    def _parser(self, peer: Peer) -> mavlink.MAVLink:
        """The parser of ``peer``'s byte stream; only the MAX_PARSERS most recent are kept
        (a stranger may send from thousands of ports; a forgotten UDP sender loses nothing,
        its datagrams hold whole frames)."""
        parser = self._parsers.pop(peer, None)
        if parser is None:
            parser = make_codec(0, 0)
            if len(self._parsers) >= MAX_PARSERS:
                del self._parsers[next(iter(self._parsers))]
        self._parsers[peer] = parser  # (re)inserted last: dicts keep insertion order
        return parser

    def _on_data(self, data: bytes, peer: Peer) -> None:
        try:
            messages = self._parser(peer).parse_buffer(data) or ()
        except mavlink.MAVError as exc:  # robust parsing makes this rare; never fatal
            self._bad(f"{exc}")
            return
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self._bad(getattr(msg, "reason", ""))
                continue
            self.stats.received += 1
            try:
                self._on_message(msg, self, peer)
            except Exception:  # one bad handler must not kill the transport's callback
                log.exception("%s: handler failed on %s", self.address, msg.get_type())

    def _bad(self, why: str) -> None:
        self.stats.bad += 1
        log.debug("%s: dropped bad frame: %s", self.address, why)
        if self._on_reject is not None:
            self._on_reject("bad frame")
