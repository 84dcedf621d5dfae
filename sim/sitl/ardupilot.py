"""Real ArduPilot Rover SITL boats for a simulated mission (``trashfleet sim --autopilot ardupilot``).

Each :class:`ArduPilotBoat` is one ``ardurover --model motorboat`` process in its own working
directory (it writes ``eeprom.bin`` and, once armed, dataflash logs there; its console goes to
``ardurover.log``), on loopback only:

- SERIAL1 pushes UDP to the ground station's ``udpin:`` port (the planner's bridge): the radio
  link. Not SERIAL0: ArduPilot treats channel 0 ("USB") as a secure channel that takes unsigned
  frames even with signing on, so a radio link there would not be authenticated.
- SERIAL0 (TCP 127.0.0.1:5760+10*i) is the boat's onboard companion: the source of positions
  for its camera (GLOBAL_POSITION_INT at a requested rate), and the link the fleet's MAVLink 2
  signing key is provisioned over before the mission (SETUP_SIGNING while disarmed; ArduPilot
  takes it from any link while it has no key, then signs everything on every link and drops
  unsigned frames on channels 1 and up). Our frames there go unsigned, as channel 0 allows.

Every start is a freshly flashed boat (``eeprom.bin`` removed) with ArduPilot's default
parameters plus ours (``id.parm``): its system id, no dataflash logs, and the periodic
stream groups off on both links (see ``STREAM_GROUPS``), so each link carries only what its
reader asks for.

Instances (``-I i``) are chosen where the TCP ports 5760+10i, 5762+10i and 5763+10i are free
on 127.0.0.1, since other processes may run SITL too; a boat whose process dies at start (a
port taken meanwhile) is tried again on another instance. ArduPilot exits when its parent
process dies, so a killed planner leaves no boats behind; but one still waiting for its
SERIAL0 client does not (seen with this build), which is why the companion connects at once.

Not imported by :mod:`sim` (the sim core does no I/O).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import time
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import IO, Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .boat import signature, signing_timestamp_now
from .ports import port_free

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
ARDUROVER_ENV = "TRASHFLEET_ARDUROVER"
BASE_PORT = 5760  # SITL's SERIAL0 port of instance 0
PORT_STRIDE = 10  # each instance's ports are 10 above the previous one's
SERIAL_OFFSETS = (0, 2, 3)  # SERIAL0, SERIAL1, SERIAL2 (TCP, whether used or not)
MAX_INSTANCE = 500
PARAM_FILES = ("rover.parm", "motorboat.parm")  # ArduPilot's defaults, in <binary dir>/params
CONSOLE_LOG = "ardurover.log"
# ArduPilot's stream-rate groups (MAVn_*: MAV1 is SERIAL0, MAV2 SERIAL1). Left at their
# defaults they carry ~1,300 messages per wall second per link at 50x: making, signing and
# parsing those takes CPU that a fleet of autopilots on a small machine needs to keep its
# clock up with the speed-up. Off, a link carries what its reader asks for with SET_MESSAGE_INTERVAL (the
# bridge asks for position, status, GPS and heartbeat), plus heartbeats, acks and texts.
# (MAVn_PARAMS, which paces parameter replies, is left alone.)
STREAM_GROUPS = ("RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2",
                 "EXTRA3", "ADSB")
_START_TRIES = 3
_RESEND_S = 0.1  # wall seconds between start-up requests (loopback: cheap, and boot is short)

_claimed: set[int] = set()  # instances this process has handed out and not released


class ArduPilotError(OSError):
    """An ArduPilot SITL boat that would not start, connect or take its signing key.

    An OSError: like a port in use, it is a problem with something outside the planner, and
    the command line reports it in one line."""


# -- finding the binary and its parameters ------------------------------------------------------
def resolve_ardurover(path: str | os.PathLike | None,
                      environ: Mapping[str, str] | None = None) -> Path:
    """The ``ardurover`` executable to run: ``path``, else ``$TRASHFLEET_ARDUROVER``.

    Raises :class:`ArduPilotError` (one line, saying how to give it) when neither names an
    existing executable file."""
    environ = os.environ if environ is None else environ
    given = path if path is not None else environ.get(ARDUROVER_ENV) or None
    if given is None:
        raise ArduPilotError(f"--autopilot ardupilot needs the ArduPilot Rover SITL binary: "
                             f"give --ardurover PATH or set {ARDUROVER_ENV}")
    binary = Path(given).expanduser()
    if not binary.is_file() or not os.access(binary, os.X_OK):
        source = "--ardurover" if path is not None else ARDUROVER_ENV
        what = "not an executable file" if binary.exists() else "no such file"
        raise ArduPilotError(f"{source} {binary}: {what} (expected ArduPilot's ardurover SITL "
                             "binary)")
    return binary.resolve()


def default_params_dir(binary: Path) -> Path:
    """Where ArduPilot's default parameter files are looked for: ``<binary dir>/params``."""
    return Path(binary).parent / "params"


