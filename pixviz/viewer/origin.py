"""Refuse cross-site websockets: a web page open in the user's browser must not drive the viewer.

Browsers let any page open a websocket to ``127.0.0.1:8080``; they send the page's ``Origin`` with it, and only
the server can refuse. Viser 1.1.1 accepts every Origin and has no option for it, so :func:`refusing_foreign_origins`
wraps the ``websockets`` server it starts with a handshake check (status 403 before Viser sees the connection).

A handshake passes when it has no ``Origin`` (not a browser, so not a web page), when its Origin is listed
(``--allow-origin``), or when it is the viewer's own page: ``Origin`` equal to ``http://`` + the ``Host`` it was
sent to, with that host a loopback address, ``localhost`` or the address the viewer binds. (The host check stops DNS
rebinding: a page of ``evil.example`` re-resolved to 127.0.0.1 is same-origin with itself, not with the viewer.)
"""

from __future__ import annotations

import contextlib
import http
import ipaddress
from collections.abc import Iterator
from urllib.parse import urlsplit

import websockets.asyncio.server as ws_server


def is_loopback(host: str) -> bool:
    """A loopback address (127.0.0.0/8, ::1) or ``localhost``; no other name (``127.evil.example`` is not one)."""
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return host == "localhost"


def origin_allowed(origin: str | None, host_header: str | None, *, bind_host: str,
                   allowed: tuple[str, ...] = ()) -> bool:
    """Whether a websocket handshake with these headers may connect (see the module doc)."""
    if origin is None:
        return True
    origin = origin.rstrip("/")
    if origin in allowed:
        return True
    if not host_header or origin != f"http://{host_header}":
        return False
    try:
        host = urlsplit(origin).hostname or ""
    except ValueError:
        return False
    return is_loopback(host) or host == bind_host


@contextlib.contextmanager
def refusing_foreign_origins(*, bind_host: str, allowed: tuple[str, ...] = ()) -> Iterator[None]:
    """While active, websocket servers that Viser starts refuse foreign Origins (wrap ``ViserServer(...)``: it
    returns once its server is listening)."""
    real_serve = ws_server.serve

    def serve(handler, *args, process_request=None, **kwargs):
        def check(connection, request):
            if request.headers.get("Upgrade", "").lower() == "websocket" and not origin_allowed(
                    request.headers.get("Origin"), request.headers.get("Host"), bind_host=bind_host, allowed=allowed):
                return connection.respond(http.HTTPStatus.FORBIDDEN, "cross-site websocket refused\n")
            return process_request(connection, request) if process_request is not None else None

        return real_serve(handler, *args, process_request=check, **kwargs)

    ws_server.serve = serve
    try:
        yield
    finally:
        ws_server.serve = real_serve
