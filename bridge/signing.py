"""MAVLink 2 message signing: key files, signature checks and the signing clock.

A MAVLink 2 signature is 13 bytes after the CRC: ``link_id`` (1), ``timestamp`` (6, little
endian, 10 us units since 2015-01-01 UTC) and the first 6 bytes of
``SHA-256(secret_key + header + payload + crc + link_id + timestamp)``.

The bridge parses every frame without a key and checks signatures here, per source system
id, because one link can carry boats with different keys (pymavlink's codec holds one key).
The rules are ArduPilot's (``GCS_Signing.cpp`` and ``mavlink_signature_check`` in the C
library), in the C library's order, signature first: a forged frame must not be able to move
a stream's timestamp.

- A (sysid, compid, link_id) stream's timestamps must go up: a frame whose timestamp is not
  newer than the last one accepted for its stream is a replay.
- A stream not seen before is accepted only if its timestamp is at most 60 s behind our own
  timestamp (the newest of our wall clock, what we sent and what we accepted).
- RADIO_STATUS and RADIO are accepted unsigned (telemetry radios cannot sign).

Key files (:func:`load_signing_key`, :func:`generate_signing_key`) hold 64 hex characters, 32
raw bytes, or (with ``kind="passphrase"``) a MAVProxy passphrase, whose key is the SHA-256 of
the passphrase as MAVProxy's ``signing setup <passphrase>`` makes it.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import string
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

KEY_LEN = 32
SIGNING_EPOCH = 1420070400  # 2015-01-01 UTC, where MAVLink signing timestamps start
NEW_STREAM_SLACK = 60 * 100_000  # 60 s in 10 us units: how far behind a new stream may start
ACCEPT_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN  # 13

KeyKind = Literal["auto", "hex", "raw", "passphrase"]
Signing = bytes | Mapping[int, bytes] | None
"""What ``Bridge(signing=...)`` takes: one fleet key, a key per system id, or nothing."""


def timestamp_now() -> int:
    """The wall clock as a MAVLink signing timestamp (10 us units since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH) * 100_000)


def check_key(key: object, what: str = "signing key") -> bytes:
    """``key`` as bytes if it is a 32-byte key; ValueError naming ``what`` otherwise."""
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_LEN:
        got = f"{len(key)} bytes" if isinstance(key, bytes | bytearray) else type(key).__name__
        raise ValueError(f"{what}: a MAVLink 2 signing key is {KEY_LEN} bytes, got {got}")
    return bytes(key)


