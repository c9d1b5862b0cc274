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
    /laser            the fan, in world coordinates: beam i from (x, y) at theta - 90 deg +
                      i * 180/179 deg, length ranges[i]. One node, one message per snapshot:
                      the fan's origin and its ranges come from the same snapshot whatever
                      the client applies in between (as a child of /robot, a pose and a scan
                      could land in different frames and the fan crossed walls)
    /trail/k          a ring of TRAIL_CHUNKS point clouds (only the newest chunk is resent)
    /option           the current option's trajectory, blue for TF, orange for HC
    /dstates          the distinctive states reached so far, one point cloud
    /winner           the winner's prototype as a polar line plot beside the robot
    /places/...       a run's A2 places, path segments and gateways (``soda_lab.scene.places``),
                      when asked (``set_places``); drawn only while that run is shown
    /gallery/...      every GNG prototype as a small polar plot (below a wide map, right of a
                      tall one); yellow boxes mark the Top-n units, a red one the winner.
                      The gallery belongs to the run it came with: another run hides it

The camera looks straight down (the problem is 2-D): the "Top-down 2-D view" checkbox keeps
it so (pan and zoom stay free; a rotation snaps back), unticked the orbit is free. Every
browser's camera is fitted to the map again when its window changes size.

Threads (measured: a viser handle assignment costs 0.2-0.3 ms in the caller, one batched
node per kind of object is cheap, thousands of separate ones are not): ``update(snapshot)`` only
stores the newest snapshot under a lock (latest wins, never blocks the caller); ONE writer
thread applies it at most ``max_hz`` times a second inside ``server.atomic()``, assigning
only what changed. ``set_map`` and ``set_prototypes`` compute their arrays in the caller's
thread and hand them to the same writer. GUI callbacks only enqueue a command; a small
dispatcher thread passes it to ``on_control(run_id, command, value)``.

