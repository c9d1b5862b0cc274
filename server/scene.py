"""The lab's live 3-D scene: one viser server, one writer thread, batched nodes, fixed names.

What the browser shows (world frame: x east, y north, z up, metres; a top-down camera)::

    /map/floor        one quad under the map's extent
    /map/walls        ONE mesh: the occupied cells merged into maximal rectangles, extruded
    /map/unknown      ONE flat mesh of the unknown cells (SLAM maps)
    /map/targets      one point cloud of grid.meta["targets"], plus one label per target
    /map/starts       one line-segment node: an arrow per start pose in grid.meta["starts"]
    /robot            a frame at the pose (x, y, theta); its children move with it:
      /robot/body     a disc (red while stalled)
      /robot/heading  one segment along the robot's +x
      /robot/laser    the fan: beam i at theta - 90 deg + i * 180/179 deg, length ranges[i]
    /trail/k          a ring of TRAIL_CHUNKS point clouds (only the newest chunk is resent)
    /option           the current option's trajectory, blue for TF, orange for HC
    /dstates          the distinctive states reached so far, one point cloud
    /winner           the winner's prototype as a polar line plot beside the robot
    /gallery/...      every GNG prototype as a small polar plot (below a wide map, right of a
                      tall one); yellow boxes mark the Top-n units, a red one the winner

Threads (the measured viser facts in ARCHITECTURE.md decide this): ``update(snapshot)`` only
stores the newest snapshot under a lock (latest wins, never blocks the caller); ONE writer
thread applies it at most ``max_hz`` times a second inside ``server.atomic()``, assigning
only what changed. ``set_map`` and ``set_prototypes`` compute their arrays in the caller's
thread and hand them to the same writer. GUI callbacks only enqueue a command; a small
dispatcher thread passes it to ``on_control(run_id, command, value)``.

The snapshot contract (pushed by the run manager)::

    {"run_id": str, "kind": str, "map": str, "steps": int, "episodes": int,
     "pose": [x, y, theta_rad], "ranges": [180 floats], "stall": bool,
     "winner": int | None, "top_n": [ids], "gng": {"units", "edges", "error"} | None,
     "curves": None | {"x": [...], "episode_length": [...], "reward": [...]},
     "option": None | {"kind": "TF" | "HC", "poses": [[x, y], ...]},
     "dstates": [[x, y], ...]}
"""

from __future__ import annotations

import contextlib
import io
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from server.security import relay_only, relay_secret
from soda.sim.grid import OCCUPIED, UNKNOWN, OccupancyGrid

ControlCallback = Callable[[str, str, Any], None]
"""``on_control(run_id, command, value)``: command is pause|resume|step|stop|speed."""

SPEEDS = ("x1", "x10", "max")
"""Speed buttons; the label is the value passed to ``on_control(run_id, "speed", value)``
(the REST API's ``{"speed": "x1" | "x10" | "max"}``)."""

COMMANDS = ("pause", "resume", "step", "stop")

WALL_HEIGHT_M = 0.3
WINNER_RADIUS = 0.9  # m, the winner's polar plot beside the robot
TRAIL_CHUNKS = 8  # fixed node names /trail/0 .. /trail/7
TRAIL_CHUNK_POINTS = 250  # so the trail holds the last 2000 distinct positions
TRAIL_MIN_STEP_M = 0.02  # a new trail point only after the robot moved this far
PANEL_PX = 325  # width of viser's docked control panel ("medium"), CSS pixels
STATUS_HZ = 4.0  # the text panel changes at most this often
CURVES_HZ = 2.0  # the uPlot curves are resent at most this often

# Colours (RGB 0-255).
FLOOR = (246, 246, 242)
WALL = (70, 76, 88)
UNKNOWN_COLOUR = (190, 190, 190)
TARGET = (40, 160, 70)
START = (40, 110, 200)
ROBOT = (30, 90, 200)
ROBOT_STALLED = (220, 40, 40)
LASER = (240, 120, 90)
TRAIL = (120, 150, 220)
OPTION_COLOURS = {"TF": (30, 120, 230), "HC": (240, 140, 20)}
DSTATE = (200, 40, 170)
DSTATES_SHOWN = 100  # the newest distinctive states drawn (thousands would flood the corridors)
PROTO = (60, 60, 60)
WINNER = (220, 40, 40)
TOP_N = (245, 190, 0)


