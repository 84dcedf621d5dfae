"""Real ArduPilot Rover SITL boats for integration tests (../shared/sitl/ardurover).

``boot_boats`` starts one motorboat process per (sysid, lat, lon) on loopback instances whose
TCP ports are free; each serves SERIAL1/2 on TCP 5762/5763 + 10 * instance (one client at a
time per port). Tests skip, saying why, where the binary is absent (a user's machine).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

SITL = Path(__file__).resolve().parents[2] / "shared" / "sitl"
BINARY = SITL / "ardurover"
SKIP_REASON = ("needs ../shared/sitl/ardurover (ArduPilot Rover SITL; absent on a user's "
               "machine)")
FIRST_INSTANCE = 40  # above what a person's own SITL (instance 0..) or other tests use


def need_sitl() -> Path:
    """The SITL binary, or skip the test with the reason."""
    if not BINARY.is_file():
        pytest.skip(SKIP_REASON)
    return BINARY


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_tcp_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_instances(count: int, start: int = FIRST_INSTANCE) -> list[int]:
    """``count`` SITL instance numbers whose three TCP ports are all free."""
    found: list[int] = []
    instance = start
    while len(found) < count:
        if instance > 600:
            raise RuntimeError("no free SITL instance ports on 127.0.0.1")
        if all(_port_free(5760 + 10 * instance + k) for k in (0, 2, 3)):
            found.append(instance)
        instance += 1
    return found


@dataclass
class SitlBoatProcess:
    """One running ArduPilot SITL boat."""

    sysid: int
    instance: int
    proc: subprocess.Popen
    folder: Path
    sink: socket.socket  # where SERIAL0 pushes (unread)

    def serial(self, n: int) -> str:
        """The bridge address of SERIALn (1 or 2; SERIAL0 pushes to ``sink``)."""
        return f"tcp:127.0.0.1:{5760 + 10 * self.instance + {1: 2, 2: 3}[n]}"

    def pause(self) -> None:
        """Freeze the autopilot (its links go silent): SIGSTOP."""
        os.kill(self.proc.pid, signal.SIGSTOP)

    def resume(self) -> None:
        os.kill(self.proc.pid, signal.SIGCONT)

    def stop(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.resume()  # a stopped process does not act on SIGTERM until continued
            self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        self.sink.close()


def launch(folder: Path, sysid: int, lat: float, lon: float, speedup: float,
           instance: int, extra: Sequence[str] = ()) -> SitlBoatProcess:
    """Start one motorboat with MAV_SYSID ``sysid`` and home at (lat, lon)."""
    binary = need_sitl()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "id.parm").write_text(f"MAV_SYSID {sysid}\n")
    params = SITL / "params"
    # SITL waits for a client on a TCP SERIAL0 before it boots: SERIAL0 pushes UDP to a
    # socket the test holds (and ignores) instead; SERIAL1 and SERIAL2 stay TCP servers
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    cmd = [str(binary), "--model", "motorboat", "--speedup", f"{speedup:g}",
           "--home", f"{lat},{lon},0,0", "-I", str(instance),
           "--serial0", f"udpclient:127.0.0.1:{sink.getsockname()[1]}", *extra, "--defaults",
           f"{params}/rover.parm,{params}/motorboat.parm,{folder}/id.parm"]
    with open(folder / "sitl.out", "wb") as out:
        proc = subprocess.Popen(cmd, cwd=folder, stdout=out, stderr=subprocess.STDOUT)
    boat = SitlBoatProcess(sysid, instance, proc, folder, sink)
    _wait_listening(boat, 5762 + 10 * instance)
    return boat


def _wait_listening(boat: SitlBoatProcess, port: int, timeout: float = 15.0) -> None:
    """Until the boat accepts TCP on ``port`` (it opens its serial ports after start-up)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if boat.proc.poll() is not None:
            raise RuntimeError(f"SITL exited with {boat.proc.returncode}; see {boat.folder}/sitl.out")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.5):
            return
        time.sleep(0.1)
    raise RuntimeError(f"SITL instance {boat.instance} not listening on {port} after {timeout} s")


@contextlib.contextmanager
def boot_boats(folder: Path, boats: Sequence[tuple[int, float, float]], speedup: float,
               extra: Sequence[str] = ()) -> Iterator[list[SitlBoatProcess]]:
    """Boot one SITL boat per (sysid, lat, lon); stop them all afterwards."""
    need_sitl()
    instances = free_instances(len(boats))
    started: list[SitlBoatProcess] = []
    try:
        for (sysid, lat, lon), instance in zip(boats, instances, strict=True):
            started.append(launch(folder / f"sysid{sysid}", sysid, lat, lon, speedup, instance,
                                  extra))
        yield started
    finally:
        for boat in started:
            boat.stop()
