"""The lab's FastAPI app: REST under ``/api``, server-sent events, the scene, the pages.

``create_app(data_dir, token=None)`` wires the store (``server.store``), the run manager
(``server.runs``, one spawned worker per run), the live scene (``server.scene.LabScene`` with
its websocket relay ``server.viser_relay``, both optional) and the static pages of
``web_assets/`` (``index.html`` at ``/``).

Endpoints (the OpenAPI schema at ``/openapi.json`` has every body and answer)::

    GET    /api/health                    {"status": "ok", "version", "runs_active"}
    GET    /api/kinds                     run kinds, their params' JSON schema and defaults
    GET    /api/maps                      built-in + user maps (size, resolution, targets, starts)
    GET    /api/maps/{name}               one map plus its grid, run-length coded
    GET    /api/maps/{name}/image         the grid as a PNG (ROS grey levels)
    POST   /api/maps                      multipart: name, image, yaml | resolution, overwrite
    DELETE /api/maps/{name}               user maps only (built-ins: 403)
    POST   /api/runs                      {"kind", "map", "seed", "params", "speed", "paused"} -> 201 {"id"}
                                          kinds: explore | walk | options | navigate | experiment (GET /api/kinds)
    GET    /api/runs                      every run, newest first; ?kind= &map= &status= &tag=
    GET    /api/runs/{id}                 status, progress (steps, episodes, ...), config, name, tags
    PATCH  /api/runs/{id}                 {"name", "tags"}: rename, retag (server.api_records)
    DELETE /api/runs/{id}                 an ended run's rows and folder (a live one: 409)
    GET    /api/runs/{id}/greedy          navigate: one greedy episode of the learned policy
    GET    /api/compare?runs=ID,ID,...    their metric series aligned by episode or step; ?format=csv
    POST   /api/runs/{id}/pause|resume|step|stop
    POST   /api/runs/{id}/speed           {"speed": "x1" | "x10" | "max"}
    GET    /api/runs/{id}/metrics         JSON series per key; ?format=csv; ?key=...
    GET    /api/runs/{id}/artifacts       files of the run folder
    GET    /api/runs/{id}/artifacts/{f}   one of them (PNG, JSON, text inline; the rest as a download)
    GET    /api/runs/{id}/events          SSE: "status" and "progress" events; ends with the run
    GET    /api/scene                     which run the scene shows
    POST   /api/scene/watch               {"run_id"}: show that run

Errors: every 4xx carries ``detail`` and ``message`` (one line); validation errors (422)
list ``detail`` entries with ``loc`` (the field) and ``msg`` (the problem), and ``message``
joins them.

Access: with a ``token``, every request (pages, REST, events, websockets) must carry it as
``Authorization: Bearer T``, ``?token=T`` or the ``soda_token`` cookie, which the app sets
when a request came with a valid ``?token=``. Before any of that, ``server.security``
refuses foreign ``Host`` names, cross-site state changes and websockets, and bodies over
their route's limit; ``server.faults`` answers a full disk with 507 and documents every
error answer in the schema (``docs/security.md`` has the whole model).
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import logging
import queue
import re
import secrets
import threading
import time
from collections.abc import AsyncIterator, Iterable
from datetime import UTC, datetime
from http.cookies import SimpleCookie
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import parse_qs

from fastapi import APIRouter, Body, FastAPI, File, Form, Query, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.datastructures import Headers, MutableHeaders
from starlette.exceptions import HTTPException as StarletteHTTPException

import soda
from server import api_demo, api_editor, api_records, faults
from server import models as m
from server.runs import RunError, RunManager
from server.security import LOOPBACK_HOSTS, TEST_HOST, SecurityGate
from server.store import MapConflict, MapFieldError, MapStore, Store, grid_png, grid_rle
from server.worker import RUN_KINDS
from soda.sim.grid import MapError

log = logging.getLogger("soda.server")

MAX_UPLOAD_BYTES = 20 * 1024 * 1024
WEB_ASSETS = Path(__file__).resolve().parents[1] / "web_assets"
ARTIFACT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,200}$")
END_STATUSES = (*m.TERMINAL_STATUSES, "interrupted")
INLINE_ARTIFACTS = frozenset({".png", ".json", ".txt", ".log", ".csv"})
TOKEN_COOKIE = "soda_token"


# -- helpers ---------------------------------------------------------------------------------


def _iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds")


def _run_out(row: dict[str, Any]) -> dict[str, Any]:
    return {
        **row,
        "heartbeat": _iso(row.get("heartbeat")),
        "created": _iso(row["created"]),
        "updated": _iso(row["updated"]),
    }


def unprocessable(loc: list[Any], msg: str) -> JSONResponse:
    """A 422 shaped like FastAPI's own validation errors."""
    field = ".".join(str(p) for p in loc[1:] or loc)
    return JSONResponse(
        {
            "detail": [{"loc": loc, "msg": msg, "type": "value_error"}],
            "message": f"{field}: {msg}",
        },
        status_code=422,
    )


