"""The lab's FastAPI app: REST under ``/api``, server-sent events, the scene, the pages.

``create_app(data_dir, token=None)`` wires the store (``soda_lab.store``), the run manager
(``soda_lab.runs.manager``, one spawned worker per run), the live scene
(``soda_lab.scene.scene.LabScene`` with its websocket relay ``soda_lab.scene.relay``, both
optional), the routers of ``soda_lab.api`` (one module per resource; they find these parts on
``app.state``) and the static pages of ``web_assets/`` (``index.html`` at ``/``).

Endpoints (the OpenAPI schema at ``/openapi.json`` has every body and answer; the map
editor's are in ``soda_lab.api.editor``, the teaching demo's in ``soda_lab.api.demo``)::

    GET    /api/health                    {"status": "ok", "version", "runs_active"}
    GET    /api/kinds                     run kinds, their params' JSON schema and defaults
    GET    /api/maps                      built-in + user maps (size, resolution, targets, starts)
    GET    /api/maps/{name}               one map plus its grid, run-length coded
    GET    /api/maps/{name}/image         the grid as a PNG (ROS grey levels)
    POST   /api/maps                      multipart: name, image, yaml | resolution, overwrite
    DELETE /api/maps/{name}               user maps only (built-ins: 403)
    POST   /api/runs                      {"kind", "map", "seed", "params", "speed", "paused"} -> 201 {"id"}
                                          kinds: GET /api/kinds (the registry, soda_lab.runs.kinds)
    GET    /api/runs                      every run, newest first; ?kind= &map= &status= &tag=
    GET    /api/runs/{id}                 status, progress (steps, episodes, ...), config, name, tags
    PATCH  /api/runs/{id}                 {"name", "tags"}: rename, retag (soda_lab.api.records)
    DELETE /api/runs/{id}                 an ended run's rows and folder (a live one: 409)
    GET    /api/runs/{id}/greedy          navigate: one greedy episode of the learned policy
    GET    /api/compare?runs=ID,ID,...    their metric series aligned by episode or step; ?format=csv
    POST   /api/runs/{id}/pause|resume|step|stop
    POST   /api/runs/{id}/speed           {"speed": "x1" | "x10" | "max"}
    GET    /api/runs/{id}/metrics         JSON series per key; ?format=csv; ?key=...
    GET    /api/runs/{id}/artifacts       files of the run folder
    GET    /api/runs/{id}/artifacts/{f}   one of them (PNG, JSON, text inline; the rest as a download)
    GET    /api/runs/{id}/events          SSE: "status" and "progress" events; ends with the run
    GET    /api/scene                     {"run_id", "snapshot_step", "watched", ...}: what the scene shows
    POST   /api/scene/watch               {"run_id"}: show that run (a live one, or an ended one's last state)

Errors (``soda_lab.errors``): every error body has ``detail`` and a human ``message``, and
``field`` where the problem is one field; validation errors (422) list ``detail`` entries
with ``loc`` (the field) and ``msg`` (the problem), and ``message`` joins them in one line.

Access: with a ``token``, every request (pages, REST, events, websockets) must carry it as
``Authorization: Bearer T``, ``?token=T`` or the ``soda_token`` cookie, which the app sets
when a request came with a valid ``?token=``. Before any of that, ``soda_lab.security``
refuses foreign ``Host`` names, cross-site state changes and websockets, and bodies over
their route's limit; ``soda_lab.faults`` answers a full disk with 507 and documents every
error answer in the schema (``docs/security.md`` has the whole model).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import secrets
import threading
from collections.abc import AsyncIterator, Iterable
from http.cookies import SimpleCookie
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from soda_lab import faults
from soda_lab import models as m
from soda_lab.api import demo as api_demo
from soda_lab.api import editor as api_editor
from soda_lab.api import lab as lab_api
from soda_lab.api import maps as maps_api
from soda_lab.api import records as records_api
from soda_lab.api import runs as runs_api
from soda_lab.api import scene as scene_api
from soda_lab.api.maps import MAX_UPLOAD_BYTES
from soda_lab.demo.runs import DemoLab
from soda_lab.errors import ApiError, error_body, validation_body
from soda_lab.runs.kinds import KINDS
from soda_lab.runs.manager import RunManager
from soda_lab.scene.feeder import SceneFeeder
from soda_lab.security import LOOPBACK_HOSTS, TEST_HOST, SecurityGate
from soda_lab.store import MapStore, Store
from starlette.datastructures import Headers, MutableHeaders
from starlette.exceptions import HTTPException as StarletteHTTPException

import soda
from soda.sim.grid import MapError

log = logging.getLogger("soda.server")

_HERE = Path(__file__).resolve().parent
WEB_ASSETS = (
    _HERE / "web_assets" if (_HERE / "web_assets").is_dir() else _HERE.parent / "web_assets"
)
"""The pages: ``soda_lab/web_assets`` in an installed wheel, the repository's ``web_assets/``
beside ``server/`` in a checkout."""
TOKEN_COOKIE = "soda_token"


# -- helpers ---------------------------------------------------------------------------------


def _clean_errors(errors: list[dict[str, Any]]) -> list[tuple[list[Any], str, str]]:
    """FastAPI's validation errors as ``(loc, msg, type)``, in the lab's words."""
    out = []
    for e in errors:
        loc = list(e.get("loc", ()))
        # Drop the union tag pydantic puts after "body" for a discriminated run body.
        if len(loc) > 1 and loc[0] == "body" and loc[1] in KINDS:
            loc = [loc[0], *loc[2:]]
        msg = str(e.get("msg", "invalid"))
        ctx = e.get("ctx") or {}
        kind = e.get("type", "value_error")
        kinds = ", ".join(sorted(KINDS))
        if kind == "json_invalid":
            where = f" at character {loc[1]}" if len(loc) > 1 else ""
            msg = f"the body is not valid JSON{where}: {ctx.get('error', msg)}"
            loc = ["body"]
        elif kind == "union_tag_invalid":
            loc = ["body", "kind"]
            msg = f"unknown kind {ctx.get('tag')!r}: the kinds are {kinds}"
        elif kind == "union_tag_not_found":
            loc = ["body", "kind"]
            msg = f"field required: one of {kinds}"
        elif kind == "extra_forbidden" and len(loc) == 2 and loc[0] == "body":
            msg = _misplaced(str(loc[1]), e.get("input"), msg)
        elif kind == "string_pattern_mismatch" and ctx.get("pattern") in m.PATTERN_WORDS:
            msg = m.PATTERN_WORDS[ctx["pattern"]]
        out.append((loc, msg, kind))
    return out


def _misplaced(field: str, value: Any, msg: str) -> str:
    """An unknown top-level field of a run body that is some kind's param: say so."""
    owners = sorted(k for k, spec in KINDS.items() if field in spec.params_model.model_fields)
    if not owners:
        return "not a field of the body (unknown fields are refused, the schema at /openapi.json lists them)"
    shown = json.dumps(value) if isinstance(value, int | float | str | bool) else "..."
    return (
        f"not a field of the body: {field!r} is a parameter of {', '.join(owners)} runs and "
        f'belongs under params, e.g. "params": {{"{field}": {shown}}}'
    )


