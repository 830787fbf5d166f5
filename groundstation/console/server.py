"""The console's HTTP and WebSocket server (aiohttp), on the caller's event loop.

    GET /            the page; /static/NAME its assets (shipped in the package)
    GET /api/scene   the scene as JSON
    GET /ws          the stream: scene, history, then frames and events; commands back

Never in the way of control: a live source only flags that a tick happened; this server's own
task builds a frame from it at most every `frame_interval_s` and puts the same text into each
client's bounded outbox (oldest dropped, `stream.Outbox`). Each client has its own sender task; a
client that does not read within SEND_TIMEOUT_S, that sends faster than `stream.RateLimit`
allows, or that sends anything `stream.parse_message` refuses is disconnected.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from dataclasses import dataclass, field
from importlib import resources
from typing import Protocol, cast

from aiohttp import WSMsgType, web

from groundstation.console.access import Access, same_origin
from groundstation.console.stream import (
    MAX_MESSAGE_BYTES,
    MessageError,
    Outbox,
    RateLimit,
    parse_message,
)

log = logging.getLogger(__name__)
SEND_TIMEOUT_S = 2.0
STATIC = {"console.js": "text/javascript", "console.css": "text/css"}
_SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; connect-src 'self'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
READ_ONLY = "error: refused: this page has no valid access token (read-only)"


class Source(Protocol):
    """What the server streams (`live.LiveSource`, `replay.ReplaySource`, `bus.BusSource`)."""

    kind: str  # "live", "bus" (frames as they happen) or "replay" (a playhead per client)
    events: list[tuple[float, str]]  # append-only

    def scene(self, t: float | None = None) -> dict: ...  # t: a replay's playhead
    def history(self) -> dict: ...
    def frame(self, t: float | None = None) -> dict: ...
    def command(self, text: str) -> str: ...


class Feed(Source, Protocol):
    """A source whose frames happen (live, bus): `changed` returns when there is a new one."""

    async def changed(self) -> None: ...


@dataclass(eq=False)  # one per connection, kept in a set by identity
class _Client:
    ws: web.WebSocketResponse
    operator: bool
    token_refused: bool = False
    scenes_sent: int = 0  # of the server's scene changes
    outbox: Outbox = field(default_factory=Outbox)
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    limit: RateLimit = field(default_factory=RateLimit)
    events_sent: int = 0
    # replay: this client's playhead, and the scene it was sent last
    t: float = 0.0
    scene: dict | None = None
    playing: bool = True
    speed: float = 1.0


class ConsoleServer:
    def __init__(
        self,
        source: Source,
        access: Access,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        frame_interval_s: float = 0.1,
    ) -> None:
        self.source, self.access = source, access
        self.host, self.port = host, port
        self.frame_interval_s = frame_interval_s
        self.clients: set[_Client] = set()
        self.disconnected: dict[str, int] = {}  # reason -> count
        self.frames_built = 0
        self._scene = source.scene()
        self.scene_changes = 0  # a new density: the scene is sent again to every client
        self._runner: web.AppRunner | None = None
        self._tasks: list[asyncio.Task] = []

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/?token={self.access.token}"

    async def start(self) -> str:
        """Listen (port 0: a free one); returns the URL with the token."""
        app = web.Application(middlewares=[_errors])
        app.add_routes([
            web.get("/", self._index),
            web.get("/static/{name}", self._static),
            web.get("/api/scene", self._scene_json),
            web.get("/favicon.ico", _no_icon),
            web.get("/ws", self._websocket),
        ])  # fmt: skip
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = int(self._runner.addresses[0][1])
        if self.source.kind != "replay":
            self._tasks.append(asyncio.create_task(self._broadcast()))
        return self.url

    async def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for client in list(self.clients):
            with contextlib.suppress(Exception):
                await client.ws.close(code=1001, message=b"console closing")
        if self._runner is not None:
            await self._runner.cleanup()

    # -- HTTP -----------------------------------------------------------------------------------
    async def _index(self, _request: web.Request) -> web.Response:
        return web.Response(
            text=_asset("index.html"), content_type="text/html", headers=_SECURITY_HEADERS
        )

    async def _static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound(text=f"no such asset: {name}")
        return web.Response(text=_asset(name), content_type=STATIC[name])

    async def _scene_json(self, _request: web.Request) -> web.Response:
        return web.Response(text=json.dumps(self._scene), content_type="application/json")

    # -- the stream -----------------------------------------------------------------------------
    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        if not same_origin(request.headers.get("Origin"), request.host):
            raise web.HTTPForbidden(text=f"origin {request.headers.get('Origin')!r} not allowed")
        token = request.query.get("token")
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE_BYTES, heartbeat=10.0)
        await ws.prepare(request)
        operator = self.access.allows(token)
        client = _Client(ws, operator, token_refused=bool(token) and not operator,
                         scenes_sent=self.scene_changes)  # fmt: skip
        history = self.source.history()
        if self.source.kind == "replay":
            client.t = history["span"][0]
        client.events_sent = len(history.get("events", []))
        await ws.send_str(self._client_scene(client))
        await ws.send_str(json.dumps(history))
        self.clients.add(client)
        sender = asyncio.create_task(
            self._play(client) if self.source.kind == "replay" else self._send(client)
        )
        try:
            async for msg in ws:
                if msg.type is not WSMsgType.TEXT:
                    await self._drop(client, "not text")
                    break
                if not client.limit.allow(time.monotonic()):
                    await self._drop(client, "flooding")
                    break
                try:
                    await self._handle(client, parse_message(msg.data))
                except MessageError as err:
                    await self._drop(client, str(err))
                    break
        finally:
            sender.cancel()
            self.clients.discard(client)
            log.info("console: a client left (%d frames dropped for it)", client.outbox.dropped)
        return ws

    def _client_scene(self, client: _Client, scene: dict | None = None) -> str:
        """The scene (None: the current one) with what this client may do."""
        access = {"operator": client.operator, "token_refused": client.token_refused}
        return json.dumps((scene or self._scene) | access)

    async def _handle(self, client: _Client, msg: dict) -> None:
        if msg["type"] == "command":
            text = msg["command"]
            if self.source.kind == "replay":
                answer = "error: a replay takes no commands"
            elif not client.operator:
                answer = READ_ONLY
            else:
                answer = self.source.command(text)
            await client.ws.send_str(json.dumps({"type": "answer", "command": text,
                                                 "answer": answer}))  # fmt: skip
            return
        if self.source.kind != "replay":
            await client.ws.send_str(json.dumps({"type": "answer", "command": msg["action"],
                                                 "answer": "error: not a replay"}))  # fmt: skip
            return
        t0, t1 = self.source.history()["span"]
        action, value = msg["action"], msg["value"]
        if action == "play":
            client.playing = True
            if client.t >= t1:
                client.t = t0
        elif action == "pause":
            client.playing = False
        elif action == "seek":
            client.t = min(max(value, t0), t1)
        elif action == "speed":
            client.speed = min(max(value, 0.1), 50.0)
        client.wake.set()

    async def _drop(self, client: _Client, reason: str) -> None:
        self.disconnected[reason] = self.disconnected.get(reason, 0) + 1
        log.info("console: client dropped: %s", reason)
        with contextlib.suppress(Exception):
            await client.ws.send_str(json.dumps({"type": "error", "error": reason}))
        await client.ws.close(code=1008, message=reason.encode()[:120])

    async def _broadcast(self) -> None:
        """Live and bus: one frame per change, at most every frame_interval_s, to every outbox."""
        feed = cast(Feed, self.source)
        last = -math.inf
        while True:
            await feed.changed()
            wait = last + self.frame_interval_s - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            last = time.monotonic()
            # Built with no client too: the frames feed the history a late client's charts get.
            text = json.dumps(self.source.frame())
            self.frames_built += 1
            scene = self.source.scene()
            if scene is not self._scene:
                self._scene = scene
                self.scene_changes += 1
            for client in self.clients:
                client.outbox.put(text)
                client.wake.set()

    async def _send(self, client: _Client) -> None:
        """One client's sender: a new scene and new events first (never dropped), then its
        queued frames."""
        try:
            while True:
                await client.wake.wait()
                client.wake.clear()
                if client.scenes_sent < self.scene_changes:
                    client.scenes_sent = self.scene_changes
                    await asyncio.wait_for(client.ws.send_str(self._client_scene(client)),
                                           SEND_TIMEOUT_S)  # fmt: skip
                events = self.source.events
                if client.events_sent < len(events):
                    batch = events[client.events_sent :]
                    await self._send_one(client, {"type": "events", "events": batch})
                    client.events_sent += len(batch)
                for text in client.outbox.take():
                    await asyncio.wait_for(client.ws.send_str(text), SEND_TIMEOUT_S)
        except TimeoutError:
            await self._drop(client, "not reading")
        except (ConnectionError, RuntimeError):
            pass

    async def _play(self, client: _Client) -> None:
        """Replay: this client's playhead advances in real time times its speed."""
        t1 = self.source.history()["span"][1]
        last = time.monotonic()
        try:
            while True:
                now = time.monotonic()
                if client.playing:
                    client.t = min(client.t + (now - last) * client.speed, t1)
                    client.playing = client.t < t1
                last = now
                scene = self.source.scene(client.t)
                if client.scene is not None and scene is not client.scene:
                    text = self._client_scene(client, scene)
                    await asyncio.wait_for(client.ws.send_str(text), SEND_TIMEOUT_S)
                client.scene = scene
                frame = self.source.frame(client.t) | {"playing": client.playing,
                                                       "speed": client.speed}  # fmt: skip
                await asyncio.wait_for(client.ws.send_str(json.dumps(frame)), SEND_TIMEOUT_S)
                client.wake.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(client.wake.wait(), self.frame_interval_s)
        except TimeoutError:
            await self._drop(client, "not reading")
        except (ConnectionError, RuntimeError):
            pass

    async def _send_one(self, client: _Client, msg: dict) -> None:
        await asyncio.wait_for(client.ws.send_str(json.dumps(msg)), SEND_TIMEOUT_S)


async def _no_icon(_request: web.Request) -> web.Response:
    return web.Response(status=204)


@web.middleware
async def _errors(request: web.Request, handler) -> web.StreamResponse:
    """Every refused request gets a one-line JSON reason, and changes nothing."""
    try:
        return await handler(request)
    except web.HTTPException as err:
        if err.status < 400:
            raise
        if err.text and not err.text.startswith(str(err.status)):
            reason = err.text
        elif err.status == 404:
            reason = f"no such page: {request.path}"
        elif err.status == 405:
            reason = f"{request.method} is not allowed on {request.path}"
        else:
            reason = err.reason
        return web.json_response({"error": reason}, status=err.status)


def _asset(name: str) -> str:
    return resources.files("groundstation.console").joinpath("static", name).read_text("utf-8")
