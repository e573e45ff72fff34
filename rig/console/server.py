"""The console's web server: aiohttp on its own thread and event loop, outside the capture and
writer paths.

Routes::

    GET  /                the console (read-only without ?token=TOKEN)
    GET  /prompter        the prompt and the count-in only, for a screen facing the speaker
                          (and ``rig layout``'s labelled reference frames)
    GET  /static/NAME     the pages' script and style sheet
    GET  /api/state       the state as JSON (see :mod:`.snapshot`)
    GET  /api/session     {"control": true|false}: whether the request carries the token
    GET  /ws[?frames=0]   live updates: JSON state messages (``state_hz`` a second, and at
                          once on a beat, a cue or a new state), or, when there are new
                          frames, one binary message with the state and every camera's new
                          frame (:func:`.snapshot.update_message`)
    POST /api/control     {"action": "next"|"redo"|"skip"|"pause"|"quit"}, with
                          ``Authorization: Bearer TOKEN`` or ``?token=TOKEN``

One broadcaster task builds the state and encodes each new frame once, whatever the number
of pages; each page's sender sends the latest update when its connection has room,
so a slow page gets fewer updates and never makes the server queue frames. Limits: at most
``max_clients`` live connections (503 beyond), control bodies of at most 1 KiB (413), at most
``control_burst`` controls then ``control_rate_hz`` a second (429 beyond). Requests whose Host
is not the address served are refused (421), so a web page elsewhere can not reach a console
bound to the loopback through DNS rebinding.
"""

from __future__ import annotations

import asyncio
import errno
import json
import logging
import math
import threading
import time
from importlib import resources

from aiohttp import WSMsgType, web

from visemecap.rig.console.binding import (
    ConsoleAddress,
    ConsoleAddressError,
    is_loopback,
    new_token,
    token_matches,
    url_host,
)
from visemecap.rig.console.feed import ConsoleFeed
from visemecap.rig.console.snapshot import build_snapshot, frame_message, update_message
from visemecap.rig.takes import ACTIONS

log = logging.getLogger("visemecap.rig.console")

STATIC = {
    "console.js": "application/javascript",
    "console.css": "text/css",
}
PAGES = {"/": "console.html", "/prompter": "prompter.html"}
SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",  # the token is in the page's URL
    "Content-Security-Policy": "default-src 'self'; img-src 'self' blob: data:; "
    "connect-src 'self'; frame-ancestors 'none'",
}


class TokenBucket:
    """At most ``burst`` events at once, refilled at ``rate_hz`` (a flood gets 429)."""

    def __init__(self, rate_hz: float, burst: int):
        self.rate_hz, self.burst = rate_hz, burst
        self.tokens, self.t = float(burst), time.monotonic()

    def take(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate_hz)
        self.t = now
        if self.tokens < 1:
            return False
        self.tokens -= 1
        return True


def _asset(name: str) -> bytes:
    return resources.files("visemecap.rig.console").joinpath("static", name).read_bytes()


