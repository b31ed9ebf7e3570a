"""The viewer's websocket server (viser) behind the app's ``Guard``: token, Host and Origin at the handshake.

viser 1.1.1 offers no hook into its websocket handshake, but it builds its server with
``websockets.asyncio.server.serve(..., process_request=...)`` while ``ViserServer`` is being constructed (the
constructor returns once the server listens). So the app swaps in a ``serve`` that puts its check in front
of viser's own ``process_request`` for exactly that moment, under a lock; nothing else in the process opens
a websocket server then. A refused handshake gets a plain HTTP 401/403, which the client shows as a failed
connection.
"""

from __future__ import annotations

import http
import threading
from typing import Any
from urllib.parse import urlsplit

import viser
import websockets.asyncio.server as ws_server
from websockets.datastructures import Headers
from websockets.http11 import Response

from .security import Guard, token_in_query

_PATCH_LOCK = threading.Lock()


def origin_allowed(guard: Guard, origin: str | None, ports: tuple[int, ...]) -> bool:
    """The websocket is opened by the app's page (another port of the same host), so its Origin is one of
    the app's own: an allowed host name on one of ``ports``."""
    if origin is None:
        return True  # not a browser: the token decides
    parts = urlsplit(origin)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return False
    try:
        port = parts.port or (443 if parts.scheme == "https" else 80)
    except ValueError:
        return False
    return guard.host_allowed(parts.hostname) and port in ports


def check_handshake(guard: Guard, request: Any, ports: tuple[int, ...]) -> Response | None:
    """A refusal for a websocket (or HTTP) request to viser's port, or None to let viser handle it."""
    _, _, query = request.path.partition("?")
    origin = request.headers.get("Origin")
    refusal = guard.refusal(
        method="GET",
        host=request.headers.get("Host"),
        origin=None,
        authorization=request.headers.get("Authorization"),
        query_token=token_in_query(query),
        needs_token=True,
    )
    if refusal is None and not origin_allowed(guard, origin, ports):
        refusal = (403, f"cross-origin websocket from {origin!r} refused")
    if refusal is None:
        return None
    status, line = refusal
    return Response(
        http.HTTPStatus(status).value,
        http.HTTPStatus(status).phrase,
        Headers({"Content-Type": "text/plain; charset=utf-8", "Connection": "close"}),
        (line + "\n").encode(),
    )


def guarded_viser_server(guard: Guard, *, host: str, port: int, app_port: int, **kwargs: Any) -> viser.ViserServer:
    """A ``ViserServer`` whose every handshake passes ``check_handshake`` first."""
    original = ws_server.serve

    def serve(*args: Any, **kw: Any) -> Any:
        inner = kw.get("process_request")

        def process_request(connection: Any, request: Any) -> Any:
            viser_port = connection.local_address[1] if connection.local_address else port
            refused = check_handshake(guard, request, (app_port, viser_port))
            if refused is not None:
                return refused
            return inner(connection, request) if inner is not None else None

        kw["process_request"] = process_request
        return original(*args, **kw)

    with _PATCH_LOCK:
        ws_server.serve = serve  # type: ignore[misc,assignment]
        try:
            server = viser.ViserServer(host=host, port=port, **kwargs)
        finally:
            ws_server.serve = original  # type: ignore[misc]
    return server
