"""Checks a map must pass before a run may use it: each problem names its field.

A drawn, imported or edited map is usable by every run kind when

- its size is within the editor's limits: at most ``MAX_SIDE_CELLS`` cells and
  ``MAX_SIDE_M`` metres a side, a resolution in [``MIN_RESOLUTION``, ``MAX_RESOLUTION``] m;
- it has FREE space, and somewhere a robot of radius ``r`` (``meta['robot_radius_m']``,
  default 0.2 m, Sec. 4.1) fits with the margin ``sample_free_poses`` uses for random
  starts: clearance ``> r + res * sqrt(2)`` (``soda.sim.poses``);
- every start pose ``[x, y, theta_deg]`` puts the robot's disc wholly on FREE cells inside
  the map (``soda.sim.robot.disc_overlaps``, the test the simulator applies on reset);
- every target ``[x, y]`` lies on a FREE cell at least ``r`` from any wall or unknown cell
  (the robot's centre must be able to stand on it);
- every task ``[start, target]`` names a start and a target (or start) of the map.

Warnings do not stop a save: no start pose (runs then start at the roomiest spot), no task
(navigate runs then pick a far free goal), a task whose target cannot be reached from its
start through space where the disc fits (connected components of clearance >= r).

``check_map`` returns a list of :class:`Problem`; an empty list of errors means the map is
good. Pure functions over an :class:`~soda.sim.grid.OccupancyGrid` and its ``meta``; no
files, no web (the lab's editor and the CLI share them).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from soda.sim.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from soda.sim.robot import RobotParams, disc_overlaps

MAX_SIDE_CELLS = 4000
"""Most cells along either side of an edited map (16 million cells in all)."""
MAX_SIDE_M = 200.0
"""Longest side of an edited map, metres (a large building floor)."""
MIN_RESOLUTION = 0.005
"""Finest cell size, metres (5 mm)."""
MAX_RESOLUTION = 1.0
"""Coarsest cell size, metres: the robot (0.4 m across) must cover at least a cell or so."""
MAX_ROBOT_RADIUS_M = 5.0
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"
"""Names of starts and targets: as map names (letters, digits, '_', '-'; at most 64)."""

Severity = Literal["error", "warning"]


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a map: where (``loc``, a field path such as ``("starts", "a")``),
    what (``msg``, a sentence a first-time user can act on) and whether it blocks a save."""

    loc: tuple[str | int, ...]
    msg: str
    severity: Severity = "error"

    def as_dict(self) -> dict[str, Any]:
        return {"loc": list(self.loc), "msg": self.msg, "severity": self.severity}


def errors(problems: list[Problem]) -> list[Problem]:
    return [p for p in problems if p.severity == "error"]


# -- size ----------------------------------------------------------------------------------


def check_size(rows: int, cols: int, resolution: float) -> list[Problem]:
    """The size limits, checked before any cell is decoded (so a huge body costs nothing)."""
    out: list[Problem] = []
    if not (math.isfinite(resolution) and MIN_RESOLUTION <= resolution <= MAX_RESOLUTION):
        out.append(
            Problem(
                ("resolution",),
                f"resolution {resolution:g} m per cell is outside [{MIN_RESOLUTION:g}, "
                f"{MAX_RESOLUTION:g}] m",
            )
        )
        return out
    limit = f"at most {MAX_SIDE_CELLS} cells and {MAX_SIDE_M:g} m a side"
    for key, n in (("width", cols), ("height", rows)):
        if n < 2:
            out.append(Problem((key,), f"the map's {key} is {n} cell(s): it needs at least 2"))
        elif n > MAX_SIDE_CELLS:
            out.append(
                Problem(
                    (key,),
                    f"the map is too big: {key} {n} cells ({n * resolution:g} m); the limit is "
                    f"{limit}: use a coarser resolution or a smaller map",
                )
            )
        elif n * resolution > MAX_SIDE_M + 1e-9:
            out.append(
                Problem(
                    (key,),
                    f"the map is too big: {key} {n * resolution:g} m; the limit is {limit}",
                )
            )
    return out


# -- geometry helpers ----------------------------------------------------------------------


def wall_distance(grid: OccupancyGrid, x: float, y: float, reach: float) -> float:
    """Distance (m) from (x, y) to the nearest non-FREE cell or the map's edge, exactly
    (cells are squares); ``reach`` when nothing is that near. 0 inside a blocked cell."""
    if not grid.contains(x, y):
        return 0.0
    ox, oy = grid.origin
    res = grid.resolution
    xmin, xmax, ymin, ymax = grid.extent
    edge = min(x - xmin, xmax - x, y - ymin, ymax - y)
    reach = min(reach, edge)
    r0, c0 = grid.world_to_cell(x - reach, y - reach)
    r1, c1 = grid.world_to_cell(x + reach, y + reach)
    r0, c0 = max(r0, 0), max(c0, 0)
    r1, c1 = min(r1, grid.rows - 1), min(c1, grid.cols - 1)
    rows, cols = np.nonzero(grid.cells[r0 : r1 + 1, c0 : c1 + 1] != FREE)
    if rows.size == 0:
        return float(reach)
    cx0 = ox + (cols + c0) * res  # each blocked cell's lower-left corner
    cy0 = oy + (rows + r0) * res
    dx = np.maximum(np.maximum(cx0 - x, 0.0), x - (cx0 + res))
    dy = np.maximum(np.maximum(cy0 - y, 0.0), y - (cy0 + res))
    return float(min(reach, np.sqrt(dx * dx + dy * dy).min()))


