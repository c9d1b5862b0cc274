"""``soda.sim.map_checks`` on hand-built grids: each problem is found, named by its field,
and a good map (and every built-in one) passes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from soda.sim import map_checks
from soda.sim.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from soda.sim.mapio import builtin_map_names, load_map

RES = 0.05


def room(width_m: float = 4.0, height_m: float = 3.0, **meta: object) -> OccupancyGrid:
    """A walled room (one-cell border) with a wall stub at x = 2 m from y = 0 to 1 m."""
    rows, cols = round(height_m / RES), round(width_m / RES)
    cells = np.full((rows, cols), FREE, dtype=np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = OCCUPIED
    cells[:20, 40] = OCCUPIED  # x in [2.0, 2.05), y in [0, 1)
    return OccupancyGrid(cells, RES, (0.0, 0.0), dict(meta))


def locs(problems: list[map_checks.Problem], severity: str = "error") -> list[tuple]:
    return [p.loc for p in problems if p.severity == severity]


def test_a_good_map_passes() -> None:
    g = room(
        starts={"a": [1.0, 2.0, 0.0]},
        targets={"b": [3.0, 2.0]},
        tasks=[["a", "b"]],
        robot_radius_m=0.2,
    )
    assert map_checks.check_map(g) == []


@pytest.mark.parametrize("name", builtin_map_names())
def test_every_builtin_map_passes(name: str) -> None:
    assert map_checks.errors(map_checks.check_map(load_map(name))) == []


def test_no_free_space() -> None:
    g = OccupancyGrid(np.full((10, 10), OCCUPIED, dtype=np.uint8), RES)
    problems = map_checks.check_map(g)
    assert locs(problems) == [("grid",)]
    assert "no free space" in problems[0].msg


def test_unknown_everywhere_is_no_free_space_either() -> None:
    g = OccupancyGrid(np.full((10, 10), UNKNOWN, dtype=np.uint8), RES)
    assert locs(map_checks.check_map(g)) == [("grid",)]


def test_a_robot_that_fits_nowhere() -> None:
    # A corridor 0.3 m wide: narrower than the 0.4 m disc.
    cells = np.full((40, 40), OCCUPIED, dtype=np.uint8)
    cells[17:23, 1:-1] = FREE  # 6 cells = 0.3 m
    problems = map_checks.check_map(OccupancyGrid(cells, RES))
    assert locs(problems) == [("grid",)]
    assert "fits nowhere" in problems[0].msg and "0.2 m" in problems[0].msg
    # A smaller robot fits.
    small = OccupancyGrid(cells, RES, meta={"robot_radius_m": 0.05})
    assert locs(map_checks.check_map(small)) == []


def test_a_start_inside_a_wall_near_a_wall_on_unknown_and_outside() -> None:
    g = room(
        starts={
            "in_wall": [2.02, 0.5, 0.0],
            "near": [1.9, 0.5, 90.0],  # 0.1 m from the stub: the disc overlaps it
            "out": [9.0, 1.0, 0.0],
            "ok": [1.0, 2.0, 0.0],
        }
    )
    g.cells[50:52, 60:62] = UNKNOWN
    g.meta["starts"]["unk"] = [3.02, 2.52, 0.0]
    problems = {p.loc: p.msg for p in map_checks.check_map(g) if p.severity == "error"}
    assert set(problems) == {
        ("starts", "in_wall"),
        ("starts", "near"),
        ("starts", "out"),
        ("starts", "unk"),
    }
    assert problems["starts", "in_wall"] == "start 'in_wall' at (2.02, 0.50) is inside a wall"
    assert "too close to a wall" in problems["starts", "near"]
    assert "outside the map" in problems["starts", "out"]
    assert "unknown space" in problems["starts", "unk"]


def test_a_start_just_clear_of_a_wall_is_fine() -> None:
    # The disc may come as close as it likes without overlapping (the simulator's rule).
    g = room(starts={"close": [2.0 - 0.21, 0.5, 0.0]})
    assert locs(map_checks.check_map(g)) == []
    g.meta["starts"]["close"] = [2.0 - 0.19, 0.5, 0.0]
    assert locs(map_checks.check_map(g)) == [("starts", "close")]


def test_targets_inside_or_closer_to_a_wall_than_the_radius() -> None:
    g = room(targets={"wall": [2.02, 0.5], "near": [1.9, 0.5], "ok": [3.0, 2.0]})
    problems = {p.loc: p.msg for p in map_checks.check_map(g) if p.severity == "error"}
    assert set(problems) == {("targets", "wall"), ("targets", "near")}
    assert "inside a wall" in problems["targets", "wall"]
    assert "closer than the robot's radius" in problems["targets", "near"]


def test_bad_names_shapes_and_tasks() -> None:
    g = room(
        starts={"a b": [1.0, 2.0, 0.0], "s": [1.0, 2.0]},
        targets={"t": [3.0, 2.0]},
        tasks=[["s", "t"], ["nobody", "t"], ["a b", "nowhere"], "x"],
        robot_radius_m=-1,
        goal_radius_m="far",
    )
    got = locs(map_checks.check_map(g))
    assert ("starts", "a b") in got  # the name
    assert ("starts", "s") in got  # two numbers, not three
    assert ("tasks", 1) in got and ("tasks", 2) in got and ("tasks", 3) in got
    assert ("robot_radius_m",) in got and ("goal_radius_m",) in got


def test_size_limits() -> None:
    assert map_checks.check_size(100, 100, 0.05) == []
    too_many = map_checks.check_size(10, map_checks.MAX_SIDE_CELLS + 1, 0.01)
    assert [p.loc for p in too_many] == [("width",)] and "too big" in too_many[0].msg
    too_long = map_checks.check_size(2100, 10, 0.1)  # 210 m
    assert [p.loc for p in too_long] == [("height",)] and "200 m" in too_long[0].msg
    assert [p.loc for p in map_checks.check_size(10, 10, 5.0)] == [("resolution",)]
    assert [p.loc for p in map_checks.check_size(10, 10, math.nan)] == [("resolution",)]


def test_warnings_do_not_block() -> None:
    # No start: a warning. Two rooms joined by nothing: the task cannot be driven.
    g = room()
    g.cells[:, 40] = OCCUPIED  # the stub becomes a full wall: two rooms
    assert locs(map_checks.check_map(g), "warning") == [("starts",)]
    g.meta.update(starts={"a": [1.0, 1.5, 0.0]}, targets={"b": [3.0, 1.5]}, tasks=[["a", "b"]])
    problems = map_checks.check_map(g)
    assert locs(problems) == []
    assert locs(problems, "warning") == [("tasks", 0)]
    assert "cannot get from 'a' to 'b'" in problems[0].msg


def test_wall_distance_is_exact() -> None:
    g = room()
    # The stub's left face is x = 2.0 m; the floor's top face (border row) y = 0.05 m.
    assert map_checks.wall_distance(g, 1.7, 0.5, 8.0) == pytest.approx(0.3)
    assert map_checks.wall_distance(g, 2.02, 0.5, 8.0) == 0.0
    assert map_checks.wall_distance(g, 1.0, 0.25, 8.0) == pytest.approx(0.2)
    assert map_checks.wall_distance(g, 9.0, 9.0, 8.0) == 0.0
