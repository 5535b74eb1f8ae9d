"""The FastAPI application of ``klane app``: the static page, the API routers, error handling, the local guard
(:mod:`klane.app.guard`: Host check, JSON-only same-origin writes, body cap)."""

from __future__ import annotations

import contextlib
import errno
import gc
import hashlib
import json
import logging
import os
import re
import socket
from collections.abc import Iterable
from pathlib import Path

import anyio
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response

from klane.app import reading
from klane.app.guard import BODY_TIMEOUT_S, LOOPBACK_HOSTS, MAX_BODY_BYTES, LocalGuard, check_host_names
from klane.app.models import ModelCatalog
from klane.app.routers import ROUTERS
from klane.app.routers import frames as frames_route
from klane.app.routers import info as info_route
from klane.app.routers import labels as labels_route
from klane.app.safety import AppError
from klane.app.saving import disk_error, start_up
from klane.app.state import AppState
from klane.errors import InputError

log = logging.getLogger(__name__)

__all__ = ["LOOPBACK_HOSTS", "MAX_BODY_BYTES", "bind", "create_app", "serve", "server_config"]

STATIC_DIR = Path(__file__).parent / "static"
_MEDIA = {
    ".html": "text/html",
    ".js": "text/javascript",
    ".css": "text/css",
    ".png": "image/png",
    ".svg": "image/svg+xml",
    ".ico": "image/x-icon",
}


def _static_files() -> dict[str, tuple[bytes, str, str]]:
    """The served static files by name: (bytes, media type, ETag), read once (a fixed listing: no path from a
    request reaches the file system)."""
    out = {}
    for p in STATIC_DIR.iterdir():
        if p.is_file() and p.suffix in _MEDIA:
            out[p.name] = _item(p.read_bytes(), _MEDIA[p.suffix])
    return out


def _static_response(request: Request, item: tuple[bytes, str, str]) -> Response:
    """A static file, revalidated by ETag (304 when the page already has it)."""
    data, media, etag = item
    headers = {"ETag": etag, "Cache-Control": "no-cache"}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    return Response(data, media_type=media, headers=headers)


_STYLE_TAG = re.compile(rb'<link rel="stylesheet" href="/static/([\w.-]+\.css)">')
_PRELOAD_MARK = b"<!--klane:modulepreload-->"

INLINE_FILES = frozenset({"app.css", "camera.css"})  # what the first frame waits for
HEAD_MODULE = "util.js"  # the page's head loads it first: it starts the first frame's requests

# Every response carries these (the page's scripts are files of this app only, no inline script, no plugin, no
# frame around it, requests to this app only). Markup comes only from the page's own escaping rule (util.js html);
# should some text still end up as markup, an inline handler in it is blocked here.
CONTENT_SECURITY_POLICY = (
    "default-src 'none'; script-src 'self'; "
    "style-src 'self' 'unsafe-inline'; "  # app.css comes inside the page; the legends colour by style attributes
    "img-src 'self' data: blob:; connect-src 'self'; "
    "object-src 'none'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
)
SECURITY_HEADERS = (
    (b"content-security-policy", CONTENT_SECURITY_POLICY.encode()),
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
)


def _item(data: bytes, media: str) -> tuple[bytes, str, str]:
    return data, media, '"' + hashlib.sha256(data).hexdigest()[:16] + '"'


def inline_page(html: bytes, static: dict[str, tuple[bytes, str, str]]) -> bytes:
    """index.html as served: the stylesheet inside the page, and a ``modulepreload`` link for each of the page's ES
    modules in its head, so that the browser fetches them all at once, beside the first frame's requests that
    util.js starts, instead of one level of imports after another. No script is inline (the
    Content-Security-Policy allows none). A stylesheet that could end its element early (``</style``) stays a
    link."""

    def style(match: re.Match) -> bytes:
        data = static.get(match.group(1).decode())
        if match.group(1).decode() not in INLINE_FILES or data is None or b"</style" in data[0]:
            return match.group(0)
        return b"<style>" + data[0] + b"</style>"

    modules = sorted(name for name in static if name.endswith(".js") and name != HEAD_MODULE)
    links = b"".join(b'<link rel="modulepreload" href="/static/' + name.encode() + b'">' for name in modules)
    return _STYLE_TAG.sub(style, html).replace(_PRELOAD_MARK, links, 1)


def _page_with_boot(page: bytes, state: AppState) -> bytes:
    """The inlined page with /api/info and the frame list's first page inside (a round trip less before the first
    frame)."""
    boot = {"info": info_route.info(state), "page": frames_route.frames(state, "", "", "", 0, frames_route.PAGE)}
    data = json.dumps(boot, separators=(",", ":")).replace("</", "<\\/")  # no "</script>" inside the script
    tag = f'<script id="klane-boot" type="application/json">{data}</script>'
    return page.replace(b"<!--klane:boot-->", tag.encode("utf-8"), 1)


