"""One port for the browser: viser's client page and a websocket relay, mounted on FastAPI.

viser 1.1 is not an ASGI app: it runs its own HTTP + websocket server in a thread
(``LabScene`` binds it to 127.0.0.1 on a free port). ``mount_viser`` adds to the app:

    GET  /viser/            viser's bundled client (the single index.html inside the wheel;
                            no CDN, so it works with no internet)
    GET  /viser/{file}      any other file of that build folder (there are none in 1.1.1)
    WS   /viser/ws          bytes relayed both ways to ws://127.0.0.1:<scene.port>
    WS   /viser             the same (the client's default URL for a page at /viser/)

The client connects to ``?websocket=URL`` when the page URL has it (``SearchParamsUtils.ts``:
``searchParamKey = "websocket"``), else to the page's own URL with ``ws://`` and no
trailing slash, hence the second route. It offers the subprotocol ``viser-v<version>`` and
viser closes any connection whose subprotocol does not name its own version, so the relay
forwards the browser's subprotocol upstream and echoes the one viser selected. viser's own
port answers only requests carrying the scene's relay secret (``soda_lab.security.relay_only``),
which only this relay sends: nothing reaches the scene without passing the app's checks.

Access token: when ``token`` is given (or ``app.state.token`` is set by the time a client
connects), the websocket must carry it as ``?token=`` (browsers cannot set headers on a
websocket) or as the ``X-Soda-Token`` header; otherwise it is closed with 1008 before it
reaches viser. The HTTP routes are left to the app's own token check.
"""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import secrets
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fastapi import FastAPI, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from soda_lab.security import RELAY_HEADER

if TYPE_CHECKING:
    from soda_lab.scene.scene import LabScene

PREFIX = "/viser"
MAX_MESSAGE_BYTES = 50 * 1024 * 1024  # what viser itself accepts


def client_build_dir() -> Path:
    """The folder of viser's prebuilt client inside the installed wheel."""
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build"


def viser_subprotocol() -> str:
    import viser

    return f"viser-v{viser.__version__}"


def mount_viser(app: FastAPI, scene: LabScene, *, token: str | None = None) -> None:
    """Serve viser's client under ``/viser/`` and relay ``/viser/ws`` to ``scene``'s server."""
    build = client_build_dir()
    if not (build / "index.html").is_file():
        raise RuntimeError(f"viser's client build is missing: {build / 'index.html'}")
    cache: dict[tuple[str, bool], bytes] = {}

    def file_bytes(rel: str, gz: bool) -> bytes | None:
        key = (rel, gz)
        if key not in cache:
            path = build / rel
            # Only files of the build folder itself: no '..', no absolute paths, no folders.
            if any(part in ("", ".", "..") for part in rel.split("/")) or not path.is_file():
                return None
            data = path.read_bytes()
            cache[key] = gzip.compress(data, 6) if gz else data
        return cache[key]

    def serve(request: Request, rel: str) -> Response:
        gz = "gzip" in request.headers.get("accept-encoding", "")
        data = file_bytes(rel, gz)
        if data is None:
            return Response("not found", status_code=404, media_type="text/plain")
        media = {
            ".html": "text/html; charset=utf-8",
            ".js": "application/javascript",
            ".css": "text/css; charset=utf-8",
            ".wasm": "application/wasm",
            ".svg": "image/svg+xml",
            ".png": "image/png",
            ".jpg": "image/jpeg",
        }.get(Path(rel).suffix.lower(), "application/octet-stream")
        headers = {"Cache-Control": "no-cache", "Vary": "Accept-Encoding"}
        if gz:
            headers["Content-Encoding"] = "gzip"
        return Response(data, media_type=media, headers=headers)

    @app.get(PREFIX, include_in_schema=False)
    async def viser_redirect(request: Request) -> Response:
        query = request.url.query
        return RedirectResponse(f"{PREFIX}/" + (f"?{query}" if query else ""), status_code=307)

    @app.get(f"{PREFIX}/", include_in_schema=False)
    async def viser_index(request: Request) -> Response:
        return serve(request, "index.html")

    @app.get(PREFIX + "/{rel:path}", include_in_schema=False)
    async def viser_file(request: Request, rel: str) -> Response:
        return serve(request, rel)

    async def relay(ws: WebSocket) -> None:
        expected = token if token is not None else getattr(app.state, "token", None)
        if expected:
            given = ws.query_params.get("token") or ws.headers.get("x-soda-token") or ""
            if not secrets.compare_digest(given.encode(), str(expected).encode()):
                await ws.close(code=1008, reason="missing or wrong access token")
                return
        await relay_to(ws, "127.0.0.1", scene.port, {RELAY_HEADER: scene.relay_secret})

    app.add_api_websocket_route(f"{PREFIX}/ws", relay)
    app.add_api_websocket_route(PREFIX, relay)


async def relay_to(
    ws: WebSocket, host: str, port: int, headers: dict[str, str] | None = None
) -> None:
    """Accept ``ws`` and pump frames both ways to ``ws://host:port`` until either side ends
    (``headers`` go with the upstream handshake: the relay's secret, ``soda_lab.security``)."""
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    offered = [p for p in ws.scope.get("subprotocols", []) if p.startswith("viser-v")]
    try:
        upstream = await connect(
            f"ws://{host}:{port}",
            subprotocols=offered or [viser_subprotocol()],  # type: ignore[list-item]
            max_size=MAX_MESSAGE_BYTES,
            compression=None,
            open_timeout=5,
            ping_interval=None,  # the browser and viser keep their own connection alive
            additional_headers=headers,
        )
    except (TimeoutError, OSError) as exc:
        await ws.close(code=1011, reason=f"scene server unreachable: {exc}"[:120])
        return

    # Echo what viser chose only if the browser offered it (the browser fails otherwise).
    chosen = upstream.subprotocol if upstream.subprotocol in offered else None
    await ws.accept(subprotocol=chosen)

    async def down() -> None:  # viser -> browser
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    async def up() -> None:  # browser -> viser
        while True:
            message: dict[str, Any] = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                await upstream.send(message["bytes"])
            elif message.get("text") is not None:
                await upstream.send(message["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, ConnectionClosed, Exception):
                await task
        code, reason = upstream.close_code, upstream.close_reason
        await upstream.close()
        with contextlib.suppress(Exception):  # the browser may be gone already
            await ws.close(code=code if code and code != 1006 else 1000, reason=reason or "")
