"""Byte transports autopilots speak: UDP (both roles), TCP (both roles) and serial.

Addresses follow mavutil/MAVProxy spelling:

- ``udpin:HOST:PORT``  listen for datagrams; answer every peer that has sent us one
  (what a GCS does for ArduPilot SITL's ``--out`` or a telemetry radio bridge).
- ``udpout:HOST:PORT`` send datagrams to HOST:PORT and read the answers (the vehicle listens).
- ``tcp:HOST:PORT``    connect to a TCP server (ArduPilot SITL's ``tcp:127.0.0.1:5760``);
  reconnects with back-off when the connection drops.
- ``tcpin:HOST:PORT``  accept TCP clients; each client is its own peer.
- ``serial:DEVICE:BAUD`` a serial port (needs pyserial, imported only when used).

``udp:`` means ``udpin:`` as in mavutil, and a ``//`` after the scheme (MAVSDK spelling) is
accepted. A transport hands every chunk of bytes to a callback with the *peer* it came from,
because one UDP socket or TCP server can carry several vehicles and each byte stream needs its
own MAVLink parser.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import queue
import threading
from abc import ABC, abstractmethod
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any, cast

from .errors import TransportError

log = logging.getLogger(__name__)

Peer = Hashable
"""Who bytes came from on a transport: an (host, port) pair for UDP, a counter for TCP."""

DataCallback = Callable[[bytes, Peer], None]
FailureCallback = Callable[[str, BaseException], None]

_KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")
_ALIASES = {"udp": "udpin", "tcpout": "tcp"}


@dataclass(frozen=True)
class Address:
    """A parsed transport address."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_address(text: str) -> Address:
    """Parse ``kind:host:port`` / ``serial:device:baud``; raise TransportError when malformed."""
    scheme, sep, rest = text.partition(":")
    scheme = _ALIASES.get(scheme.lower(), scheme.lower())
    if not sep or scheme not in _KINDS:
        raise TransportError(
            f"bad MAVLink address {text!r}: expected one of "
            "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, serial:DEVICE:BAUD"
        )
    rest = rest.removeprefix("//")
    if scheme == "serial":
        device, _, baud = rest.rpartition(":")
        if not device:
            device, baud = rest, "57600"
        return Address("serial", device=device, baud=_int_field(text, baud, "baud rate"))
    host, _, port = rest.rpartition(":")
    if scheme == "udpin" and not host:
        host = "127.0.0.1"  # listening defaults to loopback: widen it only on purpose
    if not host:
        raise TransportError(f"bad MAVLink address {text!r}: missing host")
    return Address(scheme, host=host, port=_int_field(text, port, "port"))


def _int_field(text: str, value: str, what: str) -> int:
    try:
        number = int(value)
    except ValueError:
        raise TransportError(
            f"bad MAVLink address {text!r}: {what} {value!r} is not a number") from None
    if number < 0:
        raise TransportError(f"bad MAVLink address {text!r}: {what} must not be negative")
    return number


class Transport(ABC):
    """Moves bytes to and from peers; subclasses implement one address kind."""

    def __init__(self, address: Address, on_data: DataCallback) -> None:
        self.address = address
        self._on_data = on_data
        self.on_failure: FailureCallback | None = None  # a background task of ours died

    def _watch(self, task: asyncio.Task) -> asyncio.Task:
        """Report ``task`` to ``on_failure`` if it dies of anything but cancellation."""
        def done(t: asyncio.Task) -> None:
            if t.cancelled() or (exc := t.exception()) is None:
                return
            if self.on_failure is not None:
                self.on_failure(t.get_name(), exc)
            else:
                log.error("%s: task %s died", self.address, t.get_name(), exc_info=t.exception())
        task.add_done_callback(done)
        return task

    @abstractmethod
    async def open(self) -> None:
        """Bind, listen or connect; raise TransportError when that fails."""

    @abstractmethod
    def send(self, data: bytes, peer: Peer | None = None) -> None:
        """Send to one peer, or to every known peer when ``peer`` is None. Never blocks."""

    @abstractmethod
    async def close(self) -> None:
        """Release sockets, tasks and threads."""

    @property
    def local_port(self) -> int:
        """The bound port (useful after binding port 0); 0 where it has no meaning."""
        return 0

    @property
    def peers(self) -> list[Peer]:
        """The peers ``send(data)`` reaches now."""
        return []

    def has_peer(self, peer: Peer) -> bool:
        """Whether ``peer``'s byte stream still exists (a closed TCP connection does not)."""
        return peer in self.peers


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self._owner._received(data, addr[:2])

    def error_received(self, exc: Exception) -> None:
        # ICMP "port unreachable" while the other side is not up yet: expected, keep going.
        log.debug("udp %s: %s", self._owner.address, exc)


