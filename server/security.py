"""What the lab refuses before a request reaches a route: foreign hosts and pages, big bodies.

The lab listens on loopback by default and has no accounts, so any page open in the user's
browser could otherwise talk to it. ``SecurityGate`` (one pure ASGI middleware, so it
covers websockets too) applies, in this order:

1. **Host** (DNS rebinding): the ``Host`` header's name must be in ``allowed_hosts``: the
   loopback names, the bound address and the names given with ``soda serve --allow-host``
   (``*`` allows any). Else 400, or a websocket refused before it is accepted. A page of
   ``attacker.example`` that re-resolves its name to 127.0.0.1 thus gets nothing.
2. **Origin** (CSRF, cross-site websockets): a state-changing request (POST, PUT, PATCH,
   DELETE) and every websocket whose ``Origin`` (else ``Referer``) is not this server's own
   ``scheme://host:port``, or whose ``Sec-Fetch-Site`` says ``cross-site``, is refused (403,
   or websocket close 1008). Requests with neither header (curl, scripts) pass: no browser
   sends a cross-site POST or websocket without ``Origin``.
3. **Methods** on ``/api/...``: ``OPTIONS`` answers 204 with the path's real ``Allow`` (no
   CORS: the lab serves no other origin), 404 for an unknown path; a method the path does
   not take answers 405 with ``Allow`` (never the static pages' answers).
4. **Body size**: a declared ``Content-Length`` over the route's limit is answered 413 before
   a byte is read; a body without a length is counted as it arrives and cut at the limit
   (413 too). The map routes take ``large_limit`` bytes (20 MB: an image), every other
   route ``body_limit`` (1 MB: JSON parameters).
5. **Headers** on every answer: a Content-Security-Policy (scripts, styles, frames and
   connections from this origin only; viser's bundled client under ``/viser/`` also needs
   inline and evaluated scripts, blob workers and WebAssembly), ``X-Frame-Options: SAMEORIGIN`` (the lab frames its own scene
   page and nothing else may frame it), ``Referrer-Policy: same-origin`` (the address, and a
   token in it, never leaves for another site), ``X-Content-Type-Options: nosniff``.

Every refusal is JSON like the API's other errors: ``detail`` and a human ``message``.

``relay_only`` guards viser's own server (``soda_lab.scene.LabScene``): viser 1.1 serves its
client and the scene's websocket on a second port of its own with no access check, so
while the scene is built every request to that port must carry ``RELAY_HEADER`` with a
secret only this process knows (``soda_lab.scene.relay`` sends it); all others get 403.
``viser_answers`` probes that port (the 403 counts: the guard answered).
"""

from __future__ import annotations

import contextlib
import re
import secrets
import socket
from collections.abc import Iterable, Iterator
from typing import Any
from urllib.parse import urlsplit

from starlette.datastructures import Headers, MutableHeaders
from starlette.responses import JSONResponse, Response

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
TEST_HOST = "testserver"
"""The name Starlette's ``TestClient`` sends; allowed by ``create_app``'s default (a single
label no public DNS resolves, so no rebinding target), never by ``soda serve``."""
BODY_LIMIT = 1024 * 1024
"""Largest body of a JSON route, bytes (a run's parameters are a few hundred bytes)."""
LARGE_BODY_ROUTES = (
    ("POST", re.compile(r"^/api/maps$")),
    ("POST", re.compile(r"^/api/maps/(parse|validate|scan)$")),
    ("PUT", re.compile(r"^/api/maps/[^/]+$")),
)
"""The routes that take a map (an image, or a draft's cells): ``large_limit`` bytes."""
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
RELAY_HEADER = "X-Soda-Relay"


def _csp(script: str) -> str:
    return "; ".join(
        (
            "default-src 'self'",
            f"script-src {script}",
            "style-src 'self' 'unsafe-inline'",
            "img-src 'self' data: blob:",
            "font-src 'self' data:",
            "connect-src 'self' ws: wss:",
            "worker-src 'self' blob:",
            "frame-src 'self'",
            "frame-ancestors 'self'",
            "object-src 'none'",
            "base-uri 'self'",
            "form-action 'self'",
        )
    )


CSP = _csp("'self'")
"""The lab's pages: scripts from its own files only. ``connect-src`` lists ``ws:``/``wss:``
because older browsers do not count a websocket to this same host as ``'self'``; the
Origin check still refuses foreign pages."""
VISER_CSP = _csp("'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:")
"""viser's bundled client (``/viser/``) is one packed HTML file that unpacks its scripts."""
SECURITY_HEADERS = (
    ("x-frame-options", "SAMEORIGIN"),
    ("referrer-policy", "same-origin"),
    ("x-content-type-options", "nosniff"),
)


def refusal(status: int, message: str, **extra: Any) -> JSONResponse:
    """A JSON error as the API's others: ``detail`` and ``message`` (the same text)."""
    return JSONResponse({"detail": message, "message": message}, status_code=status, **extra)


def default_allowed_hosts(bound: str | None = None, extra: Iterable[str] = ()) -> list[str]:
    """Loopback names, the bound address (with this machine's names when it is a wildcard
    or a public address) and ``extra``."""
    hosts = list(LOOPBACK_HOSTS)
    if bound and bound not in hosts:
        hosts.append(bound)
        with contextlib.suppress(OSError):
            hosts += [socket.gethostname(), socket.getfqdn()]
        if bound in ("0.0.0.0", "::"):  # every interface: this machine's own addresses too
            with contextlib.suppress(OSError):
                hosts += [a[4][0] for a in socket.getaddrinfo(socket.gethostname(), None)]
    hosts += [h.strip() for h in extra if h.strip()]
    return list(dict.fromkeys(h.lower() for h in hosts))


def split_host(value: str) -> str:
    """The name of a ``Host`` value: ``[::1]:8000`` -> ``::1``, ``a.b:80`` -> ``a.b``."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1 : value.find("]")] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class _TooLarge(Exception):
    pass


class SecurityGate:
    """The checks of the module docstring, as a pure ASGI middleware."""

    def __init__(
        self,
        app: Any,
        *,
        allowed_hosts: Iterable[str],
        large_limit: int,
        body_limit: int = BODY_LIMIT,
    ) -> None:
        self.app = app
        self.allowed = {h.lower() for h in allowed_hosts}
        self.large_limit = large_limit
        self.body_limit = body_limit

    # -- the checks ---------------------------------------------------------------------
    def host_problem(self, headers: Headers) -> str | None:
        host = headers.get("host", "")
        if "*" in self.allowed or split_host(host) in self.allowed:
            return None
        # (The allowed names are not listed: a rebinding page could read them.)
        return (
            f"host {host!r} is not served here: a foreign name that resolves to this machine "
            "is how DNS rebinding reaches the lab; start the server with --allow-host NAME "
            "to serve another name"
        )

    @staticmethod
    def origin_problem(headers: Headers, scheme: str) -> str | None:
        if headers.get("sec-fetch-site", "") == "cross-site":
            return "cross-site request refused (Sec-Fetch-Site: cross-site): the lab only answers its own pages"
        source = headers.get("origin") or headers.get("referer")
        if source is None:
            return None  # not a browser page: scripts and curl send neither
        parts = urlsplit(source)
        own = headers.get("host", "").lower()
        if parts.netloc.lower() == own and parts.scheme in (scheme, scheme.replace("ws", "http")):
            return None
        return f"cross-origin request refused: it comes from {source[:100]!r}, not from this server's own pages (http://{own})"

    def limit_for(self, method: str, path: str) -> int:
        if any(method == m and rx.match(path) for m, rx in LARGE_BODY_ROUTES):
            return self.large_limit
        return self.body_limit

    # -- ASGI ---------------------------------------------------------------------------
    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "websocket":
            headers = Headers(scope=scope)
            problem = self.host_problem(headers) or self.origin_problem(
                headers, "wss" if scope.get("scheme") == "wss" else "ws"
            )
            if problem is not None:
                await send({"type": "websocket.close", "code": 1008, "reason": problem[:120]})
                return
            await self.app(scope, receive, send)
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        method = scope["method"]
        path = scope.get("path", "")
        problem = self.host_problem(headers)
        if problem is not None:
            await refusal(400, problem)(scope, receive, _with_headers(send, path))
            return
        if method in STATE_CHANGING:
            problem = self.origin_problem(headers, scope.get("scheme", "http"))
            if problem is not None:
                await refusal(403, problem)(scope, receive, _with_headers(send, path))
                return
        if method == "OPTIONS" and path.startswith("/api/"):
            await _options(scope)(scope, receive, _with_headers(send, path))
            return
        if path.startswith("/api/") and (wrong := _not_allowed(scope)) is not None:
            await wrong(scope, receive, _with_headers(send, path))
            return
        limit = self.limit_for(method, path)
        length = headers.get("content-length", "")
        if length.isdigit() and int(length) > limit:
            await _too_large(int(length), limit, method, path)(
                scope, receive, _with_headers(send, path)
            )
            return
        await self._counted(scope, receive, _with_headers(send, path), limit)

    async def _counted(self, scope: Any, receive: Any, send: Any, limit: int) -> None:
        """Run the app with a receive that stops a body at ``limit`` bytes (413 then)."""
        seen = 0
        over = False
        started = False

        async def counting_receive() -> Any:
            nonlocal seen, over
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    over = True
                    raise _TooLarge
            return message

        async def guarded_send(message: Any) -> None:
            nonlocal started
            if over:
                return  # the app's answer to the cut body (FastAPI makes it a 400): ours wins
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except _TooLarge:
            pass
        if over and not started:
            method, path = scope["method"], scope.get("path", "")
            await _too_large(seen, limit, method, path)(scope, receive, send)


def _too_large(size: int, limit: int, method: str, path: str) -> JSONResponse:
    mb = limit / (1024 * 1024)
    what = "upload" if limit >= 2 * BODY_LIMIT else "body"
    return refusal(
        413,
        f"{what} too large: {size:,} bytes, at most {mb:g} MB for {method} {path}",
        headers={"Connection": "close"},
    )


def api_methods(app: Any, path: str) -> set[str]:
    """The methods the API takes at ``path``, from the app's OpenAPI schema (the one list of
    every operation). A concrete path wins over a template (``/api/maps/parse`` is not
    ``/api/maps/{name}``), as OpenAPI matches them. Empty when no API path matches."""
    if not hasattr(app, "openapi"):
        return set()
    table = getattr(app.state, "api_paths", None)
    if table is None:  # plumbing: the schema is built once, so are the patterns
        table = []
        for template, ops in app.openapi().get("paths", {}).items():
            pattern = re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(template))
            methods = {m.upper() for m in ops if m in ("get", "post", "put", "patch", "delete")}
            table.append((template.count("{"), re.compile(pattern), methods))
        app.state.api_paths = table
    hits = [(n, methods) for n, rx, methods in table if rx.fullmatch(path)]
    if not hits:
        return set()
    fewest = min(n for n, _ in hits)
    out = set().union(*(methods for n, methods in hits if n == fewest))
    return out | {"HEAD"} if "GET" in out else out


def _options(scope: Any) -> Response:
    """204 with the methods the API takes at this path; 404 when no API path matches."""
    methods = api_methods(scope.get("app"), scope.get("path", ""))
    if not methods:
        return refusal(404, f"no API endpoint at {scope.get('path', '')}")
    return Response(status_code=204, headers={"Allow": ", ".join(sorted(methods | {"OPTIONS"}))})


def _not_allowed(scope: Any) -> Response | None:
    """405 with ``Allow`` for a method the API path does not take (else the static pages'
    mount would answer it); None when the method is taken or the path is not the API's."""
    methods = api_methods(scope.get("app"), scope.get("path", ""))
    if not methods or scope["method"] in methods:
        return None
    allow = ", ".join(sorted(methods | {"OPTIONS"}))
    return refusal(
        405,
        f"{scope['method']} is not allowed on {scope.get('path', '')}: use {allow}",
        headers={"Allow": allow},
    )


