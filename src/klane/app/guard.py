"""The app's request guard (pure ASGI, before any route reads a byte): a local app only answers its own page.

- Host: the header must be a well-formed ``name[:port]`` whose name is in the allowed list (loopback names by
  default), so a web page whose DNS name was rebound to this machine cannot talk to the app.
- Writes (every method but GET/HEAD/OPTIONS) must send JSON (the media type compared case-insensitively) and,
  when they name an Origin, come from the page's own host, so another web site open in the browser cannot post.
- Bodies are capped: an announced Content-Length over the cap is answered 413 before the body is read, and a
  chunked body is counted as it arrives. Nothing large is ever buffered, so other requests stay served. A body
  must arrive within ``BODY_TIMEOUT_S`` (408 after it), so a stalled upload does not hold a connection.
"""

from __future__ import annotations

import asyncio
import json
import re
from collections.abc import Iterable
from urllib.parse import urlsplit

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
MAX_BODY_BYTES = 4 * 1024 * 1024
BODY_TIMEOUT_S = 30.0  # 4 MiB in 30 s: 140 KB/s, far below any link the app is used over
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

# name[:port]: a DNS name or IPv4 address, or a bracketed IPv6 address; the port 1..65535 (checked below).
_HOST = re.compile(
    r"^(?:\[(?P<v6>[0-9A-Fa-f:.]+)\]|(?P<name>[A-Za-z0-9](?:[A-Za-z0-9.-]{0,251}[A-Za-z0-9])?))(?::(?P<port>[0-9]{1,5}))?$"
)
_NAME = re.compile(r"^(?:[A-Za-z0-9](?:[A-Za-z0-9.-]{0,251}[A-Za-z0-9])?|[0-9A-Fa-f:.]*:[0-9A-Fa-f:.]*)$")


def host_name(host: str) -> str | None:
    """The lower-case name part of a Host header ("127.0.0.1:8765" -> "127.0.0.1", "[::1]:8765" -> "::1"), or
    None when the header is not a well-formed ``name[:port]``."""
    m = _HOST.match(host)
    if m is None or (m["port"] is not None and not 0 < int(m["port"]) < 65536):
        return None
    return (m["v6"] or m["name"]).lower()


def check_host_names(names: Iterable[str]) -> tuple[str, ...]:
    """Validate host names for the allowed list (ValueError naming the bad one); returns them lower-cased."""
    out = []
    for name in names:
        bare = name[1:-1] if name.startswith("[") and name.endswith("]") else name
        if not _NAME.match(bare):
            raise ValueError(f"--allow-host {name!r}: expected a host name or IP address (no port, scheme or '*')")
        out.append(bare.lower())
    return tuple(out)


def allowed_hosts_for(bind_host: str, extra: Iterable[str] = ()) -> tuple[str, ...]:
    """The Host names answered when bound to ``bind_host``: the loopback names, the bound name (unless it is a
    wildcard address) and ``extra`` (``--allow-host``)."""
    bound = [] if bind_host in ("0.0.0.0", "::", "") else [bind_host]
    return tuple(dict.fromkeys(LOOPBACK_HOSTS + check_host_names([*bound, *extra])))


def _json_response(status: int, detail: str, extra: list | None = None) -> dict:
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    return {"status": status, "headers": headers + (extra or []), "body": body}


class LocalGuard:
    """ASGI middleware: Host check, JSON-only same-origin writes, body cap, and no-store/nosniff headers."""

    def __init__(
        self,
        app,
        allowed_hosts: Iterable[str] = LOOPBACK_HOSTS,
        max_body: int = MAX_BODY_BYTES,
        body_timeout_s: float = BODY_TIMEOUT_S,
    ):
        self.app = app
        self.allowed = frozenset(check_host_names(allowed_hosts))
        self.max_body = max_body
        self.body_timeout_s = body_timeout_s

    def _refusal(self, method: str, headers: dict[bytes, bytes]) -> tuple[int, str] | None:
        host = headers.get(b"host", b"").decode("latin-1")
        name = host_name(host)
        if name is None or name not in self.allowed:
            return 403 if name else 400, f"unexpected Host header {host!r}; open the app by the URL it printed"
        if method in SAFE_METHODS:
            return None
        origin = headers.get(b"origin", b"").decode("latin-1")
        if origin and urlsplit(origin).netloc.lower() != host.lower():
            return 403, f"cross-origin write from {origin} refused"
        ctype = headers.get(b"content-type", b"").decode("latin-1").split(";")[0].strip().lower()
        if ctype != "application/json":
            return 415, "writes must send a JSON body (Content-Type: application/json)"
        return None

    def _too_large(self) -> tuple[int, str]:
        return 413, f"request body over {self.max_body / 2**20:g} MiB refused (nothing was written)"

    async def _read_body(self, headers: dict[bytes, bytes], receive) -> bytes | tuple[int, str]:
        length = headers.get(b"content-length")
        if length is not None:
            if not length.isdigit():
                return 400, f"bad Content-Length {length.decode('latin-1')!r}"
            if int(length) > self.max_body:
                return self._too_large()
        chunks, size = [], 0
        deadline = asyncio.get_running_loop().time() + self.body_timeout_s
        while True:
            try:
                message = await asyncio.wait_for(receive(), deadline - asyncio.get_running_loop().time())
            except TimeoutError:
                return 408, f"request body not received within {self.body_timeout_s:g} s (nothing was written)"
            if message["type"] != "http.request":
                break
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body:
                return self._too_large()
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        return b"".join(chunks)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.lower(): v for k, v in scope["headers"]}
        method = scope["method"]
        refusal = self._refusal(method, headers)
        if refusal is None and (method not in SAFE_METHODS or b"content-length" in headers):
            body = await self._read_body(headers, receive)
            if isinstance(body, tuple):
                refusal = body
            else:
                receive = _replay(body, receive)
        if refusal is not None:
            reply = _json_response(*refusal, extra=[(b"connection", b"close")])
            await send({"type": "http.response.start", "status": reply["status"], "headers": reply["headers"]})
            await send({"type": "http.response.body", "body": reply["body"]})
            return

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                names = {k.lower() for k, _ in message.get("headers", [])}
                extra = [(b"cache-control", b"no-store"), (b"x-content-type-options", b"nosniff")]
                message = dict(
                    message, headers=list(message.get("headers", [])) + [h for h in extra if h[0] not in names]
                )
            await send(message)

        await self.app(scope, receive, send_with_headers)


def _replay(body: bytes, receive):
    """A receive() that hands the already-read body to the app once, then defers to the connection."""
    sent = False

    async def replay():
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay
