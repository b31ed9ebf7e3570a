"""Who may talk to the app: a token, a Host allow-list and Origin checks, as Jupyter's server does it.

The app holds people's recordings and lets any caller start runs and rewrite the journal, so a web page from
another site must not be able to drive it through the user's browser, nor reach it by DNS rebinding:

- every ``/api/`` request carries the token: ``Authorization: Bearer TOKEN``, or ``?token=TOKEN`` on a GET
  (what the page's ``<img>``, ``EventSource`` and download links need, which cannot send headers). A request
  that changes something (POST, PUT, PATCH, DELETE) must use the header, which no cross-site form or simple
  request can set, and the app answers no CORS preflight;
- the ``Host`` header must name an allowed host (localhost names by default), which defeats DNS rebinding;
- a request with an ``Origin`` header must come from the origin it is sent to (a page of this app);
- the viewer's websocket (viser, on its own port) gets the same three checks at its handshake, the token in
  its URL (``ws://HOST:PORT/?token=TOKEN``).

One ASGI middleware applies this to the whole app, so a router added later is covered without extra code.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlsplit

TOKEN_ENV = "VOXELTRACK_TOKEN"
LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1")
# Paths that carry no data and that a browser must load before it has the token: the page and its assets
# (the page reads the token from its own URL), the API's description and the viewer's static client page.
PUBLIC_PREFIXES = ("/static/", "/viewer/")
PUBLIC_PATHS = frozenset({"/", "/favicon.ico", "/healthz", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc"})
_SAFE_METHODS = frozenset({"GET", "HEAD"})


def new_token() -> str:
    return secrets.token_hex(24)


def host_name(host: str) -> str:
    """``host`` as a Host header or URL spells it, without port or brackets, lower case."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    if host.count(":") == 1:
        return host.split(":", 1)[0]
    return host


@dataclass(frozen=True)
class Guard:
    """The checks, independent of the server they protect. ``allowed_hosts`` are host names (no ports);
    ``"*"`` allows any (only behind a proxy that checks the host itself)."""

    token: str
    allowed_hosts: tuple[str, ...] = LOCAL_HOSTS

    def refusal(
        self,
        *,
        method: str,
        host: str | None,
        origin: str | None,
        authorization: str | None,
        query_token: str | None,
        needs_token: bool,
    ) -> tuple[int, str] | None:
        """``(status, one line)`` when the request must be refused, else None."""
        if host is None or not self.host_allowed(host):
            return 403, (
                f"host {host!r} is not allowed: open the app as http://localhost or add the name to the "
                "allowed hosts (--allow-host)"
            )
        if origin is not None and not self.same_origin(origin, host):
            return 403, f"cross-origin request from {origin!r} refused"
        if not needs_token:
            return None
        bearer = _bearer(authorization)
        if bearer is not None:
            if secrets.compare_digest(bearer.encode(), self.token.encode()):
                return None
            return 401, "wrong token: use the one the server printed with its URL"
        if query_token is not None and method.upper() in _SAFE_METHODS:
            if secrets.compare_digest(query_token.encode(), self.token.encode()):
                return None
            return 401, "wrong token: use the one the server printed with its URL"
        if query_token is not None:
            return 401, f"{method} needs the token in an 'Authorization: Bearer' header, not in the URL"
        return 401, "the app needs its token: open the URL the server printed (…/?token=…)"

    def host_allowed(self, host: str) -> bool:
        return "*" in self.allowed_hosts or host_name(host) in self.allowed_hosts

    def same_origin(self, origin: str, host: str) -> bool:
        """Whether ``origin`` (a browser's Origin header) is this server's own: same host and port."""
        parts = urlsplit(origin)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            return False  # "null" (sandboxed frames, files) and the like
        return parts.netloc.lower() == host.strip().lower()


def public_path(path: str) -> bool:
    return path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)


def _bearer(authorization: str | None) -> str | None:
    if authorization is None:
        return None
    scheme, _, value = authorization.strip().partition(" ")
    return value.strip() if scheme.lower() == "bearer" else ""


def token_in_query(query: str) -> str | None:
    values = parse_qs(query, keep_blank_values=True).get("token")
    return values[-1] if values else None


# --- the app's middleware --------------------------------------------------------------------------------

Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]


class GuardMiddleware:
    """ASGI middleware that refuses what ``Guard`` refuses with ``{"detail": ...}`` before any route runs."""

    def __init__(self, app: Callable[[Scope, Receive, Send], Awaitable[None]], *, guard: Guard) -> None:
        self.app = app
        self.guard = guard

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = _headers(scope.get("headers", ()))
        path = scope.get("path", "")
        refusal = self.guard.refusal(
            method=scope.get("method", "GET"),
            host=headers.get("host"),
            origin=headers.get("origin"),
            authorization=headers.get("authorization"),
            query_token=token_in_query(scope.get("query_string", b"").decode("latin-1")),
            needs_token=not public_path(path),
        )
        if refusal is None:
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})
            return
        status, line = refusal
        body = json.dumps({"detail": line}).encode()
        extra = [(b"www-authenticate", b"Bearer")] if status == 401 else []
        await send(
            {
                "type": "http.response.start",
                "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
                + extra,
            }
        )
        await send({"type": "http.response.body", "body": body})


def _headers(raw: Iterable[tuple[bytes, bytes]]) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in raw:
        out.setdefault(k.decode("latin-1").lower(), v.decode("latin-1"))
    return out
