"""The operator's web view: an aiohttp server that pushes the mission to browsers.

One page (``view_static/index.html`` + ``app.js``, no build step, nothing from the internet)
and one websocket (``/ws``) that sends the JSON messages of :mod:`planner.view_state`. A page
that opens late gets the latest of each message at once; after that each client gets every
change, and a slow client skips to the newest of each kind instead of queueing (every message
holds its topic's whole state, so nothing is lost by skipping).

Sources:

* :class:`LiveFeed`: a read-only client of the mission's Zenoh bus (model, plan, fleet; the
  viewer role where the bus has logins), plus optionally the mission's own ``mission.jsonl``
  tailed for what the bus does not carry (ground-truth PTC, rejected detections);
* :func:`planner.view_replay.replay_messages`: a logged mission, played by the page.

It listens on 127.0.0.1 unless told otherwise (:func:`check_host`): the view shows every
boat's position, and it has no login of its own. For the same reason it answers only requests
addressed to it (a loopback ``Host`` unless remote viewing is allowed: no DNS rebinding) and,
from a browser, only its own page (an ``Origin`` other than the ``Host`` is refused: a web
page elsewhere cannot read the fleet through the operator's browser, which lets any site open
a websocket to 127.0.0.1).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from planner.bus_client import BusConfig, LatestFleet, LatestModel, LatestPlan, open_session
from planner.site_schema import is_loopback_host
from planner.view_state import ViewState

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).parent / "view_static"
DEFAULT_PORT = 8765
Messages = list[dict[str, Any]]


class ViewError(ValueError):
    """A view that cannot be served as asked (a non-loopback host, a port in use, ...)."""


def check_host(host: str, allow_remote: bool) -> None:
    """Refuse to listen beyond this machine unless ``allow_remote``."""
    if not allow_remote and not is_loopback_host(host):
        raise ViewError(f"--host {host} is not a loopback address: the view has no login and "
                        "shows every boat's position; use --allow-remote to serve it anyway")


def request_refusal(host_header: str, origin: str | None, allow_remote: bool) -> str | None:
    """Why a request with these ``Host`` and ``Origin`` headers is refused (None: served)."""
    host = urlsplit(f"//{host_header}").hostname or ""
    if not allow_remote and not is_loopback_host(host):
        return (f"Host {host_header!r} is not this machine (the view answers to 127.0.0.1 or "
                "localhost)")
    if origin is not None and urlsplit(origin).netloc.lower() != host_header.lower():
        return f"Origin {origin!r} is not the view's own page (http://{host_header})"
    return None


@dataclass
class ViewOptions:
    """Where the page is served and what it may show under the drawing."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT  # 0: any free port (tests)
    allow_remote: bool = False
    tiles: Path | None = None  # an XYZ folder of z/x/y.png map tiles
    # told the page's URL once the port is listening (so a URL printed is one that answers)
    on_listening: Callable[[str], None] | None = None


def tile_zooms(tiles: Path | None) -> list[int]:
    """The zoom levels a tile folder has (its numeric sub-folders)."""
    if tiles is None or not tiles.is_dir():
        return []
    return sorted(int(p.name) for p in tiles.iterdir() if p.is_dir() and p.name.isdigit())


class _Client:
    """One open page: the newest message of each type not yet sent, and its writer task."""

    def __init__(self, ws: web.WebSocketResponse, prepare: Callable[[Messages], Messages]):
        self.ws, self.prepare = ws, prepare
        self.pending: dict[str, dict[str, Any]] = {}
        self.wake = asyncio.Event()

    def offer(self, messages: Messages) -> None:
        for msg in self.prepare(messages):
            # a setup resets the page: whatever was pending before it is out of date
            if msg.get("type") == "setup":
                self.pending.clear()
            self.pending[str(msg.get("type"))] = msg
        self.wake.set()

    async def write(self) -> None:
        while not self.ws.closed:
            await self.wake.wait()
            self.wake.clear()
            batch, self.pending = list(self.pending.values()), {}
            for msg in batch:
                await self.ws.send_str(json.dumps(msg, separators=(",", ":")))


