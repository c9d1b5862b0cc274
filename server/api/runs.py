"""``/api/runs``: create, list, read and control runs; their metrics, artifacts and events.

Names, tags, deletion, comparison and the greedy episode are ``soda_lab.api.records``."""

from __future__ import annotations

import asyncio
import io
import json
import re
import time
from collections.abc import AsyncIterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Body, Query, Request
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from soda_lab import models as m
from soda_lab.api.deps import ClosedDep, ManagerDep, MapsDep, StoreDep
from soda_lab.errors import ApiError, error_response, unprocessable
from soda_lab.runs.kinds import KINDS, RunCreate
from soda_lab.runs.manager import RunManager
from soda_lab.store import MapStore, Store

from soda.sim.grid import MapError

ARTIFACT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,200}$")
END_STATUSES = (*m.TERMINAL_STATUSES, *m.RESUMABLE_STATUSES)
INLINE_ARTIFACTS = frozenset({".png", ".json", ".txt", ".log", ".csv"})
CONTROL_RESPONSES: dict[int | str, dict[str, Any]] = {404: {}, 409: {}}

router = APIRouter(prefix="/api", tags=["runs"])


def iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds")


def run_out(row: dict[str, Any]) -> dict[str, Any]:
    return {
        **row,
        "heartbeat": iso(row.get("heartbeat")),
        "created": iso(row["created"]),
        "updated": iso(row["updated"]),
    }


def run_or_404(manager: RunManager, run_id: str) -> dict[str, Any]:
    row = manager.get(run_id)
    if row is None:
        raise ApiError(404, f"no run with id {run_id!r} (GET /api/runs lists them)")
    return row


def unique(tags: list[str]) -> list[str]:
    """Tags in their first order, each once."""
    return list(dict.fromkeys(tags))


def filter_runs(
    rows: list[dict[str, Any]],
    *,
    kind: str | None = None,
    map: str | None = None,
    status: str | None = None,
    tag: str | None = None,
) -> list[dict[str, Any]]:
    """The rows matching every filter given (``tag``: the run carries it)."""
    return [
        r
        for r in rows
        if (kind is None or r["kind"] == kind)
        and (map is None or r["map"] == map)
        and (status is None or r["status"] == status)
        and (tag is None or tag in (r.get("tags") or []))
    ]


def _check_request(
    body: Any, store: Store, maps: MapStore, manager: RunManager
) -> tuple[list[str], str] | None:
    """The kind's checks that need the lab (e.g. an options run's gng_run and start)."""
    spec = KINDS[body.kind]
    problem = spec.creation_problem(body.paused, body.speed)
    if problem is not None:
        return problem

    def lookup(run_id: str) -> tuple[dict[str, Any], Path] | None:
        row = manager.get(run_id)
        return None if row is None else (row, store.run_dir(run_id))

    try:
        maps.load(body.map)  # a map whose files cannot be read fails here, not in a worker
        return spec.run_class.check_request(
            body.params, body.map, lambda: maps.load(body.map), lookup
        )
    except (KeyError, MapError) as exc:
        return ["map"], f"map {body.map!r} cannot be read: {exc}"


@router.post("/runs", status_code=201, response_model=m.RunCreated, responses={422: {}})
def create_run(
    body: Annotated[RunCreate, Body()], store: StoreDep, maps: MapsDep, manager: ManagerDep
) -> Any:
    """Start a run (queued while every core is busy). Params default to the thesis's."""
    if maps.resolve(body.map) is None:
        names = ", ".join(maps.names())
        return unprocessable(["body", "map"], f"unknown map {body.map!r} (available: {names})")
    problem = _check_request(body, store, maps, manager)
    if problem is not None:
        return unprocessable(["body", *problem[0]], problem[1])
    row = manager.create(
        body.kind,
        body.map,
        body.seed,
        body.params.model_dump(),
        body.speed,
        body.paused,
        name=(body.name or "").strip() or None,
        tags=unique(body.tags),
    )
    return JSONResponse({"id": row["id"], "status": "queued"}, status_code=201)


@router.get("/runs", response_model=m.RunList)
def list_runs(
    manager: ManagerDep,
    kind: Annotated[str | None, Query(max_length=40, description="Only runs of this kind.")] = None,
    map: Annotated[str | None, Query(max_length=200, description="Only runs on this map.")] = None,
    status: Annotated[m.RunStatus | None, Query(description="Only runs in this status.")] = None,
    tag: Annotated[
        str | None, Query(max_length=40, description="Only runs carrying this tag.")
    ] = None,
) -> Any:
    """Every run, newest first; ``kind``, ``map``, ``status`` and ``tag`` narrow the list."""
    if kind is not None and kind not in KINDS:
        return unprocessable(
            ["query", "kind"], f"unknown kind {kind!r}: the kinds are {', '.join(sorted(KINDS))}"
        )
    rows = filter_runs(manager.list(), kind=kind, map=map, status=status, tag=tag)
    return {"runs": [run_out(r) for r in rows]}


