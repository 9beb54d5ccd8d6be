"""The display's HTTP + WebSocket server, on the caller's event loop.

aiohttp, because it is an asyncio-native HTTP server *and* WebSocket server in one package that
runs on an existing loop (``AppRunner`` + ``TCPSite``: no thread, no second loop): the page's
pushes come from the same loop as the sample loop and the MAVLink link, so a snapshot is read
between two awaits and is always consistent, and nothing here can block the service.
(``websockets`` alone serves no static files; uvicorn/starlette want to own the loop.)

Routes
------
``GET /``                the page (``?token=…`` in the address unlocks its controls)
``GET /static/…``        its script and style, all local (no CDN, no map tiles)
``GET /ws``              the WebSocket: one ``hello`` with everything so far, then the pushes
``POST /api/control``    an operator's command, JSON ``{"action", "sysid", "value"}``; needs the
                         token (``Authorization: token …`` or ``?token=``): none → 401, a wrong
                         one → 403, a bad command → 400, done → 200 ``{"ack": text}``. The
                         actions are the service's ``OPERATOR_ACTIONS``, e.g. ``{"action":
                         "follow", "value": 2}`` (``"value": null`` hands the tag back to the
                         configured policy)

Access: the token is printed at start in one line ``http://HOST:PORT/?token=…`` (as Jupyter
does). Without it the page is read-only. A server bound to anything but loopback refuses to start
without a token.
"""

from __future__ import annotations

import asyncio
import errno
import hmac
import ipaddress
import json
import logging
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from aiohttp import WSMsgType, web

from mpc_track.errors import ConfigError
from mpc_track.services.service.tracking import OperatorError

__all__ = ["DisplayServer", "HttpSettings", "parse_http_address"]

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).parent / "static"
PORT_RETRIES = 10  # further ports tried when the one asked for is taken
_CLIENT_QUEUE = 512  # pushes a client may lag behind before it is dropped (it reconnects)