class ConsoleServer:
    """Serves a :class:`ConsoleFeed` (see the module docstring).

    Parameters
    ----------
    feed : ConsoleFeed
        What the rig hands over; ``feed.on_control`` receives accepted actions.
    address : ConsoleAddress
        Where to listen; when its port is taken, any free port is used instead.
    token : str, optional
        The control token (a fresh one by default).
    rate_hz : float
        How often a second the server looks for new previews (above the feed's preview rate,
        so every preview is sent).
    state_hz : float
        State updates per second sent to each page while nothing happens (sent with the next
        new frames, so a page paints once for both; at least half as often); a beat, a new
        cue or count and a new rig state are sent at the next look.
    """

    def __init__(
        self,
        feed: ConsoleFeed,
        address: ConsoleAddress,
        token: str | None = None,
        rate_hz: float = 25.0,
        state_hz: float = 10.0,
        max_clients: int = 8,
        control_rate_hz: float = 5.0,
        control_burst: int = 10,
    ):
        self.feed, self.address = feed, address
        self.token = token or new_token()
        self.rate_hz, self.state_hz, self.max_clients = rate_hz, state_hz, max_clients
        self.bucket = TokenBucket(control_rate_hz, control_burst)
        self.port: int | None = None
        self.controls: list[str] = []  # accepted actions, in order (for the log and tests)
        self._assets = {name: _asset(name) for name in (*STATIC, *PAGES.values())}
        self._clients: set[web.WebSocketResponse] = set()
        self._senders: set[asyncio.Task] = set()
        self._free_mb: float | None = None  # free disk, measured once a second
        # (version, state version, state JSON, {camera: (frame index, frame message)})
        self._latest: tuple[int, int, str, dict[str, tuple[int, bytes]]] = (0, 0, "{}", {})
        self._loop: asyncio.AbstractEventLoop | None = None
        self._cond: asyncio.Condition | None = None
        self._runner: web.AppRunner | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="console", daemon=True)

    # --- URLs --------------------------------------------------------------------------------
    @property
    def base_url(self) -> str:
        return f"http://{url_host(self.address.host)}:{self.port}"

    @property
    def url(self) -> str:
        """The console with the control token (what ``rig record`` prints)."""
        return f"{self.base_url}/?token={self.token}"

    @property
    def prompter_url(self) -> str:
        return f"{self.base_url}/prompter"

    # --- lifecycle (caller's thread) ---------------------------------------------------------
    def start(self, timeout_s: float = 10.0) -> ConsoleServer:
        """Bind and serve; returns once listening (raises if the address can not be used)."""
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise ConsoleAddressError("the console did not start listening within 10 s")
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=5)

    def __enter__(self) -> ConsoleServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- the server thread -------------------------------------------------------------------
    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # reported by start(); the rig goes on without a console
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                log.error("event=console-failed error=%r", str(exc))

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._cond = asyncio.Condition()
        self._stop = asyncio.Event()
        app = web.Application(client_max_size=1024, middlewares=[self._guard])
        app.router.add_get("/", self._page)
        app.router.add_get("/prompter", self._page)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/session", self._session)
        app.router.add_get("/ws", self._ws)
        app.router.add_post("/api/control", self._control)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        await self._bind()
        broadcaster = asyncio.create_task(self._broadcast())
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            broadcaster.cancel()
            for task in list(self._senders):
                task.cancel()
            await self._farewell()
            for ws in list(self._clients):
                await ws.close()
            await self._runner.cleanup()

    async def _bind(self) -> None:
        host, port = self.address.host, self.address.port
        try:
            site = web.TCPSite(self._runner, host, port, reuse_address=False)
            await site.start()
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE or port == 0:
                raise ConsoleAddressError(
                    f"console: can not listen on {host}:{port}: {exc}"
                ) from exc
            log.info("event=console-port-taken port=%d using=any-free", port)
            site = web.TCPSite(self._runner, host, 0)
            await site.start()
        self.port = site._server.sockets[0].getsockname()[1]
        self._allowed_hosts = {f"{url_host(host)}:{self.port}"}
        if is_loopback(host):
            self._allowed_hosts |= {f"{h}:{self.port}" for h in ("127.0.0.1", "localhost", "[::1]")}

    # --- handlers ----------------------------------------------------------------------------
    @web.middleware
    async def _guard(self, request: web.Request, handler):
        if is_loopback(self.address.host) and request.host not in self._allowed_hosts:
            return web.json_response(
                {"error": f"this console serves {self.base_url}, not {request.host}"}, status=421
            )
        try:
            response = await handler(request)
        except web.HTTPException as exc:
            exc.headers.update(SECURITY_HEADERS)
            raise
        if not isinstance(response, web.WebSocketResponse):
            response.headers.update(SECURITY_HEADERS)
        return response

    def authorized(self, request: web.Request) -> bool:
        auth = request.headers.get("Authorization", "")
        given = auth[7:] if auth.startswith("Bearer ") else request.query.get("token")
        return token_matches(given, self.token)

    async def _page(self, request: web.Request) -> web.Response:
        body = self._assets[PAGES[request.path]]
        return web.Response(body=body, content_type="text/html", charset="utf-8")

    async def _static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound(text=f"no static file {name!r}")
        return web.Response(body=self._assets[name], content_type=STATIC[name], charset="utf-8")

    def _snapshot(self) -> dict:
        board = self.feed.board
        free = board.free_mb() if board is not None and hasattr(board, "free_mb") else None
        return build_snapshot(self.feed, free)

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response(self._snapshot())

    async def _session(self, request: web.Request) -> web.Response:
        return web.json_response(
            {"control": self.authorized(request), "actions": list(ACTIONS), "rate_hz": self.rate_hz}
        )

    async def _control(self, request: web.Request) -> web.Response:
        if not self.authorized(request):
            return web.json_response(
                {
                    "error": "controls need this session's token (Authorization: Bearer TOKEN "
                    "or ?token=TOKEN, printed by rig record)"
                },
                status=403,
            )
        if not self.bucket.take():
            return web.json_response({"error": "too many controls; slow down"}, status=429)
        try:
            body = await request.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            return web.json_response({"error": "the body must be JSON"}, status=400)
        if not isinstance(body, dict) or set(body) != {"action"}:
            return web.json_response(
                {"error": 'the body must be {"action": NAME} and nothing else'}, status=400
            )
        action = body["action"]
        if action not in ACTIONS:
            return web.json_response(
                {"error": f"unknown action {action!r}: one of {', '.join(ACTIONS)}"}, status=400
            )
        if self.feed.outcome:
            return web.json_response(
                {"error": f"the session has ended ({self.feed.outcome})"}, status=409
            )
        if self.feed.on_control is None:
            return web.json_response({"error": "the rig takes no controls now"}, status=409)
        self.feed.on_control(action)
        self.controls.append(action)
        log.info("event=console-control action=%s peer=%s", action, request.remote)
        return web.json_response({"accepted": action}, status=202)

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if len(self._clients) >= self.max_clients:
            raise web.HTTPServiceUnavailable(
                text=f"at most {self.max_clients} console connections at once"
            )
        # no permessage-deflate: JPEGs do not shrink, and both ends would spend CPU trying
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=1024, compress=False)
        await ws.prepare(request)
        self._clients.add(ws)
        sender = asyncio.create_task(self._send(ws, request.query.get("frames") != "0"))
        self._senders.add(sender)
        try:
            async for msg in ws:  # pages do not talk on the socket: controls are POSTs
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            sender.cancel()
            self._senders.discard(sender)
            self._clients.discard(ws)
        return ws

    # --- updates -----------------------------------------------------------------------------
    async def _send(self, ws: web.WebSocketResponse, frames_wanted: bool) -> None:
        seen, text_sent, sent = 0, 0, {}  # version 0: nothing built yet
        try:
            while not ws.closed:
                async with self._cond:
                    await self._cond.wait_for(lambda s=seen: self._latest[0] > s)
                seen, text_version, text, frames = self._latest
                new_text = text if text_version != text_sent else None
                text_sent = text_version
                new_frames = []
                if frames_wanted or self.feed.layout:  # the prompter shows only layouts
                    for cam, (index, data) in frames.items():
                        if sent.get(cam) != index:
                            new_frames.append(data)
                            sent[cam] = index
                if new_frames:  # one message: the page paints once for all of it
                    await ws.send_bytes(update_message(new_text, new_frames))
                elif new_text is not None:
                    await ws.send_str(new_text)
        except (ConnectionError, RuntimeError):
            pass  # the page went away

    async def _farewell(self) -> None:
        """The last state (how the session or the layout step ended) to every page, before
        the server closes their sockets."""
        text = json.dumps(build_snapshot(self.feed, self._free_mb))
        for ws in list(self._clients):
            try:
                await asyncio.wait_for(ws.send_str(text), 1.0)
            except (TimeoutError, ConnectionError, RuntimeError):
                pass  # that page went away

    def _events(self) -> tuple:
        """What a page must show at once (a beat, a new cue or count, a new state); the
        rest (clocks, counters) may wait for the next ``state_hz`` update."""
        board = self.feed.board
        return (
            self.feed.beats,
            self.feed.cue,
            self.feed.outcome,
            self.feed.layout,
            getattr(board, "state", None),
            getattr(board, "current", None),
        )

    async def _broadcast(self) -> None:
        period, state_every = 1.0 / self.rate_hz, 1.0 / self.state_hz
        encoded: dict[str, tuple[int, bytes]] = {}
        free_at = 0.0
        version, text_version, text, text_at, events = 0, 0, "{}", -math.inf, None
        while True:
            await asyncio.sleep(period)
            if not self._clients:
                continue
            now = time.monotonic()
            board = self.feed.board
            if board is not None and hasattr(board, "free_mb") and now >= free_at:
                self._free_mb, free_at = board.free_mb(), now + 1.0
            new_frames = False
            for name, cam in list(self.feed.cameras.items()):
                p = cam.latest
                if p is not None and encoded.get(name, (None,))[0] != p.index:
                    encoded[name] = (p.index, frame_message(cam, p))
                    new_frames = True
            # A page paints once for what arrives together: the routine state update rides
            # with new frames when they come (within twice its period), events go at once.
            due = now - text_at >= state_every and (new_frames or now - text_at >= 2 * state_every)
            new_text = (ev := self._events()) != events or due
            if new_text:
                text = json.dumps(build_snapshot(self.feed, self._free_mb))
                text_version, text_at, events = text_version + 1, now, ev
            if not (new_frames or new_text):
                continue
            version += 1
            async with self._cond:
                self._latest = (version, text_version, text, dict(encoded))
                self._cond.notify_all()
