"""Loopback ports for simulated links: whether a port is free, and a free one to hand out.

Ports handed out lie below the ephemeral ranges (Linux 32768-60999, BSD and Windows
49152-65535) that outgoing connections and ``bind(0)`` draw from: a port found free there could
be taken by any ``connect()`` (a Zenoh client, Ray) before its link binds it. Ray's workers take
10002-19999 and ArduPilot SITL instances 5760 + 10 k, so the range starts at 20000.
"""

from __future__ import annotations

import random
import socket

LOOPBACK = "127.0.0.1"
FREE_PORTS = range(20000, 32768)
_handed_out: set[int] = set()  # never the same port twice in one process
_pick = random.SystemRandom()


def port_free(port: int, kind: socket.SocketKind = socket.SOCK_STREAM,
              reuse_address: bool = False) -> bool:
    """Whether ``port`` on 127.0.0.1 can be bound now for ``kind``. ``reuse_address`` binds
    as a server with SO_REUSEADDR does (SITL): a port held only by TIME_WAIT connections of
    an earlier run is free for it, one with a listener is not."""
    with socket.socket(socket.AF_INET, kind) as s:
        if reuse_address:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return False
    return True


def free_port() -> int:
    """A loopback port that is free now for both TCP and UDP (one check serves a Zenoh endpoint
    and a udpin link alike) and that this process has not handed out before."""
    for _ in range(200):
        port = _pick.choice(FREE_PORTS)
        if port not in _handed_out and all(port_free(port, kind) for kind in
                                           (socket.SOCK_STREAM, socket.SOCK_DGRAM)):
            _handed_out.add(port)
            return port
    raise OSError(f"no free loopback port in {FREE_PORTS.start}-{FREE_PORTS.stop - 1} after 200 tries")