@contextlib.asynccontextmanager
async def _warm_start(app: FastAPI):
    """Before the server accepts a connection: one call through the thread pool that runs the routes. Its first
    use imports anyio's asyncio backend (40-60 ms here), which the first page's five requests otherwise all wait
    for."""
    await anyio.to_thread.run_sync(lambda: None)
    gc.collect()
    gc.freeze()  # the start-up's objects (torch, numpy, the index) leave the collector's sweeps: 40-60 ms each
    yield


class _SecurityHeaders:
    """ASGI middleware: :data:`SECURITY_HEADERS` on every HTTP response (errors and refusals included)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                names = {name.lower() for name, _ in message.get("headers", [])}
                extra = [(k, v) for k, v in SECURITY_HEADERS if k not in names]
                message = {**message, "headers": [*message.get("headers", []), *extra]}
            await send(message)

        return await self.app(scope, receive, send_with_headers)


class _CountRequests:
    """ASGI middleware: tells the state how many HTTP requests are being served (its prefetcher waits for them)."""

    def __init__(self, app, state: AppState):
        self.app, self.state = app, state

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        self.state.request_started()
        try:
            return await self.app(scope, receive, send)
        finally:
            self.state.request_ended()


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err.get("loc", ()) if x != "body")
        parts.append(f"{where}: {err.get('msg')}" if where else str(err.get("msg")))
    return "invalid request: " + "; ".join(parts)


def create_app(
    data_root: str | os.PathLike,
    predictor=None,
    allowed_hosts: Iterable[str] = LOOPBACK_HOSTS,
    models: ModelCatalog | None = None,
    body_timeout_s: float = BODY_TIMEOUT_S,
) -> FastAPI:
    """Build the app for one K-Lane tree.

    Args:
        data_root: the tree (train/, test/, description_frames_test.txt); every file the app touches lies in it.
        predictor: optional object with ``name`` and ``predict(record) -> {"conf", "cls"}`` (see
            :mod:`klane.app.predict`); ``model`` on it (a torch module) enables the Explain panel. Offered as the
            active model.
        allowed_hosts: host names the Host header may carry (any port); the loopback names by default, so a web
            page that rebinds its DNS name to this machine cannot talk to the app. ``klane app --allow-host``
            adds names.
        models: the model list the page chooses from (:class:`klane.app.models.ModelCatalog`); by default only
            ``predictor``.
        body_timeout_s: a request body must arrive within this (408 after it).

    Raises:
        FileNotFoundError: ``data_root`` is not a folder.
        ValueError: a malformed name in ``allowed_hosts``.
    """
    hosts = check_host_names(allowed_hosts)
    if os.path.isdir(data_root):
        start_up(Path(data_root))  # a torn save finished, stale temps removed, before the tree is indexed
    state = AppState(data_root, models if models is not None else ModelCatalog(given=predictor))
    app = FastAPI(title="klane app", docs_url=None, redoc_url=None, openapi_url=None, lifespan=_warm_start)
    app.state.klane = state
    static = _static_files()
    page = inline_page(static["index.html"][0], static)  # once: the files are read at start-up

    @app.exception_handler(AppError)
    async def _app_error(request: Request, exc: AppError) -> JSONResponse:
        return JSONResponse({"detail": exc.message}, status_code=exc.status)

    @app.exception_handler(OSError)
    async def _disk(request: Request, exc: OSError) -> JSONResponse:
        error = disk_error(exc, state.root, writing=request.method not in ("GET", "HEAD"))
        if error is None:
            raise exc
        log.warning("%s", error.message)
        return JSONResponse({"detail": error.message}, status_code=error.status)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": _validation_message(exc)}, status_code=422)

    @app.get("/", include_in_schema=False)
    def index() -> Response:
        return Response(_page_with_boot(page, state), media_type="text/html")

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> Response:
        return Response(status_code=204)

    @app.get("/static/{name}", include_in_schema=False)
    def static_file(name: str, request: Request) -> Response:
        item = static.get(name)
        if item is None:
            raise AppError(404, f"no static file {name!r}")
        return _static_response(request, item)

    state.prefetch(reading.bev_png, state.frames[:1])  # the first frame the page shows: its BEV and label fit
    state.prefetch(labels_route.warm_label, state.frames[:1])
    for router in ROUTERS:
        app.include_router(router)
    app.add_middleware(_CountRequests, state=state)
    app.add_middleware(LocalGuard, allowed_hosts=hosts, body_timeout_s=body_timeout_s)
    app.add_middleware(_SecurityHeaders)  # outermost: the guard's refusals carry the headers too
    return app


# Connection limits: a slowly sent request (header or body) or a pile of idle connections must not hold the app.
HEADER_TIMEOUT_S = 10.0  # the request line and headers of each request must arrive within this
KEEP_ALIVE_S = 5  # an idle keep-alive connection is closed after this
MAX_CONNECTIONS = 64  # open connections; beyond, the one waiting longest for its request is closed (fds bounded)
MAX_HEAD_BYTES = 16 * 1024  # request line + headers (h11's limit; 431 beyond)


# uvicorn's public configuration has no deadline for a request's head and no cap on connections that keeps a new
# request answerable (limit_concurrency answers it 503), so klane subclasses its h11 protocol: written against
# these minor versions, which tests/app/test_server_versions.py checks (pyproject.toml pins uvicorn below the next).
UVICORN_TESTED = ("0.58",)


class _HeadDeadline:
    """The head deadline of :func:`_protocol`'s subclass: ``_arm`` starts the timer (``_header_timeout_s``), the
    timer closes a connection still without a complete request head, ``_disarm`` stops it."""

    _head_timer = None
    _header_timeout_s: float

    def _arm(self) -> None:
        self._disarm()
        self._head_timer = self.loop.call_later(self._header_timeout_s, self._head_timeout)

    def _disarm(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timeout(self) -> None:
        import h11

        self._head_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            self.transport.close()  # no complete request head in time (or idle): free the connection


def _protocol(header_timeout_s: float, max_connections: int):
    """uvicorn's h11 protocol with a deadline for each request's head and a cap on open connections (uvicorn
    itself times out only idle keep-alive connections: a head sent a byte a second stays open forever).

    Past the cap, the connection that has waited longest for (the rest of) its request is closed, not the new one:
    a pile of stalled uploads cannot keep the page's next request out. A connection whose request is complete
    (the app is answering it) is never chosen."""
    import time

    import h11
    from uvicorn.protocols.http.h11_impl import H11Protocol

    waiting_states = (h11.IDLE, h11.SEND_BODY)

    class TimedH11Protocol(_HeadDeadline, H11Protocol):
        _header_timeout_s = header_timeout_s
        _last_data = 0.0

        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            self._last_data = time.monotonic()
            if len(self.connections) > max_connections:
                waiting = [
                    c
                    for c in self.connections
                    if c is not self and c.conn.their_state in waiting_states and not c.transport.is_closing()
                ]
                victim = min(waiting, key=lambda c: c._last_data, default=self)
                log.warning("more than %d open connections: closing the one waiting longest", max_connections)
                victim.transport.close()
                if victim is self:
                    return
            self._arm()

        def data_received(self, data: bytes) -> None:
            self._last_data = time.monotonic()
            super().data_received(data)
            if self.conn.their_state is not h11.IDLE:
                self._disarm()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm()  # the next request's head has the same deadline

        def connection_lost(self, exc) -> None:
            self._disarm()
            super().connection_lost(exc)

    return TimedH11Protocol


def server_config(
    app: FastAPI,
    host: str = "127.0.0.1",
    port: int = 8765,
    header_timeout_s: float = HEADER_TIMEOUT_S,
    max_connections: int = MAX_CONNECTIONS,
):
    """The uvicorn configuration ``klane app`` serves with: the head deadline and connection cap above, idle
    keep-alive connections closed after ``KEEP_ALIVE_S``; bodies have their own deadline (:mod:`klane.app.guard`)."""
    import uvicorn

    return uvicorn.Config(
        app,
        host=host,
        port=port,
        log_level="warning",
        http=_protocol(header_timeout_s, max_connections),
        timeout_keep_alive=KEEP_ALIVE_S,
        h11_max_incomplete_event_size=MAX_HEAD_BYTES,
    )


def bind(host: str = "127.0.0.1", port: int = 8765) -> socket.socket:
    """A listening socket on ``host:port``, bound before ``klane app`` says where to open the page (uvicorn would
    bind only after the app is built and the URL printed, and then exit 3 on a busy port, the URL naming another
    app's tree).

    Raises:
        InputError: the port is in use, or the address cannot be bound (one line naming --host / --port).
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise InputError(f"--host {host}: not an address of this machine ({exc.strerror})") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn: a port in TIME_WAIT is free
    try:
        sock.bind(address)
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise InputError(
                f"--port {port}: {host}:{port} is already in use (another klane app?); stop it or pick another --port"
            ) from None
        raise InputError(f"--host {host} --port {port}: cannot listen there ({exc.strerror})") from None
    sock.set_inheritable(True)
    return sock


def serve(app: FastAPI, host: str = "127.0.0.1", port: int = 8765, sock: socket.socket | None = None) -> None:
    """Run the app with uvicorn until interrupted, on ``sock`` (from :func:`bind`) when given."""
    import uvicorn

    uvicorn.Server(server_config(app, host, port)).run(sockets=None if sock is None else [sock])