MAX_UDP_PEERS = 32
"""Senders a ``udpin`` link remembers (the most recently heard): anyone can send from any
port, and each remembered sender gets our broadcasts, so the set must not grow without end."""


class UdpTransport(Transport):
    """``udpin`` (peers learnt from what arrives, at most ``max_peers``) and ``udpout`` (one
    fixed peer)."""

    def __init__(self, address: Address, on_data: DataCallback,
                 max_peers: int = MAX_UDP_PEERS) -> None:
        super().__init__(address, on_data)
        self.max_peers = max_peers
        self._sock: asyncio.DatagramTransport | None = None
        self._peers: OrderedDict[Peer, None] = OrderedDict()  # least recently heard first
        if address.kind == "udpout":
            self._peers[(address.host, address.port)] = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            if self.address.kind == "udpin":
                self._sock, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), local_addr=(self.address.host, self.address.port)
                )
            else:
                # Bound to an ephemeral port on the same interface family; not connected, so a
                # vehicle answering from another source port is still heard.
                bind_host = "127.0.0.1" if self.address.host in ("127.0.0.1", "localhost") else ""
                self._sock, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), local_addr=(bind_host, 0)
                )
        except OSError as exc:
            raise TransportError(f"cannot open {self.address}: {exc}") from exc

    def _received(self, data: bytes, addr: Peer) -> None:
        if self.address.kind == "udpin":
            self._peers[addr] = None
            self._peers.move_to_end(addr)
            if len(self._peers) > self.max_peers:
                self._peers.popitem(last=False)
        self._on_data(data, addr)

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        if self._sock is None or self._sock.is_closing():
            return
        targets = [peer] if peer is not None else list(self._peers)
        for target in targets:
            # a UDP peer is the (host, port) address on_data reported it as
            self._sock.sendto(data, cast(tuple[str, int], target))

    async def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    @property
    def local_port(self) -> int:
        if self._sock is None:
            return 0
        return self._sock.get_extra_info("sockname")[1]

    @property
    def peers(self) -> list[Peer]:
        return list(self._peers)

    @property
    def is_open(self) -> bool:
        """Whether the socket is bound and not closing."""
        return self._sock is not None and not self._sock.is_closing()

    @property
    def write_backlog(self) -> int:
        """Bytes asyncio holds that the socket did not take yet (it queues them unbounded)."""
        if self._sock is None:
            return 0
        return int(getattr(self._sock, "get_write_buffer_size", lambda: 0)())

    def has_peer(self, peer: Peer) -> bool:
        return True  # a UDP sender has no connection to lose: only its silence tells


class _StreamPeer:
    """One TCP connection: its writer and the task reading it."""

    def __init__(self, writer: asyncio.StreamWriter) -> None:
        self.writer = writer
        self.task: asyncio.Task | None = None


async def _pump(reader: asyncio.StreamReader, peer: Peer, on_data: DataCallback) -> None:
    while True:
        data = await reader.read(4096)
        if not data:
            return
        on_data(data, peer)