def _error(status: int, message: str) -> JSONResponse:
    """A 4xx/5xx with one message: ``detail`` and ``message`` (as a 422's) carry it."""
    return JSONResponse({"detail": message, "message": message}, status_code=status)


def _clean_errors(errors: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], str]:
    out, parts = [], []
    for e in errors:
        loc = list(e.get("loc", ()))
        # Drop the union tag pydantic puts after "body" for a discriminated run body.
        if len(loc) > 1 and loc[0] == "body" and loc[1] in RUN_KINDS:
            loc = [loc[0], *loc[2:]]
        msg = str(e.get("msg", "invalid"))
        ctx = e.get("ctx") or {}
        kind = e.get("type", "value_error")
        kinds = ", ".join(sorted(RUN_KINDS))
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
        out.append({"loc": loc, "msg": msg, "type": kind})
        field = ".".join(str(p) for p in loc[1:]) if len(loc) > 1 else ".".join(map(str, loc))
        parts.append(f"{field or 'body'}: {msg}")
    return out, "; ".join(parts)


def _misplaced(field: str, value: Any, msg: str) -> str:
    """An unknown top-level field of a run body that is some kind's param: say so."""
    owners = sorted(k for k, model in m.PARAMS_MODELS.items() if field in model.model_fields)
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


# -- the scene feeder ------------------------------------------------------------------------


