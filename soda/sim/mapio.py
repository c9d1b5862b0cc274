"""Reading and writing maps in the formats robotics people already use.

Everything goes through :func:`load_map`, which takes a built-in map name (``maps/NAME.yaml``)
or a path and returns an :class:`~soda.sim.grid.OccupancyGrid`. The formats and the rules used
to turn each into FREE / OCCUPIED / UNKNOWN cells:

ROS ``map_server`` (``.yaml``/``.yml``: an image plus YAML)
    ``image``: path of a PGM/PNG relative to the YAML file; ``resolution``: metres per pixel;
    ``origin: [x, y, yaw]``: pose of the lower-left pixel (yaw must be 0 here);
    ``negate``: 0 or 1; ``occupied_thresh``, ``free_thresh``: probabilities in [0, 1].
    A pixel of value v (first channel) has occupancy ``p = (255 - v) / 255`` (``v / 255`` when
    ``negate`` is 1); ``p > occupied_thresh`` is OCCUPIED, ``p < free_thresh`` is FREE, anything
    between is UNKNOWN. The project keeps its own metadata (targets, start poses, corridor
    widths, motor basis) under a ``soda:`` key, which ``map_server`` ignores.

Bare image (``.pgm``, ``.png``, ...)
    As ROS with the default thresholds (0.65, 0.196), ``negate`` 0 and origin (0, 0); the
    caller must give the resolution, which an image does not carry.

Stage world (``.world``)
    The floorplan model's ``bitmap``, ``size [w h (z)]`` and ``pose [x y z yaw_deg]``. A pixel
    whose first channel is ``<= 127`` is an obstacle, anything else is free (Stage has no
    unknown). The bounding box of the obstacle pixels is stretched to ``size`` metres, so the
    two axes have scales ``s_x = w / bbox_cols`` and ``s_y = h / bbox_rows`` that may differ;
    the grid is resampled (nearest neighbour) to square cells of ``min(s_x, s_y)`` so that no
    obstacle pixel is lost, centred on the pose's (x, y) and rotated by its yaw (multiples of
    90 degrees only). ``boundary 1`` (Stage's default for ``floorplan``, from ``map.inc``)
    walls the outer ring of cells, as Stage boxes the bitmap in.

Vector map (``.vectormap.txt``, lines ``x1,y1,x2,y2`` in metres)
    Each wall segment is sampled at least twice per cell and every cell a sample falls in is
    OCCUPIED (plus one cell at each diagonal step, so walls stay 4-connected and the laser
    cannot slip between two cells that touch only at a corner); all else is FREE. The grid
    spans the segments' bounding box plus a 0.5 m margin.

After loading, ``load_map`` applies, in this order: ``unknown_as_wall`` (UNKNOWN -> OCCUPIED),
``close_gaps_m`` (morphological closing of OCCUPIED with a disc of radius r: mends holes up
to about r wide in SLAM walls, and also fills any free strip narrower than about 2r) and
``thicken_m`` (dilation of OCCUPIED by a disc of radius r: 1-pixel CAD walls). A disc of
radius r is the cells whose centres lie within ``r / resolution + 1/2`` cells of its centre:
the half cell rounds off the one-cell tips a digital disc of whole radius has, through which
the closing's disc would poke into every gap and close none. A map with no FREE cell left is
refused.

Saved maps use the standard trinary values: 254 free, 0 occupied, 205 unknown.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from soda.sim.grid import FREE, OCCUPIED, UNKNOWN, MapError, OccupancyGrid

ROS_FREE_PIXEL = 254
ROS_OCCUPIED_PIXEL = 0
ROS_UNKNOWN_PIXEL = 205
ROS_OCCUPIED_THRESH = 0.65
ROS_FREE_THRESH = 0.196

STAGE_DARK_MAX = 127  # Stage: a pixel is an obstacle when its first channel is <= 127
VECTORMAP_RESOLUTION = 0.05  # m per cell when the caller gives none
VECTORMAP_MARGIN_M = 0.5

# Sanity limits: anything beyond these is a unit mistake or a file that is not a floor map.
MAX_CELLS = 25_000_000
MAX_SIDE_M = 2000.0
MIN_RESOLUTION = 0.001
MAX_RESOLUTION = 10.0

MAX_YAML_BYTES = 1024 * 1024
"""Largest map YAML read or written (a floor's YAML with every start and target is a few kB)."""
MAX_YAML_DEPTH = 32
"""Deepest nesting of mappings and lists accepted in a map YAML."""

IMAGE_SUFFIXES = (".pgm", ".png", ".ppm", ".pbm", ".bmp", ".gif", ".jpg", ".jpeg", ".tif", ".tiff")
VECTORMAP_SUFFIX = ".vectormap.txt"


# -- built-in maps ----------------------------------------------------------------------


def maps_dir() -> Path:
    """The folder of built-in maps: ``$SODA_MAPS_DIR``; else, installed from a wheel, the
    package data ``soda/_maps`` (the repository's ``maps/`` shipped as ``soda._maps``,
    ``pyproject.toml``); else, in a checkout (editable or on ``PYTHONPATH``), ``maps/``
    beside the ``soda`` folder."""
    env = os.environ.get("SODA_MAPS_DIR")
    if env:
        return Path(env)
    import soda

    package = Path(soda.__file__).resolve().parent
    installed = package / "_maps"
    return installed if installed.is_dir() else package.parent / "maps"


def builtin_map_names() -> list[str]:
    """Sorted names of the built-in maps (the stems of ``maps_dir()/*.yaml``)."""
    folder = maps_dir()
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.yaml"))


def user_maps_dir() -> Path:
    """Where the lab keeps user maps (saved in its editor or uploaded): ``$SODA_DATA/maps``,
    ``./soda-data/maps`` by default (``soda serve --data DIR`` keeps them in ``DIR/maps``)."""
    return Path(os.environ.get("SODA_DATA") or "soda-data") / "maps"


def user_map_names() -> list[str]:
    """Sorted names of the user maps in :func:`user_maps_dir` that are not built-in names."""
    folder = user_maps_dir()
    if not folder.is_dir():
        return []
    builtin = set(builtin_map_names())
    return sorted(p.stem for p in folder.glob("*.yaml") if p.stem not in builtin)


# -- the entry point ----------------------------------------------------------------------


def load_map(
    spec: str | Path,
    *,
    resolution: float | None = None,
    unknown_as_wall: bool = False,
    thicken_m: float = 0.0,
    close_gaps_m: float = 0.0,
    name: str | None = None,
    stage_bitmap: str | Path | None = None,
) -> OccupancyGrid:
    """Load a built-in map by name, or a ROS YAML, image, Stage world or vector map by path.

    Args:
        spec: a built-in name (see :func:`builtin_map_names`) or a file path. A string
            without a suffix or a path separator is taken as a built-in name.
        resolution: metres per cell. Required for a bare image; for a Stage world it
            replaces the default ``min(s_x, s_y)``; for a vector map it defaults to 0.05.
            Ignored (with a note) for a ROS YAML, which states its own.
        unknown_as_wall: turn UNKNOWN cells into OCCUPIED ones (so the laser stops there).
        close_gaps_m: radius (m) of the disc used to close small holes in the walls.
        thicken_m: radius (m) by which walls are dilated.
        name: ``meta["name"]``; default: the built-in name or the file's stem.
        stage_bitmap: for a Stage world, the image read as its floorplan's bitmap whatever
            path the world names (an upload: no other file is ever opened).

    The three options apply in the order unknown_as_wall, close_gaps_m, thicken_m (see
    :func:`apply_load_options`); a map left without a FREE cell is refused.

    ``meta["source"]`` is the path loaded, ``meta["load_options"]`` the options above and
    ``meta["import_notes"]`` (when present) what the importer assumed or ignored.

    Raises:
        MapError: with a message naming the file and the problem.
    """
    if resolution is not None:
        resolution = _option_float("resolution", resolution, positive=True)
    close_gaps_m = _option_float("close_gaps_m", close_gaps_m)
    thicken_m = _option_float("thicken_m", thicken_m)
    path, builtin = _resolve_spec(spec)
    fmt = _map_format(path)
    if stage_bitmap is not None and fmt != "stage":
        raise MapError(f"stage_bitmap is only for a Stage world, not for {path}")
    if fmt == "ros":
        grid = load_ros(path)
        if resolution is not None and resolution != grid.resolution:
            _note(grid, f"resolution={resolution} ignored: the YAML states {grid.resolution} m")
    elif fmt == "image":
        if resolution is None:
            raise MapError(
                f"map image {path} carries no scale: pass its resolution in metres per pixel "
                "(--resolution, e.g. 0.05), or load a ROS YAML that states it"
            )
        grid = load_image(path, resolution)
    elif fmt == "stage":
        grid = load_stage_world(path, resolution=resolution, bitmap=stage_bitmap)
    else:
        grid = load_vectormap(path, resolution=resolution or VECTORMAP_RESOLUTION)
    grid = apply_load_options(
        grid, unknown_as_wall=unknown_as_wall, close_gaps_m=close_gaps_m, thicken_m=thicken_m
    )
    grid.meta["load_options"] = {
        "resolution": resolution,
        "unknown_as_wall": bool(unknown_as_wall),
        "close_gaps_m": close_gaps_m,
        "thicken_m": thicken_m,
    }
    if not (grid.cells == FREE).any():
        raise MapError(f"map {path} has no free space: every cell is occupied or unknown")
    grid.meta["name"] = name or builtin or _stem(path)
    grid.meta["source"] = str(path)
    return grid


def apply_load_options(
    grid: OccupancyGrid,
    *,
    unknown_as_wall: bool = False,
    close_gaps_m: float = 0.0,
    thicken_m: float = 0.0,
) -> OccupancyGrid:
    """A copy of ``grid`` with unknown-as-wall, gap closing and thickening applied, in order."""
    from scipy import ndimage

    out = grid.copy()
    cells = out.cells
    if unknown_as_wall:
        cells[cells == UNKNOWN] = OCCUPIED
    if close_gaps_m > 0:
        disc = _disc(close_gaps_m / out.resolution)
        if disc.size == 1:
            _note(out, f"close_gaps_m={close_gaps_m} is under half a cell: no effect")
        else:
            # Pad first: scipy's erosion treats the outside as free, so without room the
            # closing would drop walls along the array's edge instead of keeping them.
            pad = disc.shape[0]
            occ = np.pad(cells == OCCUPIED, pad)
            closed = ndimage.binary_closing(occ, structure=disc)[pad:-pad, pad:-pad]
            cells[closed] = OCCUPIED
    if thicken_m > 0:
        disc = _disc(thicken_m / out.resolution)
        if disc.size == 1:
            _note(out, f"thicken_m={thicken_m} is under half a cell: no effect")
        else:
            cells[ndimage.binary_dilation(cells == OCCUPIED, structure=disc)] = OCCUPIED
    return out


# -- ROS map_server -------------------------------------------------------------------------


def save_ros(grid: OccupancyGrid, yaml_path: str | Path, image_format: str = "pgm") -> Path:
    """Write ``grid`` as ``NAME.yaml`` + ``NAME.pgm`` (or ``.png``); returns the YAML path.

    ``load_ros`` of the result gives back the same cells, resolution, origin and ``meta``
    (``meta`` must be plain YAML data; tuples and numpy values come back as lists and floats).
    """
    from PIL import Image

    yaml_path = Path(yaml_path)
    image_path = yaml_path.with_suffix("." + image_format.lstrip("."))
    pixels = np.full(grid.cells.shape, ROS_FREE_PIXEL, dtype=np.uint8)
    pixels[grid.cells == OCCUPIED] = ROS_OCCUPIED_PIXEL
    pixels[grid.cells == UNKNOWN] = ROS_UNKNOWN_PIXEL
    doc: dict[str, Any] = {
        "image": image_path.name,
        "resolution": grid.resolution,
        "origin": [grid.origin[0], grid.origin[1], 0.0],
        "negate": 0,
        "occupied_thresh": ROS_OCCUPIED_THRESH,
        "free_thresh": ROS_FREE_THRESH,
        "mode": "trinary",
        # Always written, even empty, so that loading returns exactly this meta.
        "soda": _plain(grid.meta, "meta"),
    }
    text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
    if len(text.encode("utf-8")) > MAX_YAML_BYTES:
        raise MapError(
            f"cannot save {yaml_path.name}: its YAML would be {len(text.encode()):,} bytes "
            f"(at most {MAX_YAML_BYTES:,}); the map's meta is too large"
        )
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(pixels[::-1]).save(image_path)
    yaml_path.write_text(text, encoding="utf-8")
    return yaml_path


def load_ros(yaml_path: str | Path) -> OccupancyGrid:
    """Load a ROS ``map_server`` YAML and its image.

    ``meta`` is the YAML's ``soda:`` mapping when there is one (exactly as saved), else
    ``{"name": <file stem>}``.
    """
    yaml_path = Path(yaml_path)
    where = f"map YAML {yaml_path}"
    with contextlib.suppress(OSError):  # (a missing file is reported by _read_text)
        if yaml_path.stat().st_size > MAX_YAML_BYTES:  # refused before a byte is read
            raise MapError(
                f"{where} is too large for a map YAML: {yaml_path.stat().st_size:,} bytes (at most {MAX_YAML_BYTES:,})"
            )
    doc = load_yaml(_read_text(yaml_path), where)
    if not isinstance(doc, dict):
        raise MapError(f"{where} must be a mapping with 'image' and 'resolution' keys")
    for key in ("image", "resolution"):
        if key not in doc:
            raise MapError(f"{where} has no '{key}' key")
    if not isinstance(doc["image"], str) or not doc["image"].strip():
        raise MapError(f"{where}: 'image' must be a file name, got {doc['image']!r}")
    resolution = doc["resolution"]
    if not _is_number(resolution) or not resolution > 0:
        raise MapError(f"{where}: 'resolution' must be a positive number, got {resolution!r}")
    _check_resolution(float(resolution), where)
    origin = doc.get("origin", [0.0, 0.0, 0.0])
    if (
        not isinstance(origin, list | tuple)
        or len(origin) not in (2, 3)
        or not all(_is_number(v) and math.isfinite(v) for v in origin)
    ):
        raise MapError(f"{where}: 'origin' must be [x, y, yaw] numbers, got {origin!r}")
    if len(origin) == 3 and abs(origin[2]) > 1e-9:
        raise MapError(f"{where}: rotated origins (yaw={origin[2]}) are not supported")
    thresholds = {}
    for key, default in (
        ("occupied_thresh", ROS_OCCUPIED_THRESH),
        ("free_thresh", ROS_FREE_THRESH),
    ):
        value = doc.get(key, default)
        if not _is_number(value) or not 0.0 <= value <= 1.0:
            raise MapError(f"{where}: '{key}' must be a number in [0, 1], got {value!r}")
        thresholds[key] = float(value)
    if thresholds["free_thresh"] > thresholds["occupied_thresh"]:
        raise MapError(f"{where}: 'free_thresh' exceeds 'occupied_thresh'")
    negate = doc.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise MapError(f"{where}: 'negate' must be 0 or 1, got {negate!r}")
    soda_meta = doc.get("soda")
    if "soda" in doc and not isinstance(soda_meta, dict):
        raise MapError(f"{where}: 'soda' must be a mapping, got {type(soda_meta).__name__}")
    image_path = Path(doc["image"])
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    try:
        pixels = read_image(image_path)
    except MapError as exc:
        raise MapError(f"{where}: {exc}") from None
    cells = pixels_to_cells(pixels, bool(negate), **thresholds)
    meta = dict(soda_meta) if isinstance(soda_meta, dict) else {"name": yaml_path.stem}
    mode = doc.get("mode", "trinary")
    if mode != "trinary":
        meta.setdefault("import_notes", []).append(
            f"mode {mode!r} read as trinary (this simulator's cells are free/occupied/unknown)"
        )
    return _make_grid(cells, float(resolution), (float(origin[0]), float(origin[1])), meta, where)


class _MapYamlLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` without aliases and with a depth limit (plumbing).

    An alias (``*a``) repeats a node by reference, so a few hundred bytes of nested aliases
    expand to gigabytes once the document is walked or written back (the "billion laughs");
    a map never needs one. Refusing them at composition costs nothing for a plain file."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            mark = self.peek_event().start_mark
            raise yaml.composer.ComposerError(
                None,
                None,
                "aliases (*name) are not allowed in a map YAML: write the value out",
                mark,
            )
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(
                    None, None, f"nested deeper than {MAX_YAML_DEPTH} levels", mark
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def load_yaml(text: str | bytes, where: str) -> Any:
    """A map YAML document: safe types only, no aliases, at most ``MAX_YAML_BYTES`` and
    ``MAX_YAML_DEPTH`` levels. Every place that reads a user's YAML goes through here.

    Raises MapError naming ``where`` and the problem."""
    size = len(text.encode("utf-8") if isinstance(text, str) else text)
    if size > MAX_YAML_BYTES:
        raise MapError(
            f"{where} is too large for a map YAML: {size:,} bytes (at most {MAX_YAML_BYTES:,})"
        )
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError:
            raise MapError(f"{where} is not a text file (it is not UTF-8)") from None
    try:
        return yaml.load(text, Loader=_MapYamlLoader)  # a SafeLoader: plain data only
    except yaml.YAMLError as exc:
        raise MapError(f"{where} is not valid YAML: {exc}") from None
    except RecursionError:
        raise MapError(f"{where} is not valid YAML: nested too deeply") from None


def pixels_to_cells(
    pixels: np.ndarray,
    negate: bool = False,
    occupied_thresh: float = ROS_OCCUPIED_THRESH,
    free_thresh: float = ROS_FREE_THRESH,
) -> np.ndarray:
    """ROS trinary interpretation of an image (row 0 at the top) -> cells (row 0 at the bottom)."""
    v = pixels.astype(np.float64)
    p = v / 255.0 if negate else (255.0 - v) / 255.0
    cells = np.full(pixels.shape, UNKNOWN, dtype=np.uint8)
    cells[p > occupied_thresh] = OCCUPIED
    cells[p < free_thresh] = FREE
    return cells[::-1].copy()


def read_image(path: Path, max_pixels: int = MAX_CELLS) -> np.ndarray:
    """First channel of an image as uint8 (rows, cols), row 0 at the top.

    Raises MapError (never a PIL exception) for a missing, unreadable or oversized file.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as im:
            w, h = im.size
            if w * h > max_pixels:
                raise MapError(
                    f"map image {path} is too large: {w} x {h} pixels (at most {max_pixels:,})"
                )
            if im.mode == "1" or im.mode == "F" or im.mode.startswith("I"):
                band = im.convert("L")
            elif im.mode in ("P", "PA"):
                band = im.convert("RGB").getchannel(0)
            else:
                band = im.getchannel(0)
            arr = np.asarray(band)
    except FileNotFoundError:
        raise MapError(f"map image not found: {path}") from None
    except IsADirectoryError:
        raise MapError(f"map image {path} is a directory, not an image file") from None
    except PermissionError:
        raise MapError(f"map image {path} cannot be read (permission denied)") from None
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as exc:
        raise MapError(f"map image {path} is not a readable PGM/PNG image: {exc}") from None
    return np.ascontiguousarray(arr, dtype=np.uint8)


# -- bare images ----------------------------------------------------------------------------


def load_image(
    path: str | Path,
    resolution: float,
    *,
    negate: bool = False,
    occupied_thresh: float = ROS_OCCUPIED_THRESH,
    free_thresh: float = ROS_FREE_THRESH,
) -> OccupancyGrid:
    """An image without YAML, read as ``map_server`` would with origin (0, 0)."""
    path = Path(path)
    where = f"map image {path}"
    _check_resolution(resolution, where)
    pixels = read_image(path)
    cells = pixels_to_cells(pixels, negate, occupied_thresh, free_thresh)
    notes = [
        f"bare image read with ROS trinary thresholds (occupied p > {occupied_thresh}, "
        f"free p < {free_thresh}, negate {int(negate)}), {resolution} m/pixel, origin (0, 0)"
    ]
    # Editors shift grey levels by one or two (GIMP saved Willow's unknown 205 as 206, which
    # is just free): say so when much of the image reads free or occupied by that margin.
    p = (pixels / 255.0) if negate else (255.0 - pixels) / 255.0
    near_free = (p < free_thresh) & (p > free_thresh - 2.5 / 255.0)
    near_occupied = np.abs(p - occupied_thresh) < 2.5 / 255.0
    for key, thresh, near in (
        ("free", free_thresh, near_free),
        ("occupied", occupied_thresh, near_occupied),
    ):
        if near.mean() > 0.01:
            values = ", ".join(str(v) for v in np.unique(pixels[near])[:5])
            notes.append(
                f"{near.mean():.0%} of the pixels (values {values}) lie within 2 grey levels "
                f"of the {key} threshold {thresh}: check that free/unknown came out as meant "
                "(ROS's unknown is 205)"
            )
    return _make_grid(cells, resolution, (0.0, 0.0), {"import_notes": notes}, where)


# -- Stage worlds ---------------------------------------------------------------------------


def load_stage_world(
    path: str | Path, *, resolution: float | None = None, bitmap: str | Path | None = None
) -> OccupancyGrid:
    """The floorplan of a Stage ``.world`` file (see the module docstring for the rules).

    ``bitmap``, when given, is the image read as the floorplan's bitmap, whatever the world
    names; then no path the world names is opened or even looked at (an uploaded world
    must not read the server's disk).

    ``meta["stage"]`` records the model, bitmap, size, pose and the two pixel scales;
    ``meta["import_notes"]`` what else the file held and was ignored.
    """
    path = Path(path)
    where = f"Stage world {path}"
    world = _parse_stage(_read_text(path), where)
    notes = world.notes
    base = None if bitmap is not None else path.parent
    chosen, lineage, props = _pick_floorplan(world, where, base)
    label = _stage_label(chosen, props)

    named = props["bitmap"]
    if bitmap is not None:
        bitmap_path = Path(bitmap)
    elif not isinstance(named, str) or not named:
        raise MapError(f"{where}: {label} has a bitmap that is not a file name: {named!r}")
    else:
        bitmap_path = Path(named) if Path(named).is_absolute() else path.parent / named
    if not bitmap_path.is_file():
        raise MapError(f"{where}: the bitmap {named!r} of {label} is missing ({bitmap_path})")
    try:
        pixels = read_image(bitmap_path)
    except MapError as exc:
        raise MapError(f"{where}: {exc}") from None
    dark = pixels <= STAGE_DARK_MAX
    rows_any, cols_any = np.flatnonzero(dark.any(axis=1)), np.flatnonzero(dark.any(axis=0))
    if rows_any.size == 0:
        raise MapError(f"{where}: the bitmap {bitmap_path} of {label} has no dark pixels")
    dark = dark[rows_any[0] : rows_any[-1] + 1, cols_any[0] : cols_any[-1] + 1]
    bbox_rows, bbox_cols = dark.shape

    size = props.get("size")
    if size is None:
        if resolution is None:
            raise MapError(
                f"{where}: {label} has no 'size [w h]': pass a resolution (--resolution) "
                "in metres per bitmap pixel"
            )
        size_w, size_h = bbox_cols * resolution, bbox_rows * resolution
        notes.append(f"{label} has no size: used {resolution} m per pixel")
    else:
        size_w, size_h = _stage_numbers(size, "size", 2, 3, where)[:2]
        if not (size_w > 0 and size_h > 0):
            raise MapError(f"{where}: {label} 'size' must be positive, got {size!r}")
    if max(size_w, size_h) > MAX_SIDE_M:
        raise MapError(f"{where}: {label} size {size_w} x {size_h} m is too large (side > 2000 m)")
    pose = _stage_numbers(props.get("pose", [0.0, 0.0, 0.0, 0.0]), "pose", 2, 4, where)
    if len(pose) == 4:
        px, py, yaw = pose[0], pose[1], pose[3]
    elif len(pose) == 3:  # Stage 2 syntax: [x y yaw]
        px, py, yaw = pose
        notes.append(f"{label}: 3-value pose read as Stage 2's [x y yaw]")
    else:
        px, py, yaw = pose[0], pose[1], 0.0
    if "pose" not in props:
        notes.append(f"{label} has no pose: centred on (0, 0)")
    quarter_turns = yaw / 90.0
    if abs(quarter_turns - round(quarter_turns)) > 1e-6:
        raise MapError(
            f"{where}: {label} is rotated by {yaw} degrees; only multiples of 90 are supported"
        )
    origin_prop = props.get("origin")
    if isinstance(origin_prop, list) and any(_is_number(v) and v != 0 for v in origin_prop):
        notes.append(f"{label}: model origin {origin_prop} ignored")

    sx, sy = size_w / bbox_cols, size_h / bbox_rows
    res = min(sx, sy) if resolution is None else resolution
    _check_resolution(res, where)
    occ = _stretch_bitmap(dark[::-1], sx, sy, size_w, size_h, res, where)
    boundary = props.get("boundary")
    if boundary is None and "floorplan" in lineage and "floorplan" not in world.defines:
        boundary = 1
        notes.append("floorplan is defined in Stage's map.inc (not read): assumed its 'boundary 1'")
    if boundary not in (None, 0, 0.0, "0"):
        occ[[0, -1], :] = True
        occ[:, [0, -1]] = True
    # The size box (not the grid, which may overshoot it by under a cell) is centred on the
    # pose: the unrotated grid spans [-w/2, -w/2 + cols*res] x [-h/2, -h/2 + rows*res] about
    # it, and its lower-left corner after the turn is the min of the turned corners.
    k = round(quarter_turns) % 4
    cos_k, sin_k = ((1, 0), (0, 1), (-1, 0), (0, -1))[k]
    corners_x = np.array([-size_w / 2, -size_w / 2 + occ.shape[1] * res])
    corners_y = np.array([-size_h / 2, -size_h / 2 + occ.shape[0] * res])
    cx, cy = np.meshgrid(corners_x, corners_y)
    origin = (
        px + float(np.min(cos_k * cx - sin_k * cy)),
        py + float(np.min(sin_k * cx + cos_k * cy)),
    )
    occ = np.rot90(occ, k=-k)  # rows grow with y, so a counter-clockwise turn is rot90(-k)
    cells = np.where(occ, OCCUPIED, FREE).astype(np.uint8)
    notes.insert(
        0,
        f"{label}: dark-pixel box {bbox_cols} x {bbox_rows} px of {bitmap_path.name} stretched "
        f"to {size_w:g} x {size_h:g} m ({sx:.4f} x {sy:.4f} m/px), resampled to square "
        f"{res:.4f} m cells, centred on ({px:g}, {py:g}), rotated {yaw:g} degrees",
    )
    meta = {
        "stage": {
            "world": str(path),
            "model": label,
            "bitmap": str(bitmap_path),
            "size_m": [float(size_w), float(size_h)],
            "pose": [float(px), float(py), float(yaw)],
            "scale_m_per_px": [float(sx), float(sy)],
            "boundary": bool(boundary not in (None, 0, 0.0, "0")),
        },
        "import_notes": notes,
    }
    return _make_grid(cells, res, origin, meta, where)


def _stretch_bitmap(
    dark: np.ndarray, sx: float, sy: float, size_w: float, size_h: float, res: float, where: str
) -> np.ndarray:
    """Resample a (rows, cols) obstacle mask (row 0 at the bottom) with pixel scales sx, sy
    to square cells of ``res`` metres covering ``size_w`` x ``size_h`` metres."""
    n_cols = max(2, math.ceil(size_w / res - 1e-6))
    n_rows = max(2, math.ceil(size_h / res - 1e-6))
    _check_shape(n_rows, n_cols, res, where)
    rows_px, cols_px = dark.shape
    # Nearest neighbour: the pixel under each cell's centre (cells past the size stay free).
    src_c = np.floor((np.arange(n_cols) + 0.5) * res / sx).astype(np.int64)
    src_r = np.floor((np.arange(n_rows) + 0.5) * res / sy).astype(np.int64)
    ok_c, ok_r = src_c < cols_px, src_r < rows_px
    occ = np.zeros((n_rows, n_cols), dtype=bool)
    occ[np.ix_(ok_r, ok_c)] = dark[np.ix_(src_r[ok_r], src_c[ok_c])]
    # And the cell under each dark pixel's centre: a no-op when res <= min(sx, sy), but it
    # keeps thin walls when the caller asks for cells coarser than the pixels.
    rr, cc = np.nonzero(dark)
    occ[
        np.minimum(((rr + 0.5) * sy / res).astype(np.int64), n_rows - 1),
        np.minimum(((cc + 0.5) * sx / res).astype(np.int64), n_cols - 1),
    ] = True
    return occ


# Plumbing: a tolerant reader for Stage's worldfile syntax (comments, `name ( ... )` blocks,
# `define NEW PARENT ( ... )`, `include "file"`, properties with atoms or `[ ... ]` lists).

_STAGE_TOKEN = re.compile(r'\n|#[^\n]*|"[^"\n]*"?|[()\[\]]|[^\s()\[\]"#]+')


@dataclass
class _StageBlock:
    kind: str
    line: int
    props: dict[str, Any] = field(default_factory=dict)
    children: list[_StageBlock] = field(default_factory=list)


@dataclass
class _StageWorld:
    root: _StageBlock
    defines: dict[str, tuple[str, _StageBlock]]
    includes: list[str]
    notes: list[str]


def _parse_stage(text: str, where: str) -> _StageWorld:
    tokens: list[tuple[str, str, int]] = []  # (kind, text, line); kind: word|str|( ) [ ]
    line = 1
    for m in _STAGE_TOKEN.finditer(text):
        tok = m.group()
        if tok == "\n":
            line += 1
        elif tok.startswith("#"):
            continue
        elif tok.startswith('"'):
            tokens.append(("str", tok.strip('"'), line))
        elif tok in "()[]":
            tokens.append((tok, tok, line))
        else:
            tokens.append(("word", tok, line))
    world = _StageWorld(_StageBlock("world", 0), {}, [], [])
    pos = 0

    def atom(tok: tuple[str, str, int]) -> Any:
        if tok[0] == "word":
            try:
                return float(tok[1])
            except ValueError:
                return tok[1]
        return tok[1]

    def parse_list(start_line: int) -> list[Any]:
        nonlocal pos
        values: list[Any] = []
        while pos < len(tokens):
            tok = tokens[pos]
            if tok[0] == "]":
                pos += 1
                return values
            if tok[0] in "()[":
                break
            values.append(atom(tok))
            pos += 1
        world.notes.append(f"line {start_line}: unclosed '[' read up to line {tokens[-1][2]}")
        return values

    def parse_body(block: _StageBlock, depth: int) -> None:
        nonlocal pos
        while pos < len(tokens):
            kind, text_, ln = tokens[pos]
            pos += 1
            if kind == ")":
                if depth > 0:
                    return
                world.notes.append(f"line {ln}: stray ')' ignored")
                continue
            if kind != "word":
                if kind == "[":
                    parse_list(ln)
                world.notes.append(f"line {ln}: stray {text_!r} ignored")
                continue
            nxt = tokens[pos] if pos < len(tokens) else None
            if text_ == "include" and depth == 0 and nxt and nxt[0] in ("str", "word"):
                world.includes.append(nxt[1])
                pos += 1
            elif text_ == "define" and nxt and nxt[0] == "word":
                pos += 1
                parent = "model"
                if pos < len(tokens) and tokens[pos][0] == "word":
                    parent = tokens[pos][1]
                    pos += 1
                body = _StageBlock(parent, ln)
                if pos < len(tokens) and tokens[pos][0] == "(":
                    pos += 1
                    parse_body(body, depth + 1)
                else:
                    world.notes.append(f"line {ln}: 'define {nxt[1]}' without a '(' body")
                world.defines[nxt[1]] = (parent, body)
            elif nxt and nxt[0] == "(":
                pos += 1
                child = _StageBlock(text_, ln)
                parse_body(child, depth + 1)
                block.children.append(child)
            elif nxt and nxt[0] == "[":
                pos += 1
                block.props[text_] = parse_list(ln)
            elif nxt and nxt[0] in ("str", "word"):
                block.props[text_] = atom(nxt)
                pos += 1
            else:
                world.notes.append(f"line {ln}: property {text_!r} has no value")
        if depth > 0:
            world.notes.append(f"line {block.line}: '{block.kind} (' is never closed")

    parse_body(world.root, 0)
    if not world.root.children and not world.defines:
        raise MapError(f"{where} holds no Stage models: is it a Stage .world file?")
    return world


def _lineage(kind: str, defines: dict[str, tuple[str, _StageBlock]]) -> list[str]:
    """``kind`` and the types it is defined from, most derived first."""
    chain = [kind]
    while chain[-1] in defines and defines[chain[-1]][0] not in chain:
        chain.append(defines[chain[-1]][0])
    return chain


def _resolved_props(block: _StageBlock, defines: dict[str, tuple[str, _StageBlock]]) -> dict:
    props: dict[str, Any] = {}
    for kind in reversed(_lineage(block.kind, defines)):
        if kind in defines:
            props.update(defines[kind][1].props)
    props.update(block.props)
    return props


def _stage_label(block: _StageBlock, props: dict) -> str:
    name = props.get("name")
    return f"{block.kind} {name!r}" if name is not None else f"{block.kind} (line {block.line})"


def _pick_floorplan(
    world: _StageWorld, where: str, base: Path | None
) -> tuple[_StageBlock, list[str], dict]:
    """The model to import: the first bitmap model derived from or named ``floorplan``, else
    the first bitmap model. Everything else goes into ``world.notes`` (whether the other
    bitmaps exist under ``base``; nothing is looked up when ``base`` is None)."""
    candidates = []
    for block in world.root.children:
        props = _resolved_props(block, world.defines)
        if "bitmap" in props:
            lineage = _lineage(block.kind, world.defines)
            is_floor = "floorplan" in lineage or props.get("name") == "floorplan"
            candidates.append((not is_floor, block, lineage, props))
    if not candidates:
        raise MapError(f"{where} has no floorplan: no model with a 'bitmap'")
    _, chosen, lineage, props = min(candidates, key=lambda c: c[0])  # min is stable: first wins
    notes = world.notes
    for _, block, _, other in candidates:
        if block is not chosen:
            bitmap = other["bitmap"]
            exists = base is None or (isinstance(bitmap, str) and (base / bitmap).is_file())
            missing = "" if exists else ", file missing"
            notes.append(f"ignored {_stage_label(block, other)} with bitmap {bitmap!r}{missing}")
    others = Counter(b.kind for b in world.root.children if b is not chosen)
    if others:
        listed = ", ".join(f"{n} {k}" for k, n in sorted(others.items()))
        notes.append(f"ignored other models and blocks: {listed}")
    for inc in world.includes:
        notes.append(f"include {inc!r} not read (model libraries are not needed for the map)")
    if world.root.props:
        notes.append("ignored world settings: " + ", ".join(sorted(world.root.props)))
    return chosen, lineage, props


def _stage_numbers(value: Any, key: str, lo: int, hi: int, where: str) -> list[float]:
    if not isinstance(value, list) or not lo <= len(value) <= hi:
        raise MapError(f"{where}: '{key}' must be a list of {lo} to {hi} numbers, got {value!r}")
    if not all(_is_number(v) and math.isfinite(v) for v in value):
        raise MapError(f"{where}: '{key}' must hold numbers, got {value!r}")
    return [float(v) for v in value]


# -- vector maps --------------------------------------------------------------------------


def load_vectormap(
    path: str | Path,
    *,
    resolution: float = VECTORMAP_RESOLUTION,
    margin_m: float = VECTORMAP_MARGIN_M,
) -> OccupancyGrid:
    """Rasterise a ``.vectormap.txt`` (one ``x1,y1,x2,y2`` wall segment per line, metres)."""
    path = Path(path)
    where = f"vector map {path}"
    _check_resolution(resolution, where)
    rows = []
    for ln, raw in enumerate(_read_text(path).splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p for p in re.split(r"[,\s]+", line) if p]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise MapError(f"{where}: line {ln} is not 'x1,y1,x2,y2' in metres: {raw.strip()!r}")
        rows.append(values)
    if not rows:
        raise MapError(f"{where} holds no wall segments")
    seg = np.asarray(rows, dtype=np.float64)  # (n, 4): x1, y1, x2, y2
    xs, ys = seg[:, [0, 2]], seg[:, [1, 3]]
    ox, oy = xs.min() - margin_m, ys.min() - margin_m
    n_cols = max(2, math.ceil((xs.max() + margin_m - ox) / resolution))
    n_rows = max(2, math.ceil((ys.max() + margin_m - oy) / resolution))
    _check_shape(n_rows, n_cols, resolution, where)

    # Samples every res/2 along each segment (both ends included), all segments at once.
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    n = np.maximum(2, np.ceil(length / (resolution / 2)).astype(np.int64) + 1)
    which = np.repeat(np.arange(len(seg)), n)
    first = np.cumsum(n) - n
    t = (np.arange(n.sum()) - first[which]) / (n - 1)[which]
    x = seg[which, 0] + t * (seg[which, 2] - seg[which, 0])
    y = seg[which, 1] + t * (seg[which, 3] - seg[which, 1])
    col = np.clip(np.floor((x - ox) / resolution).astype(np.int64), 0, n_cols - 1)
    row = np.clip(np.floor((y - oy) / resolution).astype(np.int64), 0, n_rows - 1)
    occ = np.zeros((n_rows, n_cols), dtype=bool)
    occ[row, col] = True
    # A diagonal step between consecutive samples of one segment leaves two cells touching at
    # a corner only; fill one of the two side cells so the wall is 4-connected.
    same = which[1:] == which[:-1]
    diag = same & (row[1:] != row[:-1]) & (col[1:] != col[:-1])
    occ[row[:-1][diag], col[1:][diag]] = True
    cells = np.where(occ, OCCUPIED, FREE).astype(np.uint8)
    notes = [
        f"{len(seg)} wall segments rasterised at {resolution} m ({int((length == 0).sum())} of "
        f"zero length), {margin_m} m margin"
    ]
    return _make_grid(cells, resolution, (ox, oy), {"import_notes": notes}, where)


# -- plumbing -------------------------------------------------------------------------------


def _resolve_spec(spec: str | Path) -> tuple[Path, str | None]:
    """(path, built-in name or None). Raises MapError for a missing file or unknown name."""
    if isinstance(spec, str):
        if not spec.strip():
            raise MapError("map name is empty: give a built-in map name or a file path")
        if "/" not in spec and os.sep not in spec and not Path(spec).suffix:
            path = maps_dir() / f"{spec}.yaml"
            if path.is_file():
                return path, spec
            user = user_maps_dir() / f"{spec}.yaml"
            if user.is_file():  # saved in the lab: a name works as for a built-in map
                return user, None
            names = ", ".join(builtin_map_names()) or "none yet"
            mine = ", ".join(user_map_names()) or "none"
            raise MapError(
                f"unknown map {spec!r}: not a built-in map (available: {names}), not a user map "
                f"in {user_maps_dir()} ({mine}) and not a file path with a suffix (.yaml, .world, "
                ".pgm, .png, .vectormap.txt)"
            )
    elif not isinstance(spec, Path):
        raise MapError(f"map spec must be a name or a path, got {type(spec).__name__}")
    path = Path(spec).expanduser()
    if not path.exists():
        raise MapError(f"map file not found: {path}")
    if path.is_dir():
        raise MapError(f"map path {path} is a directory, not a map file")
    return path, None


def _map_format(path: Path) -> str:
    lower = path.name.lower()
    if lower.endswith(VECTORMAP_SUFFIX):
        return "vectormap"
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return "ros"
    if suffix == ".world":
        return "stage"
    if suffix in IMAGE_SUFFIXES:
        return "image"
    raise MapError(
        f"unknown map file extension {suffix or '(none)'!r} for {path}: expected .yaml/.yml "
        f"(ROS map_server), .world (Stage), {VECTORMAP_SUFFIX} or an image "
        f"({', '.join(IMAGE_SUFFIXES)})"
    )


def _stem(path: Path) -> str:
    if path.name.lower().endswith(VECTORMAP_SUFFIX):
        return path.name[: -len(VECTORMAP_SUFFIX)]
    return path.stem


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError(f"map file not found: {path}") from None
    except IsADirectoryError:
        raise MapError(f"map path {path} is a directory, not a map file") from None
    except UnicodeDecodeError:
        raise MapError(f"map file {path} is not a text file (it is not UTF-8)") from None
    except OSError as exc:
        raise MapError(f"map file {path} cannot be read: {exc}") from None


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _option_float(key: str, value: Any, positive: bool = False) -> float:
    if not _is_number(value) or not math.isfinite(value) or value < 0 or (positive and value == 0):
        kind = "a positive" if positive else "a non-negative"
        raise MapError(f"load option {key} must be {kind} number of metres, got {value!r}")
    return float(value)


def _check_resolution(resolution: float, where: str) -> None:
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise MapError(
            f"{where}: resolution {resolution} m per cell is outside "
            f"[{MIN_RESOLUTION}, {MAX_RESOLUTION}] m"
        )


def _check_shape(rows: int, cols: int, resolution: float, where: str) -> None:
    if rows * cols > MAX_CELLS:
        raise MapError(
            f"{where} is too large: {cols} x {rows} cells (at most {MAX_CELLS:,}); "
            "use a coarser resolution"
        )
    if max(rows, cols) * resolution > MAX_SIDE_M:
        raise MapError(
            f"{where} is too large: {cols * resolution:g} x {rows * resolution:g} m "
            f"(a side over {MAX_SIDE_M:g} m); check the resolution's unit"
        )


def _make_grid(
    cells: np.ndarray, resolution: float, origin: tuple[float, float], meta: dict, where: str
) -> OccupancyGrid:
    _check_resolution(resolution, where)
    _check_shape(cells.shape[0], cells.shape[1], resolution, where)
    try:
        return OccupancyGrid(cells, resolution, origin, meta)
    except MapError as exc:
        raise MapError(f"{where}: {exc}") from None


def _note(grid: OccupancyGrid, text: str) -> None:
    grid.meta.setdefault("import_notes", []).append(text)


def _disc(radius_cells: float) -> np.ndarray:
    """Boolean disc of the cell offsets within ``radius_cells + 1/2`` of the centre.

    A single cell when ``radius_cells < 1/2``; a 3 x 3 square from 0.92 to 1.5 cells."""
    reach = radius_cells + 0.5
    r = math.floor(reach + 1e-9)
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    return dx * dx + dy * dy <= reach * reach + 1e-9


def _plain(value: Any, where: str) -> Any:
    """``value`` as plain YAML data (dicts, lists, str, int, float, bool, None)."""
    if isinstance(value, dict):
        return {
            (k if isinstance(k, str | int) else str(k)): _plain(v, where) for k, v in value.items()
        }
    if isinstance(value, list | tuple):
        return [_plain(v, where) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), where)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, str | int | float | bool):
        return value
    raise MapError(f"cannot save {where}: {type(value).__name__} value {value!r} is not YAML data")
