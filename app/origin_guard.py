"""Only the view's own page may talk to the view: requests from other sites are refused.

viser (1.1.1) takes any WebSocket on its port, and the page's prompt box and Stop button
act on the robot. So any web page open in the user's browser could open
ws://127.0.0.1:8080 and drive the robot, and so could a DNS-rebinding page (evil.example
made to resolve to 127.0.0.1). A page cannot forge the `Host` (the address the browser
connects to) or the `Origin` (the page that opened the socket) headers. So the view
answers only requests whose Host is the address it serves and whose Origin, when there is
one, is that address too. Anything else gets HTTP 403 with a short reason, before viser
reads a message or serves a file:

    guard = OriginGuard("127.0.0.1")             # the address the view is bound to
    server = viser_server_with_guard(guard, "127.0.0.1", 8080)
    guard.port = server.get_port()               # the port actually served (viser may move on)

Allowed for a loopback server on port P: Host 127.0.0.1:P, localhost:P or [::1]:P, and an
Origin of http(s)://one of those. A client that sends no Origin (not a browser: a script,
curl) is let in when its Host matches. A server bound to another address allows that
address; one bound to every interface (0.0.0.0) allows loopback, this machine's name and
the addresses that name resolves to.
"""

from __future__ import annotations

import http
import ipaddress
import logging
import socket
import threading

from engine.errors import EgoPriMoError

log = logging.getLogger(__name__)

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
_WILDCARDS = ("", "0.0.0.0", "::")


class OriginGuardError(EgoPriMoError, RuntimeError):
    """The guard could not be put in front of viser (the message says why)."""


def _as_authority_name(host: str) -> str:
    """How a host appears in a Host header: lower case, an IPv6 address in brackets."""
    host = host.strip().lower()
    try:
        if ipaddress.ip_address(host.strip("[]")).version == 6:
            return f"[{host.strip('[]')}]"
    except ValueError:
        pass
    return host


def _is_loopback(host: str) -> bool:
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip().strip("[]")).is_loopback
    except ValueError:
        return False


def served_names(host: str) -> frozenset[str]:
    """The names a browser may use to reach a server bound to `host` (Host-header form)."""
    if _is_loopback(host):
        return frozenset(LOOPBACK_NAMES)
    if host.strip() not in _WILDCARDS:
        return frozenset({_as_authority_name(host)})
    names = {*LOOPBACK_NAMES, socket.gethostname(), socket.getfqdn()}
    try:
        names |= {info[4][0] for info in socket.getaddrinfo(socket.gethostname(), None)}
    except OSError:
        pass
    return frozenset(_as_authority_name(name) for name in names if name)


def allowed_authorities(names: frozenset[str], port: int) -> frozenset[str]:
    """Host-header values ("name:port") for `names` on `port` (port 80 may also go unwritten)."""
    allowed = {f"{name}:{port}" for name in names}
    if port == 80:
        allowed |= set(names)
    return frozenset(allowed)


def refusal_reason(headers, allowed: frozenset[str]) -> str | None:
    """Why a request with these headers (a websockets `Headers`) is refused, or None when it is
    allowed: exactly one Host, one of `allowed`; at most one Origin, http(s)://one of `allowed`."""
    hosts = headers.get_all("Host")
    if len(hosts) != 1:
        return f"{len(hosts)} Host headers (want one)"
    if hosts[0].strip().lower() not in allowed:
        return f"Host {hosts[0]!r} is not this view's address"
    origins = headers.get_all("Origin")
    if len(origins) > 1:
        return f"{len(origins)} Origin headers"
    if origins:
        scheme, sep, authority = origins[0].strip().lower().partition("://")
        if not sep or scheme not in ("http", "https") or authority.rstrip("/") not in allowed:
            return f"Origin {origins[0]!r} is not this view's page"
    return None


class OriginGuard:
    """The check in front of the view's server; counts and logs what it refuses."""

    def __init__(self, host: str, port: int | None = None):
        self.host = host
        self.names = served_names(host)
        self.port = port  # None until the server listens: everything is refused until then
        self.refused = 0  # requests refused (each is one connection: viser closes after answering)
        self._lock = threading.Lock()

    def allowed(self) -> frozenset[str]:
        return frozenset() if self.port is None else allowed_authorities(self.names, int(self.port))

    def wrap(self, process_request):
        """A websockets `process_request` that checks first, then hands the request on to
        `process_request` (viser's: it serves the page's files; None: nothing to hand on)."""

        def guarded(connection, request):
            reason = refusal_reason(request.headers, self.allowed())
            if reason is None:
                return None if process_request is None else process_request(connection, request)
            with self._lock:
                self.refused += 1
            what = "WebSocket" if request.headers.get("Upgrade", "").lower() == "websocket" else "HTTP request"
            log.warning("browser view: refused a %s from %s for %s: %s", what, _peer(connection), request.path,
                        reason)
            return connection.respond(http.HTTPStatus.FORBIDDEN, f"refused by the EgoPriMo view: {reason}\n")

        return guarded


def _peer(connection) -> str:
    try:
        address = connection.remote_address
        return f"{address[0]}:{address[1]}"
    except Exception:  # an address we cannot print must not turn a refusal into an error
        return "?"


_START_LOCK = threading.Lock()  # one guarded start at a time: the patch below is process-wide


def viser_server_with_guard(guard: OriginGuard, host: str, port: int, **viser_kwargs):
    """A started `viser.ViserServer(host, port)` that answers each request only after `guard`
    let it through.

    This patches viser internals, here and nowhere else. In viser 1.1.1 (websockets 16.1),
    `viser/infra/_infra.py` `WebsockServer._background_worker` builds its `process_request`
    (the static-file server) as a local function and passes it straight to
    `websockets.asyncio.server.serve(ws_handler, host, port, process_request=...)`. viser has
    no option to add a check. So while `ViserServer()` starts (it returns once the server
    listens), `websockets.asyncio.server.serve` is swapped for a function that wraps viser's
    `process_request` in `guard`; the original is put back before this returns. If viser no
    longer starts its server that way, this raises OriginGuardError and stops the server
    (tests/test_origin_guard.py checks it).
    """
    import viser
    import websockets.asyncio.server as ws_server

    original_serve = ws_server.serve
    guarded = []

    def serve(handler, *args, process_request=None, **kwargs):
        if getattr(handler, "__module__", None) == "viser.infra._infra":  # viser's, not someone else's
            process_request = guard.wrap(process_request)
            guarded.append(handler)
        return original_serve(handler, *args, process_request=process_request, **kwargs)

    with _START_LOCK:
        ws_server.serve = serve
        try:
            server = viser.ViserServer(host=host, port=port, **viser_kwargs)
        finally:
            ws_server.serve = original_serve
    if not guarded:
        server.stop()
        raise OriginGuardError(
            f"viser {viser.__version__} did not start its server through websockets.asyncio.server.serve, so "
            "the browser view cannot refuse other sites' pages (app/origin_guard.py was written for viser 1.1.1)")
    return server