def _param_files(params_dir: Path) -> list[Path]:
    files = [Path(params_dir) / name for name in PARAM_FILES]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise ArduPilotError(f"ArduPilot default parameters not found: {', '.join(missing)}")
    return files


# -- instances ----------------------------------------------------------------------------------
def instance_ports(instance: int) -> tuple[int, ...]:
    """The TCP ports SITL instance ``instance`` binds (SERIAL0, SERIAL1, SERIAL2)."""
    return tuple(BASE_PORT + PORT_STRIDE * instance + k for k in SERIAL_OFFSETS)


def claim_instance(avoid: Collection[int] = ()) -> int:
    """The lowest SITL instance number, not in ``avoid`` nor handed out here, whose TCP ports
    are all free on 127.0.0.1; :func:`release_instance` gives it back. Another process may
    still take a port before SITL binds it: :meth:`ArduPilotBoat.start` then tries another."""
    for instance in range(MAX_INSTANCE):
        if instance in _claimed or instance in avoid:
            continue
        # as SITL binds (SO_REUSEADDR): an earlier run's TIME_WAIT does not hold a port
        if all(port_free(port, reuse_address=True) for port in instance_ports(instance)):
            _claimed.add(instance)
            return instance
    raise ArduPilotError(f"no free ArduPilot SITL instance: TCP ports {BASE_PORT}-"
                         f"{BASE_PORT + PORT_STRIDE * MAX_INSTANCE} on {LOOPBACK} are in use")


def release_instance(instance: int) -> None:
    """Give back an instance number from :func:`claim_instance`."""
    _claimed.discard(instance)


def signed_with(key: bytes, frame: bytes | bytearray) -> bool:
    """Whether a raw MAVLink 2 frame carries a signature made with ``key``."""
    if len(frame) < 13 or frame[0] != mavlink.PROTOCOL_MARKER_V2 \
            or not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED:
        return False
    return signature(key, frame) == bytes(frame[-6:])