def disc_fits(grid: OccupancyGrid, x: float, y: float, radius: float) -> bool:
    """Whether the robot's disc at (x, y) lies on FREE cells only (touching a wall is fine),
    by the simulator's own test."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return False
    ox, oy = grid.origin
    return not disc_overlaps(float(x), float(y), float(radius), grid.cells, grid.resolution, ox, oy)


def clearance_map(grid: OccupancyGrid) -> np.ndarray:
    """(rows, cols) metres from each cell centre to the nearest non-free cell centre."""
    from soda.sim.poses import clearance_m

    return clearance_m(grid)


def robot_radius(meta: dict[str, Any]) -> float:
    """``meta['robot_radius_m']`` when it is a usable number, else the thesis robot's."""
    r = meta.get("robot_radius_m")
    if isinstance(r, int | float) and not isinstance(r, bool) and math.isfinite(r) and r > 0:
        return float(r)
    return RobotParams.radius


def _where(grid: OccupancyGrid, x: float, y: float) -> str:
    """What lies under (x, y): 'outside', 'wall', 'unknown' or 'free'."""
    if not grid.contains(x, y):
        return "outside"
    row, col = grid.world_to_cell(x, y)
    value = int(grid.cells[row, col])
    return {OCCUPIED: "wall", UNKNOWN: "unknown", FREE: "free"}[value]


def _numbers(value: Any, n: int) -> list[float] | None:
    if not isinstance(value, list | tuple) or len(value) != n:
        return None
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return None
        out.append(float(v))
    return out


# -- the checks ----------------------------------------------------------------------------


def check_map(grid: OccupancyGrid) -> list[Problem]:
    """Every problem and warning of ``grid`` and its ``meta`` (see the module docstring)."""
    meta = grid.meta
    out = check_size(grid.rows, grid.cols, grid.resolution)
    if out:
        return out
    radius = meta.get("robot_radius_m")
    if radius is not None and (
        isinstance(radius, bool)
        or not isinstance(radius, int | float)
        or not math.isfinite(radius)
        or not 0 < radius <= MAX_ROBOT_RADIUS_M
    ):
        out.append(
            Problem(
                ("robot_radius_m",),
                f"robot radius must be a number of metres in (0, {MAX_ROBOT_RADIUS_M:g}], "
                f"got {radius!r}",
            )
        )
    goal = meta.get("goal_radius_m")
    if goal is not None and (
        isinstance(goal, bool)
        or not isinstance(goal, int | float)
        or not math.isfinite(goal)
        or not goal > 0
    ):
        out.append(
            Problem(("goal_radius_m",), f"goal radius must be a positive number, got {goal!r}")
        )
    r = robot_radius(meta)

    free = grid.cells == FREE
    if not free.any():
        out.append(
            Problem(
                ("grid",),
                "the map has no free space: every cell is a wall or unknown; erase some walls "
                "(the eraser paints free space)",
            )
        )
        return out
    clearance = clearance_map(grid)
    margin = r + grid.resolution * math.sqrt(2)
    widest = float(clearance.max())
    if widest <= margin:
        out.append(
            Problem(
                ("grid",),
                f"the robot (a disc of radius {r:g} m) fits nowhere: the roomiest free spot "
                f"has {widest:.2f} m to the nearest wall, it needs more than {margin:.2f} m; "
                "widen the free space",
            )
        )

    starts = meta.get("starts") or {}
    targets = meta.get("targets") or {}
    if not isinstance(starts, dict):
        out.append(Problem(("starts",), "starts must map names to [x, y, theta_deg]"))
        starts = {}
    if not isinstance(targets, dict):
        out.append(Problem(("targets",), "targets must map names to [x, y]"))
        targets = {}
    for name, value in starts.items():
        out.extend(_check_start(grid, str(name), value, r))
    for name, value in targets.items():
        out.extend(_check_target(grid, str(name), value, r))
    out.extend(_check_tasks(grid, meta.get("tasks"), starts, targets, clearance, r))
    if not starts:
        out.append(
            Problem(
                ("starts",),
                "no start pose: runs start at the roomiest spot (add one with the Start tool)",
                "warning",
            )
        )
    return out


