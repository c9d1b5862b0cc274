"""Build the project's own maps: the T-Maze (Sec. 4.2) and an ACES-4th-floor-like floor (Sec. 4.3).

Run ``python maps/build_maps.py`` from the repository root: it rewrites ``maps/tmaze.yaml`` +
``tmaze.pgm`` and ``maps/aces4.yaml`` + ``aces4.pgm`` (ROS ``map_server`` files, metadata under
``soda:``), checks them and prints a summary. The output is a pure function of this file.

Each map is a tiny builder that carves FREE corridors, rooms and discs out of a solid
(OCCUPIED) block, so every wall is solid and far thicker than the 0.15 m the laser needs, and
the map's outer frame is always wall.

Minimum-path estimates ("about 300 primitive actions" top-left -> bottom in the T-Maze, Sec.
6.1; "around 1200 actions" in ACES, Fig. 6.9) are computed, not asserted:

1. the configuration space is the free space eroded by the robot radius ``r``: a cell centre is
   drivable when its distance to the nearest non-free cell, minus half a cell, is >= ``r``;
2. Dijkstra over 8-connected drivable cells (no corner cutting) gives a grid path, which is
   shortened by greedy line-of-sight string pulling into a polyline of length ``L``;
3. the polyline is cut where it first comes within the goal radius (0.5 m, Sec. 6.1);
4. ``forward steps = ceil(L / d)`` and ``turn steps = sum_k ceil(|dtheta_k| / dphi)`` over the
   heading changes, the first measured from the start pose's heading, with ``d`` = drive speed x
   0.1 s and ``dphi`` = turn speed x 0.1 s (Tables 4.1-4.2). Each primitive action either
   drives or turns, so the estimate is their sum. Driving backwards (a1) is not used, which is
   harmless here because every start pose faces the way it must go.
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # plumbing: run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from soda.sim.grid import FREE, OCCUPIED, OccupancyGrid  # noqa: E402
from soda.sim.mapio import save_ros  # noqa: E402

RES = 0.05
"""Cell size of both maps, metres (spec decision: 5 cm cells)."""
ROBOT_RADIUS = 0.2
"""Robot disc radius, metres (Magellan Pro, diameter about 0.4 m, Sec. 4.1)."""
GOAL_RADIUS = 0.5
"""A target is reached when the robot's centre passes within this distance, metres (Sec. 6.1)."""
MIN_CLEARANCE = 0.35
"""Every target and start must be at least this far from any non-free cell, metres."""
STEP_S = 0.1
"""One primitive step, seconds (10 commands per second, Sec. 4.1)."""


# -- drawing helpers (free-space masks, row 0 = bottom) ---------------------------------------
def canvas(width_m: float, height_m: float) -> np.ndarray:
    """A solid block: an all-False free mask of ``width_m`` x ``height_m`` metres."""
    return np.zeros((round(height_m / RES), round(width_m / RES)), dtype=bool)


