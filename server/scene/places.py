"""The scene's A2 overlay (Sec. 7.2.2): places, path segments and gateways over the map.

What it draws (fixed names, four nodes whatever the abstraction's size)::

    /places/states    one point cloud: each place's distinctive states, one colour per place
    /places/paths     one line-segment node: each path segment through its states, cyan
    /places/gateways  one line-segment node: a yellow square round each gateway
    /places/title     what the overlay is, and of which run

``places_overlay`` turns the answer of ``soda_lab.demo.places.places_of`` (the one builder
of the abstraction the demo and the scene share; poses in the API's ``[x, y, theta_deg]``
rows) into arrays in the caller's thread; ``PlacesLayer`` (the scene's writer thread) holds
one overlay and draws it only while the scene shows the run it belongs to (a unit's places
mean nothing over another run's GNG): watching another run hides it, watching its run again
shows it, until the overlay is replaced or removed.
"""

from __future__ import annotations

import colorsys
import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
from soda_lab.scene.geometry import segment_colours, square_outlines
from soda_lab.scene.mapnodes import NO_SEG

PATH = (0, 170, 200)
GATEWAY = (245, 190, 0)
GATEWAY_HALF_M = 0.18
Z = 0.08  # above the trail (0.015) and the option (0.04), under the robot's heading


@dataclass(frozen=True)
class PlacesOverlay:
    """The arrays of one run's abstraction, ready for the writer."""

    run_id: str
    states: np.ndarray  # (n, 3) float32
    state_colours: np.ndarray  # (n, 3) uint8
    paths: np.ndarray  # (m, 2, 3) float32
    gateways: np.ndarray  # (4k, 2, 3) float32
    title: str
    title_xy: tuple[float, float]


def place_colour(k: int) -> tuple[int, int, int]:
    """Well-spread hues, one per place (the golden angle, as the demo's ``places.js``)."""
    r, g, b = colorsys.hsv_to_rgb((k * 137.508 % 360) / 360, 0.75, 0.85)
    return int(255 * r), int(255 * g), int(255 * b)


def places_overlay(answer: dict[str, Any], extent: tuple[float, ...]) -> PlacesOverlay:
    """The overlay of ``answer`` (``places_of``'s), its title above the map's top edge."""
    pts, cols = [], []
    for k, place in enumerate(answer["places"]):
        for row in place["poses"]:
            pts.append((row[0], row[1], Z))
            cols.append(place_colour(k))
    segs = []
    for path in answer["paths"]:
        xy = [(r[0], r[1], Z) for r in path["poses"]]
        segs.extend([a, b] for a, b in itertools.pairwise(xy))
    centres = [(g["pose"]["x"], g["pose"]["y"]) for g in answer["gateways"] if g["pose"]]
    gateways = square_outlines(np.asarray(centres).reshape(-1, 2), GATEWAY_HALF_M, Z + 0.005)
    n_g, n_p, n_q = len(answer["gateways"]), len(answer["paths"]), len(answer["places"])
    return PlacesOverlay(
        run_id=str(answer["run_id"]),
        states=np.asarray(pts, np.float32).reshape(-1, 3),
        state_colours=np.asarray(cols, np.uint8).reshape(-1, 3),
        paths=np.asarray(segs, np.float32).reshape(-1, 2, 3),
        gateways=gateways,
        title=f"Run {answer['run_id']}: {n_q} places (dots), {n_p} path segments (cyan), "
        f"{n_g} gateways (yellow squares)",
        title_xy=(float(extent[0]), float(extent[3]) + 0.15),
    )


class PlacesLayer:
    """The overlay's nodes; only the scene's writer thread calls ``set`` and ``follow``."""

    def __init__(self, scene: Any) -> None:
        self.overlay: PlacesOverlay | None = None
        self.shown = False
        self._states = scene.add_point_cloud(
            "/places/states",
            np.zeros((1, 3), np.float32),
            (0, 0, 0),
            point_size=0.16,
            point_shape="circle",
            precision="float32",
            visible=False,
        )
        # Per-segment colours from the start (a line node cannot switch to them later).
        self._paths = scene.add_line_segments(
            "/places/paths", NO_SEG, segment_colours(PATH, 1), thickness=0.05, visible=False
        )
        self._gateways = scene.add_line_segments(
            "/places/gateways", NO_SEG, segment_colours(GATEWAY, 1), thickness=0.06, visible=False
        )
        self._title = scene.add_label(
            "/places/title", "", visible=False, anchor="bottom-left", font_screen_scale=0.8
        )

    @property
    def run_id(self) -> str | None:
        """The run whose overlay this holds (shown or not), else None."""
        return None if self.overlay is None else self.overlay.run_id

    def set(self, overlay: PlacesOverlay | None, shown_run: str | None) -> None:
        """Hold ``overlay`` (None: none) and draw it if ``shown_run`` is its run."""
        if self.shown:
            self._hide()
        self.overlay = overlay
        self.shown = False
        self.follow(shown_run)

    def follow(self, shown_run: str | None) -> None:
        """The scene now shows ``shown_run``: draw the overlay or hide it accordingly."""
        want = self.overlay is not None and self.overlay.run_id == shown_run
        if want and not self.shown:
            self._show(self.overlay)  # type: ignore[arg-type]
        elif not want and self.shown:
            self._hide()
        self.shown = want

    def _show(self, o: PlacesOverlay) -> None:
        for node, points, colour in (
            (self._paths, o.paths, PATH),
            (self._gateways, o.gateways, GATEWAY),
        ):
            if len(points):
                node.points = points
                node.colors = segment_colours(colour, len(points))
            node.visible = bool(len(points))
        if len(o.states):
            self._states.points = o.states
            self._states.colors = o.state_colours
        self._states.visible = bool(len(o.states))
        self._title.text = o.title
        self._title.position = (*o.title_xy, 0.4)
        self._title.visible = True

    def _hide(self) -> None:
        for node in (self._states, self._paths, self._gateways, self._title):
            node.visible = False