# -- one boat -----------------------------------------------------------------------------------
class ArduPilotBoat:
    """One ArduPilot Rover SITL motorboat, with its companion link for positions and signing.

    The same surface :class:`~planner.simulate.SimulatedFleet` uses from
    :class:`~sim.sitl.boat.SitlBoat`: ``start``/``stop``, ``position``, ``link_up``."""

    def __init__(
        self,
        binary: str | os.PathLike,
        sysid: int,
        home: tuple[float, float],
        *,
        gcs_port: int,
        workdir: str | os.PathLike,
        speedup: float = 1.0,
        params_dir: str | os.PathLike | None = None,
        signing_key: bytes | None = None,
        position_hz: float = 2.0,
        connect_timeout_s: float = 10.0,
        signing_timeout_s: float = 10.0,
        dataflash_logs: bool = False,
        default_streams: bool = False,
    ) -> None:
        """``home``: where the boat boots (lat, lon); ``gcs_port``: the ground station's
        ``udpin`` port SERIAL1 pushes to; ``workdir``: its own folder (made here; an
        ``eeprom.bin`` left there is removed, so every start is a freshly flashed boat);
        ``position_hz``: GLOBAL_POSITION_INT rate on the companion link, in simulated time;
        ``signing_key``: the fleet's MAVLink 2 key, provisioned at start; the timeouts are
        wall seconds; ``dataflash_logs``: let ArduPilot write its onboard logs into
        ``workdir/logs`` (off by default: with the default parameters' IMU batch logging
        they grow by ~1 MB per simulated minute and boat); ``default_streams``: leave
        ArduPilot's default stream rates on (see ``STREAM_GROUPS``; off by default)."""
        self.binary = Path(binary)
        self.sysid = sysid
        self.home = (float(home[0]), float(home[1]))
        self.gcs_port = gcs_port
        self.workdir = Path(workdir)
        self.speedup = speedup
        self.params_dir = Path(params_dir) if params_dir is not None \
            else default_params_dir(self.binary)
        self.signing_key = signing_key
        self.position_hz = position_hz
        self.connect_timeout_s = connect_timeout_s
        self.signing_timeout_s = signing_timeout_s
        self.dataflash_logs = dataflash_logs
        self.quiet_links: tuple[int, ...] = () if default_streams else (1, 2)
        self.instance: int | None = None
        self.signed = False  # whether the last heartbeat on the companion link was signed
        self._position: tuple[float, float] | None = None
        self._boot_ms = 0
        # (wall, time_boot_ms) of the first and the last position report: the clock's pace
        self._clock: tuple[tuple[float, int], tuple[float, int]] | None = None
        self._proc: asyncio.subprocess.Process | None = None
        self._console: IO[bytes] | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._reader: asyncio.Task | None = None
        self._signed_heartbeat = asyncio.Event()
        self._position_heard = asyncio.Event()
        # a companion computer speaks as its vehicle's system, component 191; our frames
        # all target the autopilot, so ArduPilot routes none of them on to the radio link
        self._codec = mavlink.MAVLink(None, srcSystem=sysid,
                                      srcComponent=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
        self._codec.robust_parsing = True
        self._stopped = False
        self._paused = False

    # -- surface used by the simulated fleet ---------------------------------------------------
    @property
    def position(self) -> tuple[float, float]:
        """The last position the autopilot reported; its home until it has a GPS fix
        (GLOBAL_POSITION_INT reads 0, 0 for its first ~13-20 simulated seconds)."""
        return self._position if self._position is not None else self.home

    @property
    def link_up(self) -> bool:
        """True while the autopilot process runs and the boat was not stopped or paused."""
        return (not self._stopped and not self._paused and self._proc is not None
                and self._proc.returncode is None)

    def pause(self) -> None:
        """Freeze the autopilot (SIGSTOP): every link goes silent, as on a lost radio."""
        if self._proc is not None and self._proc.returncode is None:
            os.kill(self._proc.pid, signal.SIGSTOP)
            self._paused = True

    def unpause(self) -> None:
        """Let a paused autopilot run again (SIGCONT)."""
        if self._proc is not None and self._proc.returncode is None:
            os.kill(self._proc.pid, signal.SIGCONT)
        self._paused = False

    @property
    def sim_time(self) -> float:
        """The autopilot's simulated seconds since boot (its last time_boot_ms)."""
        return self._boot_ms / 1000.0

    @property
    def achieved_speedup(self) -> float | None:
        """Simulated seconds per wall second the autopilot's clock ran between its first and
        its last position report; None before two of them."""
        if self._clock is None or self._clock[1][0] <= self._clock[0][0]:
            return None
        (wall0, ms0), (wall1, ms1) = self._clock
        return (ms1 - ms0) / 1000.0 / (wall1 - wall0)

    @property
    def ports(self) -> tuple[int, ...]:
        """TCP ports of this boat's SITL instance (after ``start``)."""
        if self.instance is None:
            raise RuntimeError("the boat is not started")
        return instance_ports(self.instance)

    @property
    def console_log(self) -> Path:
        """The file the autopilot's stdout and stderr go to."""
        return self.workdir / CONSOLE_LOG

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Boot the autopilot, connect the companion link, ask for positions and provision
        the signing key (waiting until it signs). Raises :class:`ArduPilotError`."""
        self._prepare_workdir()
        self._stopped = False
        tried: list[int] = []
        for attempt in range(1, _START_TRIES + 1):
            self.instance = claim_instance(avoid=tried)
            tried.append(self.instance)
            try:
                await self._launch()
                reader, self._writer = await self._connect_companion()
                break
            except ArduPilotError:
                await self._end_process()
                if attempt == _START_TRIES:
                    raise
                log.info("ArduPilot boat %d: instance %d failed to start, trying another",
                         self.sysid, self.instance)
        self._reader = asyncio.create_task(self._read(reader), name=f"ardupilot {self.sysid}")
        await self._request_positions()
        if self.signing_key is not None:
            await self._provision_signing(self.signing_key)

    async def stop(self) -> None:
        """Close the companion link and end the autopilot process (SIGTERM, then SIGKILL)."""
        if not self._stopped:
            self._report_clock()
        self._stopped = True
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
            self._reader = None
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(OSError):
                await self._writer.wait_closed()
            self._writer = None
        await self._end_process()

    def _report_clock(self) -> None:
        """Log how fast the autopilot's clock ran; warn when it fell behind the speed-up the
        mission assumed (its step timing and the trash world's drift then run ahead)."""
        achieved = self.achieved_speedup
        if achieved is None:
            return
        behind = achieved < 0.9 * self.speedup
        log.log(logging.WARNING if behind else logging.INFO,
                "ArduPilot boat %d: %.0f simulated s at %.1fx (asked %gx)%s", self.sysid,
                self.sim_time, achieved, self.speedup,
                ": the machine cannot keep up, choose a lower --speedup" if behind else "")

    # -- process -------------------------------------------------------------------------------
    def _prepare_workdir(self) -> None:
        self.workdir.mkdir(parents=True, exist_ok=True)
        # a fresh boat each start, like the mock: no key, mission or fence from an earlier one
        with contextlib.suppress(FileNotFoundError):
            (self.workdir / "eeprom.bin").unlink()
        # MAV_SYSID is this version's name (not SYSID_THISMAV)
        params = [f"MAV_SYSID {self.sysid}"]
        params += [f"MAV{link}_{group} 0" for link in self.quiet_links for group in STREAM_GROUPS]
        if not self.dataflash_logs:
            params.append("LOG_BACKEND_TYPE 0")
        (self.workdir / "id.parm").write_text("\n".join(params) + "\n")

    def _command(self) -> list[str]:
        defaults = [*_param_files(self.params_dir), self.workdir / "id.parm"]
        lat, lon = self.home
        return [str(self.binary), "--model", "motorboat", "--speedup", f"{self.speedup:g}",
                "--home", f"{lat:.8f},{lon:.8f},0,0", "-I", str(self.instance),
                "--serial1", f"udpclient:{LOOPBACK}:{self.gcs_port}",
                "--defaults", ",".join(str(Path(f).resolve()) for f in defaults)]

    def _open_console(self, command: list[str]) -> IO[bytes]:
        """The console log, appended to (a resumed boat's follows the first one's), opening
        with the command line; closed in ``_end_process``."""
        console = self.console_log.open("ab")
        console.write(f"$ {' '.join(command)}\n".encode())
        console.flush()
        return console

    async def _launch(self) -> None:
        command = self._command()
        self._console = self._open_console(command)
        self._proc = await asyncio.create_subprocess_exec(
            *command, cwd=self.workdir, stdin=asyncio.subprocess.DEVNULL,
            stdout=self._console, stderr=asyncio.subprocess.STDOUT)
        log.info("ArduPilot boat %d: pid %d, instance %d, SERIAL1 -> udp %d", self.sysid,
                 self._proc.pid, self.instance, self.gcs_port)

    async def _end_process(self) -> None:
        if self._paused:
            self.unpause()  # a stopped process does not act on SIGTERM until continued
        proc, self._proc = self._proc, None
        if proc is not None and proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 5.0)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
        if self._console is not None:
            self._console.close()
            self._console = None
        if self.instance is not None:
            release_instance(self.instance)

    def _failure(self, what: str) -> ArduPilotError:
        return ArduPilotError(f"ArduPilot boat {self.sysid} (SITL instance {self.instance}): "
                              f"{what}; see {self.console_log}")

    # -- companion link ------------------------------------------------------------------------
    async def _connect_companion(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        """Connect to SERIAL0 (SITL waits for this connection before it starts its clock)."""
        port = self.ports[0]
        deadline = time.monotonic() + self.connect_timeout_s
        while True:
            if self._proc is None or self._proc.returncode is not None:
                code = None if self._proc is None else self._proc.returncode
                raise self._failure(f"exited with status {code} at start")
            try:
                return await asyncio.open_connection(LOOPBACK, port)
            except OSError:
                if time.monotonic() > deadline:
                    raise self._failure(f"SERIAL0 (tcp {LOOPBACK}:{port}) not listening "
                                        f"after {self.connect_timeout_s:g} s") from None
            await asyncio.sleep(0.05)

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        # unsigned: channel 0 is ArduPilot's secure channel, where unsigned frames are taken
        if self._writer is not None and not self._writer.is_closing():
            self._writer.write(msg.pack(self._codec))

    async def _request_positions(self) -> None:
        """Ask for GLOBAL_POSITION_INT on the companion link, re-asking until one arrives
        (a request sent while the autopilot still boots is lost)."""
        request = self._codec.command_long_encode(
            self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1e6 / self.position_hz, 0, 0, 0, 0, 0)
        await self._until(self._position_heard, request, "no GLOBAL_POSITION_INT on SERIAL0",
                          self.connect_timeout_s)

    async def _until(self, event: asyncio.Event, msg: mavlink.MAVLink_message, what: str,
                     timeout_s: float) -> None:
        """Send ``msg`` every ``_RESEND_S`` until ``event`` is set; ArduPilotError saying
        ``what`` after ``timeout_s`` or when the autopilot exits."""
        deadline = time.monotonic() + timeout_s
        while not event.is_set():
            if not self.link_up:
                code = None if self._proc is None else self._proc.returncode
                raise self._failure(f"exited with status {code} at start ({what})")
            if time.monotonic() > deadline:
                raise self._failure(f"{what} within {timeout_s:g} s")
            self._send(msg)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(event.wait(), _RESEND_S)

    async def _read(self, reader: asyncio.StreamReader) -> None:
        try:
            while data := await reader.read(65536):
                for msg in self._codec.parse_buffer(data) or ():
                    if msg.get_srcSystem() == self.sysid:
                        self._take(msg)
        except OSError as exc:  # the autopilot died: link_up says so, the camera stops
            log.warning("ArduPilot boat %d: companion link failed: %s", self.sysid, exc)
            return
        log.info("ArduPilot boat %d: companion link closed", self.sysid)

    def _take(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            self._boot_ms = msg.time_boot_ms
            now = (time.monotonic(), msg.time_boot_ms)
            self._clock = (self._clock[0] if self._clock else now, now)
            self._position_heard.set()
            if msg.lat or msg.lon:  # 0, 0 until the GPS has a fix
                self._position = (msg.lat * 1e-7, msg.lon * 1e-7)
        elif kind == "HEARTBEAT":
            key = self.signing_key
            self.signed = key is not None and signed_with(key, msg.get_msgbuf())
            if self.signed:
                self._signed_heartbeat.set()
        elif kind == "STATUSTEXT" and msg.severity <= mavlink.MAV_SEVERITY_WARNING:
            log.info("ArduPilot boat %d: %s", self.sysid, msg.text)

    async def _provision_signing(self, key: bytes) -> None:
        """SETUP_SIGNING over the companion link, re-sent (it is not acked) until a heartbeat
        signed with ``key`` arrives there."""
        setup = self._codec.setup_signing_encode(self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1,
                                                 key, signing_timestamp_now())
        self._signed_heartbeat.clear()
        await self._until(self._signed_heartbeat, setup,
                          "no heartbeat signed with the fleet key after SETUP_SIGNING",
                          self.signing_timeout_s)

