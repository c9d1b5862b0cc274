"""``/api/maps``: list, read, upload and delete maps (the editor's routes, which save drawn
maps, are ``soda_lab.api.editor``; both read and write the same ``soda_lab.store.MapStore``)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, File, Form, Request, UploadFile
from fastapi.responses import JSONResponse, Response
from soda_lab import models as m
from soda_lab.api.deps import MapsDep, StoreDep
from soda_lab.errors import ApiError, error_response, unprocessable
from soda_lab.store import MapStore, grid_png, grid_rle

from soda.sim.grid import MapError

MAX_UPLOAD_BYTES = 20 * 1024 * 1024
"""Largest map upload (image + YAML); ``create_app(max_upload_bytes=...)`` lowers the limit
on declared lengths (``soda_lab.app.UploadLimit``)."""

router = APIRouter(prefix="/api", tags=["maps"])


def map_info_or_404(maps: MapStore, name: str) -> dict[str, Any]:
    try:
        return maps.info(name)
    except KeyError:
        raise ApiError(404, f"no map named {name!r} (GET /api/maps lists them)") from None
    except MapError as exc:
        raise ApiError(
            409, f"map {name!r} exists but cannot be read (fix or delete it): {exc}"
        ) from None


@router.get("/maps", response_model=m.MapList)
def list_maps(maps: MapsDep) -> dict[str, Any]:
    """Every readable map; a file that cannot be read is listed under ``skipped``."""
    out, skipped = maps.listing()
    return {"maps": out, "skipped": skipped}


@router.get("/maps/{name}", response_model=m.MapDetail, responses={404: {}, 409: {}})
def get_map(name: str, maps: MapsDep) -> Any:
    info = map_info_or_404(maps, name)
    grid = maps.load(name)
    meta = json.loads(json.dumps(grid.meta, default=str))
    return {**info, "grid": grid_rle(grid), "meta": meta}


@router.get(
    "/maps/{name}/image",
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}, 404: {}, 409: {}},
)
def get_map_image(name: str, maps: MapsDep) -> Response:
    map_info_or_404(maps, name)
    return Response(grid_png(maps.load(name)), media_type="image/png")


@router.post(
    "/maps",
    status_code=201,
    response_model=m.MapInfo,
    max_body_size=MAX_UPLOAD_BYTES,
    responses={409: {}, 413: {}, 422: {}},
)
async def upload_map(
    request: Request,
    maps: MapsDep,
    image: Annotated[UploadFile, File(description="The map image (PGM, PNG, ...).")],
    name: Annotated[
        str | None, Form(description="Map name; default: the YAML's or image's file stem.")
    ] = None,
    yaml: Annotated[
        UploadFile | None,
        File(
            description="A ROS map_server YAML (its 'image' key is replaced by the uploaded image)."
        ),
    ] = None,
    resolution: Annotated[
        float | None, Form(description="Metres per pixel, for a bare image.")
    ] = None,
    overwrite: Annotated[bool, Form(description="Replace a user map of that name.")] = False,
) -> Any:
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
    except MapError as exc:  # (MapFieldError and MapConflict are ApiErrors: answered as such)
        return unprocessable(["body", "yaml" if yaml is not None else "image"], str(exc))
    return JSONResponse(info, status_code=201)


@router.delete("/maps/{name}", status_code=204, responses={403: {}, 404: {}, 409: {}})
def delete_map(name: str, store: StoreDep, maps: MapsDep) -> Response:
    busy = store.runs_using_map(name, ("queued", "running", "paused"))
    if busy and name not in maps.builtin_names():
        return error_response(
            409, f"map {name!r} is in use by run(s) {', '.join(busy)}: stop them first"
        )
    try:
        maps.delete(name)  # MapConflict: an ApiError (403 or 409)
    except KeyError:
        return error_response(404, f"no user map named {name!r}")
    return Response(status_code=204)