# -- pure geometry (arrays in, arrays out) -----------------------------------------------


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
class _MapGeometry:
    """Everything ``set_map`` precomputes in the caller's thread."""

    name: str
    extent: tuple[float, float, float, float]
    walls: tuple[np.ndarray, np.ndarray]
    unknown: tuple[np.ndarray, np.ndarray] | None
    targets: dict[str, tuple[float, float]]
    start_arrows: np.ndarray  # (k, 2, 3)
    robot_radius: float


@dataclass(frozen=True)
class _Gallery:
    weights: np.ndarray  # (n, d)
    ids: tuple[int, ...]
    extent: tuple[float, float, float, float]  # of the map it was laid out beside
    layout: GalleryLayout
    plots: np.ndarray  # (n * (d-1), 2, 3)


def _gallery(weights: np.ndarray, ids: Sequence[int], extent: tuple[float, ...]) -> _Gallery:
    layout = gallery_layout(weights.shape[0], extent)  # type: ignore[arg-type]
    plots = [
        polar_polygon(weights[i], 0.42 * layout.cell)
        + np.array([*layout.centres[i], 0.02], dtype=np.float32)
        for i in range(weights.shape[0])
    ]
    return _Gallery(
        weights=weights,
        ids=tuple(int(i) for i in ids),
        extent=tuple(extent),  # type: ignore[arg-type]
        layout=layout,
        plots=np.concatenate(plots) if plots else np.zeros((0, 2, 3), np.float32),
    )


def _map_geometry(grid: OccupancyGrid) -> _MapGeometry:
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
    return _MapGeometry(
        name=grid.name,
        extent=grid.extent,
        walls=walls,
        unknown=unknown,
        targets=targets,
        start_arrows=np.asarray(arrows, dtype=np.float32).reshape(-1, 2, 3),
        robot_radius=float(grid.meta.get("robot_radius_m", 0.2)),
    )


def _builtin_map_loader(name: str) -> OccupancyGrid | None:
    from soda.sim.mapio import builtin_map_names, load_map

    return load_map(name) if name in builtin_map_names() else None


# -- the scene ---------------------------------------------------------------------------