def _check_name(kind: str, name: str) -> list[Problem]:
    if re.fullmatch(NAME_PATTERN, name):
        return []
    return [
        Problem(
            (kind + "s", name),
            f"{kind} name {name!r} is not allowed: use 1-64 letters, digits, '_' or '-', "
            "starting with a letter or digit",
        )
    ]


def _check_start(grid: OccupancyGrid, name: str, value: Any, r: float) -> list[Problem]:
    loc = ("starts", name)
    out = _check_name("start", name)
    pose = _numbers(value, 3)
    if pose is None:
        return [
            *out,
            Problem(loc, f"start {name!r} must be [x, y, theta_deg] numbers, got {value!r}"),
        ]
    x, y, _ = pose
    at = f"start {name!r} at ({x:.2f}, {y:.2f})"
    where = _where(grid, x, y)
    if where == "outside":
        out.append(Problem(loc, f"{at} is outside the map"))
    elif where == "wall":
        out.append(Problem(loc, f"{at} is inside a wall"))
    elif where == "unknown":
        out.append(
            Problem(loc, f"{at} is on unknown space: the robot may only stand on free space")
        )
    elif not disc_fits(grid, x, y, r):
        d = wall_distance(grid, x, y, r)
        out.append(
            Problem(
                loc,
                f"{at} is too close to a wall: the robot's disc (radius {r:g} m) would overlap "
                f"it ({d:.2f} m to the nearest wall); move it at least {r:g} m away",
            )
        )
    return out


def _check_target(grid: OccupancyGrid, name: str, value: Any, r: float) -> list[Problem]:
    loc = ("targets", name)
    out = _check_name("target", name)
    point = _numbers(value, 2)
    if point is None:
        return [*out, Problem(loc, f"target {name!r} must be [x, y] numbers, got {value!r}")]
    x, y = point
    at = f"target {name!r} at ({x:.2f}, {y:.2f})"
    where = _where(grid, x, y)
    if where == "outside":
        out.append(Problem(loc, f"{at} is outside the map"))
    elif where == "wall":
        out.append(Problem(loc, f"{at} is inside a wall"))
    elif where == "unknown":
        out.append(Problem(loc, f"{at} is on unknown space: put it on free space"))
    else:
        d = wall_distance(grid, x, y, r)
        if d < r - 1e-9:
            out.append(
                Problem(
                    loc,
                    f"{at} is {d:.2f} m from a wall, closer than the robot's radius ({r:g} m): "
                    "the robot could never stand on it",
                )
            )
    return out


def _check_tasks(
    grid: OccupancyGrid,
    tasks: Any,
    starts: dict[str, Any],
    targets: dict[str, Any],
    clearance: np.ndarray,
    r: float,
) -> list[Problem]:
    if tasks is None or tasks == []:
        if starts and targets:
            return [
                Problem(
                    ("tasks",),
                    "no task: navigate runs go from the first start to the first target far "
                    "enough away",
                    "warning",
                )
            ]
        return []
    if not isinstance(tasks, list):
        return [Problem(("tasks",), "tasks must be a list of [start, target] name pairs")]
    out: list[Problem] = []
    labels = None
    for i, task in enumerate(tasks):
        if not (
            isinstance(task, list | tuple)
            and len(task) == 2
            and all(isinstance(t, str) for t in task)
        ):
            out.append(
                Problem(("tasks", i), f"task {i + 1} must be [start, target] names, got {task!r}")
            )
            continue
        s, t = task
        if s not in starts:
            names = ", ".join(sorted(starts)) or "none"
            out.append(
                Problem(
                    ("tasks", i),
                    f"task {i + 1} starts at {s!r}, which is not a start (the starts: {names})",
                )
            )
            continue
        if t not in targets and t not in starts:
            names = ", ".join(sorted(targets)) or "none"
            out.append(
                Problem(
                    ("tasks", i),
                    f"task {i + 1} goes to {t!r}, which is not a target (the targets: {names})",
                )
            )
            continue
        a = _numbers(starts[s], 3)
        b = _numbers(targets.get(t, starts.get(t)), 2) or (_numbers(starts.get(t), 3) or [])[:2]
        if a is None or not b or not grid.contains(a[0], a[1]) or not grid.contains(b[0], b[1]):
            continue  # the start or target itself is reported
        if labels is None:
            from scipy import ndimage

            labels, _ = ndimage.label(clearance >= max(r - grid.resolution, 0.0) + 1e-12)
        la = labels[grid.world_to_cell(a[0], a[1])]
        lb = labels[grid.world_to_cell(b[0], b[1])]
        if la and lb and la != lb:
            out.append(
                Problem(
                    ("tasks", i),
                    f"task {i + 1}: the robot cannot get from {s!r} to {t!r}: no path wide "
                    f"enough for its disc (radius {r:g} m) joins them",
                    "warning",
                )
            )
    return out