class ViewServer:
    """The web server; ``snapshot()`` gives what a new page gets, :meth:`publish` a change."""

    def __init__(self, options: ViewOptions, snapshot: Callable[[], Messages]):
        check_host(options.host, options.allow_remote)
        self.options, self.snapshot = options, snapshot
        self.clients: set[_Client] = set()
        self.port: int | None = None
        self._runner: web.AppRunner | None = None
        self._zooms = tile_zooms(options.tiles)

    @property
    def url(self) -> str:
        host = self.options.host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/"

    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._only_for_us])
        app.router.add_get("/", self._index)
        app.router.add_get("/app.js", self._script)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/state", self._state)
        if self.options.tiles is not None:
            app.router.add_get(r"/tiles/{z:\d+}/{x:\d+}/{y:\d+}.png", self._tile)
        return app

    async def start(self) -> None:
        """Listen; :class:`ViewError` when the port cannot be had."""
        runner = web.AppRunner(self.app(), access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.options.host, self.options.port)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise ViewError(f"cannot serve the view on {self.options.host}:"
                            f"{self.options.port}: {exc.strerror or exc}") from None
        self._runner = runner
        self.port = int(runner.addresses[0][1])
        if self.options.on_listening is not None:
            self.options.on_listening(self.url)

    async def stop(self) -> None:
        for client in list(self.clients):
            with contextlib.suppress(Exception):
                await client.ws.close()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    def publish(self, messages: Messages) -> None:
        """Send ``messages`` to every open page (each skips to the newest of a kind)."""
        if messages:
            for client in self.clients:
                client.offer(messages)

    def _with_tiles(self, messages: Messages) -> Messages:
        # the zoom levels are the server's business (its folder): added to setup on the way out
        out = []
        for msg in messages:
            if msg.get("type") == "setup" and msg.get("tiles"):
                msg = {**msg, "tiles": {**msg["tiles"], "zooms": self._zooms}}
            out.append(msg)
        return out

    @web.middleware
    async def _only_for_us(self, request: web.Request, handler: Callable) -> web.StreamResponse:
        refusal = request_refusal(request.headers.get("Host", ""), request.headers.get("Origin"),
                                  self.options.allow_remote)
        if refusal is not None:
            log.warning("view: refused %s %s: %s", request.method, request.path, refusal)
            raise web.HTTPForbidden(text=f"{refusal}\n")
        return await handler(request)

    async def _index(self, _request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def _script(self, _request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "app.js",
                                headers={"Content-Type": "text/javascript; charset=utf-8"})

    async def _state(self, _request: web.Request) -> web.Response:
        return web.json_response(self._with_tiles(self.snapshot()))

    async def _tile(self, request: web.Request) -> web.StreamResponse:
        assert self.options.tiles is not None
        m = request.match_info
        path = self.options.tiles / m["z"] / m["x"] / f"{m['y']}.png"  # digits only: no ../
        if not path.is_file():
            raise web.HTTPNotFound()
        return web.FileResponse(path)

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        client = _Client(ws, self._with_tiles)
        client.offer(self.snapshot())
        self.clients.add(client)
        writer = asyncio.create_task(client.write())
        try:
            async for msg in ws:  # the page sends nothing we act on; this waits for the close
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.clients.discard(client)
            writer.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError, RuntimeError):
                await writer
        return ws