class SceneFeeder:
    """One thread: hands the watched run's snapshots to the scene (latest wins).

    The watched run is the one chosen with ``watch`` or, when a run starts later, that one.
    When it changes the scene gets the run's map first. A snapshot may carry
    ``prototypes`` (weights, ids) every few seconds; they go to ``scene.set_prototypes``.
    """

    def __init__(self, scene: Any, manager: RunManager, maps: MapStore) -> None:
        self.scene = scene
        self.manager = manager
        self.maps = maps
        self.watched: str | None = None
        self._seen_started: str | None = None
        self._stop = threading.Event()
        self.snapshots_fed = 0
        self._thread = threading.Thread(target=self._loop, name="soda-scene-feed", daemon=True)
        self._thread.start()

    def watch(self, run_id: str) -> None:
        self.watched = run_id

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _loop(self) -> None:
        current: str | None = None
        while not self._stop.is_set():
            try:
                started = self.manager.last_started
                if started != self._seen_started:
                    self._seen_started = started
                    self.watched = started
                rid = self.watched
                if rid != current:
                    current = rid
                    self._set_map(rid)
                q = self.manager.snapshot_queue(rid) if rid else None
                if q is None:
                    self._stop.wait(0.1)
                    continue
                snap = self._latest(q)
                if snap is not None:
                    protos = snap.pop("prototypes", None)
                    if protos is not None and hasattr(self.scene, "set_prototypes"):
                        self.scene.set_prototypes(protos["weights"], protos["ids"])
                    self.scene.update(snap)
                    self.snapshots_fed += 1
            except Exception:
                log.exception("scene feeder")
                self._stop.wait(0.5)

    def _latest(self, q: Any) -> dict[str, Any] | None:
        try:
            snap = q.get(timeout=0.1)
        except (queue.Empty, OSError, ValueError, EOFError):
            return None
        protos = snap.get("prototypes")
        while True:  # keep only the newest (but not lose prototypes riding on an older one)
            try:
                snap = q.get_nowait()
            except (queue.Empty, OSError, ValueError, EOFError):
                break
            protos = snap.get("prototypes") or protos
        if protos is not None:
            snap["prototypes"] = protos
        return snap

    def _set_map(self, run_id: str | None) -> None:
        if run_id is None:
            return
        row = self.manager.store.get_run(run_id)
        if row is None:
            return
        try:
            grid = self.maps.load(row["map"])
        except (KeyError, MapError):
            return
        self.scene.set_map(grid)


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
        scene: True: a ``server.scene.LabScene`` if it imports and starts (else none);
            False: none; any other object with ``set_map`` and ``update``: that one.
        max_concurrent: most runs with a live worker (default ``os.cpu_count()``).
        checkpoint_every_s: seconds between two scheduled checkpoints of a run.
        max_upload_bytes: larger map uploads are refused with 413.
        scene_hz: most scene updates per second (``LabScene(max_hz=...)``).
        allowed_hosts: the names the ``Host`` header may carry (``server.security``);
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
            from server.scene import LabScene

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
    app.state.scene = lab_scene
    app.state.feeder = feeder
    app.state.access_token = token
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
        detail, message = _clean_errors(list(exc.errors()))
        return JSONResponse({"detail": detail, "message": message}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def on_http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail
        if exc.status_code == 413:
            detail = f"upload too large: at most {max_upload_bytes / (1024 * 1024):g} MB"
        body = {"detail": detail, "message": detail if isinstance(detail, str) else str(detail)}
        return JSONResponse(body, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(RunError)
    async def on_run_error(_: Request, exc: RunError) -> JSONResponse:
        return _error(exc.status, exc.message)

    api = APIRouter(prefix="/api")

    # -- health, kinds --------------------------------------------------------------------
    @api.get("/health", response_model=m.Health, tags=["lab"])
    def health() -> dict[str, Any]:
        return {"status": "ok", "version": store.code_version, "runs_active": manager.active_count()}  # fmt: skip

    @api.get("/kinds", response_model=m.KindList, tags=["runs"])
    def kinds() -> dict[str, Any]:
        """The kinds of run, each with its params' JSON schema and defaults (thesis values)."""
        out = []
        for kind, model in m.PARAMS_MODELS.items():
            out.append(
                {
                    "kind": kind,
                    "default_speed": m.DEFAULT_SPEED.get(kind, "max"),
                    "params_schema": model.model_json_schema(),
                    "defaults": model().model_dump(),
                }
            )
        return {"kinds": out}

    # -- maps -----------------------------------------------------------------------------
    def map_or_404(name: str) -> dict[str, Any] | JSONResponse:
        try:
            return maps.info(name)
        except KeyError:
            return _error(404, f"no map named {name!r} (GET /api/maps lists them)")
        except MapError as exc:
            return _error(409, f"map {name!r} exists but cannot be read (fix or delete it): {exc}")

    @api.get("/maps", response_model=m.MapList, tags=["maps"])
    def list_maps() -> dict[str, Any]:
        """Every readable map; a file that cannot be read is listed under ``skipped``."""
        out, skipped = maps.listing()
        return {"maps": out, "skipped": skipped}

    @api.get(
        "/maps/{name}", response_model=m.MapDetail, tags=["maps"], responses={404: {}, 409: {}}
    )
    def get_map(name: str) -> Any:
        info = map_or_404(name)
        if isinstance(info, JSONResponse):
            return info
        grid = maps.load(name)
        meta = json.loads(json.dumps(grid.meta, default=str))
        return {**info, "grid": grid_rle(grid), "meta": meta}

    @api.get(
        "/maps/{name}/image",
        tags=["maps"],
        response_class=Response,
        responses={200: {"content": {"image/png": {}}}, 404: {}, 409: {}},
    )
    def get_map_image(name: str) -> Response:
        info = map_or_404(name)
        if isinstance(info, JSONResponse):
            return info
        return Response(grid_png(maps.load(name)), media_type="image/png")

    @api.post(
        "/maps",
        status_code=201,
        response_model=m.MapInfo,
        tags=["maps"],
        max_body_size=max_upload_bytes,
        responses={409: {}, 413: {}, 422: {}},
    )
    async def upload_map(
        request: Request,
        image: Annotated[UploadFile, File(description="The map image (PGM, PNG, ...).")],
        name: Annotated[str | None, Form(description="Map name; default: the YAML's or image's file stem.")] = None,
        yaml: Annotated[UploadFile | None, File(description="A ROS map_server YAML (its 'image' key is replaced by the uploaded image).")] = None,
        resolution: Annotated[float | None, Form(description="Metres per pixel, for a bare image.")] = None,
        overwrite: Annotated[bool, Form(description="Replace a user map of that name.")] = False,
    ) -> Any:  # fmt: skip
        """Upload a ROS YAML + image, or an image + resolution (at most 20 MB in all)."""
        if name is None and (await request.form()).get("name") == "":
            name = ""  # sent empty (FastAPI reads that as absent): refused below
        if name is None:
            source = (yaml.filename if yaml is not None else None) or image.filename or ""
            name = Path(source).stem
        image_bytes = await image.read()
        yaml_bytes = await yaml.read() if yaml is not None else None
        try:
            info = await asyncio.to_thread(
                maps.save_upload,
                name,
                image_bytes,
                image.filename or "",
                yaml_bytes,
                (yaml.filename if yaml is not None else None) or "map.yaml",
                resolution,
                overwrite,
            )
        except MapFieldError as exc:
            return unprocessable(["body", exc.field], str(exc))
        except MapConflict as exc:
            return _error(exc.status, str(exc))
        except MapError as exc:
            return unprocessable(["body", "yaml" if yaml is not None else "image"], str(exc))
        return JSONResponse(info, status_code=201)

    @api.delete("/maps/{name}", status_code=204, tags=["maps"], responses={403: {}, 404: {}, 409: {}})  # fmt: skip
    def delete_map(name: str) -> Response:
        busy = store.runs_using_map(name, ("queued", "running", "paused"))
        if busy and name not in maps.builtin_names():
            return _error(409, f"map {name!r} is in use by run(s) {', '.join(busy)}: stop them first")  # fmt: skip
        try:
            maps.delete(name)
        except MapConflict as exc:
            return _error(exc.status, str(exc))
        except KeyError:
            return _error(404, f"no user map named {name!r}")
        return Response(status_code=204)

    # -- runs -----------------------------------------------------------------------------
    def _lookup_run(run_id: str) -> tuple[dict[str, Any], Path] | None:
        row = manager.get(run_id)
        return None if row is None else (row, store.run_dir(run_id))

    def _check_request(body: Any) -> tuple[list[str], str] | None:
        """The kind's checks that need the lab (e.g. an options run's gng_run and start)."""
        if body.kind == "experiment" and body.paused:
            return ["paused"], "an experiment run cannot start paused (experiments cannot be paused)"  # fmt: skip
        if body.kind == "experiment" and body.speed not in (None, "max"):
            return ["speed"], "an experiment run always goes as fast as it can: leave speed out or 'max'"  # fmt: skip
        try:
            maps.load(body.map)  # a map whose files cannot be read fails here, not in a worker
            return RUN_KINDS[body.kind].check_request(
                body.params, body.map, lambda: maps.load(body.map), _lookup_run
            )
        except (KeyError, MapError) as exc:
            return ["map"], f"map {body.map!r} cannot be read: {exc}"

    def run_or_404(run_id: str) -> dict[str, Any]:
        row = manager.get(run_id)
        if row is None:
            raise RunError(404, f"no run with id {run_id!r}")
        return row

    @api.post("/runs", status_code=201, response_model=m.RunCreated, tags=["runs"], responses={422: {}})  # fmt: skip
    def create_run(body: Annotated[m.RunCreate, Body()]) -> Any:
        """Start a run (queued while every core is busy). Params default to the thesis's."""
        if maps.resolve(body.map) is None:
            names = ", ".join(maps.names())
            return unprocessable(["body", "map"], f"unknown map {body.map!r} (available: {names})")
        problem = _check_request(body)
        if problem is not None:
            return unprocessable(["body", *problem[0]], problem[1])
        row = manager.create(
            body.kind, body.map, body.seed, body.params.model_dump(), body.speed, body.paused,
            name=(body.name or "").strip() or None, tags=api_records.unique(body.tags),
        )  # fmt: skip
        return JSONResponse({"id": row["id"], "status": "queued"}, status_code=201)

    @api.get("/runs", response_model=m.RunList, tags=["runs"])
    def list_runs(
        kind: Annotated[str | None, Query(max_length=40, description="Only runs of this kind.")] = None,
        map: Annotated[str | None, Query(max_length=200, description="Only runs on this map.")] = None,
        status: Annotated[m.RunStatus | None, Query(description="Only runs in this status.")] = None,
        tag: Annotated[str | None, Query(max_length=40, description="Only runs carrying this tag.")] = None,
    ) -> dict[str, Any]:  # fmt: skip
        """Every run, newest first; ``kind``, ``map``, ``status`` and ``tag`` narrow the list."""
        if kind is not None and kind not in m.PARAMS_MODELS:
            return unprocessable(["query", "kind"], f"unknown kind {kind!r}: the kinds are {', '.join(sorted(m.PARAMS_MODELS))}")  # fmt: skip
        rows = api_records.filter_runs(manager.list(), kind=kind, map=map, status=status, tag=tag)
        return {"runs": [_run_out(r) for r in rows]}

    @api.get("/runs/{run_id}", response_model=m.Run, tags=["runs"], responses={404: {}})
    def get_run(run_id: str) -> dict[str, Any]:
        return _run_out(run_or_404(run_id))

    def _control(run_id: str, cmd: str, speed: str | None = None) -> dict[str, Any]:
        row = manager.control(run_id, cmd, speed)
        return {"id": row["id"], "status": row["status"], "progress": row["progress"]}

    control_responses: dict[int | str, dict[str, Any]] = {404: {}, 409: {}}

    @api.post("/runs/{run_id}/pause", response_model=m.ControlResult, tags=["runs"], responses=control_responses)  # fmt: skip
    def pause_run(run_id: str) -> dict[str, Any]:
        """Pause after the current chunk (a checkpoint is written); steps stop changing."""
        return _control(run_id, "pause")

    @api.post("/runs/{run_id}/resume", response_model=m.ControlResult, tags=["runs"], responses=control_responses)  # fmt: skip
    def resume_run(run_id: str) -> dict[str, Any]:
        """Resume a paused run, or restart an interrupted one from its last checkpoint."""
        return _control(run_id, "resume")

    @api.post("/runs/{run_id}/step", response_model=m.ControlResult, tags=["runs"], responses=control_responses)  # fmt: skip
    def step_run(run_id: str) -> dict[str, Any]:
        """Exactly one primitive step of a paused run; answers the progress after it."""
        return _control(run_id, "step")

    @api.post("/runs/{run_id}/stop", response_model=m.ControlResult, tags=["runs"], responses=control_responses)  # fmt: skip
    def stop_run(run_id: str) -> dict[str, Any]:
        """Stop for good (a checkpoint and the final artifacts are written)."""
        return _control(run_id, "stop")

    @api.post("/runs/{run_id}/speed", response_model=m.ControlResult, tags=["runs"], responses=control_responses)  # fmt: skip
    def speed_run(run_id: str, body: m.SpeedRequest) -> dict[str, Any]:
        """x1: real time (10 primitive steps/s); x10; max: as fast as possible."""
        return _control(run_id, "speed", body.speed)

    @api.get(
        "/runs/{run_id}/metrics",
        response_model=m.Metrics,
        tags=["runs"],
        responses={200: {"content": {"text/csv": {}}}, 404: {}},
    )
    def run_metrics(
        run_id: str,
        format: Annotated[str, Query(pattern="^(json|csv)$")] = "json",
        key: Annotated[str | None, Query(max_length=100)] = None,
    ) -> Any:
        """Logged metrics: JSON series per key, or CSV rows ``step,episode,key,value``."""
        row = run_or_404(run_id)
        rows = store.metrics(run_id, key)
        if format == "csv":
            buf = io.StringIO()
            buf.write("step,episode,key,value\n")
            for r in rows:
                v = "" if r["value"] is None else repr(float(r["value"]))
                buf.write(f"{r['step']},{r['episode']},{r['key']},{v}\n")
            return Response(
                buf.getvalue(),
                media_type="text/csv",
                headers={"Content-Disposition": f'attachment; filename="{run_id}-metrics.csv"'},
            )
        series: dict[str, dict[str, list]] = {}
        for r in rows:
            s = series.setdefault(r["key"], {"step": [], "episode": [], "value": []})
            s["step"].append(r["step"])
            s["episode"].append(r["episode"])
            s["value"].append(r["value"])
        cls = RUN_KINDS.get(row["kind"])
        definitions = dict(cls.definitions) if cls else {}
        return {"run_id": run_id, "definitions": definitions, "series": series}

    @api.get("/runs/{run_id}/artifacts", response_model=m.ArtifactList, tags=["runs"], responses={404: {}})  # fmt: skip
    def list_artifacts(run_id: str) -> dict[str, Any]:
        run_or_404(run_id)
        folder = store.run_dir(run_id)
        files = []
        if folder.is_dir():
            for p in sorted(folder.iterdir()):
                if p.is_file() and ARTIFACT_NAME.match(p.name):
                    st = p.stat()
                    files.append({"name": p.name, "size": st.st_size, "modified": _iso(st.st_mtime)})  # fmt: skip
        return {"run_id": run_id, "artifacts": files}

    @api.get(
        "/runs/{run_id}/artifacts/{name}",
        tags=["runs"],
        response_class=FileResponse,
        responses={200: {"content": {"application/octet-stream": {}}}, 404: {}},
    )
    def get_artifact(run_id: str, name: str) -> Any:
        run_or_404(run_id)
        folder = store.run_dir(run_id).resolve()
        path = (folder / name).resolve() if ARTIFACT_NAME.match(name) else None
        if path is None or path.parent != folder or not path.is_file():
            return _error(404, f"run {run_id} has no artifact {name!r}")
        # Figures and text open in the browser (the lab page links them); the rest downloads.
        inline = path.suffix.lower() in INLINE_ARTIFACTS
        return FileResponse(
            path, filename=name, content_disposition_type="inline" if inline else "attachment"
        )

    @api.get(
        "/runs/{run_id}/events",
        tags=["runs"],
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}}}, 404: {}},
    )
    async def run_events(run_id: str, request: Request) -> StreamingResponse:
        """Server-sent events: ``status`` (on every change) and ``progress`` (at most 5 a
        second) as JSON ``{"id", "status", "speed", "progress"}``; the stream ends when the
        run is finished, failed, stopped or interrupted."""
        first = await asyncio.to_thread(run_or_404, run_id)

        async def stream() -> AsyncIterator[str]:
            row: dict[str, Any] | None = first
            last_status = last_progress = None
            last_sent = time.monotonic()
            yield "retry: 2000\n\n"
            while row is not None:
                doc = {
                    "id": run_id,
                    "status": row["status"],
                    "speed": row["speed"],
                    "progress": row["progress"],
                }
                if row["status"] != last_status:
                    last_status = row["status"]
                    yield f"event: status\ndata: {json.dumps(doc)}\n\n"
                    last_sent = time.monotonic()
                if row["progress"] != last_progress:
                    last_progress = row["progress"]
                    yield f"event: progress\ndata: {json.dumps(doc)}\n\n"
                    last_sent = time.monotonic()
                if row["status"] in END_STATUSES or closed.is_set():
                    return
                if time.monotonic() - last_sent > 15:
                    yield ": keep-alive\n\n"
                    last_sent = time.monotonic()
                await asyncio.sleep(0.2)
                if await request.is_disconnected():
                    return
                row = manager.get(run_id)

        return StreamingResponse(
            stream(),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    # -- scene ----------------------------------------------------------------------------
    @api.get("/scene", response_model=m.SceneWatch, tags=["scene"])
    def scene_state() -> dict[str, Any]:
        return {
            "run_id": feeder.watched if feeder else None,
            "scene": lab_scene is not None,
            "snapshots_fed": feeder.snapshots_fed if feeder else 0,
        }

    @api.post("/scene/watch", response_model=m.SceneWatch, tags=["scene"], responses={404: {}, 409: {}})  # fmt: skip
    def scene_watch(body: m.WatchRequest) -> Any:
        """Show this run in the scene (until another run starts or is watched)."""
        run_or_404(body.run_id)
        if feeder is None:
            return _error(409, "this server has no live scene")
        feeder.watch(body.run_id)
        return {"run_id": body.run_id, "scene": True, "snapshots_fed": feeder.snapshots_fed}

    app.include_router(api)
    app.include_router(api_editor.build_router(store, maps, manager))
    app.include_router(api_demo.build_router(store, maps, manager))
    app.include_router(api_records.build_router(store, maps, manager, _run_out))

    if lab_scene is not None and scene is True:
        try:
            from server.viser_relay import mount_viser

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