def _with_headers(send: Any, path: str) -> Any:
    csp = VISER_CSP if path == "/viser" or path.startswith("/viser/") else CSP

    async def send_with_headers(message: Any) -> None:
        if message["type"] == "http.response.start":
            h = MutableHeaders(scope=message)
            for key, value in (("content-security-policy", csp), *SECURITY_HEADERS):
                if key not in h:
                    h[key] = value
        await send(message)

    return send_with_headers


# -- viser's own port -----------------------------------------------------------------------


def relay_secret() -> str:
    return secrets.token_urlsafe(24)


@contextlib.contextmanager
def relay_only(secret: str) -> Iterator[None]:
    """While viser's server is built (``with relay_only(s): viser.ViserServer(...)``), give
    the websockets server it starts a first check: the request must carry
    ``RELAY_HEADER: secret`` (the relay's, ``soda_lab.scene.relay``), else 403.

    Plumbing: viser 1.1 has no hook for this, so ``websockets.asyncio.server.serve`` is
    wrapped for the moment viser's thread calls it (the constructor waits for that call)."""
    import websockets.asyncio.server as ws_server

    original = ws_server.serve
    wanted = secret.encode()

    def guarded_serve(*args: Any, **kwargs: Any) -> Any:
        inner = kwargs.get("process_request")

        def process_request(connection: Any, request: Any) -> Any:
            given = request.headers.get(RELAY_HEADER, "")
            if not secrets.compare_digest(given.encode(), wanted):
                return connection.respond(403, "this port only answers the lab's relay\n")
            return inner(connection, request) if inner is not None else None

        kwargs["process_request"] = process_request
        return original(*args, **kwargs)

    ws_server.serve = guarded_serve
    try:
        yield
    finally:
        ws_server.serve = original


def viser_answers(host: str, port: int) -> bool:
    """True when viser answers HTTP on (host, port): the port we report is the bound one.

    A bare TCP connect would do, but viser logs a failed websocket handshake for it.
    """
    import http.client

    target = "127.0.0.1" if host in ("0.0.0.0", "") else host
    conn = http.client.HTTPConnection(target, port, timeout=3)
    try:
        conn.request("GET", "/soda-lab-probe")
        return conn.getresponse().status in (200, 403, 404)  # 403: the relay-only guard
    except OSError:
        return False
    finally:
        conn.close()
