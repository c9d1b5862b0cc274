"""The map's nodes in the scene: floor, walls, unknown cells, targets (with labels), starts.

``draw_map`` (re)draws them under fixed names (``/map/...``) from a ``MapGeometry`` the
caller precomputed; the writer thread of ``soda_lab.scene.scene.LabScene`` calls it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from soda_lab.scene.geometry import MapGeometry, boxes_mesh

FLOOR = (246, 246, 242)
WALL = (70, 76, 88)
UNKNOWN_COLOUR = (190, 190, 190)
TARGET = (40, 160, 70)
START = (40, 110, 200)
EMPTY_MESH = (np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32))
NO_SEG = np.zeros((1, 2, 3), np.float32)


def safe_name(name: str) -> str:
    """A node-name-safe version of a map's own name (letters, digits, - and _)."""
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)[:64]


def draw_map(scene: Any, geo: MapGeometry, labels: dict[str, Any]) -> None:
    """Draw ``geo`` on viser's ``scene``; ``labels`` (target name -> label handle) is kept
    up to date (labels of targets the new map lacks are removed)."""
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
        scene.add_mesh_simple("/map/unknown", *EMPTY_MESH, color=UNKNOWN_COLOUR, visible=False)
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
    for name in list(labels):  # names are the map's own: bounded
        if name not in geo.targets:
            labels.pop(name).remove()
    for name, (x, y) in geo.targets.items():
        labels[name] = scene.add_label(
            f"/map/target_labels/{safe_name(name)}",
            name,
            position=(x, y + 0.25, 0.35),
            anchor="bottom-center",
            font_screen_scale=0.75,
        )
    scene.add_line_segments(
        "/map/starts",
        geo.start_arrows if geo.start_arrows.size else NO_SEG,
        START,
        thickness=0.04,
        visible=bool(geo.start_arrows.size),
    )
