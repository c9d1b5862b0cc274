"""The map editor's endpoints (issue 7): save a drawn map, validate it, preview the laser.

``router`` (prefix ``/api``) is what ``soda_lab.app.create_app`` includes; its routes ask
for the map store and the run store (``soda_lab.api.deps``). The page is ``web_assets/editor.html``.

Endpoints (bodies and answers in ``/openapi.json``)::

    POST   /api/maps/parse                multipart: image + (yaml | world | resolution), name
                                          -> the map read for editing, not saved (grid RLE,
                                          resolution, origin, meta, import notes, problems)
    POST   /api/maps/validate             a draft {grid, resolution, origin, starts, targets,
                                          tasks, ...} -> {"ok", "problems": [{loc, msg, severity}]}
    PUT    /api/maps/{name}               the same draft plus "overwrite" -> 201 new / 200 replaced
                                          (403 built-in, 409 exists without overwrite, 422 bad)
    POST   /api/maps/scan                 {pose {x, y, theta_deg} or [x, y, theta_deg], map | grid + resolution + origin}
                                          -> the exact 180-beam scan, whether the disc fits there
    GET    /api/maps/{name}/versions      the kept versions of a user map (oldest first)
    GET    /api/maps/{name}/download      a zip of NAME.yaml + NAME.pgm (?version=N: a kept one)

A draft's ``grid`` is what ``GET /api/maps/{name}`` answers (``soda_lab.store.grid_rle``:
``{"encoding": "rle", "rows", "cols", "rle": [value, count, ...]}``, row-major from the
bottom row, values 0 free, 1 occupied, 2 unknown), or ``{"encoding": "base64", "rows",
"cols", "data"}`` with one byte per cell in the same order.

What a saved map must satisfy is ``soda.sim.map_checks`` (size limits, free space, a place
where the robot fits, starts and targets clear of walls, tasks naming them); a save is
refused with 422 listing every error by field (``["body", "starts", "a"]``), warnings
come back with the saved map. An overwritten user map is kept as a version
(``MapStore.save_grid``); a failed save leaves the old map untouched.

Errors: as the rest of the API (``soda_lab.app``): every 4xx carries ``detail``; 422s list
``{"loc", "msg", "type"}`` entries and ``message`` joins them in one line.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import hashlib
import io
import json
import math
import threading
import zipfile
from collections import OrderedDict
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from fastapi import APIRouter, Body, File, Form, Query, UploadFile
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field
from soda_lab.api.deps import MapsDep, StoreDep
from soda_lab.errors import error_response, unprocessable_many
from soda_lab.models import Pose
from soda_lab.store import MapConflict, MapFieldError, grid_rle

from soda.sim import map_checks
from soda.sim.grid import FREE, UNKNOWN, MapError, OccupancyGrid
from soda.sim.mapio import load_yaml

MAX_BODY_BYTES = 20 * 1024 * 1024  # as the lab's map upload (soda_lab.app.MAX_UPLOAD_BYTES)
MANAGED_META = (
    "name",
    "description",
    "starts",
    "targets",
    "tasks",
    "robot_radius_m",
    "goal_radius_m",
    "motor",
)
# Meta the editor drops on save: they describe the map as it was loaded or drawn first.
STALE_META = ("source", "load_options", "import_notes", "path_estimates")
GEOMETRY_CACHE = 8  # wall geometries kept for the scan preview (one per recent draft)


# -- bodies ----------------------------------------------------------------------------------


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class GridCells(BaseModel):
    """The cells, as ``GET /api/maps/{name}`` gives them (its extra keys are ignored)."""

    model_config = ConfigDict(extra="ignore", strict=True)
    encoding: Literal["rle", "base64"] = "rle"
    rows: int = Field(ge=1, le=10**7, description="cells along y (row 0 at the bottom)")
    cols: int = Field(ge=1, le=10**7, description="cells along x")
    rle: list[int] | None = Field(None, description="value, count, value, count, ...")
    data: str | None = Field(None, description="base64, one byte per cell (encoding base64)")


PoseRow = Annotated[
    list[float],
    Field(min_length=3, max_length=3, description="[x m, y m, theta_deg] (a Pose as a row)"),
]
Point = Annotated[list[float], Field(min_length=2, max_length=2, description="[x m, y m]")]
Task = Annotated[list[str], Field(min_length=2, max_length=2, description="[start, target]")]


class MapDraft(_Strict):
    """A map as the editor holds it."""

    grid: GridCells
    resolution: float = Field(description="metres per cell")
    origin: Point = Field(
        default_factory=lambda: [0.0, 0.0],
        description="world xy of cell (0, 0)'s lower-left corner, m",
    )
    starts: dict[str, PoseRow] = Field(default_factory=dict, max_length=1000)
    targets: dict[str, Point] = Field(default_factory=dict, max_length=1000)
    tasks: list[Task] = Field(default_factory=list, max_length=1000)
    description: str = Field("", max_length=4000)
    robot_radius_m: float | None = Field(None, description="default 0.2 (Sec. 4.1)")
    goal_radius_m: float | None = Field(None, description="default 0.5 (Sec. 6.1)")
    motor: dict[str, float] | None = Field(None, description="drive_mps, turn_dps (Tables 4.1-4.2)")
    meta: dict[str, Any] = Field(default_factory=dict, description="other metadata, kept as given")


class MapSave(MapDraft):
    overwrite: bool = Field(
        False, description="replace a user map of that name (kept as a version)"
    )


class MapValidate(MapDraft):
    name: str | None = Field(None, max_length=200, description="also check the name to save under")


class ScanRequest(_Strict):
    """A robot pose on a saved map (``map``) or on a draft (``grid`` + ``resolution``)."""

    pose: Pose | PoseRow = Field(
        description="The robot's pose: a Pose object, or the same as a row [x, y, theta_deg]."
    )
    map: str | None = Field(None, max_length=200)
    grid: GridCells | None = None
    resolution: float | None = None
    origin: Point = Field(default_factory=lambda: [0.0, 0.0])
    robot_radius_m: float | None = Field(None, gt=0, le=map_checks.MAX_ROBOT_RADIUS_M)


# -- plumbing: errors shaped like soda_lab.app's -----------------------------------------------


class Unprocessable(Exception):
    """422 with one entry per (loc, msg)."""

    def __init__(self, errors: list[tuple[list[Any], str]]) -> None:
        super().__init__("; ".join(m for _, m in errors))
        self.errors = errors


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds")


def _body_loc(loc: tuple[str | int, ...]) -> list[Any]:
    """A ``map_checks`` field path as a location in the draft body."""
    rename = {"width": ["grid", "cols"], "height": ["grid", "rows"]}
    head = rename.get(str(loc[0]), [loc[0]]) if loc else []
    return ["body", *head, *loc[1:]]


# -- drafts ----------------------------------------------------------------------------------


def decode_cells(grid: GridCells) -> np.ndarray:
    """(rows, cols) uint8 cells from a draft's grid. Raises Unprocessable."""
    rows, cols = grid.rows, grid.cols
    n = rows * cols
    if grid.encoding == "base64":
        if grid.data is None:
            raise Unprocessable(
                [(["body", "grid", "data"], "field required for encoding 'base64'")]
            )
        try:
            raw = base64.b64decode(grid.data, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise Unprocessable([(["body", "grid", "data"], f"not base64: {exc}")]) from None
        if len(raw) != n:
            raise Unprocessable(
                [
                    (
                        ["body", "grid", "data"],
                        f"holds {len(raw)} cells, the grid has {rows} x {cols} = {n}",
                    )
                ]
            )
        flat = np.frombuffer(raw, dtype=np.uint8)
        where = ["body", "grid", "data"]
    else:
        if grid.rle is None:
            raise Unprocessable([(["body", "grid", "rle"], "field required for encoding 'rle'")])
        where = ["body", "grid", "rle"]
        try:
            code = np.asarray(grid.rle, dtype=np.int64)
        except (OverflowError, ValueError):
            raise Unprocessable(
                [(where, "values and counts must be small whole numbers")]
            ) from None
        if code.size % 2:
            raise Unprocessable([(where, "must be value, count pairs: its length is odd")])
        values, counts = code[0::2], code[1::2]
        if (counts <= 0).any() or (counts > n).any():
            raise Unprocessable([(where, "every count must be a positive number of cells")])
        if int(counts.sum()) != n:
            raise Unprocessable(
                [(where, f"covers {int(counts.sum())} cells, the grid has {rows} x {cols} = {n}")]
            )
        if ((values < 0) | (values > 2)).any():
            raise Unprocessable(
                [(where, "cell values must be 0 (free), 1 (occupied) or 2 (unknown)")]
            )
        flat = np.repeat(values.astype(np.uint8), counts)
    if flat.size and int(flat.max()) > 2:
        raise Unprocessable([(where, "cell values must be 0 (free), 1 (occupied) or 2 (unknown)")])
    return flat.reshape(rows, cols)


def draft_grid(body: MapDraft, name: str = "draft") -> OccupancyGrid:
    """The draft as an OccupancyGrid (size checked before any cell is decoded)."""
    size = map_checks.check_size(body.grid.rows, body.grid.cols, body.resolution)
    if size:
        raise Unprocessable([(_body_loc(p.loc), p.msg) for p in size])
    cells = decode_cells(body.grid)
    meta: dict[str, Any] = {
        k: v
        for k, v in json.loads(json.dumps(body.meta)).items()
        if k not in MANAGED_META and k not in STALE_META
    }
    meta.update(
        {
            "name": name,
            "description": body.description,
            "targets": {k: [float(v) for v in xy] for k, xy in body.targets.items()},
            "starts": {k: [float(v) for v in p] for k, p in body.starts.items()},
            "tasks": [list(t) for t in body.tasks],
        }
    )
    for key in ("robot_radius_m", "goal_radius_m", "motor"):
        value = getattr(body, key)
        if value is not None:
            meta[key] = value
    try:
        return OccupancyGrid(cells, body.resolution, (body.origin[0], body.origin[1]), meta)
    except MapError as exc:
        raise Unprocessable([(["body", "grid"], str(exc))]) from None


def _problems(grid: OccupancyGrid) -> list[map_checks.Problem]:
    return map_checks.check_map(grid)


def _problem_out(p: map_checks.Problem) -> dict[str, Any]:
    return {"loc": _body_loc(p.loc), "msg": p.msg, "severity": p.severity}


def _plain_meta(meta: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(meta, default=str))


# -- the laser preview -----------------------------------------------------------------------


class _Geometries:
    """Wall geometry of recent drafts, keyed on their cells (plumbing: a probe per click
    should not rebuild the segments of an unchanged map)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[bytes, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, grid: OccupancyGrid) -> Any:
        from soda.sim.geometry import wall_geometry

        h = hashlib.blake2b(grid.cells.tobytes(), digest_size=16)
        h.update(repr((grid.cells.shape, grid.resolution, grid.origin)).encode())
        key = h.digest()
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        geo = wall_geometry(grid)
        with self._lock:
            self._items[key] = geo
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return geo


def scan(grid: OccupancyGrid, pose: Pose, radius: float, geometry: Any) -> dict[str, Any]:
    """The noise-free 180-beam scan at ``pose`` (the simulator's caster) and the disc's fit."""
    from soda.sim.world import BatchWorld

    x, y, theta_deg = pose.x, pose.y, pose.theta_deg
    theta = math.radians(theta_deg)
    world = BatchWorld(grid, laser_noise=False, motor_noise=False, geometry=geometry)
    ranges = world.scan_at((x, y, theta))
    angles = theta + world.laser.beam_angles()
    fits = map_checks.disc_fits(grid, x, y, radius)
    reach = float(world.laser.max_range)
    clearance = map_checks.wall_distance(grid, x, y, reach)
    row, col = grid.world_to_cell(x, y)
    value = int(grid.cells[row, col])
    where = "wall" if value not in (FREE, UNKNOWN) else ("unknown" if value == UNKNOWN else "free")
    near = f"{clearance:.2f} m to the nearest wall" + (" or more" if clearance >= reach else "")
    if fits:
        message = f"The robot fits here: {near}."
    elif where == "wall":
        message = "The robot does not fit here: this point is inside a wall."
    elif where == "unknown":
        message = "The robot does not fit here: this point is unknown space (not drivable)."
    else:
        message = (
            f"The robot does not fit here: its disc (radius {radius:g} m) overlaps a wall ({near})."
        )
    return {
        "pose": pose.model_dump(),
        "ranges": [round(float(r), 6) for r in ranges],
        "angles": [round(float(a), 6) for a in angles],
        "max_range": reach,
        "robot_radius_m": radius,
        "fits": bool(fits),
        "clearance_m": round(clearance, 4),
        "where": where,
        "message": message,
    }


# -- downloads -------------------------------------------------------------------------------


def map_zip(yaml_path: Path, image_path: Path, stem: str) -> bytes:
    """A zip of ``stem.yaml`` + ``stem.<image suffix>`` (the YAML's ``image`` renamed)."""
    doc = load_yaml(yaml_path.read_text(encoding="utf-8"), yaml_path.name)
    image_name = f"{stem}{image_path.suffix.lower()}"
    doc["image"] = image_name
    if isinstance(doc.get("soda"), dict):
        doc["soda"]["name"] = stem
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr(f"{stem}.yaml", yaml.safe_dump(doc, sort_keys=False, allow_unicode=True))
        z.writestr(image_name, image_path.read_bytes())
    return buf.getvalue()


# -- the routes ------------------------------------------------------------------------------


router = APIRouter(prefix="/api")
_geometries = _Geometries(GEOMETRY_CACHE)
"""Wall geometry of recent drafts (keyed on their cells, so one cache serves every app)."""


@router.post(
    "/maps/parse",
    tags=["editor"],
    max_body_size=MAX_BODY_BYTES,
    responses={413: {}, 422: {}},
)
async def parse_map(
    maps: MapsDep,
    image: Annotated[
        UploadFile,
        File(
            description="The map image (PGM, PNG, ...): a ROS map's, a Stage floorplan bitmap or a plain image."
        ),
    ],
    yaml: Annotated[
        UploadFile | None,
        File(description="A ROS map_server YAML (its 'image' is the uploaded image)."),
    ] = None,
    world: Annotated[
        UploadFile | None,
        File(description="A Stage .world file (its floorplan bitmap is the uploaded image)."),
    ] = None,
    resolution: Annotated[
        float | None,
        Form(
            description="Metres per pixel: needed for a plain image; for a Stage world it replaces the scale from 'size'."
        ),
    ] = None,
    name: Annotated[
        str | None,
        Form(max_length=200, description="Suggested map name; default: the file's stem."),
    ] = None,
) -> Any:
    """Read an uploaded map for editing, without saving it (at most 20 MB in all)."""
    source = (yaml or world or image).filename or "imported"
    draft_name = name or Path(source).stem
    if not maps.valid_name(draft_name):
        draft_name = "imported"
    image_bytes = await image.read()
    yaml_bytes = await yaml.read() if yaml is not None else None
    world_bytes = await world.read() if world is not None else None
    try:
        grid = await asyncio.to_thread(
            maps.parse_upload,
            draft_name,
            image_bytes,
            image.filename or "",
            yaml_bytes,
            (yaml.filename if yaml is not None else None) or "map.yaml",
            resolution,
            world_bytes,
            (world.filename if world is not None else None) or "map.world",
        )
    except MapFieldError as exc:
        return unprocessable_many([(["body", exc.field], str(exc))])
    except MapError as exc:
        field = "yaml" if yaml is not None else "world" if world is not None else "image"
        return unprocessable_many([(["body", field], str(exc))])
    notes = [str(n) for n in grid.meta.get("import_notes", [])]
    return {
        "name": draft_name,
        "resolution": grid.resolution,
        "origin": [grid.origin[0], grid.origin[1]],
        "cells": [grid.cols, grid.rows],
        "grid": grid_rle(grid),
        "meta": _plain_meta(grid.meta),
        "notes": notes,
        "problems": [_problem_out(p) for p in _problems(grid)],
    }


@router.post("/maps/validate", tags=["editor"], max_body_size=MAX_BODY_BYTES, responses={422: {}})
def validate_map(body: Annotated[MapValidate, Body()], maps: MapsDep) -> Any:
    """Every problem (errors block a save) and warning of a draft; saves nothing."""
    try:
        grid = draft_grid(body, body.name or "draft")
    except Unprocessable as exc:
        problems = [{"loc": loc, "msg": msg, "severity": "error"} for loc, msg in exc.errors]
    else:
        problems = [_problem_out(p) for p in _problems(grid)]
    if body.name is not None:
        problems[:0] = _name_problems(maps, body.name)
    errors = [p for p in problems if p["severity"] == "error"]
    message = "; ".join(f"{'.'.join(map(str, p['loc'][1:]))}: {p['msg']}" for p in errors)
    return {"ok": not errors, "problems": problems, "message": message}


def _name_problems(maps: Any, name: str) -> list[dict[str, Any]]:
    if not maps.valid_name(name):
        msg = (
            f"map name {name!r} is not allowed: use 1-64 letters, digits, '_' or '-', "
            "starting with a letter or digit (no dots, slashes or spaces)"
        )
        return [{"loc": ["body", "name"], "msg": msg, "severity": "error"}]
    if name in maps.builtin_names():
        msg = f"'{name}' is a built-in map: save your copy under another name"
        return [{"loc": ["body", "name"], "msg": msg, "severity": "error"}]
    other = maps.case_clash(name)
    if other is not None:
        msg = f"map name '{name}' differs from the existing map '{other}' only in letter case: choose another name"
        return [{"loc": ["body", "name"], "msg": msg, "severity": "error"}]
    if name in maps.user_names():
        msg = f"a user map '{name}' exists: saving replaces it (after you confirm) and keeps the old one as a version"
        return [{"loc": ["body", "name"], "msg": msg, "severity": "warning"}]
    return []


@router.put(
    "/maps/{name}",
    tags=["editor"],
    status_code=201,
    max_body_size=MAX_BODY_BYTES,
    responses={
        200: {"description": "replaced (the old map kept as a version)"},
        403: {},
        409: {},
        422: {},
    },
)
def save_map(name: str, body: Annotated[MapSave, Body()], maps: MapsDep, store: StoreDep) -> Any:
    """Save a drawn map as a user map (ROS map_server YAML + PGM), usable at once by every
    run kind and ``soda`` command. Built-in maps are never replaced (403); an existing
    user map only with ``overwrite`` (else 409), and its old version is kept."""
    if not maps.valid_name(name):
        return unprocessable_many([(["path", "name"], _name_problems(maps, name)[0]["msg"])])
    if name in maps.builtin_names():
        return error_response(
            403,
            f"'{name}' is a built-in map: it cannot be replaced; save your copy under another name",
        )
    # The content first: a map that cannot be saved should not ask to replace another.
    try:
        grid = draft_grid(body, name)
    except Unprocessable as exc:
        return unprocessable_many(exc.errors)
    problems = _problems(grid)
    bad = map_checks.errors(problems)
    if bad:
        return unprocessable_many([(_body_loc(p.loc), p.msg) for p in bad])
    exists = name in maps.user_names()
    if exists and not body.overwrite:
        return error_response(
            409,
            f"a user map '{name}' exists already: confirm to overwrite it (send overwrite: true); the old one is kept as a version",
        )
    if exists:
        busy = store.runs_using_map(name, ("queued", "running", "paused"))
        if busy:
            return error_response(
                409,
                f"map {name!r} is in use by run(s) {', '.join(busy)}: stop them first, or save under another name",
            )
    try:
        info = maps.save_grid(name, grid, overwrite=body.overwrite)
    except MapFieldError as exc:
        return unprocessable_many([(["path", exc.field], str(exc))])
    except MapConflict as exc:
        return error_response(exc.status, str(exc))
    except MapError as exc:
        return unprocessable_many([(["body"], str(exc))])
    info["warnings"] = [_problem_out(p) for p in problems if p.severity == "warning"]
    return JSONResponse(info, status_code=200 if info["previous_version"] else 201)


@router.post(
    "/maps/scan", tags=["editor"], max_body_size=MAX_BODY_BYTES, responses={404: {}, 422: {}}
)
def scan_map(body: Annotated[ScanRequest, Body()], maps: MapsDep) -> Any:
    """What the robot's laser reads at a pose (noise off: the exact caster of every run)
    and whether its disc fits there; ``angles`` are world angles in radians."""
    if (body.map is None) == (body.grid is None):
        return unprocessable_many(
            [
                (
                    ["body", "map"],
                    "give either a saved map's name ('map') or a draft ('grid' + 'resolution')",
                )
            ]
        )
    if body.map is not None:
        try:
            grid = maps.load(body.map)
        except KeyError:
            return error_response(404, f"no map named {body.map!r} (GET /api/maps lists them)")
        except MapError as exc:
            return unprocessable_many(
                [(["body", "map"], f"map {body.map!r} cannot be read: {exc}")]
            )
    else:
        if body.resolution is None:
            return unprocessable_many([(["body", "resolution"], "field required with a 'grid'")])
        draft = MapDraft(grid=body.grid, resolution=body.resolution, origin=body.origin)  # type: ignore[arg-type]
        try:
            grid = draft_grid(draft)
        except Unprocessable as exc:
            return unprocessable_many(exc.errors)
    pose = (
        body.pose
        if isinstance(body.pose, Pose)
        else Pose(x=body.pose[0], y=body.pose[1], theta_deg=body.pose[2])
    )
    x, y = pose.x, pose.y
    if not grid.contains(x, y):
        xmin, xmax, ymin, ymax = grid.extent
        return unprocessable_many(
            [
                (
                    ["body", "pose"],
                    f"({x:g}, {y:g}) is outside the map (x in [{xmin:g}, {xmax:g}), y in [{ymin:g}, {ymax:g}))",
                )
            ]
        )
    radius = body.robot_radius_m or map_checks.robot_radius(grid.meta)
    return scan(grid, pose, radius, _geometries.get(grid))


@router.get("/maps/{name}/versions", tags=["editor"], responses={404: {}})
def map_versions(name: str, maps: MapsDep) -> Any:
    """The kept versions of a user map, oldest first (each overwrite keeps one)."""
    kept = maps.versions(name)
    if not kept and maps.resolve(name) is None:
        return error_response(404, f"no map named {name!r} (GET /api/maps lists them)")
    return {
        "name": name,
        "versions": [
            {
                "version": v["version"],
                "saved": _iso(v["saved"]),
                "download": f"/api/maps/{name}/download?version={v['version']}",
            }
            for v in kept
        ],
    }


@router.get(
    "/maps/{name}/download",
    tags=["editor"],
    response_class=Response,
    responses={200: {"content": {"application/zip": {}}}, 404: {}},
)
def download_map(
    name: str,
    maps: MapsDep,
    version: Annotated[int | None, Query(ge=1, le=10**9, description="a kept version")] = None,
) -> Response:
    """The map in ROS map_server form, zipped: NAME.yaml + NAME.pgm (``map_server`` and
    ``soda --map NAME.yaml`` read it as is)."""
    files = maps.files(name, version)
    if files is None:
        what = f"version {version} of map {name!r}" if version else f"map {name!r}"
        return error_response(404, f"no {what} (GET /api/maps/{name}/versions lists the kept ones)")
    stem = name if version is None else f"{name}-v{version}"
    data = map_zip(*files, stem)
    return Response(
        data,
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="{stem}.zip"'},
    )