# -- access token (plumbing: a pure ASGI middleware, so websockets are covered too) ----------


class TokenGate:
    """Refuse requests without the access token (401, or websocket close 1008)."""

    def __init__(self, app: Any, token: str) -> None:
        self.app = app
        self.token = token.encode()

    def _ok(self, given: str | None) -> bool:
        return bool(given) and secrets.compare_digest(str(given).encode(), self.token)

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        auth = headers.get("authorization", "")
        bearer = auth[7:].strip() if auth.lower().startswith("bearer ") else None
        cookie = SimpleCookie()
        with contextlib.suppress(Exception):
            cookie.load(headers.get("cookie", ""))
        from_cookie = cookie[TOKEN_COOKIE].value if TOKEN_COOKIE in cookie else None
        from_query = (query.get("token") or [None])[0]
        candidates = (bearer, from_query, from_cookie, headers.get("x-soda-token"))
        if not any(self._ok(c) for c in candidates):
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})
                return
            response = JSONResponse(
                {
                    "detail": "missing or wrong access token: send 'Authorization: Bearer <token>', ?token=<token> or the soda_token cookie",
                    "message": "missing or wrong access token: open the address soda serve printed (with ?token=...) or send 'Authorization: Bearer <token>'",
                },
                status_code=401,
                headers={"WWW-Authenticate": "Bearer"},
            )
            await response(scope, receive, send)
            return
        if scope["type"] == "http" and self._ok(from_query) and not self._ok(from_cookie):
            token = self.token.decode()

            async def send_with_cookie(message: dict[str, Any]) -> None:
                if message["type"] == "http.response.start":
                    h = MutableHeaders(scope=message)
                    h.append(
                        "set-cookie",
                        f"{TOKEN_COOKIE}={token}; Path=/; HttpOnly; SameSite=Strict",
                    )
                await send(message)

            await self.app(scope, receive, send_with_cookie)
            return
        await self.app(scope, receive, send)


# -- the app ---------------------------------------------------------------------------------