class LiveFeed:
    """The mission's bus (and optionally its log) into a :class:`ViewState`."""

    def __init__(self, state: ViewState, config: BusConfig,
                 publish: Callable[[Messages], None], log_path: Path | None = None,
                 poll_s: float = 0.5):
        """``config``: a client (or peer) configuration of the mission's bus; ``log_path``:
        the mission's ``mission.jsonl``, read as it grows."""
        self.state, self.config, self.publish = state, config, publish
        self.log_path, self.poll_s = log_path, poll_s
        self.session: Any = None
        self.readers: list[Any] = []
        self.bad_log_lines = 0
        self._tasks: list[asyncio.Task[None]] = []

    async def start(self) -> None:
        """Join the bus and start following it (raises ``zenoh.ZError`` when no router
        answers, ``SecurityConfigError`` for bad credentials)."""
        self.session = await asyncio.to_thread(open_session, self.config)
        prefix = self.config.key_prefix
        model = await LatestModel.open(self.session, prefix)
        plan = await LatestPlan.open(self.session, prefix)
        fleet = await LatestFleet.open(self.session, prefix)
        self.readers = [model, plan, fleet]

        def on_model(msg: Any) -> Messages:
            out = self.state.on_model(msg)
            if out and out[0]["type"] == "setup":
                # the first grid: a plan or fleet state that came before it can be placed now
                if plan.latest is not None:
                    out += self.state.on_plan(plan.latest)
                if fleet.latest is not None:
                    out += self.state.on_fleet(fleet.latest)
            return out

        self._tasks = [asyncio.create_task(self._follow(model, on_model)),
                       asyncio.create_task(self._follow(plan, self.state.on_plan)),
                       asyncio.create_task(self._follow(fleet, self.state.on_fleet))]
        if self.log_path is not None:
            self._tasks.append(asyncio.create_task(self._tail_log(self.log_path)))

    async def _follow(self, reader: Any, handle: Callable[[Any], Messages]) -> None:
        async for msg in reader:
            try:
                self.publish(handle(msg))
            except Exception:  # a view bug must not stop the others following the bus
                log.exception("view: could not show a %s message", reader.TOPIC)

    async def _tail_log(self, path: Path) -> None:
        """Step records as the mission appends them (a partial last line waits for its end)."""
        offset, rest = 0, b""
        while True:
            with contextlib.suppress(FileNotFoundError):
                with path.open("rb") as f:
                    f.seek(offset)
                    chunk = f.read()
                offset += len(chunk)
                *lines, rest = (rest + chunk).split(b"\n")
                for line in lines:
                    self._log_line(line)
            await asyncio.sleep(self.poll_s)

    def _log_line(self, line: bytes) -> None:
        if not line.strip():
            return
        try:
            record = json.loads(line)
        except (ValueError, RecursionError):
            self.bad_log_lines += 1
            log.warning("view: unreadable line in %s skipped", self.log_path)
            return
        if isinstance(record, dict) and record.get("type") == "step":
            self.publish(self.state.on_log_step(record))

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for reader in self.readers:
            reader.close()
        if self.session is not None:
            await asyncio.to_thread(self.session.close)
            self.session = None


@contextlib.asynccontextmanager
async def live_view(options: ViewOptions, config: BusConfig, *, site: Any = None,
                    steps: int | None = None, log_path: Path | None = None) -> AsyncIterator[
                        ViewServer]:
    """Serve the live view of the bus ``config`` joins, for as long as the block runs."""
    name = site.name if site is not None else config.site
    state = ViewState(name, site=site, steps=steps, tiles=options.tiles is not None)
    server = ViewServer(options, state.snapshot)
    await server.start()
    feed = LiveFeed(state, config, server.publish, log_path=log_path)
    try:
        await feed.start()
        yield server
    finally:
        await feed.stop()
        await server.stop()


@contextlib.asynccontextmanager
async def replay_view(options: ViewOptions, log_path: Path,
                      site_path: Path | None = None) -> AsyncIterator[ViewServer]:
    """Serve a logged mission for the page to play; :class:`ReplayError` for a log that
    cannot be read."""
    from planner.view_replay import replay_messages

    messages = await asyncio.to_thread(replay_messages, log_path, site_path=site_path,
                                       tiles=options.tiles is not None)
    server = ViewServer(options, lambda: messages)
    await server.start()
    try:
        yield server
    finally:
        await server.stop()


async def serve_forever() -> None:
    """Wait until cancelled (Ctrl-C)."""
    await asyncio.Event().wait()


def mission_view(options: ViewOptions, site: Any, endpoints: list[str], credentials: Any,
                 log_path: Path, steps: int | None) -> contextlib.AbstractAsyncContextManager[
                     ViewServer]:
    """The live view of a mission run on this machine (``trashfleet sim --view``): joins the
    planner at ``endpoints`` as the viewer of ``credentials`` (a
    :class:`~planner.bus_security.BusCredentials`, or None for an open bus) and follows the
    mission's log for PTC and rejected detections."""
    from planner.bus_security import BusSecurity

    security = None if credentials is None else BusSecurity.for_role(credentials, "viewer")
    config = BusConfig(mode="client" if security is not None else "peer", connect=endpoints,
                       site=site.name, key_prefix=site.key_prefix, security=security)
    return live_view(options, config, site=site, steps=steps, log_path=log_path)