def passphrase_key(passphrase: str) -> bytes:
    """The key MAVProxy's ``signing setup <passphrase>`` uses: SHA-256 of the passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_signing_key(path: str | os.PathLike, kind: KeyKind = "auto") -> bytes:
    """Read a 32-byte signing key from a file.

    ``kind`` "hex": 64 hex characters (surrounding whitespace ignored); "raw": exactly 32
    bytes; "passphrase": the file's first line is a MAVProxy passphrase; "auto": hex or raw,
    whichever the file is (a passphrase is never guessed). Raises ValueError naming the file
    and what was expected, OSError when it cannot be read.
    """
    path = Path(path)
    data = path.read_bytes()
    if kind == "passphrase":
        phrase = data.decode("utf-8", "replace").splitlines()[0].strip() if data.strip() else ""
        if not phrase:
            raise ValueError(f"signing key file {path}: empty; expected a passphrase on line 1")
        return passphrase_key(phrase)
    text = data.strip()
    if kind in ("auto", "hex") and len(text) == 2 * KEY_LEN and _is_hex(text):
        return bytes.fromhex(text.decode("ascii"))
    if kind in ("auto", "raw") and len(data) == KEY_LEN:
        return data
    expected = {"hex": f"{2 * KEY_LEN} hex characters",
                "raw": f"exactly {KEY_LEN} raw bytes",
                "auto": f"{2 * KEY_LEN} hex characters or exactly {KEY_LEN} raw bytes"}[kind]
    hint = "" if kind != "auto" else " (for a MAVProxy passphrase use kind='passphrase')"
    raise ValueError(f"signing key file {path}: expected {expected}, got {len(data)} bytes "
                     f"that are neither{hint}")


def _is_hex(text: bytes) -> bool:
    return all(chr(c) in string.hexdigits for c in text)


def generate_signing_key(path: str | os.PathLike, *, overwrite: bool = False) -> bytes:
    """Write a new random key to ``path`` as 64 hex characters, readable by its owner only
    (mode 0600), and return it. Refuses (FileExistsError) to replace a key unless
    ``overwrite``: a lost key means re-provisioning every boat."""
    path = Path(path)
    key = secrets.token_bytes(KEY_LEN)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    fd = os.open(path, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file keeps its mode on O_TRUNC: narrow it
        os.write(fd, key.hex().encode("ascii") + b"\n")
    finally:
        os.close(fd)
    return key


def signature(key: bytes, frame: bytes | bytearray) -> bytes:
    """The 6 signature bytes for a signed frame (everything up to the signature itself)."""
    return hashlib.sha256(bytes(key) + bytes(frame[:-6])).digest()[:6]


def is_signed(frame: bytes | bytearray) -> bool:
    """Whether a raw MAVLink frame carries a signature block (MAVLink 1 never does)."""
    return (len(frame) > 2 + _SIGNATURE_LEN and frame[0] == mavlink.PROTOCOL_MARKER_V2
            and bool(frame[2] & mavlink.MAVLINK_IFLAG_SIGNED))


def frame_timestamp(frame: bytes | bytearray) -> tuple[int, int]:
    """(link_id, timestamp) of a signed frame."""
    return frame[-13], int.from_bytes(frame[-12:-6], "little")


class SigningPolicy:
    """Keys by system id, the incoming-signature rules and our signing clock (one per bridge).

    ``keys``: one key for the whole fleet, a mapping sysid -> key, or None. ``require``: drop
    frames from a keyed system id that are unsigned, wrongly signed or replayed. Without
    ``require`` such frames pass as unsigned ones (and the bridge's unsigned rules apply).
    """

    def __init__(self, keys: Signing = None, require: bool = False) -> None:
        self._fleet: bytes | None = None
        self._keys: dict[int, bytes | None] = {}
        if isinstance(keys, bytes | bytearray):
            self._fleet = check_key(keys, "fleet signing key")
        elif keys is not None:
            for sysid, key in keys.items():
                self._keys[int(sysid)] = check_key(key, f"signing key of system {sysid}")
        if require and self._fleet is None and not self._keys:
            raise ValueError("require_signing needs a signing key (signing=KEY or {sysid: KEY})")
        self.require = require
        self._streams: dict[tuple[int, int, int], int] = {}
        self._clock = 0

    # -- keys ----------------------------------------------------------------------------------

    def key_for(self, sysid: int) -> bytes | None:
        """The key frames to and from ``sysid`` are signed with (None: unsigned)."""
        return self._keys.get(sysid, self._fleet)  # an explicit None means unsigned

    def set_key(self, sysid: int, key: bytes | None) -> None:
        """Use ``key`` for ``sysid`` from now on (None: talk to it unsigned)."""
        self._keys[sysid] = None if key is None else check_key(key, f"signing key of system {sysid}")

    @property
    def enabled(self) -> bool:
        """Whether any key is configured."""
        return self._fleet is not None or any(k is not None for k in self._keys.values())

    def outgoing_keys(self) -> Sequence[bytes | None]:
        """The keys to sign a frame with when we do not know who will read it (a heartbeat
        to a peer no vehicle has spoken from yet): each distinct key, or unsigned when none.
        An autopilot without a key reads signed frames too, so unsigned is never needed
        next to a key."""
        keys = {k for k in (self._fleet, *self._keys.values()) if k is not None}
        return sorted(keys) if keys else [None]

    # -- clock ---------------------------------------------------------------------------------

    def next_timestamp(self) -> int:
        """The timestamp for the next frame we sign: our wall clock, always going up."""
        self._clock = max(self._clock + 1, timestamp_now())
        return self._clock

    # -- incoming ------------------------------------------------------------------------------

    def check(self, msg: mavlink.MAVLink_message) -> tuple[bool, str | None]:
        """Judge one parsed frame: (authenticated, reason to drop it or None).

        ``authenticated`` is True only for a frame signed with its system's key, with a
        timestamp that passes the replay rules.
        """
        sysid = msg.get_srcSystem()
        key = self.key_for(sysid)
        if key is None:
            return False, None
        frame = msg.get_msgbuf()
        reason = self._verify(key, frame, sysid, msg.get_srcComponent())
        if reason is None:
            return True, None
        if not self.require or msg.get_msgId() in ACCEPT_UNSIGNED:
            return False, None
        return False, reason

    def _verify(self, key: bytes, frame: bytearray, sysid: int, compid: int) -> str | None:
        if not is_signed(frame):
            return "unsigned"
        if signature(key, frame) != bytes(frame[-6:]):
            return "bad signature"
        link_id, stamp = frame_timestamp(frame)
        stream = (sysid, compid, link_id)
        last = self._streams.get(stream)
        if last is not None:
            if stamp <= last:
                return "old signature timestamp"  # a replay, or a frame from the past
        elif stamp + NEW_STREAM_SLACK < max(self._clock, timestamp_now()):
            return "old signature timestamp"
        self._streams[stream] = stamp
        self._clock = max(self._clock, stamp)
        return None