def create_app(
    data_dir: str | Path = "soda-data",
    token: str | None = None,
    *,
    scene: Any = True,
    max_concurrent: int | None = None,
    checkpoint_every_s: float = 30.0,
    max_upload_bytes: int = MAX_UPLOAD_BYTES,
    close_on_shutdown: bool = True,
    scene_hz: float = 30.0,
    allowed_hosts: Iterable[str] | None = None,
) -> FastAPI:
    """The lab app on ``data_dir``.

    Args:
        token: when set, every request must carry it (see the module docstring).
        scene: True: a ``soda_lab.scene.scene.LabScene`` if it imports and starts (else none);
            False: none; any other object with ``set_map`` and ``update``: that one.
        max_concurrent: most runs with a live worker (default ``os.cpu_count()``).
        checkpoint_every_s: seconds between two scheduled checkpoints of a run.
        max_upload_bytes: larger map uploads are refused with 413.
        scene_hz: most scene updates per second (``LabScene(max_hz=...)``).
        allowed_hosts: the names the ``Host`` header may carry (``soda_lab.security``);
            default: the loopback names and TestClient's.
        close_on_shutdown: the ASGI lifespan's end stops everything (``app.state.close``);
            False for hosts that cycle the lifespan (schemathesis does per test): then the
            caller calls ``app.state.close()``.
    """
    store = Store(data_dir)
    maps = MapStore(store.data_dir / "maps")
    manager = RunManager(
        store,
        max_concurrent=max_concurrent,
        checkpoint_every_s=checkpoint_every_s,
        map_resolver=maps.resolve,
    )

    lab_scene: Any = None
    if scene is True:
        try:
            from soda_lab.scene.scene import LabScene

            def load_for_scene(name: str) -> Any:
                try:
                    return maps.load(name)
                except (KeyError, MapError):
                    return None

            lab_scene = LabScene(map_loader=load_for_scene, max_hz=scene_hz)
        except Exception as exc:  # viser missing or its port refused: the API still works
            log.warning("no live scene: %s: %s", type(exc).__name__, exc)
    elif scene not in (False, None):
        lab_scene = scene

    feeder = SceneFeeder(lab_scene, manager, maps) if lab_scene is not None else None
    if lab_scene is not None and hasattr(lab_scene, "on_control"):
        lab_scene.on_control = _scene_control(manager)

    closed = threading.Event()

    def close() -> None:
        """Stop everything this app started (idempotent): feeder, workers, scene, store."""
        if closed.is_set():
            return
        closed.set()
        if feeder is not None:
            feeder.close()
        manager.shutdown()
        if lab_scene is not None and scene is True and hasattr(lab_scene, "close"):
            with contextlib.suppress(Exception):
                lab_scene.close()
        store.close()

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        yield
        if close_on_shutdown:
            await asyncio.to_thread(close)

    app = FastAPI(
        title="SODA Lab",
        version=soda.__version__,
        description="Runs of the SODA learners (Provost 2007) on simulated robots: start, watch, pause, inspect.",
        lifespan=lifespan,
    )
    app.state.store = store
    app.state.maps = maps
    app.state.manager = manager
    app.state.demo = DemoLab(store, maps, manager)
    app.state.scene = lab_scene
    app.state.feeder = feeder
    app.state.access_token = token
    app.state.closed = closed
    app.state.close = close
    if token:
        app.add_middleware(TokenGate, token=token)
    # Added last, so it runs first: hosts, origins, methods, body sizes, headers.
    hosts = allowed_hosts if allowed_hosts is not None else (*LOOPBACK_HOSTS, TEST_HOST)
    app.add_middleware(SecurityGate, allowed_hosts=hosts, large_limit=max_upload_bytes)

    faults.install(app)
    faults.document_errors(app, token=bool(token))

    @app.exception_handler(RequestValidationError)
    async def on_validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(validation_body(_clean_errors(list(exc.errors()))), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def on_http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail
        if exc.status_code == 413:
            detail = f"upload too large: at most {max_upload_bytes / (1024 * 1024):g} MB"
        if isinstance(detail, str):
            body = error_body(detail)
        else:
            body = {"detail": detail, "message": str(detail)}
        return JSONResponse(body, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(ApiError)
    async def on_api_error(_: Request, exc: ApiError) -> JSONResponse:
        return exc.response()

    for router in (
        lab_api.router,
        maps_api.router,
        runs_api.router,
        records_api.router,
        scene_api.router,
        api_editor.router,
        api_demo.router,
    ):
        app.include_router(router)

    if lab_scene is not None and scene is True:
        try:
            from soda_lab.scene.relay import mount_viser

            mount_viser(app, lab_scene)
        except Exception as exc:
            log.warning("scene relay not mounted: %s: %s", type(exc).__name__, exc)

    if WEB_ASSETS.is_dir():
        from fastapi.staticfiles import StaticFiles

        app.mount("/", StaticFiles(directory=WEB_ASSETS, html=True), name="web")
    return app


def _scene_control(manager: RunManager) -> Any:
    """The scene's GUI buttons call this (from its dispatcher thread): the REST controls."""
    speeds = {1: "x1", 10: "x10", "max": "max", "x1": "x1", "x10": "x10"}

    def on_control(run_id: str, command: str, value: Any) -> None:
        if command == "speed":
            manager.control(run_id, "speed", speeds.get(value, "max"))
        else:
            manager.control(run_id, command)

    return on_control