def parse_http_address(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` → (host, port); port 0 picks a free one."""
    host, sep, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not sep or not host or not 0 <= number <= 65535:
        raise ConfigError(f"--http must be HOST:PORT (e.g. 127.0.0.1:8765), got {text!r}")
    return host.strip("[]"), number


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class HttpSettings:
    """Where the display listens and who may steer.

    ``host``, ``port`` (0: any free port); ``token`` the access token of the controls (None: a
    fresh random one; "": none — anyone who reaches the page may steer, allowed on loopback only).
    """

    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None

    def __post_init__(self):
        if not isinstance(self.host, str) or not self.host:
            raise ConfigError(f"http host must be a host name or address, got {self.host!r}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ConfigError(f"http port must be an integer in 0..65535, got {self.port!r}")
        if self.token is None:
            object.__setattr__(self, "token", secrets.token_urlsafe(24))
        if not isinstance(self.token, str):
            raise ConfigError(f"http token must be a string, got {type(self.token).__name__}")
        if not self.token and not _is_loopback(self.host):
            raise ConfigError(f"refusing to serve the display on {self.host} without an access token: "
                              "anyone on that network could steer the boats (drop --http-token '' or bind 127.0.0.1)")


class Source(Protocol):
    """What the server shows: a live service or a recording."""

    def hello(self) -> dict: ...

    async def control(self, action: str, sysid: int | None, value: float | None) -> str: ...


class DisplayServer:
    """The page and its pushes for one :class:`Source`.

    Parameters
    ----------
    source : Source
        ``hello()`` → the first message of every WebSocket; ``control(...)`` → an acknowledgement.
    settings : HttpSettings
    announce : callable
        Called once with the line ``http://HOST:PORT/?token=…`` when the server listens.
    """

    def __init__(self, source: Source, settings: HttpSettings, announce: Callable[[str], None] = print):
        self.source, self.settings, self._announce = source, settings, announce
        self._clients: set[asyncio.Queue] = set()
        self._runner: web.AppRunner | None = None
        self.url: str | None = None
        app = web.Application()
        app.router.add_get("/", self._page)
        app.router.add_static("/static/", STATIC_DIR, show_index=False)
        app.router.add_get("/ws", self._socket)
        app.router.add_post("/api/control", self._control)
        self._app = app

    async def start(self) -> str:
        """Listen; returns (and announces) the page's address with its token. A port in use
        is followed by the next ones (:data:`PORT_RETRIES`, as Jupyter does): the announced
        line says which one answers."""
        self._runner = web.AppRunner(self._app, access_log=None, handle_signals=False)
        await self._runner.setup()
        ports = [self.settings.port] if self.settings.port == 0 else \
            range(self.settings.port, min(65536, self.settings.port + PORT_RETRIES + 1))
        for port in ports:
            try:
                await web.TCPSite(self._runner, self.settings.host, port).start()
                break
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE or port == ports[-1]:
                    await self._runner.cleanup()
                    raise
                log.info("display: port %d in use, trying %d", port, port + 1)
        host, port = self._runner.addresses[0][:2]  # the bound address (port 0: the one picked)
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{port}/" + (f"?token={self.settings.token}" if self.settings.token else "")
        self._announce(f"display: {self.url}")
        return self.url

    async def drain(self, timeout_s: float) -> bool:
        """Wait (up to ``timeout_s`` wall seconds) until every page has been sent all that was
        broadcast to it (a page that goes away meanwhile is not waited for); returns whether
        they all were."""
        try:
            await asyncio.wait_for(asyncio.gather(*(queue.join() for queue in list(self._clients))), timeout_s)
        except TimeoutError:
            return False
        return True

    async def close(self) -> None:
        """Close every WebSocket and stop listening."""
        for queue in list(self._clients):
            queue.put_nowait(None)
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    async def __aenter__(self) -> DisplayServer:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @property
    def clients(self) -> int:
        return len(self._clients)

    def broadcast(self, message: dict) -> None:
        """Push ``message`` to every page (encoded once); a page too far behind is dropped."""
        if not self._clients:
            return
        text = json.dumps(message, allow_nan=False)
        for queue in list(self._clients):
            try:
                queue.put_nowait(text)
            except asyncio.QueueFull:
                self._clients.discard(queue)
                queue.get_nowait()
                _release(queue)
                queue.put_nowait(None)

    # --- handlers ------------------------------------------------------------------------------
    def _token_state(self, request: web.Request) -> str:
        """"ok", "missing" or "wrong" for the request's token."""
        if not self.settings.token:
            return "ok"
        given = request.query.get("token")
        header = request.headers.get("Authorization", "")
        if header.lower().startswith("token "):
            given = header[6:].strip()
        if not given:
            return "missing"
        return "ok" if hmac.compare_digest(given.encode(), self.settings.token.encode()) else "wrong"

    async def _page(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    async def _socket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        queue: asyncio.Queue = asyncio.Queue(_CLIENT_QUEUE)
        hello = {**self.source.hello(), "type": "hello", "can_control": self._token_state(request) == "ok"}
        await ws.send_str(json.dumps(hello, allow_nan=False))
        self._clients.add(queue)
        sender = asyncio.create_task(self._send_queue(ws, queue), name="display push")
        try:
            async for message in ws:  # the page only listens; this notices it going away
                if message.type == WSMsgType.ERROR:
                    break
        finally:
            self._clients.discard(queue)
            sender.cancel()
            try:
                await sender
            except asyncio.CancelledError:
                pass
            _release(queue)
        return ws

    @staticmethod
    async def _send_queue(ws: web.WebSocketResponse, queue: asyncio.Queue) -> None:
        while (text := await queue.get()) is not None:
            await ws.send_str(text)
            queue.task_done()  # sent: what drain() waits for
        await ws.close()

    async def _control(self, request: web.Request) -> web.Response:
        state = self._token_state(request)
        if state == "missing":
            return web.json_response({"error": "the controls need the access token printed at start"
                                               " (open the page through the http://…/?token=… line)"}, status=401)
        if state == "wrong":
            return web.json_response({"error": "wrong access token"}, status=403)
        try:
            body = await request.json()
            if not isinstance(body, dict):
                raise ValueError("not a JSON object")
            sysid = body.get("sysid")
            ack = await self.source.control(str(body.get("action")), None if sysid is None else int(sysid),
                                            body.get("value"))
        except OperatorError as exc:
            return web.json_response({"error": str(exc)}, status=400)
        except (ValueError, TypeError) as exc:
            return web.json_response({"error": f"a control request is a JSON object "
                                               f'{{"action", "sysid", "value"}} ({exc})'}, status=400)
        return web.json_response({"ack": ack})


def _release(queue: asyncio.Queue) -> None:
    """Mark everything put on ``queue`` as done: its page is gone, and :meth:`DisplayServer.drain`
    waits for it no more."""
    while True:
        try:
            queue.task_done()
        except ValueError:  # nothing left unfinished
            return