class _TcpClient(Transport):
    """``tcp``: one connection to a server, re-established when it drops."""

    RETRY_S = (0.2, 0.5, 1.0, 2.0)

    def __init__(self, address: Address, on_data: DataCallback) -> None:
        super().__init__(address, on_data)
        self._writer: asyncio.StreamWriter | None = None
        self._reader: asyncio.StreamReader | None = None
        self._task: asyncio.Task | None = None
        self._generation = itertools.count()
        self._peer: Peer = 0

    async def open(self) -> None:
        try:
            await self._connect()
        except OSError as exc:
            raise TransportError(f"cannot connect {self.address}: {exc}") from exc
        self._task = self._watch(asyncio.create_task(self._run(), name=f"tcp {self.address}"))

    async def _connect(self) -> asyncio.StreamReader:
        reader, self._writer = await asyncio.open_connection(self.address.host, self.address.port)
        # A new connection is a new byte stream: give it a new peer key so the parser restarts.
        self._peer = next(self._generation)
        self._reader = reader
        return reader

    async def _run(self) -> None:
        attempt = 0
        while True:
            assert self._reader is not None  # _run starts once open has connected
            try:
                await _pump(self._reader, self._peer, self._on_data)
            except (OSError, asyncio.IncompleteReadError) as exc:
                log.info("%s: connection lost: %s", self.address, exc)
            self._writer = None
            while True:
                await asyncio.sleep(self.RETRY_S[min(attempt, len(self.RETRY_S) - 1)])
                attempt += 1
                try:
                    await self._connect()
                    attempt = 0
                    break
                except OSError:
                    continue

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        if self._writer is not None and not self._writer.is_closing():
            self._writer.write(data)

    @property
    def peers(self) -> list[Peer]:
        return [self._peer] if self._writer is not None else []

    def has_peer(self, peer: Peer) -> bool:
        return peer == self._peer  # a new connection is a new peer; the old one is gone

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class _TcpServer(Transport):
    """``tcpin``: accept clients; each connection is a peer."""

    def __init__(self, address: Address, on_data: DataCallback) -> None:
        super().__init__(address, on_data)
        self._server: asyncio.Server | None = None
        self._clients: dict[Peer, _StreamPeer] = {}  # by peer id (an int from _ids)
        self._ids = itertools.count()

    async def open(self) -> None:
        try:
            self._server = await asyncio.start_server(
                self._accept, self.address.host, self.address.port
            )
        except OSError as exc:
            raise TransportError(f"cannot listen on {self.address}: {exc}") from exc

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer_id = next(self._ids)
        client = _StreamPeer(writer)
        self._clients[peer_id] = client
        try:
            await _pump(reader, peer_id, self._on_data)
        except OSError:
            pass
        finally:
            self._clients.pop(peer_id, None)
            writer.close()

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        targets = [self._clients.get(peer)] if peer is not None else list(self._clients.values())
        for client in targets:
            if client is not None and not client.writer.is_closing():
                client.writer.write(data)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            for client in list(self._clients.values()):
                client.writer.close()
            await self._server.wait_closed()
            self._server = None

    @property
    def local_port(self) -> int:
        if self._server is None or not self._server.sockets:
            return 0
        return self._server.sockets[0].getsockname()[1]

    @property
    def peers(self) -> list[Peer]:
        return list(self._clients)


class _SerialTransport(Transport):
    """``serial``: pyserial in a reader thread and a writer thread (no asyncio serial API)."""

    PEER = "serial"

    def __init__(self, address: Address, on_data: DataCallback) -> None:
        super().__init__(address, on_data)
        self._port: Any = None  # a serial.Serial while open (pyserial is optional, untyped)
        self._out: queue.Queue[bytes | None] = queue.Queue()
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()

    async def open(self) -> None:
        try:
            import serial  # type: ignore[import-not-found]  # optional: only serial links need it
        except ImportError as exc:
            raise TransportError(
                "serial links need pyserial: pip install 'pyserial>=3.5'"
            ) from exc
        try:
            self._port = serial.Serial(self.address.device, self.address.baud, timeout=0.1)
        except (OSError, serial.SerialException) as exc:
            raise TransportError(f"cannot open {self.address}: {exc}") from exc
        loop = asyncio.get_running_loop()
        self._threads = [
            threading.Thread(target=self._read, args=(loop,), daemon=True),
            threading.Thread(target=self._write, daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def _read(self, loop: asyncio.AbstractEventLoop) -> None:
        while not self._stop.is_set():
            try:
                data = self._port.read(max(1, self._port.in_waiting))
            except OSError as exc:
                log.warning("%s: read failed: %s", self.address, exc)
                return
            if data:
                loop.call_soon_threadsafe(self._on_data, data, self.PEER)

    def _write(self) -> None:
        while (data := self._out.get()) is not None:
            try:
                self._port.write(data)
            except OSError as exc:
                log.warning("%s: write failed: %s", self.address, exc)

    def send(self, data: bytes, peer: Peer | None = None) -> None:
        if self._port is not None:
            self._out.put(data)

    @property
    def peers(self) -> list[Peer]:
        return [self.PEER] if self._port is not None else []

    async def close(self) -> None:
        self._stop.set()
        self._out.put(None)
        for thread in self._threads:
            await asyncio.to_thread(thread.join, 1.0)
        if self._port is not None:
            self._port.close()
            self._port = None


def make_transport(address: Address | str, on_data: DataCallback) -> Transport:
    """Build the transport for an address (not opened yet)."""
    if isinstance(address, str):
        address = parse_address(address)
    if address.kind in ("udpin", "udpout"):
        return UdpTransport(address, on_data)
    if address.kind == "tcp":
        return _TcpClient(address, on_data)
    if address.kind == "tcpin":
        return _TcpServer(address, on_data)
    return _SerialTransport(address, on_data)