The snapshot contract (pushed by the run manager; every kind builds it with
``runs.base.LabRun.scene_snapshot``)::

    {"run_id": str, "kind": str, "map": str, "steps": int, "episodes": int,
     "pose": [x, y, theta_rad], "ranges": [180 floats], "stall": bool,
     "winner": int | None, "top_n": [ids], "gng": {"units", "edges", "error"} | None,
     "curves": None | {"x": [...], "x_label": "episode" | "step", KEY: [...], ...},
         KEY in CURVES (episode_length, reward, units, quantisation_error): one plot each,
         shown only while the watched run sends it,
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
from typing import Any

import numpy as np
from soda_lab.scene.geometry import (
    NO_MAP,
    Gallery,
    MapGeometry,
    disc_mesh,
    gallery,
    is_top_down,
    laser_fan,
    laser_segments,
    map_geometry,
    polar_polygon,
    scene_frame,
    segment_colours,
    square_outlines,
    yaw_wxyz,
)
from soda_lab.scene.mapnodes import NO_SEG, draw_map
from soda_lab.scene.panel import SPEEDS, ScenePanel
from soda_lab.scene.places import PlacesLayer, places_overlay
from soda_lab.security import relay_only, relay_secret, viser_answers

from soda.sim.grid import OccupancyGrid

ControlCallback = Callable[[str, str, Any], None]
"""``on_control(run_id, command, value)``: command is pause|resume|step|stop|speed."""

WINNER_RADIUS = 0.9  # m, the winner's polar plot beside the robot
TRAIL_CHUNKS = 8  # fixed node names /trail/0 .. /trail/7
TRAIL_CHUNK_POINTS = 250  # so the trail holds the last 2000 distinct positions
TRAIL_MIN_STEP_M = 0.02  # a new trail point only after the robot moved this far
PANEL_PX = 325  # width of viser's docked control panel ("medium"), CSS pixels
STATUS_HZ = 4.0  # the text panel changes at most this often
CURVES_HZ = 2.0  # the uPlot curves are resent at most this often


# Colours (RGB 0-255).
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
        # Its port answers only the lab's relay (soda_lab.security.relay_only).
        self.relay_secret = relay_secret()
        with contextlib.redirect_stdout(io.StringIO()), relay_only(self.relay_secret):
            self._server = viser.ViserServer(host=host, port=port, verbose=False, label="SODA Lab")
        self._host = host
        self._port = int(self._server.get_port())
        if port not in (0, self._port) or not viser_answers(host, self._port):
            bound = self._port
            self._server.stop()
            raise OSError(f"viser could not bind {host}:{port} (it took port {bound})")

        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._pending: dict[str, Any] | None = None
        self._busy = False  # the writer is applying what it took
        self._pending_map: MapGeometry | None = None
        self._pending_gallery: tuple[np.ndarray, tuple[int, ...], str | None] | None = None
        self._pending_places: dict[str, Any] | None = None  # {"answer": ... | None}
        self._controls: queue.Queue[tuple[str, str, Any]] = queue.Queue(maxsize=64)

        self.frames_applied = 0
        """Snapshots the writer applied (tests and benchmarks read it)."""
        self.last_error: str | None = None
        """The last exception the writer caught (it keeps running)."""
        self._snapshots_seen = 0
        self._shown: tuple[str, int] | None = None

        # Writer-thread state (only the writer touches these after __init__).
        self._map: MapGeometry | None = None
        self._gallery: Gallery | None = None
        self._run_id: str | None = None
        self._last_status = 0.0
        self._last_curves = 0.0
        self._throttled: dict[str, Any] | None = None  # a snapshot whose text/curves wait
        self._late_status: dict[str, Any] | None = None
        self._late_curves: dict[str, Any] | None = None
        self._sig: dict[str, Any] = {}
        self._trail = np.zeros((TRAIL_CHUNKS, TRAIL_CHUNK_POINTS, 3), dtype=np.float32)
        self._trail_fill = np.zeros(TRAIL_CHUNKS, dtype=np.int64)
        self._trail_chunk = 0
        self._trail_last: tuple[float, float] | None = None
        self._target_labels: dict[str, Any] = {}
        self._unloadable: set[str] = set()

        # Browsers whose camera the writer must fit ("fit") or turn back to straight down
        # ("top_down"), by client id; and the window size each was last fitted to.
        self._pending_clients: dict[int, tuple[Any, str]] = {}
        self._client_sizes: dict[int, tuple[int, int]] = {}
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

    @property
    def places_run(self) -> str | None:
        """The run whose A2 overlay the scene holds (drawn while that run is shown)."""
        return self._places.run_id

    @property
    def shown(self) -> tuple[str, int] | None:
        """``(run_id, steps)`` of the snapshot the scene shows now (the last applied)."""
        return self._shown

    def set_map(self, grid: OccupancyGrid) -> None:
        """Draw ``grid`` (walls, floor, targets, starts) and point the camera at it."""
        geo = map_geometry(grid)
        with self._lock:
            self._pending_map = geo
            self._wake.set()

    def set_prototypes(
        self, weights: np.ndarray, ids: Sequence[int], run_id: str | None = None
    ) -> None:
        """Show the GNG's prototypes (n, d) with their unit ids as the gallery.

        ``run_id``: the run they belong to; a snapshot of another run hides them. Only
        checks shapes here; the writer lays the gallery out (so this never blocks).
        """
        w = np.array(weights, dtype=np.float64)  # a copy: the caller may reuse its buffer
        if w.ndim != 2 or w.shape[0] != len(ids):
            raise ValueError(f"weights must be (n, d) with n = len(ids), got {w.shape}")
        with self._lock:
            self._pending_gallery = (w, tuple(int(i) for i in ids), run_id)
            self._wake.set()

    def set_places(self, answer: dict[str, Any] | None) -> None:
        """Overlay a run's A2 abstraction (the answer of ``soda_lab.demo.places.places_of``:
        its ``run_id``, places, paths and gateways); None removes the overlay."""
        with self._lock:
            self._pending_places = {"answer": answer}
            self._wake.set()

    def update(self, snapshot: dict[str, Any]) -> None:
        """Store the newest snapshot (latest wins); never blocks on the browser.

        A snapshot may also carry ``"prototypes": {"ids": [...], "weights": [[...], ...]}``
        (sent only when the GNG changed): that is the same as calling ``set_prototypes``.
        """
        protos = snapshot.get("prototypes")
        if protos:
            try:
                self.set_prototypes(
                    np.asarray(protos["weights"]), list(protos["ids"]), snapshot.get("run_id")
                )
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
                    and self._pending_places is None
                    and self._throttled is None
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
        server = self._server
        server.scene.set_up_direction("+z")
        # No environment map: a flat 2-D scene gains nothing from one, and viser's client keeps
        # its canvas at 5 % opacity until the map's HDR image has loaded and been filtered on
        # the GPU, which in a software-rendered browser took longer than a run (the scene
        # looked washed out, the robot and laser barely visible). Default lights stay.
        server.scene.configure_environment_map(hdri=None)
        self._panel = ScenePanel(
            server, self._on_command_click, self._on_speed_click, self._refit_all
        )

        scene = server.scene
        self._robot = scene.add_frame("/robot", show_axes=False, visible=False)
        self._laser = scene.add_line_segments(
            "/laser",
            laser_segments(np.zeros(180)),
            LASER,
            thickness=1.0,
            thickness_units="screen",  # hairlines: the map stays readable under the fan
            visible=False,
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
            NO_SEG,
            segment_colours(OPTION_COLOURS["TF"], 1),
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
            NO_SEG,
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
            NO_SEG,
            segment_colours(TOP_N, 1),
            thickness=3.0,
            thickness_units="screen",
            visible=False,
        )
        self._gallery_title = scene.add_label(
            "/gallery/title", "", visible=False, anchor="bottom-left", font_screen_scale=0.9
        )
        self._places = PlacesLayer(scene)
        self._panel.show_run(None)

    def _on_client_connect(self, client: Any) -> None:
        self._ask_camera(client, "fit")  # only enqueue: the writer fits its camera
        client.camera.on_update(self._on_camera_update)

    def _on_camera_update(self, camera: Any) -> None:
        """A browser moved its camera or resized its window (viser's thread: only enqueue)."""
        client = camera.client
        size = (int(camera.image_width), int(camera.image_height))
        if self._client_sizes.get(client.client_id) != size:
            self._ask_camera(client, "fit")
        elif self._panel.top_down.value and not is_top_down(camera.position, camera.look_at):
            self._ask_camera(client, "top_down")

    def _ask_camera(self, client: Any, action: str) -> None:
        with self._lock:
            cid = client.client_id
            if self._pending_clients.get(cid, (None, ""))[1] != "fit":  # fit covers both
                self._pending_clients[cid] = (client, action)
            self._wake.set()

    def lock_top_down(self) -> None:
        """Every browser's camera straight down and fitted to the map, and kept so (the panel's
        "Top-down 2-D view" ticked): a presentation's locked view."""
        self._panel.top_down.value = True
        self._refit_all()

    def _refit_all(self, _event: Any = None) -> None:
        for client in self._server.get_clients().values():
            self._ask_camera(client, "fit")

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
                self._panel.control_note.content = "*No backend is attached to these buttons.*"
                continue
            try:
                cb(run_id, command, value)
                shown = command if value is None else f"{command} {value}"
                self._panel.control_note.content = f"Sent **{shown}** to run `{run_id}`."
            except Exception as exc:  # the backend's message, shown where the user clicked
                self._panel.control_note.content = f"**{command} failed:** {exc}"

    # -- the writer --------------------------------------------------------------------
    def _write_loop(self) -> None:
        next_t = 0.0
        while not self._closing.is_set():
            self._wake.wait(timeout=0.5 if self._throttled is None else 1.0 / CURVES_HZ / 4)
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
                clients, self._pending_clients = self._pending_clients, {}
                places, self._pending_places = self._pending_places, None
                self._wake.clear()
                self._busy = True
            try:
                with self._server.atomic():
                    if geo is not None:
                        self._apply_map(geo)
                    if gal is not None:
                        self._apply_gallery(gallery(*gal, (self._map or NO_MAP).extent))
                    if places is not None:
                        self._apply_places(places["answer"])
                    for client, action in clients.values():
                        if action == "fit":
                            self._frame_client(client)
                        else:
                            self._keep_top_down(client)
                    if snap is not None:
                        name = snap.get("map")
                        if name and (self._map is None or name != self._map.name):
                            self._autoload_map(str(snap["map"]))
                        self._apply_snapshot(snap)
                        self.frames_applied += 1
                    elif self._throttled is not None:
                        self._apply_throttled()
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
        self._apply_map(map_geometry(grid))
        if self._gallery is not None:  # re-place the gallery beside the new map
            self._apply_gallery(self._gallery)

    def _apply_map(self, geo: MapGeometry) -> None:
        scene = self._server.scene
        draw_map(scene, geo, self._target_labels)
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
        self._laser.visible = False  # until a snapshot on this map places it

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
            self._client_sizes[client.client_id] = (int(w), int(h))

    def _keep_top_down(self, client: Any) -> None:
        """Turn one browser's camera back to straight down, keeping its pan and zoom."""
        cam = client.camera
        with contextlib.suppress(Exception):
            look = np.asarray(cam.look_at, dtype=np.float64)
            d = float(np.linalg.norm(np.asarray(cam.position, dtype=np.float64) - look))
            look[2] = 0.0
            cam.position = look + np.array([0.0, -1e-3 * d, d])
            cam.look_at = look

    def _apply_gallery(self, gal: Gallery) -> None:
        extent = (self._map or NO_MAP).extent
        if gal.extent != extent:  # the map changed since the caller laid it out
            gal = gallery(gal.weights, gal.ids, gal.run_id, extent)
        self._gallery = gal
        self._gallery_plots.points = gal.plots if gal.plots.size else NO_SEG
        self._gallery_plots.visible = bool(gal.plots.size)
        tx, ty = gal.layout.title_xy
        self._gallery_title.position = (tx, ty, 0.4)
        self._gallery_title.text = f"Prototype gallery: {len(gal.ids)} GNG units"
        self._gallery_title.visible = bool(gal.ids)
        self._sig.pop("highlight", None)
        self._sig.pop("winner", None)

    def _apply_places(self, answer: dict[str, Any] | None) -> None:
        overlay = None if answer is None else places_overlay(answer, (self._map or NO_MAP).extent)
        self._places.set(overlay, self._run_id)

    def _clear_gallery(self) -> None:
        self._gallery = None
        self._gallery_plots.visible = False
        self._gallery_title.visible = False
        self._gallery_marks.visible = False
        self._sig.pop("highlight", None)
        self._sig.pop("winner", None)

    def _apply_snapshot(self, snap: dict[str, Any]) -> None:
        run_id = snap.get("run_id")
        if run_id != self._run_id:
            self._reset_run_state()
            self._run_id = None if run_id is None else str(run_id)
            self._panel.show_run(snap)
            gal = self._gallery
            if gal is not None and gal.run_id is not None and gal.run_id != self._run_id:
                self._clear_gallery()  # an earlier run's GNG (this one may have none)
            self._places.follow(self._run_id)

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
        if ranges is not None and len(ranges) and math.isfinite(x):
            # One assignment carries pose and ranges together (see /laser above).
            self._laser.points = laser_fan(x, y, th, np.asarray(ranges, dtype=np.float64))
            if not self._laser.visible:
                self._laser.visible = True
        elif self._laser.visible:
            self._laser.visible = False

        stall = bool(snap.get("stall", False))
        if self._sig.get("stall") != stall and self._body is not None:
            self._body.color = ROBOT_STALLED if stall else ROBOT
            self._sig["stall"] = stall

        self._apply_option(snap.get("option"))
        self._apply_dstates(snap.get("dstates"))
        self._apply_units(snap.get("winner"), snap.get("top_n") or (), x, y, th)

        self._apply_throttled(snap)
        self._shown = (str(run_id), int(snap.get("steps") or 0))

    def _apply_throttled(self, snap: dict[str, Any] | None = None) -> None:
        """The text panel and the curves, at most STATUS_HZ / CURVES_HZ; what is skipped
        is kept (each on its own) and applied when due, so the last snapshot's counts
        always land. ``snap`` None: apply what was kept, if due."""
        if snap is not None:
            self._late_status = self._late_curves = snap
        now = time.monotonic()
        if self._late_status is not None and now - self._last_status >= 1.0 / STATUS_HZ:
            self._last_status = now
            self._panel.show_status(self._late_status)
            self._late_status = None
        if self._late_curves is not None and now - self._last_curves >= 1.0 / CURVES_HZ:
            self._last_curves = now
            self._panel.show_curves(self._late_curves.get("curves"))
            self._late_curves = None
        self._throttled = self._late_status or self._late_curves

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
        self._panel.reset()
        self._throttled = self._late_status = self._late_curves = None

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