class LabScene:
    """A viser server drawing one watched run. See the module docstring for the layout.

    Args:
        host: interface to bind; 127.0.0.1 unless you mean to expose viser itself (the lab
            relays it through the app's port, so it never needs to be reachable).
        port: 0 picks a free port; any other busy port raises (viser would silently move on).
        max_hz: most scene updates per second the writer applies.
        map_loader: turns a snapshot's ``map`` name into a grid when no ``set_map`` gave it
            (default: the built-in maps); return None to leave the scene's map as it is.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        max_hz: float = 30.0,
        map_loader: Callable[[str], OccupancyGrid | None] | None = _builtin_map_loader,
    ) -> None:
        import viser  # lazily: the library and its tests never need it

        if max_hz <= 0:
            raise ValueError(f"max_hz must be positive, got {max_hz}")
        self._interval = 1.0 / max_hz
        self._map_loader = map_loader
        self.on_control: ControlCallback | None = None

        # viser prints a banner with its own address: the lab's users never open that one.
        # Its port answers only the lab's relay (server.security.relay_only).
        self.relay_secret = relay_secret()
        with contextlib.redirect_stdout(io.StringIO()), relay_only(self.relay_secret):
            self._server = viser.ViserServer(host=host, port=port, verbose=False, label="SODA Lab")
        self._host = host
        self._port = int(self._server.get_port())
        if port not in (0, self._port) or not _accepts(host, self._port):
            bound = self._port
            self._server.stop()
            raise OSError(f"viser could not bind {host}:{port} (it took port {bound})")

        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._pending: dict[str, Any] | None = None
        self._busy = False  # the writer is applying what it took
        self._pending_map: _MapGeometry | None = None
        self._pending_gallery: tuple[np.ndarray, tuple[int, ...]] | None = None
        self._controls: queue.Queue[tuple[str, str, Any]] = queue.Queue(maxsize=64)

        self.frames_applied = 0
        """Snapshots the writer applied (tests and benchmarks read it)."""
        self.last_error: str | None = None
        """The last exception the writer caught (it keeps running)."""
        self._snapshots_seen = 0

        # Writer-thread state (only the writer touches these after __init__).
        self._map: _MapGeometry | None = None
        self._gallery: _Gallery | None = None
        self._run_id: str | None = None
        self._last_status = 0.0
        self._last_curves = 0.0
        self._sig: dict[str, Any] = {}
        self._trail = np.zeros((TRAIL_CHUNKS, TRAIL_CHUNK_POINTS, 3), dtype=np.float32)
        self._trail_fill = np.zeros(TRAIL_CHUNKS, dtype=np.int64)
        self._trail_chunk = 0
        self._trail_last: tuple[float, float] | None = None
        self._target_labels: dict[str, Any] = {}
        self._unloadable: set[str] = set()

        self._pending_clients: list[Any] = []  # browsers whose camera the writer must fit
        self._build_static()
        self._server.on_client_connect(self._on_client_connect)
        self._writer = threading.Thread(target=self._write_loop, name="lab-scene-writer")
        self._writer.daemon = True
        self._writer.start()
        self._dispatcher = threading.Thread(target=self._control_loop, name="lab-scene-controls")
        self._dispatcher.daemon = True
        self._dispatcher.start()

    # -- public API (any thread) -------------------------------------------------------
    @property
    def port(self) -> int:
        """The port viser actually bound on ``host``."""
        return self._port

    @property
    def host(self) -> str:
        return self._host

    @property
    def server(self) -> Any:
        """The ``viser.ViserServer`` (for the relay; do not draw on it from outside)."""
        return self._server

    @property
    def run_id(self) -> str | None:
        """The run whose snapshot was applied last."""
        return self._run_id

    def set_map(self, grid: OccupancyGrid) -> None:
        """Draw ``grid`` (walls, floor, targets, starts) and point the camera at it."""
        geo = _map_geometry(grid)
        with self._lock:
            self._pending_map = geo
            self._wake.set()

    def set_prototypes(self, weights: np.ndarray, ids: Sequence[int]) -> None:
        """Show the GNG's prototypes (n, d) with their unit ids as the gallery.

        Only checks shapes here; the writer lays the gallery out (so this never blocks).
        """
        w = np.array(weights, dtype=np.float64)  # a copy: the caller may reuse its buffer
        if w.ndim != 2 or w.shape[0] != len(ids):
            raise ValueError(f"weights must be (n, d) with n = len(ids), got {w.shape}")
        with self._lock:
            self._pending_gallery = (w, tuple(int(i) for i in ids))
            self._wake.set()

    def update(self, snapshot: dict[str, Any]) -> None:
        """Store the newest snapshot (latest wins); never blocks on the browser.

        A snapshot may also carry ``"prototypes": {"ids": [...], "weights": [[...], ...]}``
        (sent only when the GNG changed): that is the same as calling ``set_prototypes``.
        """
        protos = snapshot.get("prototypes")
        if protos:
            try:
                self.set_prototypes(np.asarray(protos["weights"]), list(protos["ids"]))
            except (KeyError, TypeError, ValueError) as exc:
                self.last_error = f"prototypes: {exc}"
        with self._lock:
            self._pending = snapshot
            self._snapshots_seen += 1
            self._wake.set()

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Block until the writer has applied everything handed to it (tests use this)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                idle = (
                    not self._busy
                    and self._pending is None
                    and self._pending_map is None
                    and self._pending_gallery is None
                    and not self._wake.is_set()
                )
            if idle:
                return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        """Stop the threads and the viser server; the port is free afterwards."""
        if self._closing.is_set():
            return
        self._closing.set()
        self._wake.set()
        self._writer.join(timeout=5)
        self._dispatcher.join(timeout=5)
        with contextlib.redirect_stdout(io.StringIO()):
            self._server.stop()

    def __enter__(self) -> LabScene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- GUI (built once; callbacks only enqueue) ----------------------------------------
    def _build_static(self) -> None:
        import viser.uplot

        server = self._server
        server.scene.set_up_direction("+z")
        server.gui.configure_theme(
            control_width="medium", dark_mode=False, show_logo=False, show_share_button=False
        )
        server.gui.main_panel.dock_right()  # beside the canvas, not over the gallery
        self._title = server.gui.add_markdown(_NO_RUN_TEXT)
        with server.gui.add_folder("Run controls"):
            self._buttons = server.gui.add_button_group("Run", ("Pause", "Resume", "Step", "Stop"))
            self._speed = server.gui.add_button_group("Speed", SPEEDS)
            self._control_note = server.gui.add_markdown("")
        self._buttons.on_click(self._on_command_click)
        self._speed.on_click(self._on_speed_click)
        with server.gui.add_folder("Progress"):
            self._status = server.gui.add_markdown("")
        # Hidden until a run sends curves (episodic kinds): empty plots only puzzle people.
        self._curves = server.gui.add_folder("Learning curves", visible=False)
        with self._curves:
            empty = (np.zeros(0), np.zeros(0))
            axis = viser.uplot.Scale(time=False, auto=True)
            self._plot_len = server.gui.add_uplot(
                empty,
                (
                    viser.uplot.Series(label="episode"),
                    viser.uplot.Series(label="steps", stroke="#1e78e6", width=2),
                ),
                title="Episode length (steps)",
                scales={"x": axis, "y": viser.uplot.Scale(auto=True)},
                aspect=2.0,
            )
            self._plot_reward = server.gui.add_uplot(
                empty,
                (
                    viser.uplot.Series(label="episode"),
                    viser.uplot.Series(label="reward", stroke="#e0601e", width=2),
                ),
                title="Reward per episode",
                scales={"x": axis, "y": viser.uplot.Scale(auto=True)},
                aspect=2.0,
            )
        with server.gui.add_folder("What you see", expand_by_default=False):
            server.gui.add_markdown(_LEGEND_TEXT)

        scene = server.scene
        self._robot = scene.add_frame("/robot", show_axes=False, visible=False)
        self._laser = scene.add_line_segments(
            "/robot/laser",
            laser_segments(np.zeros(180)),
            LASER,
            thickness=1.0,
            thickness_units="screen",  # hairlines: the map stays readable under the fan
        )
        self._heading = scene.add_line_segments(
            "/robot/heading", np.zeros((1, 2, 3), np.float32), (255, 255, 255), thickness=0.04
        )
        self._body: Any = None
        self._trail_nodes = [
            scene.add_point_cloud(
                f"/trail/{k}",
                np.zeros((1, 3), np.float32),
                TRAIL,
                point_size=0.05,
                point_shape="circle",
                precision="float32",
                visible=False,
            )
            for k in range(TRAIL_CHUNKS)
        ]
        # Per-segment colours from the start: viser's client does not switch a line node
        # from one uniform colour to per-segment colours (it then draws them grey).
        self._option = scene.add_line_segments(
            "/option",
            _NO_SEG,
            _segment_colours(OPTION_COLOURS["TF"], 1),
            thickness=0.05,
            visible=False,
        )
        self._dstates = scene.add_point_cloud(
            "/dstates",
            np.zeros((1, 3), np.float32),
            DSTATE,
            point_size=0.12,
            point_shape="diamond",
            precision="float32",
            visible=False,
        )
        # The winner's prototype: a frame beside the robot, turned like the robot.
        self._winner = scene.add_frame("/winner", show_axes=False, visible=False)
        self._winner_plot = scene.add_line_segments(
            "/winner/plot",
            _NO_SEG,
            WINNER,
            thickness=2.5,
            thickness_units="screen",
        )
        ring = np.linspace(0, 2 * math.pi, 65)
        ring_xy = np.stack([np.cos(ring), np.sin(ring), np.zeros_like(ring)], axis=1)
        scene.add_line_segments(
            "/winner/ring",
            (WINNER_RADIUS * np.stack([ring_xy[:-1], ring_xy[1:]], axis=1)).astype(np.float32),
            (210, 210, 210),
            thickness=1.0,
            thickness_units="screen",
        )
        # Not a child of /winner: that frame turns with the robot, the caption must not.
        self._winner_label = scene.add_label(
            "/winner_label", "", visible=False, anchor="bottom-center", font_screen_scale=0.8
        )
        self._gallery_plots = scene.add_line_segments(
            "/gallery/prototypes",
            np.zeros((1, 2, 3), np.float32),
            PROTO,
            thickness=1.2,
            thickness_units="screen",
            visible=False,
        )
        self._gallery_marks = scene.add_line_segments(
            "/gallery/highlight",
            _NO_SEG,
            _segment_colours(TOP_N, 1),
            thickness=3.0,
            thickness_units="screen",
            visible=False,
        )
        self._gallery_title = scene.add_label(
            "/gallery/title", "", visible=False, anchor="bottom-left", font_screen_scale=0.9
        )
        self._apply_gui_run(None)

    def _on_client_connect(self, client: Any) -> None:
        with self._lock:  # only enqueue: the writer fits its camera
            self._pending_clients.append(client)
            self._wake.set()

    async def _on_command_click(self, event: Any) -> None:
        self._enqueue(str(event.target.value).lower(), None)

    async def _on_speed_click(self, event: Any) -> None:
        value = str(event.target.value)
        if value in SPEEDS:
            self._enqueue("speed", value)

    def _enqueue(self, command: str, value: Any) -> None:
        run_id = self._run_id
        if run_id is None:
            return
        with contextlib.suppress(queue.Full):  # a flood of clicks: drop the excess
            self._controls.put_nowait((run_id, command, value))

    def _control_loop(self) -> None:
        while not self._closing.is_set():
            try:
                run_id, command, value = self._controls.get(timeout=0.25)
            except queue.Empty:
                continue
            cb = self.on_control
            if cb is None:
                self._control_note.content = "*No backend is attached to these buttons.*"
                continue
            try:
                cb(run_id, command, value)
                shown = command if value is None else f"{command} {value}"
                self._control_note.content = f"Sent **{shown}** to run `{run_id}`."
            except Exception as exc:  # the backend's message, shown where the user clicked
                self._control_note.content = f"**{command} failed:** {exc}"

    # -- the writer --------------------------------------------------------------------
    def _write_loop(self) -> None:
        next_t = 0.0
        while not self._closing.is_set():
            self._wake.wait(timeout=0.5)
            if self._closing.is_set():
                break
            delay = next_t - time.monotonic()
            if delay > 0 and self._closing.wait(delay):
                break
            start = time.monotonic()
            with self._lock:
                snap, self._pending = self._pending, None
                geo, self._pending_map = self._pending_map, None
                gal, self._pending_gallery = self._pending_gallery, None
                clients, self._pending_clients = self._pending_clients, []
                self._wake.clear()
                self._busy = True
            try:
                with self._server.atomic():
                    if geo is not None:
                        self._apply_map(geo)
                    if gal is not None:
                        self._apply_gallery(_gallery(*gal, (self._map or _NO_MAP).extent))
                    for client in clients:
                        self._frame_client(client)
                    if snap is not None:
                        name = snap.get("map")
                        if name and (self._map is None or name != self._map.name):
                            self._autoload_map(str(snap["map"]))
                        self._apply_snapshot(snap)
                        self.frames_applied += 1
            except Exception as exc:  # keep drawing: one bad snapshot must not kill the view
                self.last_error = f"{type(exc).__name__}: {exc}"
            finally:
                with self._lock:
                    self._busy = False
            next_t = start + self._interval

    def _autoload_map(self, name: str) -> None:
        if name in self._unloadable:
            return
        try:
            grid = self._map_loader(name) if self._map_loader else None
        except Exception as exc:
            self.last_error = f"map {name!r}: {exc}"
            grid = None
        if grid is None:
            self._unloadable.add(name)  # tried once; the backend may still call set_map
            return
        self._apply_map(_map_geometry(grid))
        if self._gallery is not None:  # re-place the gallery beside the new map
            self._apply_gallery(self._gallery)

    def _apply_map(self, geo: _MapGeometry) -> None:
        scene = self._server.scene
        xmin, xmax, ymin, ymax = geo.extent
        floor = np.array([[xmin, xmax, ymin, ymax]])
        scene.add_mesh_simple(
            "/map/floor",
            *boxes_mesh(floor, -0.02, -0.001, sides=False),
            color=FLOOR,
            receive_shadow=False,
            cast_shadow=False,
        )
        if geo.walls[1].shape[0]:
            scene.add_mesh_simple(
                "/map/walls",
                *geo.walls,
                color=WALL,
                flat_shading=True,
                cast_shadow=False,
                receive_shadow=False,
            )
        if geo.unknown is not None:
            scene.add_mesh_simple(
                "/map/unknown",
                *geo.unknown,
                color=UNKNOWN_COLOUR,
                cast_shadow=False,
                receive_shadow=False,
            )
        else:
            scene.add_mesh_simple("/map/unknown", *_EMPTY_MESH, color=UNKNOWN_COLOUR, visible=False)
        pts = np.array([[x, y, 0.02] for x, y in geo.targets.values()], dtype=np.float32)
        scene.add_point_cloud(
            "/map/targets",
            pts.reshape(-1, 3) if pts.size else np.zeros((1, 3), np.float32),
            TARGET,
            point_size=0.35,
            point_shape="circle",
            precision="float32",
            visible=bool(pts.size),
        )
        for name in list(self._target_labels):  # names are the map's own: bounded
            if name not in geo.targets:
                self._target_labels.pop(name).remove()
        for name, (x, y) in geo.targets.items():
            self._target_labels[name] = scene.add_label(
                f"/map/target_labels/{_safe(name)}",
                name,
                position=(x, y + 0.25, 0.35),
                anchor="bottom-center",
                font_screen_scale=0.75,
            )
        scene.add_line_segments(
            "/map/starts",
            geo.start_arrows if geo.start_arrows.size else _NO_SEG,
            START,
            thickness=0.04,
            visible=bool(geo.start_arrows.size),
        )
        verts, faces = disc_mesh(geo.robot_radius, 0.0, 0.12)
        self._body = scene.add_mesh_simple(
            "/robot/body", verts, faces, color=ROBOT, cast_shadow=False, receive_shadow=False
        )
        self._heading.points = np.array(
            [[[0.0, 0.0, 0.13], [1.2 * geo.robot_radius, 0.0, 0.13]]], dtype=np.float32
        )
        position, look_at = scene_frame(geo.extent)
        cam = self._server.initial_camera
        cam.position, cam.look_at = position, look_at
        cam.far = float(10 * position[2] + 100)
        self._map = geo
        for client in self._server.get_clients().values():
            self._frame_client(client)
        self._sig.pop("stall", None)

    def _frame_client(self, client: Any) -> None:
        """Point one browser's camera at the map, fitted to its canvas."""
        if self._map is None:
            return
        cam = client.camera
        with contextlib.suppress(Exception):  # a client that just left, or no size yet
            # The client reports its window's size; the docked control panel (about
            # PANEL_PX wide) takes its share of that from the canvas.
            w, h = float(cam.image_width), float(cam.image_height)
            canvas_w = w - PANEL_PX if w > 2 * PANEL_PX else w
            aspect = canvas_w / h if h > 0 else 1.0
            position, look_at = scene_frame(self._map.extent, aspect)
            cam.far = float(10 * position[2] + 100)
            cam.position, cam.look_at = position, look_at

    def _apply_gallery(self, gal: _Gallery) -> None:
        extent = (self._map or _NO_MAP).extent
        if gal.extent != extent:  # the map changed since the caller laid it out
            gal = _gallery(gal.weights, gal.ids, extent)
        self._gallery = gal
        self._gallery_plots.points = gal.plots if gal.plots.size else _NO_SEG
        self._gallery_plots.visible = bool(gal.plots.size)
        tx, ty = gal.layout.title_xy
        self._gallery_title.position = (tx, ty, 0.4)
        self._gallery_title.text = f"Prototype gallery: {len(gal.ids)} GNG units"
        self._gallery_title.visible = bool(gal.ids)
        self._sig.pop("highlight", None)
        self._sig.pop("winner", None)

    def _apply_gui_run(self, snap: dict[str, Any] | None) -> None:
        if snap is None:
            self._title.content = _NO_RUN_TEXT
            return
        self._title.content = (
            f"**Watching run `{snap.get('run_id')}`**: {snap.get('kind', '?')} on map "
            f"**{snap.get('map', '?')}**. The buttons below control this run, like the lab page."
        )

    def _apply_snapshot(self, snap: dict[str, Any]) -> None:
        run_id = snap.get("run_id")
        if run_id != self._run_id:
            self._reset_run_state()
            self._run_id = None if run_id is None else str(run_id)
            self._apply_gui_run(snap)

        pose = snap.get("pose")
        if pose is not None and len(pose) >= 3:
            x, y, th = (float(v) for v in pose[:3])
            self._robot.position = (x, y, 0.0)
            self._robot.wxyz = yaw_wxyz(th)
            if not self._robot.visible:
                self._robot.visible = True
            self._extend_trail(x, y)
        else:
            x = y = th = float("nan")

        ranges = snap.get("ranges")
        if ranges is not None and len(ranges):
            self._laser.points = laser_segments(np.asarray(ranges, dtype=np.float64))

        stall = bool(snap.get("stall", False))
        if self._sig.get("stall") != stall and self._body is not None:
            self._body.color = ROBOT_STALLED if stall else ROBOT
            self._sig["stall"] = stall

        self._apply_option(snap.get("option"))
        self._apply_dstates(snap.get("dstates"))
        self._apply_units(snap.get("winner"), snap.get("top_n") or (), x, y, th)

        now = time.monotonic()
        if now - self._last_status >= 1.0 / STATUS_HZ:
            self._last_status = now
            text = _status_text(snap)
            if self._sig.get("status") != text:
                self._status.content = text
                self._sig["status"] = text
        if now - self._last_curves >= 1.0 / CURVES_HZ:
            self._last_curves = now
            self._apply_curves(snap.get("curves"))

    def _reset_run_state(self) -> None:
        self._trail_fill[:] = 0
        self._trail_chunk = 0
        self._trail_last = None
        for node in self._trail_nodes:
            node.visible = False
        self._sig = {k: v for k, v in self._sig.items() if k == "stall"}
        self._option.visible = False
        self._dstates.visible = False
        self._winner.visible = False
        self._winner_label.visible = False
        self._gallery_marks.visible = False
        self._curves.visible = False
        empty = (np.zeros(0), np.zeros(0))
        self._plot_len.data = empty
        self._plot_reward.data = empty

    def _extend_trail(self, x: float, y: float) -> None:
        last = self._trail_last
        if last is not None and math.hypot(x - last[0], y - last[1]) < TRAIL_MIN_STEP_M:
            return
        self._trail_last = (x, y)
        k = self._trail_chunk
        if self._trail_fill[k] >= TRAIL_CHUNK_POINTS:  # move on; the oldest chunk is reused
            k = self._trail_chunk = (k + 1) % TRAIL_CHUNKS
            self._trail_fill[k] = 0
        i = int(self._trail_fill[k])
        self._trail[k, i] = (x, y, 0.015)
        self._trail_fill[k] = i + 1
        node = self._trail_nodes[k]
        node.points = self._trail[k, : i + 1].copy()
        node.colors = np.broadcast_to(np.array(TRAIL, np.uint8), (i + 1, 3)).copy()
        if not node.visible:
            node.visible = True

    def _apply_option(self, option: dict[str, Any] | None) -> None:
        poses = None if not option else option.get("poses")
        if not poses or len(poses) < 2:
            if self._sig.get("option") is not None:
                self._option.visible = False
                self._sig["option"] = None
            return
        kind = str(option.get("kind", "TF")).upper()
        sig = (kind, len(poses), tuple(poses[0][:2]), tuple(poses[-1][:2]))
        if sig == self._sig.get("option"):
            return
        p = np.asarray([q[:2] for q in poses], dtype=np.float32)
        p3 = np.column_stack([p, np.full(len(p), 0.04, np.float32)])
        seg = np.stack([p3[:-1], p3[1:]], axis=1)
        colour = np.array(OPTION_COLOURS.get(kind, OPTION_COLOURS["TF"]), np.uint8)
        self._option.points = seg
        self._option.colors = np.broadcast_to(colour, seg.shape).copy()
        self._option.visible = True
        self._sig["option"] = sig

    def _apply_dstates(self, dstates: Sequence[Sequence[float]] | None) -> None:
        if not dstates:
            if self._sig.get("dstates"):
                self._dstates.visible = False
                self._sig["dstates"] = None
            return
        sig = (len(dstates), tuple(dstates[-1][:2]))
        if sig == self._sig.get("dstates"):
            return
        p = np.asarray([d[:2] for d in dstates[-DSTATES_SHOWN:]], dtype=np.float32)
        pts = np.column_stack([p, np.full(len(p), 0.05, np.float32)])
        self._dstates.points = pts
        self._dstates.colors = np.broadcast_to(np.array(DSTATE, np.uint8), pts.shape).copy()
        self._dstates.visible = True
        self._sig["dstates"] = sig

    def _apply_units(
        self, winner: int | None, top_n: Sequence[int], x: float, y: float, th: float
    ) -> None:
        gal = self._gallery
        if gal is None:
            return
        index = {u: i for i, u in enumerate(gal.ids)}
        sig_h = (winner, tuple(top_n))
        if sig_h != self._sig.get("highlight"):
            self._sig["highlight"] = sig_h
            half = 0.48 * gal.layout.cell
            tops = [index[u] for u in top_n if u in index and u != winner]
            segs = [square_outlines(gal.layout.centres[tops], half, 0.03)] if tops else []
            cols = [np.broadcast_to(np.array(TOP_N, np.uint8), (4 * len(tops), 2, 3))]
            if winner in index:
                segs.append(square_outlines(gal.layout.centres[[index[winner]]], half, 0.035))
                cols.append(np.broadcast_to(np.array(WINNER, np.uint8), (4, 2, 3)))
            if segs:
                self._gallery_marks.points = np.concatenate(segs)
                self._gallery_marks.colors = np.concatenate(cols)[: sum(len(s) for s in segs)]
                self._gallery_marks.visible = True
            else:
                self._gallery_marks.visible = False
        # The winner's prototype, beside the robot, turned like the robot's own scan.
        if winner in index and math.isfinite(x):
            if self._sig.get("winner") != winner:
                self._sig["winner"] = winner
                self._winner_plot.points = polar_polygon(gal.weights[index[winner]], WINNER_RADIUS)
                self._winner_label.text = f"winner: unit {winner}"
            # Beside the robot, on the side of the map's centre line away from the nearer
            # wall (flips only when the robot crosses that line).
            cy = 0.5 * (self._map.extent[2] + self._map.extent[3]) if self._map else y
            dy = -1.3 if y > cy else 1.3
            self._winner.position = (x + 1.3, y + dy, 0.45)
            self._winner.wxyz = yaw_wxyz(th)
            self._winner_label.position = (x + 1.3, y + dy + WINNER_RADIUS + 0.05, 0.45)
            if not self._winner.visible:
                self._winner.visible = True
                self._winner_label.visible = True
        elif self._winner.visible:
            self._winner.visible = False
            self._winner_label.visible = False
            self._sig["winner"] = None

    def _apply_curves(self, curves: dict[str, Sequence[float]] | None) -> None:
        if not curves or not curves.get("x"):
            return
        xs = curves["x"]
        sig = (
            len(xs),
            xs[-1],
            len(curves.get("episode_length") or ()),
            len(curves.get("reward") or ()),
        )
        if sig == self._sig.get("curves"):
            return
        self._sig["curves"] = sig
        if not self._curves.visible:
            self._curves.visible = True
        x = np.asarray(xs, dtype=np.float64)
        for handle, key in ((self._plot_len, "episode_length"), (self._plot_reward, "reward")):
            y = np.asarray(curves.get(key) or [], dtype=np.float64)
            n = min(len(x), len(y))
            handle.data = (x[:n], y[:n])


