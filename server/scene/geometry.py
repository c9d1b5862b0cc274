"""The scene's geometry: pure functions from poses, scans, masks and extents to arrays.

Arrays in, float32 / uint32 arrays out, no viser: what ``soda_lab.scene.scene.LabScene``
draws (beam fans, meshes of merged wall rectangles, polar plots of prototypes, the gallery's
layout beside the map, the top-down camera that frames them) and what it precomputes in
the caller's thread (``MapGeometry``, ``Gallery``). Beam i of n lies at -90 deg + i *
180/(n-1) deg in the robot frame (beam 0 on the robot's right), as ``soda.sim.laser``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from soda.sim.grid import OCCUPIED, UNKNOWN, OccupancyGrid

WALL_HEIGHT_M = 0.3
TOP_DOWN_TOLERANCE = 0.02  # rad: a camera further than this from straight down is turned back


def yaw_wxyz(theta: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``theta`` radians about +z."""
    return np.array([math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)])


def beam_angles(n: int) -> np.ndarray:
    """Beam i's angle in the robot frame: -90 deg + i * 180/(n-1) deg (beam 0 on the right)."""
    return np.linspace(-math.pi / 2, math.pi / 2, n) if n > 1 else np.zeros(n)


def laser_segments(ranges: np.ndarray, z: float = 0.06) -> np.ndarray:
    """(n, 2, 3) float32 segments from the robot's centre to each beam's end, robot frame."""
    r = np.asarray(ranges, dtype=np.float64)
    a = beam_angles(r.shape[0])
    seg = np.zeros((r.shape[0], 2, 3), dtype=np.float32)
    seg[:, :, 2] = z
    seg[:, 1, 0] = r * np.cos(a)
    seg[:, 1, 1] = r * np.sin(a)
    return seg


def laser_fan(x: float, y: float, theta: float, ranges: np.ndarray, z: float = 0.06) -> np.ndarray:
    """(n, 2, 3) float32 beam segments in the world frame, from the pose (x, y, theta)."""
    seg = laser_segments(ranges, z).astype(np.float64)
    c, s = math.cos(theta), math.sin(theta)
    px, py = seg[..., 0].copy(), seg[..., 1].copy()
    seg[..., 0] = x + c * px - s * py
    seg[..., 1] = y + s * px + c * py
    return seg.astype(np.float32)


def is_top_down(position: Any, look_at: Any) -> bool:
    """Whether a camera at ``position`` looking at ``look_at`` looks (nearly) straight down."""
    v = np.asarray(look_at, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    n = float(np.linalg.norm(v))
    return n > 0 and math.acos(max(-1.0, min(1.0, -v[2] / n))) <= TOP_DOWN_TOLERANCE


def polar_polygon(values: np.ndarray, radius: float, z: float = 0.0) -> np.ndarray:
    """(n-1, 2, 3) float32 segments joining the beam ends of a scan-like vector.

    ``values`` is scaled so its largest entry reaches ``radius`` (a prototype's shape, not
    its metres, is what the eye compares).
    """
    v = np.asarray(values, dtype=np.float64)
    peak = float(np.max(np.abs(v))) if v.size else 0.0
    v = v * (radius / peak) if peak > 0 else v
    a = beam_angles(v.shape[0])
    pts = np.stack([v * np.cos(a), v * np.sin(a), np.full_like(v, z)], axis=1)
    return np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)


def occupied_rectangles(mask: np.ndarray) -> np.ndarray:
    """Cover ``mask`` (rows, cols) with disjoint rectangles: (R, 4) int [row0, row1, col0, col1).

    Row runs first, then identical runs in consecutive rows merge upwards; clean maps give
    a handful of rectangles, SLAM maps a few thousand (a mesh of 10 triangles each).
    """
    m = np.asarray(mask, dtype=bool)
    rows, cols = m.shape
    padded = np.zeros((rows, cols + 2), dtype=np.int8)
    padded[:, 1:-1] = m
    diff = np.diff(padded, axis=1)
    starts = np.argwhere(diff == 1)
    stops = np.argwhere(diff == -1)
    open_: dict[tuple[int, int], int] = {}  # (c0, c1) -> row0 of a rectangle still growing
    out: list[tuple[int, int, int, int]] = []
    by_row: dict[int, list[tuple[int, int]]] = {}
    for (r, s), (_, e) in zip(starts, stops, strict=True):
        by_row.setdefault(int(r), []).append((int(s), int(e)))
    for r in range(rows + 1):
        runs = set(by_row.get(r, ()))
        for key in [k for k in open_ if k not in runs]:
            out.append((open_.pop(key), r, key[0], key[1]))
        for key in runs:
            open_.setdefault(key, r)
    return np.asarray(out, dtype=np.int64).reshape(-1, 4)