@router.get("/runs/{run_id}", response_model=m.Run, responses={404: {}})
def get_run(run_id: str, manager: ManagerDep) -> dict[str, Any]:
    return run_out(run_or_404(manager, run_id))


def _control(manager: RunManager, run_id: str, cmd: str, speed: str | None = None) -> dict:
    row = manager.control(run_id, cmd, speed)
    return {"id": row["id"], "status": row["status"], "progress": row["progress"]}


@router.post("/runs/{run_id}/pause", response_model=m.ControlResult, responses=CONTROL_RESPONSES)
def pause_run(run_id: str, manager: ManagerDep) -> dict[str, Any]:
    """Pause after the current chunk (a checkpoint is written); steps stop changing."""
    return _control(manager, run_id, "pause")


@router.post("/runs/{run_id}/resume", response_model=m.ControlResult, responses=CONTROL_RESPONSES)
def resume_run(run_id: str, manager: ManagerDep) -> dict[str, Any]:
    """Resume a paused run, or restart an interrupted one from its last checkpoint."""
    return _control(manager, run_id, "resume")


@router.post("/runs/{run_id}/step", response_model=m.ControlResult, responses=CONTROL_RESPONSES)
def step_run(run_id: str, manager: ManagerDep) -> dict[str, Any]:
    """Exactly one primitive step of a paused run; answers the progress after it."""
    return _control(manager, run_id, "step")


@router.post("/runs/{run_id}/stop", response_model=m.ControlResult, responses=CONTROL_RESPONSES)
def stop_run(run_id: str, manager: ManagerDep) -> dict[str, Any]:
    """Stop for good (a checkpoint and the final artifacts are written)."""
    return _control(manager, run_id, "stop")


@router.post("/runs/{run_id}/speed", response_model=m.ControlResult, responses=CONTROL_RESPONSES)
def speed_run(run_id: str, body: m.SpeedRequest, manager: ManagerDep) -> dict[str, Any]:
    """x1: real time (10 primitive steps/s); x10; max: as fast as possible."""
    return _control(manager, run_id, "speed", body.speed)


@router.get(
    "/runs/{run_id}/metrics",
    response_model=m.Metrics,
    responses={200: {"content": {"text/csv": {}}}, 404: {}},
)
def run_metrics(
    run_id: str,
    store: StoreDep,
    manager: ManagerDep,
    format: Annotated[str, Query(pattern="^(json|csv)$")] = "json",
    key: Annotated[str | None, Query(max_length=100)] = None,
) -> Any:
    """Logged metrics: JSON series per key, or CSV rows ``step,episode,key,value``."""
    row = run_or_404(manager, run_id)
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
    spec = KINDS.get(row["kind"])
    definitions = dict(spec.run_class.definitions) if spec else {}
    return {"run_id": run_id, "definitions": definitions, "series": series}


@router.get("/runs/{run_id}/artifacts", response_model=m.ArtifactList, responses={404: {}})
def list_artifacts(run_id: str, store: StoreDep, manager: ManagerDep) -> dict[str, Any]:
    run_or_404(manager, run_id)
    folder = store.run_dir(run_id)
    files = []
    if folder.is_dir():
        for p in sorted(folder.iterdir()):
            if p.is_file() and ARTIFACT_NAME.match(p.name):
                st = p.stat()
                files.append({"name": p.name, "size": st.st_size, "modified": iso(st.st_mtime)})
    return {"run_id": run_id, "artifacts": files}


@router.get(
    "/runs/{run_id}/artifacts/{name}",
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, 404: {}},
)
def get_artifact(run_id: str, name: str, store: StoreDep, manager: ManagerDep) -> Any:
    run_or_404(manager, run_id)
    folder = store.run_dir(run_id).resolve()
    path = (folder / name).resolve() if ARTIFACT_NAME.match(name) else None
    if path is None or path.parent != folder or not path.is_file():
        return error_response(404, f"run {run_id} has no artifact {name!r}")
    # Figures and text open in the browser (the lab page links them); the rest downloads.
    inline = path.suffix.lower() in INLINE_ARTIFACTS
    return FileResponse(
        path, filename=name, content_disposition_type="inline" if inline else "attachment"
    )


@router.get(
    "/runs/{run_id}/events",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}, 404: {}},
)
async def run_events(
    run_id: str, request: Request, manager: ManagerDep, closed: ClosedDep
) -> StreamingResponse:
    """Server-sent events: ``status`` (on every change) and ``progress`` (at most 5 a
    second) as JSON ``{"id", "status", "speed", "progress"}``; the stream ends when the
    run is finished, failed, stopped or interrupted."""
    first = await asyncio.to_thread(run_or_404, manager, run_id)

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