_NO_MAP = _MapGeometry(
    "",
    (0.0, 10.0, 0.0, 6.0),
    (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)),
    None,
    {},
    np.zeros((0, 2, 3), np.float32),
    0.2,
)
_EMPTY_MESH = (np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32))
_NO_SEG = np.zeros((1, 2, 3), np.float32)

_NO_RUN_TEXT = (
    "**No run is being watched.** Start a run on the lab page, or pick one in its run list: "
    "the robot, its laser and what it learns appear here."
)
_LEGEND_TEXT = """
- **Blue disc**: the robot (red while stalled against a wall); white tick: its heading.
- **Orange fan**: the 180-beam laser scan, beam 0 on the robot's right.
- **Light-blue dots**: where the robot has been (the last 2000 positions).
- **Green dots**: the map's targets; **blue arrows**: its start poses.
- **Magenta diamonds**: the last 100 distinctive states reached.
- **Blue / orange line**: the current option's path (trajectory-following / hill-climbing).
- **Red polar plot** beside the robot: the prototype of the winning GNG unit, i.e. the
  perceptual feature that best matches the current scan.
- **Gallery** below a wide map (right of a tall one): every GNG prototype; yellow boxes
  mark the Top-n units, the red box the winner.
"""


def _count(n: Any, noun: str) -> str:
    """'1 edge', '3 edges', '? edges' (an unknown count)."""
    if not isinstance(n, int | float):
        return f"? {noun}s"
    return f"{int(n):,} {noun}{'' if int(n) == 1 else 's'}"


def _status_text(snap: dict[str, Any]) -> str:
    lines = [
        f"- steps: **{int(snap.get('steps') or 0):,}**",
        f"- episodes: **{int(snap.get('episodes') or 0):,}**",
    ]
    gng = snap.get("gng")
    if gng:
        err = gng.get("error")
        err_s = f"{float(err):.4f}" if isinstance(err, int | float) else "n/a"
        lines.append(
            f"- GNG: **{_count(gng.get('units'), 'unit')}**, {_count(gng.get('edges'), 'edge')}, "
            f"error {err_s}"
        )
    if snap.get("winner") is not None:
        top = ", ".join(str(u) for u in (snap.get("top_n") or ())[:8])
        lines.append(f"- winner: unit **{snap['winner']}**; Top-n: {top or 'none'}")
    if snap.get("stall"):
        lines.append("- **stalled** against a wall")
    return "\n".join(lines)


def _segment_colours(rgb: tuple[int, int, int], n: int) -> np.ndarray:
    """(n, 2, 3) uint8: one colour for every end of n line segments."""
    return np.broadcast_to(np.array(rgb, np.uint8), (n, 2, 3)).copy()


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)[:64]


def _accepts(host: str, port: int) -> bool:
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