def _centres(free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ys = (np.arange(free.shape[0]) + 0.5) * RES
    xs = (np.arange(free.shape[1]) + 0.5) * RES
    return xs, ys


def rect(free: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> None:
    """Carve the axis-aligned box [x0, x1] x [y0, y1] (cells whose centre lies inside)."""
    xs, ys = _centres(free)
    cols = (xs > min(x0, x1)) & (xs < max(x0, x1))
    rows = (ys > min(y0, y1)) & (ys < max(y0, y1))
    free[np.ix_(rows, cols)] = True


def corridor(
    free: np.ndarray,
    a: Sequence[float],
    b: Sequence[float],
    width: float,
    extend: float | None = None,
) -> None:
    """Carve an axis-aligned corridor of ``width`` along the centre line a -> b.

    Both ends are extended by ``extend`` (default: half the width), so corridors meeting at a
    centre-line point join squarely (L, T and X junctions) and a dead end's wall stands
    ``width / 2`` past its end point. A branch that ends on a wider-walled corridor uses
    ``extend=0`` so it cannot poke through that corridor's far wall.
    """
    (xa, ya), (xb, yb) = a, b
    if xa != xb and ya != yb:
        raise ValueError(f"corridor {a} -> {b} is not axis-aligned")
    h = width / 2
    e = h if extend is None else extend
    if ya == yb:  # horizontal
        rect(free, min(xa, xb) - e, ya - h, max(xa, xb) + e, ya + h)
    else:
        rect(free, xa - h, min(ya, yb) - e, xa + h, max(ya, yb) + e)


def disc(free: np.ndarray, cx: float, cy: float, radius: float) -> None:
    """Carve a disc (cells whose centre lies inside)."""
    xs, ys = _centres(free)
    free |= (xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2 < radius**2


def to_grid(free: np.ndarray, meta: dict[str, Any], border_m: float = 0.15) -> OccupancyGrid:
    """Free mask -> OccupancyGrid (non-free is OCCUPIED), insisting on a solid outer frame."""
    n = math.ceil(border_m / RES)
    frame = np.ones_like(free)
    frame[n:-n, n:-n] = False
    if (free & frame).any():
        raise AssertionError(f"{meta['name']}: free space reaches the {border_m} m border")
    cells = np.where(free, FREE, OCCUPIED).astype(np.uint8)
    return OccupancyGrid(cells, RES, (0.0, 0.0), tidy(meta))


def tidy(value: Any) -> Any:
    """Plain YAML-safe values: floats rounded to 1e-6 m (0.9, not 0.8999999999999999)."""
    if isinstance(value, dict):
        return {k: tidy(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [tidy(v) for v in value]
    if isinstance(value, float | np.floating):
        return round(float(value), 6)
    if isinstance(value, np.integer):
        return int(value)
    return value


# -- the maps ----------------------------------------------------------------------------------
def build_tmaze() -> OccupancyGrid:
    """T-Maze (Sec. 4.2, Fig. 4.1, 6.1): a 10 m x 6 m T-shaped room.

    A 1.6 m corridor spans the top of the room; a 1.6 m stem runs from its middle down to the
    bottom wall; 0.2 m outer walls sit inside the 10 m x 6 m box. The width is our choice
    (spec decision): 1.6 m makes the top-left -> bottom minimum path about 300 primitive
    actions of 25 mm / 2 deg, as Sec. 6.1 reports.
    """
    W, H, wall, cw = 10.0, 6.0, 0.2, 1.6
    yc = H - wall - cw / 2  # centre line of the top corridor: 5.0
    xc = W / 2  # centre line of the stem: 5.0
    end = wall + 0.7  # targets sit 0.7 m from the end walls
    free = canvas(W, H)
    corridor(free, (wall + cw / 2, yc), (W - wall - cw / 2, yc), cw)
    corridor(free, (xc, wall + cw / 2), (xc, yc), cw)
    meta: dict[str, Any] = {
        "name": "tmaze",
        "description": (
            "T-Maze (Provost 2007, Sec. 4.2, Fig. 4.1): a 10 m x 6 m T-shaped room, a 1.6 m "
            "corridor along the top and a 1.6 m stem down from its middle; one decision point "
            "(the junction); targets at the three extremities (Fig. 6.1)."
        ),
        "corridor_widths_m": {"top": cw, "stem": cw},
        "targets": {
            "top_left": [end, yc],
            "top_right": [W - end, yc],
            "bottom": [xc, end],
            "junction": [xc, yc],
        },
        "starts": {
            "top_left": [end, yc, 0.0],
            "top_right": [W - end, yc, 180.0],
            "bottom": [xc, end, 90.0],
            "junction": [xc, yc, 270.0],
        },
        "motor": {"drive_mps": 0.25, "turn_dps": 20.0},
        "tasks": [
            [a, b]
            for a in ("top_left", "top_right", "bottom")
            for b in ("top_left", "top_right", "bottom")
            if a != b
        ],
        "robot_radius_m": ROBOT_RADIUS,
        "goal_radius_m": GOAL_RADIUS,
    }
    return to_grid(free, meta)


def build_aces4() -> OccupancyGrid:
    """An ACES-4th-floor-like floor (Sec. 4.3, Fig. 4.4, 6.8), drawn by us: 40 m x 35 m.

    The original map is not public (spec decision). This one has the features the thesis
    names: a ring of long 2 m outer corridors (four L corners, 0.3 m solid outer wall), a
    9 m round atrium west of centre with 2.2 m corridors running into it from the west, east
    and north, a 2.2 m corridor south out of the atrium that ends in a dead end, a 1.8 m link
    corridor in the upper left, a 1.8 m cross corridor in the lower right, and a shallow
    alcove off the left corridor. Exactly eight corridor junctions (seven T, one X at the
    atrium), each in its own 10 m x 10 m (x, y) bin (Sec. 6.3 gives the agent those bins).
    """
    W, H = 40.0, 35.0
    ring_w, cross_w, link_w = 2.0, 2.2, 1.8
    xl, xr, yb, yt = 1.3, W - 1.3, 1.3, H - 1.3  # ring centre lines
    ax, ay, ar = 18.0, 19.5, 4.5  # atrium centre and radius
    y_link = 28.5  # upper-left link corridor, ring -> north arm
    x_cross = 29.0  # lower-right corridor, bottom ring -> east arm
    y_dead = 8.0  # end point of the dead-end corridor south of the atrium
    free = canvas(W, H)
    ring = [(xl, yb), (xr, yb), (xr, yt), (xl, yt)]
    for a, b in itertools.pairwise([*ring, ring[0]]):
        corridor(free, a, b, ring_w)
    disc(free, ax, ay, ar)
    corridor(free, (xl, ay), (xr, ay), cross_w, extend=0.0)  # west + east arms
    corridor(free, (ax, ay), (ax, yt), cross_w, extend=0.0)  # north arm
    corridor(free, (ax, ay), (ax, y_dead), cross_w)  # south arm, a dead end
    corridor(free, (xl, y_link), (ax, y_link), link_w, extend=0.0)
    corridor(free, (x_cross, yb), (x_cross, ay), link_w, extend=0.0)
    alcove = (xl + ring_w / 2, 8.5, xl + ring_w / 2 + 1.2, 11.5)  # 3 m wide, 1.2 m deep
    rect(free, *alcove)

    intersections = [
        ("centre_right", "T", xr, ay),
        ("east_cross", "T", x_cross, ay),
        ("atrium", "X", ax, ay),
        ("centre_left", "T", xl, ay),
        ("top_centre", "T", ax, yt),
        ("upper_centre", "T", ax, y_link),
        ("upper_left", "T", xl, y_link),
        ("bottom_right", "T", x_cross, yb),
    ]
    targets: dict[str, list[float]] = {"start": [xr, ay], "goal": [xl, yb]}
    targets.update({name: [x, y] for name, _, x, y in intersections})
    meta: dict[str, Any] = {
        "name": "aces4",
        "description": (
            "ACES-4th-floor-like floor (Provost 2007, Sec. 4.3, Fig. 4.4; drawn by the project, "
            "the original map is not public): 40 m x 35 m, a ring of 2 m outer corridors, a "
            "9 m round atrium with 2.2 m corridors into it from west, east and north and a "
            "dead end to the south, two 1.8 m cross corridors, an alcove; T and L "
            "intersections, eight junctions. Task (Fig. 6.8): centre-right intersection to "
            "the lower-left corner."
        ),
        "corridor_widths_m": {"ring": ring_w, "atrium_arms": cross_w, "cross": link_w},
        "atrium": {"centre": [ax, ay], "diameter_m": 2 * ar},
        "intersections": [
            {"name": name, "kind": kind, "xy": [x, y]} for name, kind, x, y in intersections
        ],
        "landmarks": {
            "dead_end": [ax, y_dead],
            "alcove": [(alcove[0] + alcove[2]) / 2, (alcove[1] + alcove[3]) / 2],
            "corners": [[xl, yb], [xr, yb], [xr, yt], [xl, yt]],
        },
        "targets": targets,
        "starts": {"start": [xr, ay, 180.0]},  # facing west, toward the atrium
        "motor": {"drive_mps": 0.5, "turn_dps": 20.0},
        "tasks": [["start", "goal"]],
        "robot_radius_m": ROBOT_RADIUS,
        "goal_radius_m": GOAL_RADIUS,
        "xy_bin_m": 10.0,
        "timeout_steps": 30_000,  # Sec. 6.3: an episode's time-out on the ACES floor
        "explore_walk": "tf",  # Sec. 4.3: ACES was explored with a random walk over TF macros
    }
    return to_grid(free, meta)


# -- checks and path estimates ------------------------------------------------------------------
def clearance_m(grid: OccupancyGrid, x: float, y: float, search_m: float = 2.0) -> float:
    """Exact distance from point (x, y) to the nearest non-free cell (0 inside one)."""
    r0, c0 = grid.world_to_cell(x, y)
    n = math.ceil(search_m / grid.resolution)
    rows = slice(max(r0 - n, 0), min(r0 + n + 1, grid.rows))
    cols = slice(max(c0 - n, 0), min(c0 + n + 1, grid.cols))
    rr, cc = np.nonzero(grid.blocked[rows, cols])
    if rr.size == 0:
        return search_m
    ox, oy = grid.origin
    x0 = ox + (cc + cols.start) * grid.resolution
    y0 = oy + (rr + rows.start) * grid.resolution
    dx = np.maximum(np.maximum(x0 - x, x - (x0 + grid.resolution)), 0.0)
    dy = np.maximum(np.maximum(y0 - y, y - (y0 + grid.resolution)), 0.0)
    return float(min(np.hypot(dx, dy).min(), search_m))


def drivable(grid: OccupancyGrid, radius: float) -> np.ndarray:
    """Cells whose centre can hold the robot's disc: free space eroded by ``radius``."""
    dist = ndimage.distance_transform_edt(grid.cells == FREE) * grid.resolution
    return dist - grid.resolution / 2 >= radius


def _line_of_sight(grid: OccupancyGrid, mask: np.ndarray, p: np.ndarray, q: np.ndarray) -> bool:
    """Whether every point of segment p-q (sampled every quarter cell) lies in ``mask``."""
    res = grid.resolution
    n = max(int(np.ceil(np.hypot(*(q - p)) / (res / 4))), 1)
    pts = p + np.linspace(0.0, 1.0, n + 1)[:, None] * (q - p) - np.asarray(grid.origin)
    return bool(
        mask[np.floor(pts[:, 1] / res).astype(int), np.floor(pts[:, 0] / res).astype(int)].all()
    )


def estimate_path(
    grid: OccupancyGrid, start: Sequence[float], goal: Sequence[float]
) -> dict[str, Any]:
    """Estimated minimum primitive-action count from start pose [x, y, theta_deg] to goal [x, y].

    The count along the (near) length-shortest path, see the module docstring. Returns the
    path length to the goal circle, forward and turn steps, their total and the step sizes.
    """
    meta = grid.meta
    step_m = meta["motor"]["drive_mps"] * STEP_S
    turn_deg = meta["motor"]["turn_dps"] * STEP_S
    ok = drivable(grid, meta["robot_radius_m"])
    ids = np.full(ok.shape, -1, dtype=np.int64)
    ids[ok] = np.arange(int(ok.sum()))
    # plumbing: 8-connected graph over drivable cells, diagonals only where both sides are clear
    src, dst, wts = [], [], []
    R, C = ok.shape
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ra, rb = slice(max(0, -dr), R - max(0, dr)), slice(max(0, dr), R - max(0, -dr))
        ca, cb = slice(max(0, -dc), C - max(0, dc)), slice(max(0, dc), C - max(0, -dc))
        both = ok[ra, ca] & ok[rb, cb]
        if dr and dc:
            both &= ok[ra, cb] & ok[rb, ca]
        ia, ib = ids[ra, ca][both], ids[rb, cb][both]
        src += [ia, ib]
        dst += [ib, ia]
        wts += [np.full(ia.size, math.hypot(dr, dc))] * 2
    n = int(ok.sum())
    graph = csr_matrix((np.concatenate(wts), (np.concatenate(src), np.concatenate(dst))), (n, n))
    s_cell = grid.world_to_cell(start[0], start[1])
    g_cell = grid.world_to_cell(goal[0], goal[1])
    s_id, g_id = int(ids[s_cell]), int(ids[g_cell])
    if s_id < 0 or g_id < 0:
        raise AssertionError(f"{grid.name}: start {start} or goal {goal} is not drivable")
    _, pred = dijkstra(graph, indices=s_id, return_predecessors=True)
    if pred[g_id] < 0 and g_id != s_id:
        raise AssertionError(f"{grid.name}: goal {goal} is unreachable from {start}")
    chain = [g_id]
    while chain[-1] != s_id:
        chain.append(int(pred[chain[-1]]))
    rows, cols = np.nonzero(ok)
    cells = np.array([[cols[i], rows[i]] for i in chain[::-1]], dtype=float)
    pts = (cells + 0.5) * grid.resolution + np.asarray(grid.origin)
    pts[0], pts[-1] = start[:2], goal[:2]
    # greedy string pulling: extend each straight leg while the robot's centre keeps clear
    poly = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        j = i + 1
        while j + 1 < len(pts) and _line_of_sight(grid, ok, pts[i], pts[j + 1]):
            j += 1
        poly.append(pts[j])
        i = j
    # second pass: drop any vertex its neighbours can see past (removes cell-lattice wiggles)
    changed = True
    while changed:
        changed = False
        k = 1
        while k < len(poly) - 1:
            if _line_of_sight(grid, ok, poly[k - 1], poly[k + 1]):
                del poly[k]
                changed = True
            else:
                k += 1
    poly_a = np.array(poly)
    # stop where the centre first comes within the goal radius
    length, legs = 0.0, []
    for p, q in itertools.pairwise(poly_a):
        seg = q - p
        seg_len = float(np.hypot(*seg))
        d_goal = np.asarray(goal[:2]) - p
        # first t in [0, 1] with |p + t seg - goal| <= goal radius (a quadratic in t)
        a2, b2 = seg_len**2, -2 * float(d_goal @ seg)
        c2 = float(d_goal @ d_goal) - meta["goal_radius_m"] ** 2
        disc2 = b2 * b2 - 4 * a2 * c2
        t_hit = None
        if c2 <= 0:
            t_hit = 0.0
        elif disc2 >= 0 and a2 > 0:
            t = (-b2 - math.sqrt(disc2)) / (2 * a2)
            if 0.0 <= t <= 1.0:
                t_hit = t
        if t_hit is not None:
            length += t_hit * seg_len
            if t_hit > 0:
                legs.append(seg)
            break
        length += seg_len
        legs.append(seg)
    heading = math.radians(start[2])
    turn_steps = 0
    for seg in legs:
        h = math.atan2(seg[1], seg[0])
        dtheta = abs(math.degrees((h - heading + math.pi) % (2 * math.pi) - math.pi))
        turn_steps += math.ceil(dtheta / turn_deg - 1e-9)
        heading = h
    forward = math.ceil(length / step_m - 1e-9)
    return {
        "length_m": round(length, 2),
        "forward_steps": forward,
        "turn_steps": turn_steps,
        "primitive_actions": forward + turn_steps,
        "step_m": step_m,
        "turn_step_deg": turn_deg,
    }


def check(grid: OccupancyGrid) -> None:
    """Assert the invariants every project map must satisfy (see the module docstring)."""
    name = grid.name
    free = grid.cells == FREE
    for kind, named in (("target", grid.meta["targets"]), ("start", grid.meta["starts"])):
        for key, p in named.items():
            assert grid.contains(p[0], p[1]), f"{name}: {kind} {key} {p} is off the map"
            assert free[grid.world_to_cell(p[0], p[1])], f"{name}: {kind} {key} is not free"
            c = clearance_m(grid, p[0], p[1])
            assert c >= MIN_CLEARANCE, f"{name}: {kind} {key} has {c:.2f} m clearance"
    _, n_free = ndimage.label(free)
    assert n_free == 1, f"{name}: free space has {n_free} components, not 1"
    labels, _ = ndimage.label(drivable(grid, grid.meta["robot_radius_m"]))
    points = [*grid.meta["targets"].values(), *grid.meta["starts"].values()]
    comps = {int(labels[grid.world_to_cell(p[0], p[1])]) for p in points}
    assert len(comps) == 1 and 0 not in comps, f"{name}: targets not mutually reachable"
    if "xy_bin_m" in grid.meta:  # Sec. 6.3: the bins give each intersection its own signature
        b = grid.meta["xy_bin_m"]
        bins = [tuple(int(v // b) for v in j["xy"]) for j in grid.meta["intersections"]]
        assert len(set(bins)) == len(bins), f"{name}: two intersections share an (x, y) bin"


def annotate_paths(grid: OccupancyGrid) -> None:
    """Add ``meta['path_estimates']`` ("start->goal" -> estimate) for every task."""
    meta = grid.meta
    meta["path_estimates"] = tidy(
        {
            f"{a}->{b}": estimate_path(grid, meta["starts"][a], meta["targets"][b])
            for a, b in meta["tasks"]
        }
    )


BUILDERS = {"tmaze": build_tmaze, "aces4": build_aces4}


def main(out_dir: Path = ROOT / "maps") -> None:
    for name, build in BUILDERS.items():
        grid = build()
        check(grid)
        annotate_paths(grid)
        path = save_ros(grid, out_dir / f"{name}.yaml")
        print(
            f"{name}: {grid.width_m:.1f} m x {grid.height_m:.1f} m, {grid.cols} x {grid.rows} "
            f"cells of {grid.resolution} m, free fraction {grid.free_fraction():.3f} -> {path}"
        )
        points = [*grid.meta["targets"].values(), *grid.meta["starts"].values()]
        worst = min(clearance_m(grid, p[0], p[1]) for p in points)
        print(f"  {len(points)} targets/starts, least clearance {worst:.2f} m")
        for j in grid.meta.get("intersections", []):
            print(f"  {j['kind']} junction {j['name']} at {j['xy']}")
        for task, est in grid.meta["path_estimates"].items():
            print(
                f"  {task}: {est['length_m']:.2f} m = {est['forward_steps']} forward "
                f"+ {est['turn_steps']} turn = {est['primitive_actions']} primitive actions"
            )


if __name__ == "__main__":
    main()