def boxes_mesh(
    rects: np.ndarray, z0: float, z1: float, sides: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """One mesh of axis-aligned boxes. ``rects`` (R, 4) = x0, x1, y0, y1 in metres.

    Returns float32 vertices (8R, 3) and uint32 faces (10R or 2R, 3): top and, with
    ``sides``, four walls (the bottom is never seen from above).
    """
    r = np.asarray(rects, dtype=np.float64).reshape(-1, 4)
    x0, x1, y0, y1 = r[:, 0], r[:, 1], r[:, 2], r[:, 3]
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    verts = np.empty((r.shape[0], 8, 3), dtype=np.float32)
    for k, (x, y) in enumerate(corners):
        verts[:, k] = np.stack([x, y, np.full_like(x, z0)], axis=1)
        verts[:, k + 4] = np.stack([x, y, np.full_like(x, z1)], axis=1)
    tri = [(4, 5, 6), (4, 6, 7)]  # top, counter-clockwise seen from above
    if sides:
        tri += [(0, 1, 5), (0, 5, 4), (1, 2, 6), (1, 6, 5)]
        tri += [(2, 3, 7), (2, 7, 6), (3, 0, 4), (3, 4, 7)]
    base = (np.arange(r.shape[0], dtype=np.uint32) * 8)[:, None, None]
    faces = (np.asarray(tri, dtype=np.uint32)[None] + base).reshape(-1, 3)
    return verts.reshape(-1, 3), faces


def grid_rect_mesh(
    grid: OccupancyGrid, mask: np.ndarray, z0: float, z1: float, sides: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """``boxes_mesh`` of the merged rectangles of ``mask``, in world metres."""
    rc = occupied_rectangles(mask)
    ox, oy = grid.origin
    res = grid.resolution
    rects = np.stack(
        [ox + rc[:, 2] * res, ox + rc[:, 3] * res, oy + rc[:, 0] * res, oy + rc[:, 1] * res],
        axis=1,
    )
    return boxes_mesh(rects, z0, z1, sides)


def disc_mesh(radius: float, z0: float, z1: float, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A flat cylinder (prism over an n-gon) centred on the origin."""
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    verts = np.concatenate(
        [
            np.column_stack([ring, np.full(n, z0)]),
            np.column_stack([ring, np.full(n, z1)]),
            [[0.0, 0.0, z1]],
        ]
    ).astype(np.float32)
    top = [(2 * n, n + i, n + (i + 1) % n) for i in range(n)]
    side = [(i, (i + 1) % n, n + (i + 1) % n) for i in range(n)]
    side += [(i, n + (i + 1) % n, n + i) for i in range(n)]
    return verts, np.asarray(top + side, dtype=np.uint32)


def segment_colours(rgb: tuple[int, int, int], n: int) -> np.ndarray:
    """(n, 2, 3) uint8: one colour for every end of n line segments."""
    return np.broadcast_to(np.array(rgb, np.uint8), (n, 2, 3)).copy()


def square_outlines(centres: np.ndarray, half: float, z: float) -> np.ndarray:
    """(4k, 2, 3) float32 segments: a square of side 2*half around each centre (k, 2)."""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    off = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64) * half
    corners = c[:, None, :] + off[None]  # (k, 4, 2)
    nxt = np.roll(corners, -1, axis=1)
    seg = np.stack([corners, nxt], axis=2).reshape(-1, 2, 2)
    return np.concatenate([seg, np.full((*seg.shape[:2], 1), z)], axis=2).astype(np.float32)


def gallery_box(extent: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of the region the prototype gallery fills beside the map.

    A band below a wide map (width >= height), a column right of a tall one, 45 % of the
    map's short side deep, so map and gallery together stay close to square on screen.
    """
    xmin, xmax, ymin, ymax = extent
    w, h = xmax - xmin, ymax - ymin
    if w >= h:
        gap = 0.12 * h
        return xmin, xmax, ymin - gap - 0.45 * h, ymin - gap
    gap = 0.08 * w
    return xmax + gap, xmax + gap + 0.45 * w, ymin, ymax


@dataclass(frozen=True)
class GalleryLayout:
    """Where each prototype's polar plot sits: n square cells packed in ``gallery_box``."""

    centres: np.ndarray  # (n, 2) cell centres, m
    cell: float  # cell side, m
    title_xy: tuple[float, float]  # the title's anchor (bottom-left), just above the box


def gallery_layout(n: int, extent: tuple[float, float, float, float]) -> GalleryLayout:
    """Row-major cells, as large as lets all ``n`` fit in the gallery's box."""
    x0, x1, y0, y1 = gallery_box(extent)
    bw, bh = x1 - x0, y1 - y0
    cell = min(bh, bw, math.sqrt(bw * bh / max(n, 1)))
    while int(bw // cell) * int(bh // cell) < n:
        cell *= 0.97
    cols = max(1, int(bw // cell))
    idx = np.arange(n)
    centres = np.stack(
        [x0 + (idx % cols + 0.5) * cell, y1 - (idx // cols + 0.5) * cell], axis=1
    ).reshape(-1, 2)
    return GalleryLayout(centres, cell, (x0, y1 + 0.02 * bh))


def scene_frame(
    extent: tuple[float, float, float, float], aspect: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Top-down camera (position, look_at) framing the map and its gallery.

    ``aspect`` is the canvas's width / height; the vertical field of view is viser's
    default 75 deg. The camera sits a hair south of straight overhead so the orbit controls
    keep +z up (and the map's north at the top of the screen).
    """
    gx0, gx1, gy0, gy1 = gallery_box(extent)
    xmin, xmax = min(extent[0], gx0), max(extent[1], gx1)
    ymin, ymax = min(extent[2], gy0), max(extent[3], gy1)
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    t = math.tan(math.radians(75.0) / 2)
    a = aspect if math.isfinite(aspect) and aspect > 0.1 else 1.0
    height = 1.15 * max((ymax - ymin) / 2 / t, (xmax - xmin) / 2 / (t * a))
    return np.array([cx, cy - 1e-3 * height, height]), np.array([cx, cy, 0.0])


@dataclass(frozen=True)
class MapGeometry:
    """Everything ``set_map`` precomputes in the caller's thread."""

    name: str
    extent: tuple[float, float, float, float]
    walls: tuple[np.ndarray, np.ndarray]
    unknown: tuple[np.ndarray, np.ndarray] | None
    targets: dict[str, tuple[float, float]]
    start_arrows: np.ndarray  # (k, 2, 3)
    robot_radius: float


NO_MAP = MapGeometry(
    "",
    (0.0, 10.0, 0.0, 6.0),
    (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)),
    None,
    {},
    np.zeros((0, 2, 3), np.float32),
    0.2,
)
"""The extent galleries and overlays are laid out beside before a map is drawn."""


@dataclass(frozen=True)
class Gallery:
    """The prototype gallery ``set_prototypes`` lays out in the caller's thread."""

    weights: np.ndarray  # (n, d)
    ids: tuple[int, ...]
    run_id: str | None  # the run whose GNG this is (None: any)
    extent: tuple[float, float, float, float]  # of the map it was laid out beside
    layout: GalleryLayout
    plots: np.ndarray  # (n * (d-1), 2, 3)


def gallery(
    weights: np.ndarray, ids: Sequence[int], run_id: str | None, extent: tuple[float, ...]
) -> Gallery:
    layout = gallery_layout(weights.shape[0], extent)  # type: ignore[arg-type]
    plots = [
        polar_polygon(weights[i], 0.42 * layout.cell)
        + np.array([*layout.centres[i], 0.02], dtype=np.float32)
        for i in range(weights.shape[0])
    ]
    return Gallery(
        weights=weights,
        ids=tuple(int(i) for i in ids),
        run_id=run_id,
        extent=tuple(extent),  # type: ignore[arg-type]
        layout=layout,
        plots=np.concatenate(plots) if plots else np.zeros((0, 2, 3), np.float32),
    )


def map_geometry(grid: OccupancyGrid) -> MapGeometry:
    walls = grid_rect_mesh(grid, grid.cells == OCCUPIED, 0.0, WALL_HEIGHT_M)
    unknown = None
    if (grid.cells == UNKNOWN).any():
        unknown = grid_rect_mesh(grid, grid.cells == UNKNOWN, 0.0, 0.01, sides=False)
    targets = {
        str(k): (float(v[0]), float(v[1])) for k, v in (grid.meta.get("targets") or {}).items()
    }
    arrows: list[list[list[float]]] = []
    for x, y, th_deg in (list(v)[:3] for v in (grid.meta.get("starts") or {}).values()):
        th = math.radians(float(th_deg))
        tip = (x + 0.45 * math.cos(th), y + 0.45 * math.sin(th))
        arrows.append([[x, y, 0.03], [tip[0], tip[1], 0.03]])
        for side in (-1, 1):
            b = th + math.pi + side * 0.5
            arrows.append(
                [
                    [tip[0], tip[1], 0.03],
                    [tip[0] + 0.15 * math.cos(b), tip[1] + 0.15 * math.sin(b), 0.03],
                ]
            )
    return MapGeometry(
        name=grid.name,
        extent=grid.extent,
        walls=walls,
        unknown=unknown,
        targets=targets,
        start_arrows=np.asarray(arrows, dtype=np.float32).reshape(-1, 2, 3),
        robot_radius=float(grid.meta.get("robot_radius_m", 0.2)),
    )
